# How the network runs in task=stream (anomalyzoo/engine/infer_paths.py, INFER_PATHS).
# auto: the path that keeps the precision the run was evaluated at (metrics.json params.precision):
# bf16 / cuda_bf16 for a bf16 run; an fp32 run gets cuda with a GPU, else onnx (channels_last
# without onnxruntime). benchmarks/NOTES.md has the measurements behind the fp32 choice.
path: auto             # auto | eager | channels_last | fused | bf16 | compile | onnx | int8 | cuda | cuda_fp16 | cuda_bf16
# threads: the top-level `threads` setting (conf/config.yaml) sets torch's and ONNX Runtime's
# intra-op threads for every task, the stream included.

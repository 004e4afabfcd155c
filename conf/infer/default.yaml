# How the network runs in task=stream (anomalyzoo/engine/infer_paths.py, INFER_PATHS).
# auto: the path that keeps the precision the run was evaluated at (metrics.json params.precision):
# bf16 / cuda_bf16 for a bf16 run; an fp32 run gets cuda with a GPU, else onnx (channels_last
# without onnxruntime). benchmarks/NOTES.md has the measurements behind the fp32 choice.
path: auto             # auto | eager | channels_last | fused | bf16 | bf16_weights | compile | compile_bf16 | onnx | int8 | cuda | cuda_fp16 | cuda_bf16
# threads: the top-level `threads` setting (conf/config.yaml) sets torch's and ONNX Runtime's
# intra-op threads for every task. Unset (null), the stream gives its path all cores but one:
# the decode thread keeps its core. `python -m anomalyzoo` sets OMP_WAIT_POLICY=PASSIVE
# unless the environment already has it: idle OpenMP threads sleep instead of spinning
# (a spinning pool made realtime latency 100x worse on 2 cores: docs/benchmarks.md).

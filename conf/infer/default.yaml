# How the network runs in task=stream (anomalyzoo/engine/infer_paths.py, INFER_PATHS).
# auto: cuda_bf16/cuda_fp16 with a GPU; bf16 on CPUs with native bf16 (AMX/AVX512-BF16); else onnx
# (channels_last without onnxruntime). benchmarks/NOTES.md has the measurements behind this.
path: auto             # auto | eager | channels_last | fused | bf16 | compile | onnx | int8 | cuda | cuda_fp16 | cuda_bf16
threads: null          # intra-op threads for torch / ONNX Runtime; null = library default (all cores).
                       # On a 2-core machine shared with other work, 1 is faster and steadier at batch 1.

# How the network runs in task=stream (anomalyzoo/engine/infer_paths.py, INFER_PATHS).
# auto: cuda_bf16/cuda_fp16 with a GPU; bf16 on CPUs with native bf16 (AMX/AVX512-BF16); else channels_last.
path: auto             # auto | eager | channels_last | bf16 | compile | onnx | int8 | cuda | cuda_fp16 | cuda_bf16
threads: null          # intra-op threads for torch / ONNX Runtime; null = library default (all cores)

# How the network runs (anomalyzoo/deploy/paths.py, INFER_PATHS), in the test stage (fit,
# task=test) and task=stream alike (anomalyzoo/deploy/predictor.py). A named path runs as named
# in both. auto in the test stage: the reference path of the run's precision (32-true: eager,
# bf16-*: bf16, cuda* on a GPU).
# auto in task=stream, on a CPU: measured (anomalyzoo/stream/auto_path.py). Paths of the precision
# the run was evaluated at (metrics.json params.precision: bf16 | bf16_weights for a bf16 run,
# onnx | channels_last | fused | eager for fp32; no bf16_weights without native bf16;
# compile/int8 only by name) are timed for a second each beside a decoding thread, once per machine and model
# (cached in $ANOMALYZOO_CACHE or ~/.cache/anomalyzoo/infer_auto.json); the fastest whose p90
# latency fits stream.latency_budget_ms (realtime) and whose errors agree with the test stage's
# path is run. stream_summary.json (infer_auto) says what was measured and why it won.
# With a GPU: cuda_bf16 / cuda_fp16 / cuda, the run's precision.
path: auto             # auto | eager | channels_last | fused | bf16 | bf16_weights | compile | compile_bf16 | onnx | int8 | cuda | cuda_fp16 | cuda_bf16
# members: model=fused only (anomalyzoo/deploy/member_paths.py): each member runs on its own path,
# the fusion in fp32. infer.path=P runs every member on P where it can, else on its reference
# (eager: the fused test stage's); auto in the test stage: eager for every member; auto in
# task=stream on a CPU: measured per member, the fastest path agreeing with eager.
# null: no pin. A list with one path or null per member ('infer.members=[onnx,null]'), or a
# mapping from a member's index or model name to a path ('infer.members={feature_gauss: onnx}').
members: null
# threads: the top-level `threads` setting (conf/config.yaml) sets torch's and ONNX Runtime's
# intra-op threads for every task. Unset (null), the stream gives its path all cores but one:
# the decode thread keeps its core. `python -m anomalyzoo` sets OMP_WAIT_POLICY=PASSIVE
# unless the environment already has it: idle OpenMP threads sleep instead of spinning
# (what a spinning pool does to realtime latency on 2 cores: docs/benchmarks.md,
# "Threads and OpenMP waiting: realtime latency").

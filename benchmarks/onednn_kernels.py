"""Which oneDNN kernel does each convolution of a training step run, per precision and layout?

    python benchmarks/onednn_kernels.py [--model resae_lite] [--batch 64] [--steps 3]

Runs the plain training step that benchmarks/train_throughput.py times (benchmarks/common/
training.py: the run's network, loss and Adam) in a child process per configuration with
``ONEDNN_VERBOSE=1`` (set before torch loads oneDNN), over --steps steps after one warm-up step, and tables oneDNN's own log: per primitive
(convolution, reorder, ...), direction (forward, backward_data, backward_weights) and
implementation (e.g. ``brg_conv_bwd_w:avx512_core_amx_bf16``, ``jit:avx512_core``, ``gemm``,
``ref``), how many calls and their milliseconds per step. A ``ref`` or ``gemm`` kernel, or
reorders around every convolution, is what would keep a bf16 step far from the matmul rate.
Ops torch runs itself (BatchNorm, activations, the optimiser) do not appear: see
benchmarks/train_profile.py for those.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
from pathlib import Path

from anomalyzoo.hardware import cpu_has_bf16
from common.measure import cpu_name, loadavg
from common.training import CONFIGS

# run with benchmarks/ as its working directory: ``python -c`` puts that first on the path
CHILD = """
from common.training import Frames, config, plain_step
cfg = config({model!r}, {precision!r}, {cl!r})
size = int(cfg.model.input_size)
step = plain_step(cfg, {cl!r})
batch = Frames({batch}, size).images
step(batch)
print("#MARK", flush=True)
for _ in range({steps}):
    step(batch)
"""


def kernels(model: str, precision: str, cl: bool, batch: int, steps: int) -> dict:
    """{(primitive, direction, implementation): [calls, ms]} per step, from oneDNN's log of the
    timed steps (after the warm-up step's marker)."""
    code = CHILD.format(model=model, precision=precision, cl=cl, batch=batch, steps=steps)
    env = {**os.environ, "ONEDNN_VERBOSE": "1", "DNNL_VERBOSE": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parent).stdout
    table: dict = collections.defaultdict(lambda: [0, 0.0])
    timed = False
    for line in out.splitlines():
        if line.startswith("#MARK"):
            timed = True
            continue
        if not timed or not line.startswith(("onednn_verbose", "dnnl_verbose")) or ",exec," not in line:
            continue
        f = line.split(",")
        i = f.index("cpu")  # ... exec,cpu,<primitive>,<implementation>,<direction>, ... ,<ms>
        key = (f[i + 1], f[i + 3], f[i + 2])
        table[key][0] += 1
        table[key][1] += float(f[-1])
    return {k: [c / steps, ms / steps] for k, (c, ms) in table.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="resae_lite")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="also write the tables here")
    args = ap.parse_args()
    configs = [c for c in CONFIGS if cpu_has_bf16() or not c[1].startswith("bf16")]
    before = loadavg()
    results = {}
    for label, precision, cl in configs:
        results[label] = kernels(args.model, precision, cl, args.batch, args.steps)
    print(f"Machine: {cpu_name()}, native bf16: {cpu_has_bf16()}; load average before {before}, "
          f"after {loadavg()}. {args.model}, batch {args.batch}; oneDNN calls and ms per training "
          f"step, mean of {args.steps} steps after one warm-up step")
    for label, table in results.items():
        print(f"\n**{label}** ({sum(ms for _, ms in table.values()):.1f} ms of oneDNN per step)\n")
        print("| primitive | direction | implementation | calls / step | ms / step |")
        print("|---|---|---|---|---|")
        for (prim, direction, impl), (calls, ms) in sorted(table.items(), key=lambda kv: -kv[1][1]):
            print(f"| {prim} | {direction} | {impl} | {calls:.0f} | {ms:.1f} |")
    if args.json:
        args.json.write_text(json.dumps({k: {" / ".join(kk): v for kk, v in t.items()}
                                         for k, t in results.items()}, indent=1))


if __name__ == "__main__":
    main()

"""How fast does `model=feature_gauss` extract its features in fp32 and in bf16, and how far apart are they?

    python benchmarks/feature_precision.py [--size 128] [--budget-s 2] [--threads N]

feature_gauss (anomalyzoo/models/feature_gauss.py) runs its backbone under bf16 autocast at a
bf16 run precision (``bf16_features``: `precision=auto` picks bf16 on a CPU with native bf16).
This times its ``features`` on random frames at batch 1, 16 and 64, in fp32 (NCHW) and under
bf16 autocast, as the median ms per frame over as many calls as fit in --budget-s, and prints
the largest relative distance between the two precisions' feature vectors. One markdown table,
with the CPU, its fp32/bf16 matmul rates (benchmarks/common/measure.py) and the load average
before and after. The backbone's weights are the pinned ImageNet ones (the `features` extra).
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `python -m anomalyzoo` does, before torch

import argparse
import sys
import time

import torch

from anomalyzoo.config import compose
from anomalyzoo.hardware import cores, cpu_has_bf16
from anomalyzoo.models.zoo import build_network
from common.measure import cpu_name, loadavg, matmul_rates, median_time

BATCHES = (1, 16, 64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=128, help="input size (model.input_size)")
    ap.add_argument("--budget-s", type=float, default=2.0, help="timing budget per measurement")
    ap.add_argument("--threads", type=int, default=cores(), help="intra-op threads (default: all cores)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    load_before = loadavg()
    native = cpu_has_bf16()
    rates = matmul_rates(0.5, native)
    net = build_network(compose(["model=feature_gauss", f"model.input_size={args.size}"]).model).eval()
    rows = []
    with torch.inference_mode():
        for batch in BATCHES:
            x = torch.rand(batch, 3, args.size, args.size, generator=torch.Generator().manual_seed(batch))

            def bf16():
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    return net.features(x)

            fp32_ms = 1000 * median_time(lambda: net.features(x), args.budget_s) / batch
            bf16_ms = 1000 * median_time(bf16, args.budget_s) / batch
            a, b = net.features(x).double(), bf16().double()
            dev = float(((a - b).norm(dim=1) / a.norm(dim=1)).max())
            rows.append((batch, fp32_ms, bf16_ms, dev))
            print(f"# batch {batch}: fp32 {fp32_ms:.2f} ms/frame, bf16 {bf16_ms:.2f}, deviation {dev:.1e}",
                  file=sys.stderr, flush=True)
    print(f"feature_gauss features at {args.size}² ({', '.join(net.backbone.layers)}), "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {cpu_name()}, {cores()} cores, "
          f"{args.threads} threads, native bf16: {native}; matmul fp32 {rates['fp32']:.0f} GFLOP/s, "
          f"bf16 {rates['bf16']:.0f} GFLOP/s; load average before {load_before}, after {loadavg()}\n")
    print("| batch | fp32 ms/frame | bf16 ms/frame | bf16 speed-up | largest relative feature distance, bf16 vs fp32 |")
    print("|---|---|---|---|---|")
    for batch, f, b, dev in rows:
        print(f"| {batch} | {f:.2f} | {b:.2f} | {f / b:.2f}× | {dev:.1e} |")


if __name__ == "__main__":
    main()

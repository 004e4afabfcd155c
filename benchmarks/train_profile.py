"""Where a training step's time goes, per kind of op, at each precision and layout.

    python benchmarks/train_profile.py [--model resae_lite] [--batch 64] [--steps 10] [--busy] [--threads N]
        [--configs "fp32,fp32 channels-last,bf16-mixed (channels-last),bf16-true (channels-last)"]

The plain training step that benchmarks/train_throughput.py times (benchmarks/common/training.py:
the run's own network, loss and Adam; forward, loss, backward, step), profiled with torch.profiler over --steps steps after
warm-up. Each aten op's self CPU time is put in one bucket: convolution forward, convolution
backward, BatchNorm forward / backward, activations (forward and backward), dtype casts and
copies, the optimiser's update, and the rest (the loss, views, allocation). One markdown table
per run: ms per step in each bucket and its share, and the step's frames/s measured outside the
profiler in the same run. The CPU, both matmul rates and the load average are printed. --busy
runs it beside one busy process (`python -c 'while True: pass'`).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time

import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils.data import DataLoader

from anomalyzoo.hardware import cores, cpu_has_bf16
from common.measure import cpu_name, loadavg, matmul_rates
from common.training import CONFIGS, Frames, config, plain_step

# op-name fragment -> bucket; the first match wins, so the specific names come first
BUCKETS = [
    ("convolution_backward", "conv backward"),
    ("batch_norm_backward", "BatchNorm backward"),
    ("threshold_backward", "activations"),
    ("convolution", "conv forward"),
    ("batch_norm", "BatchNorm forward"),
    ("relu", "activations"), ("sigmoid", "activations"),
    ("_foreach", "optimiser"), ("addcdiv", "optimiser"), ("addcmul", "optimiser"),
    ("lerp", "optimiser"), ("sqrt", "optimiser"),
    ("_to_copy", "casts and copies"), ("copy_", "casts and copies"), ("aten::to", "casts and copies"),
    ("contiguous", "casts and copies"), ("clone", "casts and copies"),
]
ORDER = ["conv forward", "conv backward", "BatchNorm forward", "BatchNorm backward",
         "activations", "casts and copies", "optimiser", "other"]


def bucket(name: str) -> str:
    return next((b for fragment, b in BUCKETS if fragment in name), "other")


def measure(cfg, channels_last: bool, batch: torch.Tensor, steps: int, warmup: int):
    step = plain_step(cfg, channels_last)
    for _ in range(warmup):
        step(batch)
    start = time.perf_counter()
    for _ in range(steps):
        step(batch)
    fps = steps * len(batch) / (time.perf_counter() - start)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            step(batch)
    ms = {b: 0.0 for b in ORDER}
    for evt in prof.key_averages():
        if evt.key.startswith("aten::") or evt.key.startswith("mkldnn"):
            ms[bucket(evt.key)] += evt.self_cpu_time_total / 1e3 / steps
    return fps, ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="resae_lite")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--busy", action="store_true")
    ap.add_argument("--threads", type=int, default=None, help="intra-op threads (default: all cores)")
    ap.add_argument("--configs", default=None,
                    help="comma-separated subset of: " + ", ".join(c[0] for c in CONFIGS))
    args = ap.parse_args()
    chosen = [c for c in CONFIGS if args.configs is None or c[0] in args.configs.split(",")]
    if args.threads:
        torch.set_num_threads(args.threads)
    if not cpu_has_bf16():  # emulated bf16 is far slower: not a configuration to profile
        chosen = [c for c in chosen if not c[1].startswith("bf16")]
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.busy else None
    try:
        before = loadavg()
        rates = matmul_rates(2.0, cpu_has_bf16())
        rows = []
        for label, precision, cl in chosen:
            cfg = config(args.model, precision, cl)
            size = int(cfg.model.input_size)
            loader = DataLoader(Frames(args.batch, size), batch_size=args.batch)
            batch = next(iter(loader))["image"]
            fps, ms = measure(cfg, cl, batch, args.steps, args.warmup)
            rows.append((label, fps, ms))
        after = loadavg()
    finally:
        if busy is not None:
            busy.kill()
    print(f"Machine: {cpu_name()}, {cores()} cores, {torch.get_num_threads()} intra-op threads, "
          f"torch {torch.__version__}, native bf16: {cpu_has_bf16()}; "
          f"{'beside one busy process' if args.busy else 'no competing load started'}; "
          f"load average before {before}, after {after}")
    print(f"Matmul rates in this run: fp32 2048^3 {rates['fp32']:.1f} GFLOP/s, bf16 "
          f"{rates['bf16_n']}^3 {rates['bf16']:.1f} GFLOP/s. {args.model}, batch {args.batch}, Adam; "
          f"{args.steps} profiled steps after {args.warmup} warm-up (frames/s timed outside the profiler)")
    print()
    print("| config | frames/s | " + " | ".join(f"{b} ms (share)" for b in ORDER) + " |")
    print("|---|---|" + "---|" * len(ORDER))
    for label, fps, ms in rows:
        total = sum(ms.values()) or 1.0
        cells = [f"{ms[b]:.1f} ({100 * ms[b] / total:.0f} %)" for b in ORDER]
        print(f"| {label} | {fps:.1f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

"""How fast does training run per precision and layout, and what does the framework cost?

    python benchmarks/train_throughput.py [--model resae_lite] [--batch 32] [--steps 20]
                                          [--threads N] [--busy]

One markdown table from one run: training frames/s of the model's ReconstructionSystem
under a Lightning Trainer (build_system + the run's loss, exactly as task=fit builds
them) at fp32, bf16-mixed, fp32 channels-last and bf16-true (bf16 weights, no fp32 master
copy), each against a plain-torch loop over
the same network (seed-0 weights), loss, optimizer and batches (forward, loss, backward,
Adam step: nothing else), so the framework's overhead is the ratio of the two. Steps
are timed after --warmup steps (setup, first allocations and oneDNN kernel choice
excluded), as the median frames/s of 3 repeats of --steps steps. The CPU and its fp32 and
bf16 matmul rates are printed (measured in this run, benchmarks/inference_paths.py's
helper). --busy runs it all beside one busy process (`python -c 'while True: pass'`), to
show how training degrades on a shared machine. OMP_WAIT_POLICY=PASSIVE as the CLI sets
it unless the environment has a value (try OMP_WAIT_POLICY=ACTIVE to compare).
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `python -m anomalyzoo` does, before torch

import argparse
import contextlib
import logging
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

from anomalyzoo.config import compose
from anomalyzoo.engine.build import build_system
from anomalyzoo.hardware import cores, cpu_has_bf16
from anomalyzoo.losses import build_loss

sys.path.insert(0, str(Path(__file__).resolve().parent))
from inference_paths import cpu_name, loadavg, matmul_rates  # noqa: E402

# (label, Lightning precision, fast.channels_last)
CONFIGS = [("fp32", "32-true", False), ("bf16-mixed (channels-last)", "bf16-mixed", True),
           ("fp32 channels-last", "32-true", True), ("bf16-true (channels-last)", "bf16-true", True)]


class Frames(Dataset):
    """Fixed random frames as the DataModule yields them: {"image": float [3, S, S] in [0, 1]}."""

    def __init__(self, n: int, size: int):
        self.images = torch.rand(n, 3, size, size, generator=torch.Generator().manual_seed(0))

    def __len__(self):
        return len(self.images)

    def __getitem__(self, i):
        return {"image": self.images[i]}


def config(model: str, precision: str, channels_last: bool):
    return compose([f"model={model}", f"trainer.precision={precision}",
                    f"fast.channels_last={channels_last}", "trainer.accelerator=cpu"])


class StepClock(L.Callback):
    def __init__(self):
        self.times = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.times.append(time.perf_counter())


def fps(times: list[float], warmup: int, batch: int) -> float:
    timed = times[warmup:]
    return batch * (len(timed) - 1) / (timed[-1] - timed[0])


def framework(cfg, loader, steps: int, warmup: int, batch: int) -> float:
    torch.manual_seed(0)
    system = build_system(cfg)
    clock = StepClock()
    trainer = L.Trainer(accelerator="cpu", devices=1, precision=str(cfg.trainer.precision),
                        max_steps=warmup + steps + 1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, callbacks=[clock],
                        num_sanity_val_steps=0, limit_val_batches=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Lightning's notes about workers and log intervals
        trainer.fit(system, loader)
    return fps(clock.times, warmup, batch)


def plain_step(cfg, channels_last: bool):
    """The plain-torch training step over the run's network (seed-0 weights), loss and Adam:
    forward, loss, backward, step, nothing else; ``step(images)`` runs one."""
    torch.manual_seed(0)
    net = build_system(cfg).net  # the same network, same seed, as the framework run
    net = net.to(memory_format=torch.channels_last) if channels_last else net
    loss_fn = build_loss(cfg.loss)
    optim = torch.optim.Adam(net.parameters(), lr=float(cfg.model.optim.lr))
    bf16 = str(cfg.trainer.precision) == "bf16-mixed"
    if str(cfg.trainer.precision) == "bf16-true":  # what Lightning's bf16-true does: bf16 weights
        net = net.to(torch.bfloat16)
    net.train()
    dtype = next(net.parameters()).dtype

    def step(images: torch.Tensor) -> None:
        x = images.to(dtype)
        x = x.contiguous(memory_format=torch.channels_last) if channels_last else x
        with torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext():
            recon, aux = net.reconstruct(x)
            loss = loss_fn(recon, x) + sum(aux.values())
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()

    return step


def plain(cfg, loader, steps: int, warmup: int, batch: int, channels_last: bool) -> float:
    step = plain_step(cfg, channels_last)
    times = []
    while len(times) < warmup + steps + 1:
        for b in loader:
            step(b["image"])
            times.append(time.perf_counter())
            if len(times) >= warmup + steps + 1:
                break
    return fps(times, warmup, batch)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="resae_lite")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=20, help="timed steps per repeat")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None, help="intra-op threads (default: torch's)")
    ap.add_argument("--busy", action="store_true", help="run beside one busy process")
    ap.add_argument("--configs", default=None,
                    help="comma-separated subset of: " + ", ".join(c[0] for c in CONFIGS))
    args = ap.parse_args()
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)  # no per-fit banner
    if args.threads:
        torch.set_num_threads(args.threads)
    native_bf16 = cpu_has_bf16()
    load_before = loadavg()
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.busy else None
    try:
        rates = matmul_rates(2.0, native_bf16)
        rows = []
        chosen = [c for c in CONFIGS if args.configs is None or c[0] in args.configs.split(",")]
        for label, precision, channels_last in chosen:
            cfg = config(args.model, precision, channels_last)
            size = int(cfg.model.input_size)
            loader = DataLoader(Frames(args.batch * 8, size), batch_size=args.batch, shuffle=True,
                                drop_last=True)
            fw, pl = [], []
            for _ in range(args.repeats):  # interleaved: both see the same machine
                fw.append(framework(cfg, loader, args.steps, args.warmup, args.batch))
                pl.append(plain(cfg, loader, args.steps, args.warmup, args.batch, channels_last))
            rows.append((label, statistics.median(fw), statistics.median(pl)))
            print(f"# {label}: framework {fw}, plain {pl}", file=sys.stderr, flush=True)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()

    print(f"Machine: {cpu_name()}, {cores()} cores, {torch.get_num_threads()} intra-op threads, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}, torch {torch.__version__}, "
          f"Lightning {L.__version__}, native bf16: {native_bf16}; "
          f"{'beside one busy process' if args.busy else 'no competing load started'}; load average "
          f"before {load_before}, after {loadavg()}")
    print(f"Matmul rates in this run: fp32 2048^3 {rates['fp32']:.1f} GFLOP/s, bf16 {rates['bf16_n']}^3 "
          f"{rates['bf16']:.1f} GFLOP/s. {args.model} {size}², batch {args.batch}, Adam; median of "
          f"{args.repeats} × {args.steps} steps after {args.warmup} warm-up steps")
    print()
    print("| config | Lightning frames/s | plain-torch frames/s | Lightning slower by | vs fp32 (Lightning) |")
    print("|---|---|---|---|---|")
    fp32 = next((fw for label, fw, _ in rows if label == "fp32"), None)
    for label, fw, pl in rows:
        vs = "–" if fp32 is None else f"{fw / fp32:.2f}×"
        print(f"| {label} | {fw:.1f} | {pl:.1f} | {100 * (pl / fw - 1):+.1f} % | {vs} |")


if __name__ == "__main__":
    main()

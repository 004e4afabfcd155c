"""How fast does training run per precision and layout, what does precision=auto choose,
and what does the framework cost?

    python benchmarks/train_throughput.py [--model resae_lite] [--batch 64] [--steps 20]
                                          [--threads N] [--busy] [--configs ...] [--variants]

One markdown table from one run: training frames/s of the model's ReconstructionSystem
under a Lightning Trainer (build_system + the run's loss, exactly as task=fit builds
them) at fp32, fp32 channels-last, bf16-mixed and bf16-true (bf16 weights, no fp32 master
copy), and the configuration ``precision=auto`` chooses (engine/train_auto.py: its probe run
here, in a fresh cache, under the same load), each against a plain-torch loop over the same
network (seed-0 weights), loss, optimizer and batches (forward, loss, backward, Adam step:
nothing else), so the framework's overhead is the ratio of the two. GFLOP/s is frames/s times
the training FLOPs of one frame (torch.utils.flop_counter over forward + backward) and is
given against the matmul rate of the precision the row computes in. Steps are timed after
--warmup steps (setup, first allocations and oneDNN kernel choice excluded), as the median
frames/s of --repeats repeats of --steps steps. The CPU and its fp32 and bf16 matmul rates are
printed (measured in this run, benchmarks/common/measure.py). --variants adds
plain-torch-only rows Lightning has no precision for: bf16 weights with an fp32 master copy
in the optimiser, bf16-true with BatchNorm kept fp32, and torch.compile of the network
(fp32 and bf16-mixed channels-last; compile time excluded, printed). --busy runs it all beside
one busy process (`python -c 'while True: pass'`), to show how training degrades on a shared
machine. OMP_WAIT_POLICY=PASSIVE as the CLI sets it unless the environment has a value.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `python -m anomalyzoo` does, before torch

import argparse
import logging
import statistics
import subprocess
import sys
import time
import warnings

import lightning as L
import torch
from torch.utils.data import DataLoader
from torch.utils.flop_counter import FlopCounterMode

from anomalyzoo.config import compose
from anomalyzoo.data.clips import last_frame
from anomalyzoo.engine import train_auto
from anomalyzoo.engine.build import build_system
from anomalyzoo.hardware import cores, cpu_has_bf16
from anomalyzoo.losses import build_loss
from common.measure import cpu_name, loadavg, matmul_rates, probe_cache
from common.training import CONFIGS, Frames, config, input_channels, plain_step

# plain-torch only (--variants): (label, kind, channels_last)
VARIANTS = [("bf16 weights, fp32 master (channels-last)", "bf16_master", True),
            ("bf16-true, BatchNorm fp32 (channels-last)", "bf16_bn_fp32", True),
            ("compiled fp32 channels-last", "compile_fp32", True),
            ("compiled bf16-mixed (channels-last)", "compile_bf16", True)]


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


def variant_step(cfg, kind: str):
    """A plain step Lightning has no precision for (--variants); -> (step, setup seconds)."""
    torch.manual_seed(0)
    net = build_system(cfg).net.to(memory_format=torch.channels_last)
    loss_fn = build_loss(cfg.loss)
    lr = float(cfg.model.optim.lr)
    t0 = time.perf_counter()
    if kind.startswith("compile"):
        net.train()
        net.reconstruct = torch.compile(net.reconstruct)
        step = train_auto.plain_step(net, loss_fn, lr, "bf16-mixed" if kind == "compile_bf16"
                                     else "32-true", True)
        size = int(cfg.model.input_size)
        step(torch.rand(2, input_channels(cfg), size, size))  # compiles
        return step, time.perf_counter() - t0
    if kind == "bf16_bn_fp32":
        net = net.to(torch.bfloat16)
        for m in net.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.float()
        return train_auto.plain_step(net, loss_fn, lr, "32-true", True), 0.0
    # bf16_master: bf16 weights compute, an fp32 copy of each is what Adam updates
    master = [p.detach().clone().float().requires_grad_(False) for p in net.parameters()]
    net = net.to(torch.bfloat16).train()
    optim = torch.optim.Adam(master, lr=lr)

    def step(images):
        x = images.to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
        recon, aux = net.reconstruct(x)
        loss = loss_fn(recon, last_frame(x)) + sum(aux.values())
        net.zero_grad(set_to_none=True)
        loss.backward()
        for m, p in zip(master, net.parameters()):
            m.grad = p.grad.float()
        optim.step()
        with torch.no_grad():
            for m, p in zip(master, net.parameters()):
                p.copy_(m)
        return loss.detach()

    return step, 0.0


def train_flops_per_frame(cfg, batch: int) -> float:
    """FLOPs of one frame's forward + backward (torch.utils.flop_counter, fp32)."""
    step = plain_step(cfg, False, "32-true")
    size = int(cfg.model.input_size)
    with FlopCounterMode(display=False) as counter:
        step(torch.rand(batch, input_channels(cfg), size, size))
    return counter.get_total_flops() / batch


def timed(step, loader, steps: int, warmup: int, batch: int) -> float:
    times = []
    while len(times) < warmup + steps + 1:
        for b in loader:
            step(b["image"])
            times.append(time.perf_counter())
            if len(times) >= warmup + steps + 1:
                break
    return fps(times, warmup, batch)


def plain(cfg, loader, steps: int, warmup: int, batch: int, channels_last: bool) -> float:
    return timed(plain_step(cfg, channels_last), loader, steps, warmup, batch)


def auto_choice(model: str, loader) -> tuple[train_auto.TrainingChoice, dict]:
    """What ``precision=auto fast.channels_last=auto threads=null`` chooses now, probed in a
    fresh cache on the run's batch size (this loader's frames stand in for the run's)."""
    cfg = compose([f"model={model}", "trainer.accelerator=cpu"])
    cfg.model.batch_size = loader.batch_size
    with probe_cache(shared=False):
        return train_auto.choose_training(cfg, loader.dataset, rule_precision="32-true",
                                          seed=0, on_cpu=True)


def compute_rate(label: str, rates: dict) -> float:
    """The matmul rate of the precision a row computes its convolutions in."""
    return rates["bf16"] if "bf16" in label else rates["fp32"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="resae_lite")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=20, help="timed steps per repeat")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None, help="intra-op threads (default: torch's)")
    ap.add_argument("--busy", action="store_true", help="run beside one busy process")
    ap.add_argument("--configs", default=None,
                    help="comma-separated subset of: " + ", ".join(c[0] for c in CONFIGS) + ", auto")
    ap.add_argument("--variants", action="store_true", help="add the plain-torch-only variants")
    args = ap.parse_args()
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)  # no per-fit banner
    logging.getLogger("anomalyzoo").setLevel(logging.WARNING)
    if args.threads:
        torch.set_num_threads(args.threads)
    native_bf16 = cpu_has_bf16()
    wanted = None if args.configs is None else args.configs.split(",")
    chosen = [c for c in CONFIGS if wanted is None or c[0] in wanted]
    if not native_bf16:  # emulated bf16 is far slower (docs/benchmarks.md): not measured
        chosen = [c for c in chosen if not c[1].startswith("bf16")]
    variants = [v for v in VARIANTS if native_bf16 or "bf16" not in v[0]] if args.variants else []
    cfg0 = config(args.model, "32-true", False)
    size = int(cfg0.model.input_size)
    flops = train_flops_per_frame(cfg0, 4)
    loader = DataLoader(Frames(args.batch * 8, size, input_channels(cfg0)), batch_size=args.batch,
                        shuffle=True, drop_last=True)
    load_before = loadavg()
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.busy else None
    try:
        time.sleep(0.5 if busy else 0)  # spinning before anything is measured
        rates = matmul_rates(2.0, native_bf16)
        notes = []
        # (label, cfg, channels_last, threads, plain step factory or None for Lightning rows)
        cells = [(label, config(args.model, precision, cl), cl, None) for label, precision, cl in chosen]
        if wanted is None or "auto" in wanted:
            choice, record = auto_choice(args.model, loader)  # probed under this run's load
            cells.append((f"auto: {choice.label()}", config(args.model, choice.precision,
                          choice.channels_last), choice.channels_last, choice.threads))
            notes.append(f"auto probed {len(record['candidates'])} candidates in "
                         f"{record['probe_s']:.1f} s, {record['busy_cores_elsewhere']:.2f} cores busy "
                         f"elsewhere: " + "; ".join(f"{k} {r['fps']:.0f}" for k, r in
                                                    record["candidates"].items()))
        steps = {}
        for label, kind, _ in variants:
            steps[label], setup = variant_step(config(args.model, "32-true", True), kind)
            if setup:
                notes.append(f"{label}: compiled in {setup:.0f} s")
        fw = {c[0]: [] for c in cells}
        pl = {c[0]: [] for c in cells} | {label: [] for label in steps}
        # round-robin: every repeat times every row once, so a slow phase of a shared
        # machine lands on all rows alike and the ratios of one run hold
        for _ in range(args.repeats):
            for label, cfg, cl, threads in cells:
                with train_auto.intra_op_threads(threads or torch.get_num_threads()):
                    fw[label].append(framework(cfg, loader, args.steps, args.warmup, args.batch))
                    pl[label].append(plain(cfg, loader, args.steps, args.warmup, args.batch, cl))
            for label, step in steps.items():
                pl[label].append(timed(step, loader, args.steps, args.warmup, args.batch))
        rows = [(label, statistics.median(fw[label]) if label in fw else None,
                 statistics.median(pl[label])) for label in pl]
        for label in pl:
            print(f"# {label}: framework {fw.get(label)}, plain {pl[label]}", file=sys.stderr)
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
          f"{rates['bf16']:.1f} GFLOP/s. {args.model} {size}², batch {args.batch}, Adam, "
          f"{flops / 1e9:.3f} GFLOP per training frame; median of {args.repeats} × {args.steps} "
          f"steps after {args.warmup} warm-up steps")
    for note in notes:
        print(f"- {note}")
    print()
    print("| config | Lightning frames/s | plain-torch frames/s | Lightning slower by | vs fp32 "
          "(Lightning) | GFLOP/s (Lightning) | of its matmul rate |")
    print("|---|---|---|---|---|---|---|")
    fp32 = next((fw for label, fw, _ in rows if label == "fp32"), None)
    for label, fw, pl in rows:
        shown = fw if fw is not None else pl
        gflops = shown * flops / 1e9
        vs = "–" if fp32 is None else f"{shown / fp32:.2f}×"
        print(f"| {label} | {'–' if fw is None else f'{fw:.1f}'} | {pl:.1f} | "
              f"{'–' if fw is None else f'{100 * (pl / fw - 1):+.1f} %'} | {vs} | "
              f"{gflops:.1f}{'' if fw is not None else ' (plain)'} | "
              f"{100 * gflops / compute_rate(label, rates):.1f} % |")


if __name__ == "__main__":
    main()

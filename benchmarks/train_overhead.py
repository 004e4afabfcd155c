"""What does a real fit spend besides the training steps, and does data feeding stall them?

    python benchmarks/train_overhead.py [overrides ...]      # default: the bare run's config

On the run's own data (the synthetic copy and frame cache are built first, untimed), one
``task=fit`` exactly as ``python -m anomalyzoo <overrides>`` runs it (its probe, Lightning, the
per-step logs and scores, validation each epoch, the checkpoints), and then, at the precision,
layout and threads that fit chose, a plain-torch loop over the same DataLoader for the same
epochs (forward, loss, backward, Adam; nothing else). Printed, from one run:

- the fit's training wall (``metrics.json`` ``train_time_s``) against the plain loop's, the
  framework's share being their difference;
- where the fit's time went, from a callback's clock: the training steps (batch start to end),
  the waits between them (the DataLoader's next batch, and Lightning's own loop), validation,
  and the rest of the epoch ends (checkpoints, logs);
- the plain loop's time waiting for batches (``next(loader)``) as a share of its wall.

The CPU, the matmul rates and the load average before and after are printed; run it alone.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `python -m anomalyzoo` does, before torch

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import lightning as L
import torch

from anomalyzoo.config import compose
from anomalyzoo.data import build_splits
from anomalyzoo.engine.build import build_system
from anomalyzoo.engine.datamodule import FrameDataModule
from anomalyzoo.tasks import run
from anomalyzoo.engine.train_auto import intra_op_threads, plain_step
from anomalyzoo.losses import build_loss
from anomalyzoo.registry import load_all
from common.measure import cpu_name, loadavg, matmul_rates


class Clock(L.Callback):
    """Wall time in training steps, between them, and in everything else of each epoch."""

    def __init__(self):
        self.step_s = self.between_s = self.val_s = 0.0
        self.steps = 0
        self._start = self._end = None
        self.fit_start = self.fit_end = None

    def on_train_start(self, trainer, pl_module):
        self.fit_start = time.perf_counter()

    def on_train_epoch_start(self, trainer, pl_module):
        self._end = None  # the first batch's wait is the epoch's loader start, counted as between

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self._start = time.perf_counter()
        if self._end is not None:
            self.between_s += self._start - self._end

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self._end = time.perf_counter()
        self.step_s += self._end - self._start
        self.steps += 1

    def on_validation_start(self, trainer, pl_module):
        self._val = time.perf_counter()

    def on_validation_end(self, trainer, pl_module):
        self.val_s += time.perf_counter() - self._val

    def on_train_end(self, trainer, pl_module):
        self.fit_end = time.perf_counter()


def timed_fit(overrides: list[str], run_dir: Path) -> tuple[dict, Clock]:
    """task=fit with the Clock attached to the Trainer the fit builds."""
    clock = Clock()
    real_trainer = L.Trainer

    def trainer_with_clock(*args, **kwargs):
        kwargs["callbacks"] = [*kwargs.get("callbacks", []), clock]
        return real_trainer(*args, **kwargs)

    L.Trainer = trainer_with_clock  # fit looks L.Trainer up when it builds one
    try:
        metrics = run(compose([*overrides, f"run_dir={run_dir}", "trainer.enable_progress_bar=false"]))
    finally:
        L.Trainer = real_trainer
    return metrics, clock


def plain_loop(cfg, params: dict, epochs: int) -> tuple[float, float, int]:
    """The plain loop over the fit's own DataLoader: -> (wall s, s waiting for batches, steps)."""
    splits = build_splits(cfg.data)
    torch.manual_seed(int(cfg.seed))
    net = build_system(cfg).net
    step = plain_step(net, build_loss(cfg.loss), float(cfg.model.optim.lr), params["precision"],
                      bool(params["channels_last"]))
    dm = FrameDataModule(splits, batch_size=int(cfg.model.batch_size),
                         num_workers=int(cfg.data.num_workers), seed=int(cfg.seed))
    loader = dm.train_dataloader()
    wait, steps = 0.0, 0
    with intra_op_threads(int(params["train_threads"])):
        start = time.perf_counter()
        for epoch in range(epochs):
            loader.sampler.set_epoch(epoch)
            batches = iter(loader)
            while True:
                t = time.perf_counter()
                try:
                    batch = next(batches)
                except StopIteration:
                    break
                wait += time.perf_counter() - t
                step(batch["image"])
                steps += 1
        wall = time.perf_counter() - start
    return wall, wait, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("overrides", nargs="*", help="the run's overrides, as on the command line")
    args = ap.parse_args()
    load_all()
    cfg = compose(args.overrides)
    build_splits(cfg.data)  # generation and the frame cache, before anything is timed
    before = loadavg()
    rates = matmul_rates(2.0, True)
    with tempfile.TemporaryDirectory() as tmp:
        metrics, clock = timed_fit(args.overrides, Path(tmp) / "run")
    params = metrics["params"]
    epochs = int(params["epochs"])
    fit_s = float(metrics["train_time_s"])
    plain_s, wait_s, steps = plain_loop(cfg, params, epochs)
    inside = clock.fit_end - clock.fit_start
    rest = inside - clock.step_s - clock.between_s - clock.val_s
    print(f"Machine: {cpu_name()}, {torch.get_num_threads()} intra-op threads; fp32 matmul "
          f"{rates['fp32']:.0f} GFLOP/s, bf16 {rates['bf16']:.0f}; load average before {before}, "
          f"after {loadavg()}")
    print(f"Run: {' '.join(args.overrides) or '(bare defaults)'}: {params['model']}, "
          f"{params['precision']}, channels_last={params['channels_last']}, "
          f"{params['train_threads']} threads ({metrics['training_choice'].get('how')}), "
          f"{epochs} epochs, {clock.steps} steps of batch {cfg.model.batch_size}, "
          f"data.num_workers={cfg.data.num_workers}\n")
    print("| part | seconds | share of the fit's training wall |")
    print("|---|---|---|")
    for name, s in [("training steps (batch start to end)", clock.step_s),
                    ("between steps (next batch, Lightning's loop)", clock.between_s),
                    ("validation (calibration frames, each epoch)", clock.val_s),
                    ("epoch ends (checkpoints, logs)", rest),
                    ("before the first epoch (setup, probe excluded)", fit_s - inside)]:
        print(f"| {name} | {s:.1f} | {100 * s / fit_s:.1f} % |")
    print(f"| **fit's training wall** | {fit_s:.1f} | 100 % |")
    print(f"\nPlain loop, same DataLoader, precision, layout and threads: {plain_s:.1f} s for "
          f"{steps} steps, {wait_s:.2f} s of it waiting for batches ({100 * wait_s / plain_s:.1f} %). "
          f"The framework costs {100 * (fit_s / plain_s - 1):+.1f} % of the plain loop "
          f"({fit_s:.1f} vs {plain_s:.1f} s).")
    print(json.dumps({"fit_s": fit_s, "plain_s": plain_s, "wait_s": wait_s, "step_s": clock.step_s,
                      "between_s": clock.between_s, "val_s": clock.val_s, "epoch_end_s": rest}), file=sys.stderr)


if __name__ == "__main__":
    main()

"""One fitting epoch for several closed-form members of a fused run (engine/members.py).

A FrameScorer (feature_gauss, colorhist) is fitted by one Lightning epoch of float64 sums
(engine/system.py ``FrameScorerSystem``). Members whose epochs would read the same batches
(members.py ``pass_key``) are fitted by one epoch instead: a LightningModule holding their
systems runs each one's own ``training_step`` on every batch and each one's own epoch end, so
each batch is read from the cache once and every member sees it under the same precision,
autocast and threads as its own fit would. Each member's fit then keeps the fitted system and
skips its own epoch (engine/train.py ``observed``).

A gradient-trained member (an autoencoder) cannot join: its batches feed steps that depend on
the previous ones, epoch after epoch.
"""
from __future__ import annotations

import logging
import time

import lightning as L
from omegaconf import DictConfig

from anomalyzoo.engine.build import build_system, trainer_kwargs
from anomalyzoo.engine.datamodule import FrameDataModule
from anomalyzoo.engine.members import ObservedFit, pass_key
from anomalyzoo.engine.train import fit_splits, training_choice
from anomalyzoo.engine.train_auto import intra_op_threads
from anomalyzoo.runs.rundir import RunDir

log = logging.getLogger(__name__)


class SharedPass(L.LightningModule):
    """The member systems as one module. Each is a direct child, so that Lightning attaches
    its trainer to each (LightningModule.trainer's setter reaches children only)."""

    def __init__(self, systems: list):
        super().__init__()
        for k, system in enumerate(systems):
            self.add_module(f"member{k}", system)
        self.systems = list(systems)
        self.automatic_optimization = False  # closed-form fits: no optimiser steps

    def training_step(self, batch, batch_idx):
        for system in self.systems:
            system.training_step(batch, batch_idx)

    def on_train_epoch_end(self):
        for system in self.systems:  # each fits from its sums, and ends the fit
            system.on_train_epoch_end()

    def configure_optimizers(self):
        return None


def observe_together(members: list[DictConfig]) -> list[ObservedFit | None]:
    """For each member config, its fitted system where a pass shared with another member
    fitted it, else None (it fits alone). Each system is built as its own fit builds it:
    right after the member's seed."""
    systems = []
    for member in members:
        L.seed_everything(int(member.seed), workers=True, verbose=False)
        systems.append(build_system(member))
    groups: dict[tuple, list[int]] = {}
    for k, (member, system) in enumerate(zip(members, systems)):
        key = pass_key(member, system)
        if key is not None:
            groups.setdefault(key, []).append(k)
    observed: list[ObservedFit | None] = [None] * len(members)
    for group in groups.values():
        if len(group) > 1:
            fitted = _one_pass([members[k] for k in group], [systems[k] for k in group])
            for k, fit in zip(group, fitted):
                observed[k] = fit
    return observed


def _one_pass(members: list[DictConfig], systems: list) -> list[ObservedFit]:
    first, system = members[0], systems[0]
    seed = int(first.seed)
    splits, fit_split = fit_splits(first, system.net,
                                   any(getattr(s, "reads_focus", False) for s in systems))
    # the precision and threads each member's own fit would choose (the same for all: the
    # members share the fused run's trainer settings), recorded by each member's fit
    choice, _ = training_choice(first, RunDir(first.run_dir), system, splits, seed, save=False)
    log.info("model=fused: one %s pass of %d frames fits %s", fit_split, len(splits[fit_split]),
             ", ".join(str(m.model.name) for m in members))
    trainer = L.Trainer(**trainer_kwargs(first, choice.precision), logger=False, callbacks=[],
                        enable_checkpointing=False)
    dm = FrameDataModule(splits, batch_size=int(first.model.batch_size),
                         num_workers=int(first.data.num_workers), seed=seed, fit_split=fit_split,
                         val_stride=int(first.fast.val_stride))
    t0 = time.perf_counter()
    try:
        with intra_op_threads(choice.threads):
            trainer.fit(SharedPass(systems), datamodule=dm)
    except SystemExit:  # Lightning 2.6 turns Ctrl-C into sys.exit(1) after its own shutdown
        if not trainer.interrupted:
            raise
    if trainer.interrupted:
        raise KeyboardInterrupt("fit stopped in its members' shared fitting pass; rerun the "
                                "same command into a new run_dir")
    seconds = time.perf_counter() - t0
    return [ObservedFit(s, trainer.current_epoch, seconds) for s in systems]

"""Several devices per run: ``trainer.strategy=ddp_spawn`` (and its fork variants).

The launching process evaluates and writes metrics.json after ``fit``; the
spawned ranks train. ``SpawnDDPStrategy`` brings rank 0's loop and checkpoint
state back to it. Builds on Lightning's private spawn launcher (checked on
Lightning 2.6.6); docs/sweeps.md has the commands.
"""
from __future__ import annotations

import io

import torch
from lightning.pytorch.plugins.environments import LightningEnvironment
from lightning.pytorch.strategies import DDPStrategy, StrategyRegistry
from lightning.pytorch.strategies.launchers.multiprocessing import _MultiProcessingLauncher
from lightning_utilities.core.apply_func import apply_to_collection


class _RankZeroStateLauncher(_MultiProcessingLauncher):
    """Lightning's spawn launcher, also bringing rank 0's epoch count and checkpoint state home.

    Under ``ddp_spawn`` the launching process keeps going after ``fit`` (it
    evaluates and writes metrics.json), but Lightning returns it only the weights,
    the best checkpoint's path and ``callback_metrics``: ``trainer.current_epoch``
    stays 0 and ``best_model_score`` None, so metrics.json would report
    ``epochs: 0`` for a trained model. This carries the fit loop's epoch and
    optimizer-step progress and each ModelCheckpoint's state too.
    """

    def get_extra_results(self, trainer) -> dict:
        extra = super().get_extra_results(trainer)
        loop = trainer.fit_loop
        state = apply_to_collection({
            "epoch_progress": loop.epoch_progress.state_dict(),
            "optim_progress": loop.epoch_loop.automatic_optimization.optim_progress.state_dict(),
            "checkpoints": [cb.state_dict() for cb in trainer.checkpoint_callbacks],
        }, torch.Tensor, lambda t: t.cpu())
        # As bytes, like Lightning's callback_metrics: a tensor put on the queue as
        # is travels as a shared-memory handle that dies with the worker.
        buffer = io.BytesIO()
        torch.save(state, buffer)
        extra["anomalyzoo_state_bytes"] = buffer.getvalue()
        return extra

    def update_main_process_results(self, trainer, extra: dict) -> None:
        super().update_main_process_results(trainer, extra)
        state = torch.load(io.BytesIO(extra["anomalyzoo_state_bytes"]), weights_only=True)
        loop = trainer.fit_loop
        loop.epoch_progress.load_state_dict(state["epoch_progress"])
        loop.epoch_loop.automatic_optimization.optim_progress.load_state_dict(state["optim_progress"])
        for cb, cb_state in zip(trainer.checkpoint_callbacks, state["checkpoints"]):
            cb.load_state_dict(cb_state)


class SpawnDDPStrategy(DDPStrategy):
    """DDP whose ranks are spawned processes (``trainer.strategy=ddp_spawn``); see the launcher."""

    def _configure_launcher(self) -> None:
        super()._configure_launcher()
        if isinstance(self._launcher, _MultiProcessingLauncher):
            self._launcher = _RankZeroStateLauncher(self, start_method=self._start_method)


def resolve_strategy(name, num_nodes: int = 1):
    """A registered DDP name that spawns (or forks) its ranks -> SpawnDDPStrategy with its settings.

    On one node the spawned ranks are this machine's processes, whatever scheduler
    started the job: inside a SLURM job of one task (the submitit launcher's
    default) Lightning would otherwise take SLURM's layout and refuse
    ``devices=2`` for ``--ntasks-per-node=1``. Other names (``auto``, ``ddp``,
    ``fsdp``, ...) and Strategy objects pass to Lightning unchanged.
    """
    if not isinstance(name, str) or name not in StrategyRegistry:
        return name
    entry = StrategyRegistry[name]
    params = dict(entry["init_params"])
    if entry["strategy"] is not DDPStrategy or params.get("start_method", "popen") == "popen":
        return name
    if num_nodes == 1:
        params["cluster_environment"] = LightningEnvironment()
    return SpawnDDPStrategy(**params)

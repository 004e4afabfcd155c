"""Hydra callbacks of a sweep: its expected total time after the first cell, and its
results table when it ends.

Enabled in conf/config.yaml under ``hydra.callbacks``. ``on_multirun_start`` and
``on_multirun_end`` run in the launching process (the end after every job has returned,
failed jobs included, see ``__main__``); ``on_job_end`` runs in the job's own process (a
joblib worker under ``hydra/launcher=local``), so the launcher and its jobs share the plan
through a file in the sweep directory.
"""
from __future__ import annotations

import json
import logging
import math
import os
import time
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.hardware import cores
from anomalyzoo.sweep.results import find_runs
from anomalyzoo.sweep.summary import write_summary

log = logging.getLogger(__name__)

PLAN = ".sweep_plan.json"  # cells, cells at a time, start time: written by the launching process
ETA_DONE = ".sweep_eta"     # created by the first job to finish, so only it prints the estimate


def count_cells(config: DictConfig) -> int:
    """The sweep's number of jobs: the product of its sweep overrides' lengths, from the
    command line and ``hydra.sweeper.params`` (an experiment's), the command line winning."""
    node = config.hydra.sweeper.get("params")
    params = OmegaConf.to_container(node, resolve=False) if node else {}
    lines = [f"{k}={v}" for k, v in params.items()] + list(config.hydra.overrides.task)
    sweeps: dict[str, int] = {}
    for override in OverridesParser.create().parse_overrides(lines):
        key = override.get_key_element()
        sweeps[key] = len(list(override.sweep_string_iterator())) if override.is_sweep_override() else 1
    return math.prod(sweeps.values()) if sweeps else 1


def parallel_cells(config: DictConfig) -> int:
    """How many cells the launcher runs at once: joblib's n_jobs (-1 = one per core), else 1."""
    n = config.hydra.launcher.get("n_jobs") if "launcher" in config.hydra else None
    if n is None:
        return int(config.hydra.launcher.get("array_parallelism") or 1) if "launcher" in config.hydra else 1
    n = int(n)
    return cores() if n < 0 else max(1, n)


def estimate(first_cell_s: float, cells: int, at_once: int) -> float:
    """The sweep's expected wall: the first cell's time per round of ``at_once`` cells."""
    return first_cell_s * math.ceil(cells / at_once)


def duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"


class SweepSummary(Callback):
    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        try:
            plan = {"cells": count_cells(config), "at_once": parallel_cells(config),
                    "started": time.time()}
            sweep_dir.mkdir(parents=True, exist_ok=True)
            (sweep_dir / PLAN).write_text(json.dumps(plan))
        except Exception as exc:  # noqa: BLE001 - an estimate never stops a sweep
            log.warning("no time estimate for this sweep (%s)", exc)

    def on_job_end(self, config: DictConfig, job_return=None, **kwargs) -> None:
        if not HydraConfig.initialized() or HydraConfig.get().mode.name != "MULTIRUN":
            return
        sweep_dir = Path(HydraConfig.get().sweep.dir)
        try:
            plan = json.loads((sweep_dir / PLAN).read_text())
            os.close(os.open(sweep_dir / ETA_DONE, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except (OSError, ValueError):  # no plan, or another job printed it already
            return
        first = time.time() - float(plan["started"])
        total = estimate(first, int(plan["cells"]), int(plan["at_once"]))
        log.info("sweep: first cell done in %.0f s; %d cells, %d at a time: expected total "
                 "about %s (cells of other models or sizes take other times)",
                 first, plan["cells"], plan["at_once"], duration(total))

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        runs = find_runs(sweep_dir)
        paths = write_summary(sweep_dir, runs)
        failed = [r.name for r in runs if r.status != "ok"]
        if failed:
            log.warning("%d run(s) did not finish: %s (errors in %s)", len(failed),
                        ", ".join(failed), paths["md"])
        log.info("sweep summary: %s", ", ".join(str(p) for p in paths.values()))

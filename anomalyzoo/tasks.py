"""The dispatcher behind ``task=<name>``: ``run(cfg)`` checks the config, then calls the task
registered under that name (``TASKS``).

Each task takes the composed config and returns a dict of its results (a fit's metrics).
They are not pure functions: fit, test, stream and export write a run directory that they
claim first (runs/owner.py), generate writes a dataset, the dashboard serves pages.
``__main__`` is a thin Hydra wrapper around ``run``; tests, benchmarks and notebooks call it
(or one task) directly. Where each task lives:

    fit                     engine/fit.py        test        engine/reevaluate.py
    generate                data/generate_task.py
    stream                  stream/task.py       export      deploy/export_task.py
    dashboard               dashboard/replay.py

Lightning is imported by the tasks that train or load a LightningModule, when they run: the
dispatcher's own checks (keys, ranges, the machine's memory) and the tasks that do not train
start without it (tests/project/test_layering.py holds this; ``python -X importtime -c
'import lightning'`` shows what it would cost).
"""
from __future__ import annotations

import torch
from omegaconf import DictConfig

from anomalyzoo.engine.memory_check import check_machine
from anomalyzoo.overrides import check_added_keys
from anomalyzoo.ranges import RUN_MODEL_TASKS, check_ranges
from anomalyzoo.registry import TASKS, load_all


def run(cfg: DictConfig) -> dict:
    """Dispatch on ``cfg.task``, once every number is in its range and fits this machine."""
    from hydra.core.hydra_config import HydraConfig

    load_all()  # every task is registered (stream, export, plugins), whoever calls run

    if HydraConfig.initialized():  # the real command line (tests compose configs directly)
        check_added_keys(list(HydraConfig.get().overrides.task))
    # every number in its range before any task does work (anomalyzoo/ranges.py); a task that
    # loads a run's model checks the rules tied to the model against that run's own config
    check_ranges(cfg, own_model=str(cfg.task) not in RUN_MODEL_TASKS)
    check_machine(cfg)  # and every size within this machine's memory and cores
    if cfg.get("threads"):
        # Parallel sweep jobs on few cores: one intra-op thread each keeps OpenMP threads from
        # spin-waiting on each other (docs/benchmarks.md, the row "1 intra-op thread instead of 2"
        # under "The Zen 1 EPYC (AVX2, no native bf16)")
        torch.set_num_threads(int(cfg.threads))
    return TASKS.get(str(cfg.task))(cfg)

"""Hydra callback that writes the sweep's results table when a multirun ends.

Enabled in conf/config.yaml under ``hydra.callbacks``; runs in the launching
process after every job has returned (failed jobs included, see ``__main__``).
"""
from __future__ import annotations

import logging
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from anomalyzoo.sweep.results import find_runs
from anomalyzoo.sweep.summary import write_summary

log = logging.getLogger(__name__)


class SweepSummary(Callback):
    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        runs = find_runs(sweep_dir)
        paths = write_summary(sweep_dir, runs)
        failed = [r.name for r in runs if r.status != "ok"]
        if failed:
            log.warning("%d run(s) did not finish: %s (errors in %s)", len(failed),
                        ", ".join(failed), paths["md"])
        log.info("sweep summary: %s", ", ".join(str(p) for p in paths.values()))

"""``python -m anomalyzoo [overrides]``: a thin Hydra entry that dispatches on ``task``."""
from __future__ import annotations

import os

# Before anything imports torch: libgomp reads these when it loads. Idle OpenMP threads
# sleep instead of spinning, so on a shared machine (or beside the stream's decode thread)
# they do not burn the cores other work needs; a user's own setting wins (docs/benchmarks.md).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import load_all

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
log = logging.getLogger("anomalyzoo")


@hydra.main(config_path=CONF_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig):
    from anomalyzoo.engine.tasks import run
    from anomalyzoo.engine.rundir import RunDir

    try:
        load_all()  # launcher workers (joblib, submitit) are fresh processes
        return run(cfg)
    except Exception as exc:
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            # One failed run must not abort the sweep: record it for the summary table.
            log.error("run failed (recorded in failed.json; the sweep goes on): %s", exc,
                      exc_info=not isinstance(exc, AnomalyzooError))  # user mistakes: one line
            RunDir(HydraConfig.get().runtime.output_dir).write_failure(exc)
            return {"status": "failed", "error": str(exc)}
        if isinstance(exc, AnomalyzooError):
            log.error("error: %s", exc)  # into the run's log file
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)
        raise


def drop_cwd_from_sys_path() -> None:
    """Take the current directory off ``sys.path`` before Hydra scans for its plugins.

    ``python -m`` (and an empty ``$PYTHONPATH`` entry) put the current directory
    on ``sys.path``, and Hydra imports every module of the ``hydra_plugins``
    namespace package it can find there: a ``hydra_plugins/`` folder in whatever
    directory a run starts from would execute. anomalyzoo is already imported by
    now, and the code that runs by design (``plugins/``, $ANOMALYZOO_PLUGINS,
    entry points, installed Hydra plugins) is found without the current directory.
    """
    try:
        cwd = os.path.realpath(os.getcwd())
    except FileNotFoundError:  # run from a deleted directory: nothing there to import
        return
    sys.path[:] = [p for p in sys.path if os.path.realpath(p or os.curdir) != cwd]


def cli() -> None:
    drop_cwd_from_sys_path()
    # Plugins register before Hydra composes, so their components are config choices.
    try:
        load_all()
    except AnomalyzooError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    main()


if __name__ == "__main__":
    cli()

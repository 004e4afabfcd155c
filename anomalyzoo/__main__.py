"""``python -m anomalyzoo [overrides]``: a thin Hydra entry that dispatches on ``task``."""
from __future__ import annotations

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
    from anomalyzoo.report.summary import write_failure

    try:
        load_all()  # launcher workers (joblib, submitit) are fresh processes
        return run(cfg)
    except Exception as exc:
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            # One failed run must not abort the sweep: record it for the summary table.
            log.error("run failed (recorded in failed.json; the sweep goes on): %s", exc,
                      exc_info=not isinstance(exc, AnomalyzooError))  # user mistakes: one line
            write_failure(Path(HydraConfig.get().runtime.output_dir), exc)
            return {"status": "failed", "error": str(exc)}
        if isinstance(exc, AnomalyzooError):
            log.error("error: %s", exc)  # into the run's log file
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)
        raise


def cli() -> None:
    # Plugins register before Hydra composes, so their components are config choices.
    try:
        load_all()
    except AnomalyzooError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    main()


if __name__ == "__main__":
    cli()

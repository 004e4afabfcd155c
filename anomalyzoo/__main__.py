"""``python -m anomalyzoo [overrides]``: a thin Hydra entry that dispatches on ``task``."""
from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import load_all

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
log = logging.getLogger("anomalyzoo")


@hydra.main(config_path=CONF_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig):
    from anomalyzoo.engine.tasks import run

    try:
        return run(cfg)
    except AnomalyzooError as exc:
        log.error("error: %s", exc)
        if cfg.get("fail_fast", True):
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

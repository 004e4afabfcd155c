"""``task=generate``: write the synthetic copy of a dataset's layout (data/synthetic/)."""
from __future__ import annotations

import logging
import time
from pathlib import Path

from omegaconf import DictConfig

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import TASKS

log = logging.getLogger(__name__)


@TASKS.register("generate")
def generate(cfg: DictConfig) -> dict:
    """Write the synthetic copy of ``data=``'s layout to ``data.root``."""
    if cfg.data.root is None:
        raise AnomalyzooError("task=generate needs data.root=<directory to write>", key="data.root")
    from anomalyzoo.data import generate_dataset  # the package imports this module to register it

    t0 = time.perf_counter()
    root = generate_dataset(cfg.data, Path(cfg.data.root))
    log.info("wrote synthetic %s dataset to %s in %.1f s", cfg.data.name, root, time.perf_counter() - t0)
    return {"root": str(root)}


"""``task=generate``: write the synthetic copy of a dataset's layout (data/synthetic/)."""
from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import TASKS


@TASKS.register("generate")
def generate(cfg: DictConfig) -> dict:
    """Write the synthetic copy of ``data=``'s layout to ``data.root``; the generator says
    what it writes, and logs the one line when it is done."""
    if cfg.data.root is None:
        raise AnomalyzooError("task=generate needs data.root=<directory to write>", key="data.root")
    from anomalyzoo.data import generate_dataset  # the package imports this module to register it

    root = generate_dataset(cfg.data, Path(cfg.data.root))
    return {"root": str(root)}


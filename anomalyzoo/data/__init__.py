"""The data layer: decode, cache, label and split frames into FrameSets.

``import anomalyzoo.data`` registers the sources ``cholec80``, ``saras``,
``videos`` and ``folder`` in ``DATASETS`` (the ``data=`` config group), and ``task=generate``.
"""
# No `from __future__ import annotations` here: it would bind the name `annotations`
# in this package and shadow the `anomalyzoo.data.annotations` submodule.
from pathlib import Path
from typing import Iterable

from omegaconf import DictConfig

from anomalyzoo.data import generate_task  # noqa: F401  (registers task=generate)
from anomalyzoo.data import sources  # noqa: F401  (registers the sources)
from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.data.sources.roots import generate_synthetic
from anomalyzoo.registry import DATASETS


def build_splits(data_cfg: DictConfig, also_sizes: Iterable[int] = ()) -> dict[str, FrameSet]:
    """``{"train", "calib", "test"}`` FrameSets of the source ``data_cfg.name``.
    ``also_sizes``: the cache entries it builds are also written at these image sizes, from
    the same decode (data/cache.py ``also_at``), for a run that reads them next."""
    source = DATASETS.get(data_cfg.name)(data_cfg)
    if also_sizes:  # every source reads its frames through its ``cache`` (sources/base.py)
        source.cache = source.cache.also_at(also_sizes)
    return source.load()


def generate_dataset(data_cfg: DictConfig, root: str | Path) -> Path:
    """Write the synthetic copy of ``data_cfg.name``'s layout to ``root`` (task=generate)."""
    return generate_synthetic(data_cfg, data_cfg.name, Path(root).expanduser())


__all__ = ["FrameSet", "build_splits", "generate_dataset"]

"""Re-reading finished runs' stored errors (errors.npz): a score/threshold candidate's config,
and the robust z that puts several runs' errors on one axis (as model=fused normalises its
members). Nothing here imports torch: these scripts read runs only."""
from __future__ import annotations

import functools

import numpy as np
from omegaconf import DictConfig

from anomalyzoo.config import compose
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.overrides import evaluation_config
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.rundir import RunDir


@functools.lru_cache(maxsize=None)
def _composed(score: str, threshold: str) -> DictConfig:
    """``score=<score> threshold=<threshold>`` composed as the command line composes it: the
    defaults lists apply and plugin-published configs are found (anomalyzoo.config)."""
    return compose(["task=test", f"score={score}", f"threshold={threshold}"])


def candidate_cfg(run_cfg: DictConfig, candidate: str) -> DictConfig:
    """The run's config evaluated with ``candidate`` ("score/threshold"), as
    ``task=test from_run=RUN score=<score> threshold=<threshold>`` evaluates it."""
    score, _, threshold = candidate.partition("/")
    if not score or not threshold:
        raise AnomalyzooError(f"a candidate is score/threshold, got {candidate!r}",
                              key="--candidates")
    return evaluation_config(_composed(score, threshold), run_cfg, named=None)


def robust_scale(calib: np.ndarray) -> tuple[float, float]:
    """(median, 1.4826 MAD) of calibration errors: what a robust z subtracts and divides by."""
    med = float(np.median(calib))
    mad = 1.4826 * float(np.median(np.abs(calib - med)))
    floor = 1e-6 * max(1.0, abs(med))  # a (near-)constant calibration score: the std, then 1
    return med, mad if mad > floor else (float(np.std(calib)) if np.std(calib) > floor else 1.0)


def robust_z(store: ErrorStore, key: str, two_sided: bool) -> dict[str, np.ndarray]:
    med, mad = robust_scale(store.errors("calib", key))
    out = {split: (store.errors(split, key) - med) / mad for split in ("calib", "test")}
    return {k: np.abs(v) if two_sided else v for k, v in out.items()}


def fuse_check(sources: list[tuple[RunDir, str, bool]]) -> list[ErrorStore]:
    """The sources' stores; refused unless every run scored the same frames."""
    stores = [run.errors() for run, _, _ in sources]
    first = stores[0]
    for (run, _, _), store in zip(sources[1:], stores[1:]):
        for split in ("calib", "test"):
            for m in ("videos", "frames"):
                if not np.array_equal(first.meta(split)[m], store.meta(split)[m]):
                    raise AnomalyzooError(f"{run.path} scored other {split} frames than "
                                          f"{sources[0][0].path}: fusion needs one data set",
                                          key=f"{split}/{m}")
    return stores

"""Finished runs' files written without training: scores of made-up videos, an errors store,
a run directory that ``task=test`` and the benchmark scripts can read."""
from pathlib import Path

import numpy as np
from conftest import compose_cfg

from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.rundir import RunDir


def one_video(seed: int, n: int = 40):
    """Scores, labels, predictions and types of one video with smoke and bleeding frames."""
    rng = np.random.default_rng(seed)
    types = np.array(["normal"] * n, dtype=object)
    types[5:12], types[25:30] = "smoke", "bleeding"
    labels = (types != "normal").astype(int)
    scores = np.round(rng.normal(size=n) + labels, 1)  # rounded: ties across classes
    return scores, labels, (scores > 0.8).astype(int), types.astype(str)


def small_store() -> ErrorStore:
    """Stored rmse errors of one calibration and one test video, without fps (an older file)."""
    rng = np.random.default_rng(0)
    _, labels, _, types = one_video(0)
    return ErrorStore({"calib/rmse": rng.uniform(0.9, 1.1, 40), "calib/labels": np.zeros(40, int),
                       "calib/types": np.full(40, "normal"), "calib/videos": np.full(40, "c"),
                       "calib/frames": np.arange(40), "test/rmse": 1 + labels * rng.uniform(0, 1, 40),
                       "test/labels": labels, "test/types": types.astype(str),
                       "test/videos": np.full(40, "t"), "test/frames": 2 * np.arange(40)})


def stored_run(path: Path, *overrides: str) -> Path:
    """A finished run's files without training: config.yaml (tiny_ae, composed), errors.npz
    (small_store) and a metrics.json naming its score."""
    run = RunDir.create(compose_cfg(["model=tiny_ae", f"run_dir={path}", *overrides]))
    run.save_errors(small_store())
    run.write_metrics({"score": "rmse", "threshold": {"name": "dual"}})
    return path

"""Comparisons on common frames: every detector of a table scored on the same test frames.

A temporal model (data/clips.py) cannot score the first ``span`` frames of a video (its
clip would reach before the video began), so its run leaves them out of its test split and
records how many (metrics.json ``params.clip.warmup_frames``). A table that put it beside a
frame model scored on every frame would compare different frames. ``evaluate_on_common``
re-evaluates each run from its stored errors, with its own score and threshold, on the test
frames that the run with the longest warm-up scored: the first ``max warm-up`` frames of
every test video are left out for every run (events there are then not counted). Test
splits hold every frame of a video in order, so those are the same frames in each run.
"""
from __future__ import annotations

from omegaconf import DictConfig

from anomalyzoo.report.evaluate import Evaluation, evaluate
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.rundir import RunDir


def warmup_frames(metrics: dict) -> int:
    """The frames per test video a run left out before its first full clip (0: a frame model)."""
    clip = (metrics.get("params") or {}).get("clip") or {}
    value = clip.get("warmup_frames", 0)
    return int(value) if isinstance(value, int) and not isinstance(value, bool) else 0


def on_common_frames(store: ErrorStore, own_warmup: int, common_warmup: int) -> ErrorStore:
    """``store`` restricted to the frames a run with ``common_warmup`` warm-up frames scores."""
    return store.without_first("test", common_warmup - own_warmup)


def evaluate_on_common(runs: list[RunDir], configs: list[DictConfig] | None = None
                       ) -> tuple[list[Evaluation], int]:
    """-> (each run evaluated on the common frames, the warm-up frames left out per video).
    ``configs``: the evaluation settings of each run (default: each run's own config)."""
    metrics = [r.metrics() for r in runs]
    own = [warmup_frames(m) for m in metrics]
    common = max(own, default=0)
    configs = configs or [r.config() for r in runs]
    return [evaluate(cfg, on_common_frames(run.errors(), w, common))
            for run, cfg, w in zip(runs, configs, own)], common

"""Comparisons on common frames: every detector of a table scored on the same test frames.

A temporal model (data/clips.py) cannot score the first ``span`` frames of a video (its
clip would reach before the video began), so its run leaves them out of its test split and
records how many, in cached and in native frames (metrics.json ``params.clip``). A table
that put it beside a frame model scored on every frame would compare different frames.
``evaluate_on_common`` re-evaluates each run from its stored errors, with its own score and
threshold, after the longest warm-up: the first ``max warm-up`` native frames of every test
video are left out for every run (events there are then not counted). Test splits hold
every frame of a video in order, so at one data.stride those are the same frames in each
run; across strides, the same stretch of video.
"""
from __future__ import annotations

from omegaconf import DictConfig

from anomalyzoo.report.evaluate import Evaluation, evaluate
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.rundir import RunDir


def _int(value) -> int | None:
    return int(value) if isinstance(value, int) and not isinstance(value, bool) else None


def warmup_native(metrics: dict, data_stride: int | None = None) -> int:
    """Native frames per test video a run left out before its first full clip (0: a frame
    model). Runs that recorded only cached frames count them ``data_stride`` apart."""
    clip = (metrics.get("params") or {}).get("clip") or {}
    native = _int(clip.get("warmup_native_frames"))
    if native is not None:
        return native
    return (_int(clip.get("warmup_frames")) or 0) * (data_stride or 1)


def run_warmup(run: RunDir) -> int:
    metrics = run.metrics()
    clip = (metrics.get("params") or {}).get("clip") or {}
    stride = None if "warmup_native_frames" in clip else int(run.config().data.stride)
    return warmup_native(metrics, stride)


def on_common_frames(store: ErrorStore, own_warmup: int, common_warmup: int) -> ErrorStore:
    """``store`` after ``common_warmup`` native frames of each test video (its own: ``own``)."""
    return store.after_warmup("test", own_warmup, common_warmup)


def evaluate_on_common(runs: list[RunDir], configs: list[DictConfig] | None = None,
                       at_least: int = 0) -> tuple[list[Evaluation], int]:
    """-> (each run evaluated after the longest warm-up, that warm-up in native frames).
    ``configs``: the evaluation settings of each run (default: each run's own config);
    ``at_least``: a warm-up to leave out in any case (a fused run's own)."""
    own = [run_warmup(r) for r in runs]
    common = max(own + [at_least])
    configs = configs or [r.config() for r in runs]
    return [evaluate(cfg, on_common_frames(run.errors(), w, common))
            for run, cfg, w in zip(runs, configs, own)], common

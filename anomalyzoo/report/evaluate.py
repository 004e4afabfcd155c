"""Calibrate a threshold policy on normal errors and evaluate it on the test errors.

``evaluate`` works purely from an ErrorStore and writes nothing, so ``task=test
from_run=DIR threshold=...`` and the benchmark scripts re-evaluate a finished run
without retraining, with the same computation; ``write_evaluation`` stores the result.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.bootstrap import Bootstrap
from anomalyzoo.report.error_budget import error_budget
from anomalyzoo.report.events_eval import event_metrics, frame_rates
from anomalyzoo.report.figures import error_over_time, save
from anomalyzoo.report.metrics import detection_metrics, undefined_metrics
from anomalyzoo.report.paper_tables import render_report
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.layout import FIGURES, REPORT, SCORES_COLUMNS, SCORES_CSV
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.runs.writing import atomic_write_text, make_dir, write_csv
from anomalyzoo.scores import score_key
from anomalyzoo.decision.detector import hysteresis
from anomalyzoo.decision.thresholds import (FORCE_DEGENERATE, build_threshold, degenerate, fit_reference,
                                   score_as_streamed, stored_state)
from anomalyzoo.vocabulary import NORMAL

log = logging.getLogger(__name__)


def split_validation(meta: dict, n_videos: int) -> np.ndarray:
    """Mask of test frames held out as a *labelled* validation split (first n videos)."""
    videos = list(dict.fromkeys(meta["videos"].tolist()))
    held = set(videos[:n_videos])
    if len(held) >= len(videos):
        return np.zeros(len(meta["videos"]), dtype=bool)
    return np.isin(meta["videos"], list(held))


@dataclass(frozen=True)
class Evaluation:
    """What evaluating one score and threshold policy on a run's stored errors gives: the
    metrics (what metrics.json holds) and the per-frame table behind them (scores.csv)."""

    metrics: dict
    score_key: str
    videos: np.ndarray
    frames: np.ndarray
    errors: np.ndarray
    scores: np.ndarray       # the policy's signed score: > 0 is anomalous
    labels: np.ndarray
    types: np.ndarray

    @property
    def predictions(self) -> np.ndarray:
        return (self.scores > 0).astype(np.int64)


def evaluate(cfg: DictConfig, store: ErrorStore, extra: dict | None = None) -> Evaluation:
    """Fit ``cfg.threshold`` on the calib errors of ``cfg.score`` and score the test frames.
    Pure: nothing is written (``write_evaluation`` stores it), so benchmarks re-score runs
    in memory with exactly what ``task=test`` computes.

    Intervals come from the optional ``bootstrap:`` config section (resamples, seed,
    level; defaults in report.bootstrap.Bootstrap); events use the hysteresis ``task=stream``
    applies: the policy's own when it fitted one (``threshold=budget``), else
    ``stream.open_frames`` and ``stream.close_frames``.
    """
    bootstrap = Bootstrap.from_cfg(cfg.get("bootstrap"))
    key = score_key(cfg.score)
    calib = store.errors("calib", key)
    test_err = store.errors("test", key)
    meta, cal = store.meta("test"), store.meta("calib")
    policy = build_threshold(cfg.threshold)
    small_calibration = policy.check_calibration(len(calib))  # also for a plugin's own fit
    val_mask = np.zeros(len(test_err), dtype=bool)
    if policy.uses_labels:
        val_mask = split_validation(meta, int(cfg.threshold.val_videos))
        policy.fit(calib, test_err[val_mask], meta["labels"][val_mask])
        log.warning("threshold=%s USES LABELS of held-out validation video(s) %s: analysis only",
                    cfg.threshold.name, sorted(set(meta["videos"][val_mask].tolist())))
    elif policy.sequential:  # a per-video baseline: calibrated on each calibration video alone
        policy.fit(calib, calib_videos=cal["videos"])
    elif policy.timed:  # an alarm rate per hour: the calibration videos in time
        policy.fit(calib, calib_videos=cal["videos"], calib_frames=cal["frames"],
                   calib_fps=frame_rates(cal.get("fps"), len(calib))[0])
    else:
        policy.fit(calib)
    fit_reference(policy, cfg.threshold, calib)  # threshold.adapt_reference_s; null: off
    keep = ~val_mask
    err, labels = test_err[keep], meta["labels"][keep]
    if not len(err):
        raise AnomalyzooError("the test split has no frame left to evaluate: every metric would "
                              "be meaningless", key="data")
    flags_all_or_none = degenerate(policy, calib, cal["videos"], cal["frames"])
    if flags_all_or_none:  # the metrics below stay true to it: a warning here, a refusal at stream
        flags_all_or_none = (f"threshold={policy.name} {flags_all_or_none}; task=stream refuses "
                             f"to deploy it unless {FORCE_DEGENERATE}=true")
    warnings = ([w for w in (small_calibration, flags_all_or_none) if w] + policy.fit_warnings()
                + undefined_metrics(labels))
    for text in warnings:
        log.warning("%s", text)
    types, videos, frames = meta["types"][keep], meta["videos"][keep], meta["frames"][keep]
    fps = meta["fps"][keep] if "fps" in meta else None
    # each video in frame order, as the stream feeds it (matters for sequential policies and
    # for a patient reference, timed as events are: native index / fps)
    scores = score_as_streamed(policy, err, videos, frames, frames / frame_rates(fps, len(err))[0])
    preds = (scores > 0).astype(np.int64)

    metrics = detection_metrics(labels, scores, preds, types, videos, bootstrap=bootstrap)
    open_frames, close_frames = hysteresis(policy, cfg.stream.open_frames, cfg.stream.close_frames)
    metrics["events"] = event_metrics(videos, frames, types, labels, preds, scores, fps,
                                      open_frames, close_frames, resamples=bootstrap.resamples,
                                      seed=bootstrap.seed, level=bootstrap.level)
    metrics["threshold"] = stored_state(policy)
    if policy.hysteresis() is not None:  # the estimate beside the measurement, for README tables
        metrics["events"]["hysteresis_from"] = f"threshold={policy.name}"
        for key in ("budget_per_hour", "rate_per_hour", "rate_interval"):
            if key in metrics["threshold"]:
                metrics["events"][f"estimated_{key}"] = metrics["threshold"][key]
    metrics["score"] = key
    metrics["warnings"] = warnings
    metrics["calibration"] = {"frames": int(len(calib)), "error_mean": float(np.mean(calib)),
                              "error_p1": float(np.percentile(calib, 1)),
                              "error_p99": float(np.percentile(calib, 99))}
    # Why a threshold on this score can or cannot work: spread between/within videos vs shifts.
    metrics["error_budget"] = error_budget(calib, cal["videos"], err, labels,
                                           types, videos)
    metrics.update(extra or {})
    return Evaluation(metrics, key, videos, frames, err, scores, labels, types)


def write_evaluation(result: Evaluation, out_dir: Path, title: str, writer=None) -> dict:
    """Store an Evaluation in a run directory: scores.csv, metrics.json, report.md and the
    error-over-time figures (also to TensorBoard's ``writer``); -> its metrics."""
    out_dir = Path(out_dir)
    write_csv(out_dir / SCORES_CSV, list(SCORES_COLUMNS),
              zip(result.videos, result.frames.tolist(), result.errors.round(6).tolist(),
                  result.scores.round(6).tolist(), result.labels.tolist(), result.types,
                  result.predictions.tolist()))
    RunDir(out_dir).write_metrics(result.metrics)
    atomic_write_text(out_dir / REPORT, render_report(result.metrics, title))
    _error_figures(out_dir, result.videos, result.frames, result.errors, result.types,
                   result.metrics["threshold"], result.score_key, writer)
    return result.metrics


def evaluation_title(cfg: DictConfig) -> str:
    return (f"{cfg.model.name} on {cfg.data.name}: score={score_key(cfg.score)}, "
            f"threshold={cfg.threshold.name}")


# Error-over-time figures are drawn for at most this many test videos (each costs a
# matplotlib render): the synthetic protocol has 96, a real test set a handful, and
# scores.csv has every frame.
MAX_FIGURES = 24


def figure_videos(videos: np.ndarray, types: np.ndarray, limit: int = MAX_FIGURES) -> list[str]:
    """Test videos to draw, in order, taking turns over the anomaly types each video holds so
    every type is shown; videos of a single frame (an image set: data=folder) are skipped."""
    groups: dict[str, list[str]] = {}
    for v in dict.fromkeys(videos.tolist()):
        sel = videos == v
        if sel.sum() >= 2:
            kinds = "+".join(sorted(set(types[sel].tolist()) - {NORMAL}))
            groups.setdefault(kinds, []).append(v)
    chosen, queues = [], list(groups.values())
    while len(chosen) < limit and any(queues):
        for queue in queues:
            if queue and len(chosen) < limit:
                chosen.append(queue.pop(0))
    order = {v: i for i, v in enumerate(dict.fromkeys(videos.tolist()))}
    return sorted(chosen, key=order.get)


def _error_figures(out_dir, videos, frames, err, types, threshold, key, writer) -> None:
    fig_dir = make_dir(out_dir / FIGURES)
    chosen = figure_videos(videos, types)
    if len(chosen) == MAX_FIGURES < len(set(videos.tolist())):
        log.info("error-over-time figures for %d of %d test videos (every anomaly type); "
                 "scores.csv has every frame", len(chosen), len(set(videos.tolist())))
    for v in chosen:
        sel = videos == v
        fig = error_over_time(v, frames[sel], err[sel], types[sel], threshold, key)
        if writer is not None:
            writer.add_figure(f"error_over_time/{v}", fig, 0, close=False)
        save(fig, fig_dir / f"error_{v}.png")

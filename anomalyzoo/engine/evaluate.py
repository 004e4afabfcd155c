"""Calibrate a threshold policy on normal errors and evaluate it on the test errors.

Works purely from an ErrorStore, so ``task=test from_run=DIR threshold=...``
re-evaluates a finished run without retraining.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from anomalyzoo.data.frameset import NORMAL
from anomalyzoo.engine.errors_store import ErrorStore, score_key
from anomalyzoo.engine.rundir import RunDir
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.error_budget import error_budget
from anomalyzoo.report.figures import error_over_time, save
from anomalyzoo.atomic import atomic_write_text
from anomalyzoo.report.bootstrap import Bootstrap
from anomalyzoo.report.events_eval import event_metrics
from anomalyzoo.report.files import write_csv
from anomalyzoo.report.metrics import detection_metrics, undefined_metrics
from anomalyzoo.report.paper_tables import render_report
from anomalyzoo.thresholds import build_threshold

log = logging.getLogger(__name__)


def split_validation(meta: dict, n_videos: int) -> np.ndarray:
    """Mask of test frames held out as a *labelled* validation split (first n videos)."""
    videos = list(dict.fromkeys(meta["videos"].tolist()))
    held = set(videos[:n_videos])
    if len(held) >= len(videos):
        return np.zeros(len(meta["videos"]), dtype=bool)
    return np.isin(meta["videos"], list(held))


def evaluate(cfg: DictConfig, store: ErrorStore, out_dir: Path, writer=None,
             extra: dict | None = None) -> dict:
    """Fit ``cfg.threshold`` on calib errors, score test, write scores/metrics/report.

    Intervals come from the optional ``bootstrap:`` config section (resamples, seed,
    level; defaults in report.bootstrap.Bootstrap); events use ``stream.open_frames`` and
    ``stream.close_frames``, the hysteresis ``task=stream`` applies.
    """
    out_dir = Path(out_dir)
    bootstrap = Bootstrap.from_cfg(cfg.get("bootstrap"))
    key = score_key(cfg.score)
    calib = store.errors("calib", key)
    test_err = store.errors("test", key)
    meta = store.meta("test")
    policy = build_threshold(cfg.threshold)
    small_calibration = policy.check_calibration(len(calib))  # also for a plugin's own fit
    val_mask = np.zeros(len(test_err), dtype=bool)
    if policy.uses_labels:
        val_mask = split_validation(meta, int(cfg.threshold.val_videos))
        policy.fit(calib, test_err[val_mask], meta["labels"][val_mask])
        log.warning("threshold=%s USES LABELS of held-out validation video(s) %s: analysis only",
                    cfg.threshold.name, sorted(set(meta["videos"][val_mask].tolist())))
    elif policy.sequential:  # a per-video baseline: calibrated on each calibration video alone
        policy.fit(calib, calib_videos=store.meta("calib")["videos"])
    else:
        policy.fit(calib)
    keep = ~val_mask
    err, labels = test_err[keep], meta["labels"][keep]
    if not len(err):
        raise AnomalyzooError("the test split has no frame left to evaluate: every metric would "
                              "be meaningless", key="data")
    warnings = [w for w in (small_calibration,) if w] + undefined_metrics(labels)
    for text in warnings:
        log.warning("%s", text)
    types, videos, frames = meta["types"][keep], meta["videos"][keep], meta["frames"][keep]
    # each video in frame order, as the stream feeds it (matters for sequential policies)
    scores = policy.score_videos(err, videos, frames)
    preds = (scores > 0).astype(np.int64)

    metrics = detection_metrics(labels, scores, preds, types, videos, bootstrap=bootstrap)
    metrics["events"] = event_metrics(videos, frames, types, labels, preds, scores,
                                      meta["fps"][keep] if "fps" in meta else None,
                                      int(cfg.stream.open_frames), int(cfg.stream.close_frames))
    metrics["threshold"] = policy.state()
    metrics["score"] = key
    metrics["warnings"] = warnings
    metrics["calibration"] = {"frames": int(len(calib)), "error_mean": float(np.mean(calib)),
                              "error_p1": float(np.percentile(calib, 1)),
                              "error_p99": float(np.percentile(calib, 99))}
    # Why a threshold on this score can or cannot work: spread between/within videos vs shifts.
    metrics["error_budget"] = error_budget(calib, store.meta("calib")["videos"], err, labels,
                                           types, videos)
    metrics.update(extra or {})

    write_csv(out_dir / "scores.csv",
              ["video", "frame", "error", "score", "label", "type", "prediction"],
              zip(videos, frames.tolist(), err.round(6).tolist(), scores.round(6).tolist(),
                  labels.tolist(), types, preds.tolist()))
    RunDir(out_dir).write_metrics(metrics)
    title = f"{cfg.model.name} on {cfg.data.name}: score={key}, threshold={cfg.threshold.name}"
    atomic_write_text(out_dir / "report.md", render_report(metrics, title))
    _error_figures(out_dir, videos, frames, err, types, metrics["threshold"], key, writer)
    return metrics


# Error-over-time figures are drawn for at most this many test videos (about 0.1 s each):
# the powered synthetic protocol has 96, a real test set a handful. scores.csv has every frame.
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
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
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

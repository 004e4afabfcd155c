"""Frame-level detection metrics (torchmetrics) from labels, scores and predictions, with
prevalence-free ones (TPR at a fixed FPR, the flag-all baseline) and, optionally, intervals
from a bootstrap over test videos (report.bootstrap)."""
from __future__ import annotations

import numpy as np
import torch
from torchmetrics.functional.classification import (
    binary_auroc,
    binary_average_precision,
    binary_confusion_matrix,
)

from anomalyzoo.report.bootstrap import Bootstrap, FPR_LEVELS, fpr_key, intervals, weighted_metrics
from anomalyzoo.report.events_eval import false_alarm_summary
from anomalyzoo.vocabulary import NORMAL


def _t(a, dtype=torch.float64):
    return torch.as_tensor(np.asarray(a), dtype=dtype)


def _ranks(scores) -> torch.Tensor:
    """Scores mapped into [0, 1] by their rank, ties kept: AUROC and AP depend on the order
    only, and torchmetrics reads scores outside [0, 1] as logits, whose sigmoid rounds every
    score above ~37 to 1.0 (a dual-policy score divides by the band width, so reaches that)
    and so ties them."""
    levels = np.unique(np.asarray(scores, dtype=np.float64), return_inverse=True)[1]
    return _t(levels / max(int(levels.max(initial=0)), 1))


def _auroc(scores, labels) -> float | None:
    labels = np.asarray(labels)
    if labels.min(initial=1) == labels.max(initial=0):  # one class only: undefined
        return None
    return float(binary_auroc(_ranks(scores), _t(labels, torch.long)))


def _aupr(scores, labels) -> float | None:
    labels = np.asarray(labels)
    if labels.min(initial=1) == labels.max(initial=0):
        # no anomaly: undefined; no normal frame: every threshold is precise, a trivial 1.0
        return None
    return float(binary_average_precision(_ranks(scores), _t(labels, torch.long)))


def _prf(labels, preds) -> dict:
    cm = binary_confusion_matrix(_t(preds, torch.long), _t(labels, torch.long)).numpy()
    tn, fp, fn, tp = (int(v) for v in cm.ravel())
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f1": f1,
            "confusion": {"tp": tp, "fp": fp, "fn": fn, "tn": tn}}


def undefined_metrics(labels) -> list[str]:
    """What a test set cannot measure, each with its cause: the warnings metrics.json keeps.
    An empty test set measures nothing and is an error (raised by the caller)."""
    labels = np.asarray(labels)
    out = []
    if not labels.any():
        out.append("the test set has no anomalous frame (an anomalies.csv with no span, spans "
                   "only in videos outside the test split, or spans shorter than data.stride): "
                   "auroc, aupr, recall and event recall are undefined; only the false-positive "
                   "rate is measured")
    if labels.all():
        out.append("the test set has no normal frame: auroc and the false-positive rate are "
                   "undefined and aupr would be a trivial 1.0, so both are reported as n/a")
    return out


def detection_metrics(labels, scores, preds, types, videos,
                      bootstrap: Bootstrap | None = None) -> dict:
    """Headline, confusion, per-type and per-video metrics for one test set.

    With ``bootstrap``, every AUROC, AUPR, P/R/F1 and TPR at a fixed FPR, overall and per
    type, gets a percentile interval from resampling whole test videos (report.bootstrap).
    """
    labels, scores, preds = np.asarray(labels), np.asarray(scores), np.asarray(preds)
    types, videos = np.asarray(types), np.asarray(videos)
    out = {"auroc": _auroc(scores, labels), "aupr": _aupr(scores, labels), **_prf(labels, preds),
           "frames": int(len(labels)), "anomalous_frames": int(labels.sum())}
    normal = types == NORMAL
    out["false_positive_rate"] = float(preds[normal].mean()) if normal.any() else None
    ids, video_idx = np.unique(videos, return_inverse=True)
    counts = bootstrap.counts(len(ids)) if bootstrap and bootstrap.resamples and len(ids) else None
    scope_metrics = _ScopeMetrics(labels, scores, preds, video_idx, len(ids), counts, bootstrap)
    out.update(scope_metrics(np.ones(len(labels), dtype=bool)))
    used = {"all": out.pop("resamples_used", None)}
    per_type = {}
    for t in sorted(set(types.tolist()) - {NORMAL}):
        sel = types == t
        both = sel | normal  # this type against all normal test frames
        prf = _prf(labels[both], preds[both])
        per_type[t] = {"frames": int(sel.sum()), "precision": prf["precision"],
                       "recall": float(preds[sel].mean()), "f1": prf["f1"],
                       "auroc": _auroc(scores[both], labels[both]),
                       "aupr": _aupr(scores[both], labels[both]), **scope_metrics(both)}
        used[t] = per_type[t].pop("resamples_used", None)
    out["per_type"] = per_type
    if counts is not None:
        # used: resamples that hold both classes in that scope (the others are skipped)
        out["bootstrap"] = {"resamples": bootstrap.resamples, "videos": int(len(ids)),
                            "seed": bootstrap.seed, "level": bootstrap.level, "used": used}
    per_video = {v: _auroc(scores[videos == v], labels[videos == v]) for v in sorted(set(videos.tolist()))}
    defined = [a for a in per_video.values() if a is not None]
    out["auroc_per_video"] = per_video
    out["auroc_video_mean"] = float(np.mean(defined)) if defined else None
    out["auroc_video_minmax"] = _auroc(_minmax_per_video(scores, videos), labels)
    return out


class _ScopeMetrics:
    """TPR at fixed FPRs, prevalence, the flag-all baseline and (with resamples) the
    bootstrap intervals of one scope of the test frames (all, or one type plus normals).
    Every scope is evaluated on the same resampled videos."""

    def __init__(self, labels, scores, preds, video_idx, n_videos, counts, bootstrap):
        self.labels, self.scores, self.preds, self.video_idx = labels, scores, preds, video_idx
        ones = np.ones((1, n_videos))
        self.weights = ones if counts is None else np.vstack([ones, counts])  # row 0: the point
        self.bootstrap = bootstrap

    def __call__(self, scope: np.ndarray) -> dict:
        labels = self.labels[scope]
        rows = weighted_metrics(self.weights, self.video_idx[scope], labels, self.scores[scope],
                                self.preds[scope])
        flag_all = _prf(labels, np.ones_like(labels))
        out = {"tpr_at_fpr": {fpr_key(lv): _defined(rows[f"tpr@{fpr_key(lv)}"][0])
                              for lv in FPR_LEVELS},
               "prevalence": float(labels.mean()) if len(labels) else None,
               "flag_all": {k: flag_all[k] for k in ("precision", "recall", "f1")}}
        if len(self.weights) > 1:
            out.update(intervals({k: v[1:] for k, v in rows.items()}, self.bootstrap.level))
        return out


def _defined(v) -> float | None:
    return None if np.isnan(v) else float(v)


def _minmax_per_video(scores: np.ndarray, videos: np.ndarray) -> np.ndarray:
    """The field's offline convention: rescale each video's scores to [0, 1].

    It removes between-video offsets of the error, which a deployed detector
    cannot do (it needs the whole video), so it is reported, never thresholded.
    """
    out = np.zeros(len(scores), dtype=np.float64)
    for v in set(videos.tolist()):
        sel = videos == v
        lo, hi = scores[sel].min(), scores[sel].max()
        out[sel] = (scores[sel] - lo) / (hi - lo) if hi > lo else 0.0
    return out


def summary_line(metrics: dict) -> str:
    """The one line a finished run prints: AUROC with its interval, TPR at 5 % FPR first."""
    def f(v):
        return "n/a" if v is None else f"{v:.3f}"
    ci = metrics.get("auroc_ci")
    auroc = f(metrics.get("auroc")) + (f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "")
    line = (f"auroc={auroc} tpr@5%fpr={f(metrics.get('tpr_at_fpr', {}).get('0.05'))} "
            f"aupr={f(metrics.get('aupr'))} precision={f(metrics.get('precision'))} "
            f"recall={f(metrics.get('recall'))} f1={f(metrics.get('f1'))}")
    events = metrics.get("events")
    if events:
        ci = events.get("recall_ci")
        line += f" events={events['detected']}/{events['spans']}"
        line += f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else ""
        delay = events.get("delay_s") or {}
        if delay.get("median") is not None:
            dci = delay.get("median_ci")
            line += f" delay={delay['median']:.2f}s" + (f" [{dci[0]:.2f}, {dci[1]:.2f}]" if dci else "")
    warned = len(metrics.get("warnings") or ())
    return (line + (f" warnings={warned} (metrics.json)" if warned else "")
            + false_alarm_summary(events))

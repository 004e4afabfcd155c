"""Frame-level detection metrics (torchmetrics) from labels, scores and predictions."""
from __future__ import annotations

import numpy as np
import torch
from torchmetrics.functional.classification import (
    binary_auroc,
    binary_average_precision,
    binary_confusion_matrix,
)

from anomalyzoo.data.frameset import NORMAL


def _t(a, dtype=torch.float64):
    return torch.as_tensor(np.asarray(a), dtype=dtype)


def _auroc(scores, labels) -> float | None:
    labels = np.asarray(labels)
    if labels.min(initial=1) == labels.max(initial=0):  # one class only: undefined
        return None
    return float(binary_auroc(_t(scores), _t(labels, torch.long)))


def _aupr(scores, labels) -> float | None:
    if np.sum(labels) == 0:
        return None
    return float(binary_average_precision(_t(scores), _t(labels, torch.long)))


def _prf(labels, preds) -> dict:
    cm = binary_confusion_matrix(_t(preds, torch.long), _t(labels, torch.long)).numpy()
    tn, fp, fn, tp = (int(v) for v in cm.ravel())
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f1": f1,
            "confusion": {"tp": tp, "fp": fp, "fn": fn, "tn": tn}}


def detection_metrics(labels, scores, preds, types, videos) -> dict:
    """Headline, confusion, per-type and per-video metrics for one test set."""
    labels, scores, preds = np.asarray(labels), np.asarray(scores), np.asarray(preds)
    types, videos = np.asarray(types), np.asarray(videos)
    out = {"auroc": _auroc(scores, labels), "aupr": _aupr(scores, labels), **_prf(labels, preds),
           "frames": int(len(labels)), "anomalous_frames": int(labels.sum())}
    normal = types == NORMAL
    out["false_positive_rate"] = float(preds[normal].mean()) if normal.any() else None
    per_type = {}
    for t in sorted(set(types.tolist()) - {NORMAL}):
        sel = types == t
        both = sel | normal  # this type against all normal test frames
        prf = _prf(labels[both], preds[both])
        per_type[t] = {"frames": int(sel.sum()), "precision": prf["precision"],
                       "recall": float(preds[sel].mean()), "f1": prf["f1"],
                       "auroc": _auroc(scores[both], labels[both])}
    out["per_type"] = per_type
    per_video = {v: _auroc(scores[videos == v], labels[videos == v]) for v in sorted(set(videos.tolist()))}
    defined = [a for a in per_video.values() if a is not None]
    out["auroc_per_video"] = per_video
    out["auroc_video_mean"] = float(np.mean(defined)) if defined else None
    out["auroc_video_minmax"] = _auroc(_minmax_per_video(scores, videos), labels)
    return out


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
    """The one line a finished run prints."""
    def f(k):
        v = metrics.get(k)
        return "n/a" if v is None else f"{v:.3f}"
    return (f"auroc={f('auroc')} aupr={f('aupr')} precision={f('precision')} "
            f"recall={f('recall')} f1={f('f1')}")

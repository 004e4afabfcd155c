"""A bootstrap over test *videos*: 95 % percentile intervals for the frame-level metrics.

Frames of one video are not independent (one patient, one camera, one long event),
so a resample draws whole videos with replacement and recomputes each metric on
the pooled frames of the drawn videos. A video drawn c times weighs c, so one
resample is a row of per-video counts, and every metric is a product of the counts
with per-video tallies made once from the frames sorted by score:

- AUROC (Mann-Whitney, ties half) is ``w @ pairs @ w``, ``pairs[k, j]`` being the
  positives of video k scored above the negatives of video j;
- AP sums precision over the score levels that hold a positive;
- TPR at FPR <= 5 % looks only at the levels some video's own top 5 % reaches.

This is exact: it equals torchmetrics on the repeated frames (to its float32 rounding;
tests/report/test_benchmark_metrics.py). Why the tallies: every run bootstraps a thousand
resamples for each scope (all frames, each type), and torchmetrics' AUROC and AP called per
resample and scope would make the intervals the slowest part of a test stage; a resample
here is a few small matrix products.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from anomalyzoo.errors import AnomalyzooError

# the frame-level metrics every run reports, each with its interval (also the sweep table's)
CI_METRICS = ("auroc", "aupr", "precision", "recall", "f1")
FPR_LEVELS = (0.01, 0.05)
_CHUNK = 250  # resamples evaluated at once: bounds memory at CHUNK x score levels floats


def fpr_key(level: float) -> str:
    """``0.05`` -> ``"0.05"``: the key of a level in ``tpr_at_fpr``."""
    return f"{level:g}"


@dataclass(frozen=True)
class Bootstrap:
    resamples: int = 1000
    seed: int = 0
    level: float = 0.95

    @classmethod
    def from_cfg(cls, section) -> "Bootstrap":
        """From the optional ``bootstrap:`` config section (absent = the defaults)."""
        section = dict(section or {})
        unknown = sorted(set(section) - {"resamples", "seed", "level"})
        if unknown:
            raise AnomalyzooError(f"unknown setting(s) {', '.join(unknown)}; available: "
                                  "resamples, seed, level", key=f"bootstrap.{unknown[0]}")
        out = cls(**{k: v for k, v in section.items() if v is not None})
        if isinstance(out.resamples, bool) or not isinstance(out.resamples, int) or out.resamples < 0:
            raise AnomalyzooError(f"must be an integer >= 0 (0 = no intervals), got {out.resamples!r}",
                                  key="bootstrap.resamples")
        if isinstance(out.seed, bool) or not isinstance(out.seed, int):
            raise AnomalyzooError(f"must be an integer, got {out.seed!r}", key="bootstrap.seed")
        if isinstance(out.level, bool) or not isinstance(out.level, (int, float)) \
                or not 0 < out.level < 1:
            raise AnomalyzooError(f"must lie in (0, 1), got {out.level!r}", key="bootstrap.level")
        return out

    def counts(self, n_videos: int) -> np.ndarray:
        """[resamples, n_videos] int: how often each video is drawn in each resample."""
        rng = np.random.default_rng(self.seed)
        return rng.multinomial(n_videos, np.full(n_videos, 1.0 / n_videos), size=self.resamples)


def weighted_metrics(weights: np.ndarray, video_idx: np.ndarray, labels: np.ndarray,
                     scores: np.ndarray, preds: np.ndarray) -> dict[str, np.ndarray]:
    """Every metric for each row of ``weights`` ([R, K] per-video weights); NaN where the
    weighted frames hold one class only (the metric is undefined there).

    ``video_idx`` maps each frame to its column of ``weights``. With all weights 1 this is
    the metric of the frames themselves. Keys: CI_METRICS and ``tpr@<level>``.
    """
    weights = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    tallies = _Tallies(weights.shape[1], np.asarray(video_idx), np.asarray(labels).astype(bool),
                       np.asarray(scores, dtype=np.float64), np.asarray(preds).astype(bool))
    parts = [tallies.metrics(weights[i:i + _CHUNK]) for i in range(0, len(weights), _CHUNK)]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den, 0 where den is 0: the convention of report.metrics for P/R/F1."""
    return np.divide(num, den, out=np.zeros_like(num, dtype=np.float64), where=den > 0)


class _Tallies:
    """Per-video counts at each score level (levels = distinct scores, descending), from
    which each metric of a weighted resample is a product with the weights."""

    def __init__(self, n_videos: int, video_idx, labels, scores, preds):
        order = np.argsort(-scores, kind="stable")
        s = scores[order]
        level = np.cumsum(np.r_[True, s[1:] != s[:-1]]) - 1 if len(s) else np.zeros(0, int)
        n_levels = int(level[-1]) + 1 if len(s) else 0
        cell = video_idx[order] * n_levels + level
        shape = (n_videos, n_levels)
        pos = np.bincount(cell, labels[order], n_videos * n_levels).reshape(shape)
        neg = np.bincount(cell, ~labels[order], n_videos * n_levels).reshape(shape)
        self.cum_pos, self.cum_neg = np.cumsum(pos, 1), np.cumsum(neg, 1)  # flagged at >= level
        self.n_pos, self.n_neg = pos.sum(1), neg.sum(1)
        # Mann-Whitney between videos: pairs[k, j] = positives of k above negatives of j,
        # ties counted half, so a resample's AUROC numerator is w @ pairs @ w
        below = self.n_neg[:, None] - self.cum_neg
        self.pairs = pos @ (below + 0.5 * neg).T
        # AP adds precision at each level that holds a positive; no other level counts
        ap_levels = pos.any(0)
        self.ap_pos, self.ap_tp, self.ap_fp = (a[:, ap_levels] for a in (pos, self.cum_pos,
                                                                         self.cum_neg))
        # TPR at FPR <= lv: a level past which every video has more than lv of its own
        # negatives above it exceeds lv in any resample, so only the levels before count
        over = self.cum_neg > max(FPR_LEVELS) * self.n_neg[:, None] + 1e-9
        reachable = ~over[self.n_neg > 0].all(0) if (self.n_neg > 0).any() else over[0]
        self.roc_tp, self.roc_fp = self.cum_pos[:, reachable], self.cum_neg[:, reachable]
        self.conf = np.stack([np.bincount(video_idx, labels & preds, n_videos),
                              np.bincount(video_idx, ~labels & preds, n_videos),
                              np.bincount(video_idx, labels & ~preds, n_videos)], 1)

    def metrics(self, w: np.ndarray) -> dict:
        n_pos, n_neg = w @ self.n_pos, w @ self.n_neg
        valid = (n_pos > 0) & (n_neg > 0)
        safe_pos, safe_neg = np.where(valid, n_pos, 1.0), np.where(valid, n_neg, 1.0)
        tp, fp = w @ self.ap_tp, w @ self.ap_fp
        out = {"auroc": ((w @ self.pairs) * w).sum(1) / (safe_pos * safe_neg),
               "aupr": ((w @ self.ap_pos) * _ratio(tp, tp + fp)).sum(1) / safe_pos}
        tp, fp = w @ self.roc_tp, w @ self.roc_fp
        for lv in FPR_LEVELS:
            # the lowest threshold whose FPR is still <= lv: TPR and FPR only grow as it falls
            ok = fp <= lv * n_neg[:, None] + 1e-9
            out[f"tpr@{fpr_key(lv)}"] = np.where(ok, tp, 0.0).max(1, initial=0.0) / safe_pos
        c_tp, c_fp, c_fn = (w @ self.conf).T
        precision, recall = _ratio(c_tp, c_tp + c_fp), _ratio(c_tp, c_tp + c_fn)
        out.update(precision=precision, recall=recall,
                   f1=_ratio(2 * precision * recall, precision + recall))
        return {k: np.where(valid, v, np.nan) for k, v in out.items()}


def intervals(samples: dict[str, np.ndarray], level: float) -> dict:
    """Percentile intervals of the resampled metrics, skipping undefined resamples:
    ``<m>_ci: [lo, hi]`` for CI_METRICS, ``tpr_at_fpr_ci: {level: [lo, hi]}``, and
    ``resamples_used``. An interval is None when no resample defines the metric."""
    tail = 100 * (1 - level) / 2

    def ci(values):
        values = values[~np.isnan(values)]
        if not len(values):
            return None
        lo, hi = np.percentile(values, [tail, 100 - tail])
        return [float(lo), float(hi)]

    out = {f"{m}_ci": ci(samples[m]) for m in CI_METRICS}
    out["tpr_at_fpr_ci"] = {fpr_key(lv): ci(samples[f"tpr@{fpr_key(lv)}"]) for lv in FPR_LEVELS}
    out["resamples_used"] = int((~np.isnan(samples["auroc"])).sum())
    return out

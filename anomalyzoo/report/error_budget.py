"""The error budget of a run: where the normal error varies, against how far each anomaly type moves it.

A threshold on a per-frame error can only separate a type whose shift is large
against the normal error's spread *within a video*; and a band fitted on a few
calibration videos only holds on new videos if the spread *between videos* is
small. This module measures both from stored errors, so report.md can say why a
threshold missed instead of only that it did.
"""
from __future__ import annotations

import numpy as np

from anomalyzoo.vocabulary import NORMAL


def video_spread(errors: np.ndarray, videos: np.ndarray) -> tuple[float, float]:
    """(std of the per-video means, pooled std around each video's own mean); the first is
    undefined (NaN) for fewer than two videos."""
    if len(errors) == 0:
        return float("nan"), float("nan")
    names, inverse = np.unique(videos, return_inverse=True)
    means = np.bincount(inverse, weights=errors) / np.bincount(inverse)
    between = float(np.std(means)) if len(names) > 1 else float("nan")
    return between, float(np.std(errors - means[inverse]))


def error_budget(calib: np.ndarray, calib_videos: np.ndarray, test: np.ndarray,
                 test_labels: np.ndarray, test_types: np.ndarray, test_videos: np.ndarray,
                 low_q: float = 1.0, high_q: float = 99.0) -> dict:
    """Spread of the calibration and test-normal errors, and per type the mean shift from the
    normal frames of the same test videos, also in units of the within-video std (effect size d).

    The band is always the calibration [p1, p99], whatever threshold policy the run used, so
    budgets of runs with different policies compare. Non-finite errors are left out."""
    keep = np.isfinite(calib)
    calib, calib_videos = calib[keep], calib_videos[keep]
    keep = np.isfinite(test)
    test, test_labels, test_types, test_videos = (test[keep], test_labels[keep], test_types[keep],
                                                  test_videos[keep])
    lo, hi = np.percentile(calib, [low_q, high_q]) if len(calib) else (np.nan, np.nan)
    normal = test_labels == 0
    groups = {"calibration": (calib, calib_videos), "test_normal": (test[normal], test_videos[normal])}
    out: dict = {"band": [float(lo), float(hi)], "band_percentiles": [low_q, high_q]}
    for name, (err, vids) in groups.items():
        between, within = video_spread(err, vids)
        out[name] = {"frames": len(err), "videos": len(np.unique(vids)),
                     "mean": float(np.mean(err)) if len(err) else float("nan"),
                     "between_video_std": between, "within_video_std": within,
                     "outside_band": float(np.mean((err < lo) | (err > hi))) if len(err) else float("nan")}
    out["test_minus_calibration_mean"] = out["test_normal"]["mean"] - out["calibration"]["mean"]
    within = out["test_normal"]["within_video_std"]
    out["per_type"] = {}
    for kind in sorted(set(test_types[~normal].tolist()) - {NORMAL}):
        sel = test_types == kind
        ref = test[normal & np.isin(test_videos, np.unique(test_videos[sel]))]
        shift = float(np.mean(test[sel]) - np.mean(ref)) if len(ref) else float("nan")
        out["per_type"][kind] = {
            "frames": int(sel.sum()), "shift": shift,
            "effect_size": shift / within if within > 0 else float("nan"),
            "below_band": float(np.mean(test[sel] < lo)), "above_band": float(np.mean(test[sel] > hi))}
    return _finite_or_none(out)


def _finite_or_none(obj):
    """NaN (an empty group, a flat normal error) becomes None: metrics.json is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite_or_none(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def _fmt(value, spec: str, scale: float = 1.0, suffix: str = "") -> str:
    return "n/a" if value is None else f"{format(scale * value, spec)}{suffix}"


def render_budget(budget: dict) -> list[str]:
    """Markdown lines for report.md and the benchmark script."""
    lo, hi = budget["band"]
    ql, qh = budget["band_percentiles"]
    lines = [f"Calibration band [p{ql:g}, p{qh:g}] = [{_fmt(lo, '.4g')}, {_fmt(hi, '.4g')}]", "",
             "| normal frames | videos | mean | between-video std | within-video std | outside band |",
             "|---|---|---|---|---|---|"]
    for name in ("calibration", "test_normal"):
        g = budget[name]
        lines.append(f"| {name.replace('_', ' ')} | {g['videos']} | {_fmt(g['mean'], '.4g')} | "
                     f"{_fmt(g['between_video_std'], '.3g')} | {_fmt(g['within_video_std'], '.3g')} | "
                     f"{_fmt(g['outside_band'], '.1f', 100, ' %')} |")
    shift = _fmt(budget["test_minus_calibration_mean"], "+.3g")
    lines += ["", f"Test-normal mean minus calibration mean: {shift}", "",
              "| type | frames | mean shift vs normal of its videos | effect size d | below band | above band |",
              "|---|---|---|---|---|---|"]
    for kind, t in budget["per_type"].items():
        lines.append(f"| {kind} | {t['frames']} | {_fmt(t['shift'], '+.3g')} | "
                     f"{_fmt(t['effect_size'], '+.2f')} | {_fmt(t['below_band'], '.1f', 100, ' %')} | "
                     f"{_fmt(t['above_band'], '.1f', 100, ' %')} |")
    return lines

"""Why does a run's threshold miss? Where the normal error varies, against how far anomalies move it.

Reads a finished run's errors.npz (no model, no data) and prints, for one stored
score, two tables in the score's units (grey levels for rmse, l1, patch_max):

- the normal error's spread split into *between videos* (std of per-video means)
  and *within a video* (pooled std around each video's mean), for the calibration
  and the test-normal frames, and the shift of the test-normal mean from the
  calibration mean (the calibration set's blind spot);
- per anomaly type, its mean shift from the normal frames *of the same test
  videos*, in score units and in units of the normal within-video std (an effect
  size d: at |d| < 1 the type's frames mostly overlap the normal ones, so no
  threshold on this score separates them frame by frame);
- how many normal test frames and how many of each type fall outside the
  calibration band [p1, p99].

    python benchmarks/error_budget.py RUN_DIR [--score rmse]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from anomalyzoo.engine.errors_store import ErrorStore


def video_spread(err: np.ndarray, videos: np.ndarray) -> tuple[float, float]:
    """(std of per-video means, pooled within-video std)."""
    means = {v: err[videos == v].mean() for v in np.unique(videos)}
    resid = err - np.array([means[v] for v in videos])
    return float(np.std(list(means.values()))), float(resid.std())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--score", default="rmse", help="stored score key (see errors.npz)")
    args = ap.parse_args()
    store = ErrorStore.load(args.run_dir)
    cal, test = store.errors("calib", args.score), store.errors("test", args.score)
    cal_meta, test_meta = store.meta("calib"), store.meta("test")
    normal = test_meta["labels"] == 0
    lo, hi = np.percentile(cal, [1, 99])

    print(f"run {args.run_dir}, score {args.score}; calibration band [p1, p99] = "
          f"[{lo:.4g}, {hi:.4g}]\n")
    print("| frames | videos | mean | between-video std | within-video std | outside band |")
    print("|---|---|---|---|---|---|")
    within = {}
    for name, err, vids in (("calibration normal", cal, cal_meta["videos"]),
                            ("test normal", test[normal], test_meta["videos"][normal])):
        between, within[name] = video_spread(err, vids)
        outside = np.mean((err < lo) | (err > hi))
        print(f"| {name} | {len(np.unique(vids))} | {err.mean():.4g} | {between:.3g} | "
              f"{within[name]:.3g} | {100 * outside:.1f} % |")
    print(f"\ntest-normal mean minus calibration mean: {test[normal].mean() - cal.mean():+.3g}\n")

    print("| type | frames | mean shift vs normal of same videos | effect size d | "
          "below p1 | above p99 |")
    print("|---|---|---|---|---|---|")
    types = test_meta["types"]
    for kind in sorted(set(types[~normal])):
        sel = types == kind
        vids = np.unique(test_meta["videos"][sel])
        ref = test[normal & np.isin(test_meta["videos"], vids)]
        shift = test[sel].mean() - ref.mean()
        d = shift / within["test normal"]
        print(f"| {kind} | {sel.sum()} | {shift:+.3g} | {d:+.2f} | "
              f"{100 * np.mean(test[sel] < lo):.1f} % | {100 * np.mean(test[sel] > hi):.1f} % |")


if __name__ == "__main__":
    main()

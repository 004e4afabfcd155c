"""Why does a run's threshold miss? Where the normal error varies, against how far anomalies move it.

Reads a finished run's errors.npz (no model, no data, no torch: the run through
anomalyzoo.runs, the budget from anomalyzoo.report.error_budget) and prints, for one stored
score (default: the run's own), the error budget that report.md also carries:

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

    python benchmarks/error_budget.py RUN_DIR [--score KEY]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.error_budget import error_budget, render_budget
from anomalyzoo.runs.rundir import RunDir


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--score", help="stored score key (see errors.npz); default: the run's own")
    args = ap.parse_args()
    try:
        run = RunDir.open(args.run_dir)
        if args.score is None:
            args.score = run.metrics()["score"]
        store = run.errors()  # a task=test directory reads the errors of the run it re-evaluated
        calib, test = store.errors("calib", args.score), store.errors("test", args.score)
    except AnomalyzooError as exc:
        raise SystemExit(f"error: {exc}") from None
    cal_meta, test_meta = store.meta("calib"), store.meta("test")
    budget = error_budget(calib, cal_meta["videos"], test, test_meta["labels"],
                          test_meta["types"], test_meta["videos"])
    print(f"run {args.run_dir}, score {args.score}\n")
    print("\n".join(render_budget(budget)))


if __name__ == "__main__":
    main()

"""Fuse the stored errors of two or more finished runs on the same data into one score: the
maximum of robust z-scores, each calibrated on that run's calibration normals only.

    python benchmarks/fuse_scores.py RUN_A:detail_ratio RUN_B:rmse [--two-sided RUN_B:rmse] \
        [--threshold single|adaptive]

z = (error - median) / (1.4826 * MAD) over the calibration frames; a source named with
--two-sided enters as |z| (RMSE, which smoke lowers and camera_out raises). No test label
or test statistic is used. The fused score is thresholded by the named policy, fitted on
the fused calibration scores, and evaluated like any run (bootstrap intervals over test
videos, events), so it compares directly with benchmarks/select_detector.py's rows.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.evaluate import evaluate, write_evaluation
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.rundir import RunDir
from common.stored import candidate_cfg, fuse_check, robust_z

CARRIER = "rmse"  # evaluate() reads a registered score's key; the fused values travel under it


def fuse(sources: list[tuple[RunDir, str, bool]]) -> ErrorStore:
    stores = fuse_check(sources)
    first = stores[0]
    arrays = {f"{split}/{m}": v for split in ("calib", "test")
              for m, v in first.meta(split).items()}
    zs = [robust_z(store, key, two) for store, (_, key, two) in zip(stores, sources)]
    for split in ("calib", "test"):
        arrays[f"{split}/{CARRIER}"] = np.max(np.stack([z[split] for z in zs]), axis=0)
    return ErrorStore(arrays)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sources", nargs="+", help="RUN_DIR:score_key")
    ap.add_argument("--two-sided", nargs="*", default=[], help="sources (RUN_DIR:score) entering as |z|")
    ap.add_argument("--threshold", default="single")
    ap.add_argument("--out", type=Path,
                    help="also write the evaluation (metrics.json, scores.csv, report.md, figures) here")
    args = ap.parse_args()
    try:
        unknown = sorted(set(args.two_sided) - set(args.sources))
        if unknown:
            raise AnomalyzooError(f"--two-sided {unknown[0]!r} is not one of the sources "
                                  f"{args.sources}", key="--two-sided")
        sources = []
        for text in args.sources:
            path, _, key = text.rpartition(":")
            if not path:
                raise AnomalyzooError(f"a source is RUN_DIR:score_key, got {text!r}", key="sources")
            sources.append((RunDir.open(Path(path)), key, text in args.two_sided))
        store = fuse(sources)
        cfg = candidate_cfg(sources[0][0].config(), f"{CARRIER}/{args.threshold}")
        result = evaluate(cfg, store)
        if args.out is not None:
            write_evaluation(result, args.out, f"fused max-z of {', '.join(args.sources)}, "
                                               f"threshold={args.threshold}")
        m = result.metrics
    except AnomalyzooError as exc:
        sys.exit(f"error: {exc}")
    ev = m["events"]
    print(f"fused max-z of {', '.join(args.sources)} / {args.threshold}: AUROC {m['auroc']:.3f} "
          f"[{m['auroc_ci'][0]:.3f}, {m['auroc_ci'][1]:.3f}] TPR@5%FPR {m['tpr_at_fpr']['0.05']:.3f} "
          f"FPR {m['false_positive_rate']:.3f} events {ev['detected']}/{ev['spans']} "
          f"false alarms/h {ev['false_alarms_per_hour']:.1f}")
    print(json.dumps({t: round(d["auroc"], 3) for t, d in m["per_type"].items()}))


if __name__ == "__main__":
    main()

"""The data-size table: AUROC and the between-video spread of the normal error against the
number of training videos, from one finished ``experiment=data_size`` sweep.

For every job of the sweep it reads the stored errors (no retraining) and evaluates two
detectors: the paper's rmse/dual (the sweep's own) and detail_ratio/single, re-scored
from the same errors.npz; then prints one markdown table with the bootstrap intervals.

    python -m anomalyzoo -m experiment=data_size
    python benchmarks/data_size.py multirun/<date>/<time>
"""
from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

from anomalyzoo.data.sources.base import id_list
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.evaluate import evaluate
from anomalyzoo.runs.rundir import RunDir
from common.stored import candidate_cfg

DETECTORS = (("rmse", "dual"), ("detail_ratio", "single"))


def interval(metrics: dict, key: str) -> str:
    value, ci = metrics.get(key), metrics.get(f"{key}_ci")
    if value is None:
        return "n/a"
    return f"{value:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else f"{value:.3f}"


def rows(sweep: Path):
    for job in sorted((p for p in sweep.iterdir() if p.is_dir() and p.name.isdigit()),
                      key=lambda p: int(p.name)):
        run = RunDir(job)
        if not run.has_metrics():
            print(f"skipping {job}: no metrics.json (failed or unfinished)", file=sys.stderr)
            continue
        cfg = run.config()
        train = id_list(cfg.data.splits.train, "data.splits.train")
        store = run.errors()
        for score, threshold in DETECTORS:
            m = evaluate(candidate_cfg(cfg, f"{score}/{threshold}"), store).metrics
            budget = m["error_budget"]
            yield (len(train), str(cfg.model.name), f"{score}/{threshold}", interval(m, "auroc"),
                   f"{m['tpr_at_fpr']['0.05']:.3f}" if m.get("tpr_at_fpr") else "n/a",
                   budget["calibration"]["between_video_std"],
                   budget["test_normal"]["between_video_std"],
                   budget["test_normal"]["within_video_std"],
                   m["params"]["train_time_s"] if "params" in m else run.metrics().get("train_time_s"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", type=Path)
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print("| train videos | model | score/threshold | AUROC [95 % CI] | TPR@5 % FPR | "
          "calib between-video std | test-normal between-video std | within-video std |")
    print("|---|---|---|---|---|---|---|---|")
    try:
        for r in sorted(rows(args.sweep)):
            n, model, det, auroc, tpr, cb, tb, tw, _ = r
            fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
            print(f"| {n} | {model} | {det} | {auroc} | {tpr} | {fmt(cb)} | {fmt(tb)} | {fmt(tw)} |")
    except AnomalyzooError as exc:
        sys.exit(f"error: {exc}")


if __name__ == "__main__":
    main()

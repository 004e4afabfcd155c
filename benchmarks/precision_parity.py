"""Does bf16 autocast change the detection metrics? One table from one run.

Loads a finished run, recomputes the calibration and test errors of its
checkpoint under fp32 and under bf16 autocast (channels-last), fits the run's
threshold policy on each, and prints the metrics side by side. On a CPU
without native bf16 (no AMX / AVX512-BF16) bf16 is emulated and slow, so the
timing column says so; the metrics are what this script is for.

    python benchmarks/precision_parity.py outputs/2026-12-12/14-00-00
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from anomalyzoo.data import build_splits
from anomalyzoo.deploy.predictor import compute_errors
from anomalyzoo.hardware import cpu_has_bf16
from anomalyzoo.registry import load_all
from anomalyzoo.report.metrics import detection_metrics
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.scores import build_score
from anomalyzoo.thresholds import build_threshold


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    args = ap.parse_args()
    load_all()
    run = RunDir.open(args.run_dir)
    cfg = run.config()
    splits = build_splits(cfg.data)
    system = run.load_system()  # weights_only: a shared run directory cannot run code
    fns = {"e": build_score(cfg.score)}
    rows, errors = [], {}
    # each precision runs the inference path the test stage would (infer_paths.precision_path)
    for label, precision in (("fp32 eager", "32-true"), ("bf16 autocast, channels-last", "bf16-mixed")):
        t0 = time.perf_counter()
        calib = compute_errors(system, splits["calib"], precision=precision, score_fns=fns)["e"]
        test = compute_errors(system, splits["test"], precision=precision, score_fns=fns)["e"]
        fps = (len(calib) + len(test)) / (time.perf_counter() - t0)
        policy = build_threshold(cfg.threshold).fit(calib)
        t = splits["test"]
        m = detection_metrics(t.labels, policy.score(test), policy.predict(test), t.types, t.videos)
        errors[label] = test
        rows.append((label, m, fps))
    print(f"run: {args.run_dir}  model={cfg.model.name} data={cfg.data.name} "
          f"score={cfg.score.name} threshold={cfg.threshold.name}; native bf16: {cpu_has_bf16()}\n")
    types = list(rows[0][1]["per_type"])
    print("| path | AUROC | AUPR | precision | recall | F1 | " + " | ".join(f"F1 {t}" for t in types)
          + " | frames/s |")
    print("|---" * (7 + len(types)) + "|")
    for label, m, fps in rows:
        print(f"| {label} | {m['auroc']:.4f} | {m['aupr']:.4f} | {m['precision']:.4f} | {m['recall']:.4f} "
              f"| {m['f1']:.4f} | " + " | ".join(f"{m['per_type'][t]['f1']:.4f}" for t in types)
              + f" | {fps:.1f} |")
    a, b = errors.values()
    rel = np.abs(a - b) / np.maximum(np.abs(a), 1e-9)
    print(f"\nper-frame error, bf16 vs fp32: median relative difference {np.median(rel):.2e}, "
          f"max {rel.max():.2e}")


if __name__ == "__main__":
    main()

"""Does bf16 autocast change the detection metrics? One table from one run.

Loads a finished run, recomputes the calibration and test errors of its
checkpoint under fp32 and under bf16 autocast (channels-last), each on the
inference path the test stage runs at that precision, and evaluates each with
the run's score and threshold policy exactly as ``task=test`` does
(``report.evaluate.evaluate``: the same fit, labelled validation videos held out
for f1_optimal, per-video causal scoring for adaptive), printing the metrics side
by side. On a CPU without native bf16 (no AMX / AVX512-BF16) bf16 is emulated and
slow, so the timing column says so; the metrics are what this script is for.

    python benchmarks/precision_parity.py outputs/2026-12-12/14-00-00
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from anomalyzoo.data import build_splits
from anomalyzoo.engine.build import load_system
from anomalyzoo.engine.test_stage import measure_errors, test_stage_predictor
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cpu_has_bf16
from anomalyzoo.registry import load_all
from anomalyzoo.report.evaluate import evaluate
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.scores import build_score, score_key

PRECISIONS = (("fp32", "32-true"), ("bf16 autocast", "bf16-mixed"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    args = ap.parse_args()
    load_all()  # plugin models (tiny_ae) register before the run's network is built
    try:
        run = RunDir.open(args.run_dir)
        cfg = run.config()  # the score and threshold policy the run was evaluated with
        trained = run.trained_from()  # a task=test directory: the run that holds the network
        train_cfg = trained.config()
        splits = build_splits(train_cfg.data)
        system = load_system(run)  # weights_only: a shared run directory cannot run code
        key = score_key(cfg.score)
        fns = {key: build_score(cfg.score)}
        rows, errors = [], {}
        # each precision on the path the test stage runs it on (auto: paths.precision_path)
        for label, precision in PRECISIONS:
            predict = test_stage_predictor(train_cfg, system, precision, "auto", fns,
                                           splits["calib"])
            t0 = time.perf_counter()
            store, _ = measure_errors(train_cfg, predict, splits)  # as the test stage measures
            fps = (len(splits["calib"]) + len(splits["test"])) / (time.perf_counter() - t0)
            errors[label] = store.errors("test", key)
            rows.append((f"{label}, infer.path={predict.path}", evaluate(cfg, store).metrics, fps))
    except AnomalyzooError as exc:
        sys.exit(f"error: {exc}")
    print(f"run: {args.run_dir}  model={train_cfg.model.name} data={train_cfg.data.name} "
          f"score={key} threshold={cfg.threshold.name}; native bf16: {cpu_has_bf16()}\n")
    types = list(rows[0][1]["per_type"])
    print("| path | AUROC | AUPR | precision | recall | F1 | " + " | ".join(f"F1 {t}" for t in types)
          + " | frames/s |")
    print("|---" * (7 + len(types)) + "|")
    fmt = lambda v: "n/a" if v is None else f"{v:.4f}"  # noqa: E731
    for label, m, fps in rows:
        print(f"| {label} | {fmt(m['auroc'])} | {fmt(m['aupr'])} | {fmt(m['precision'])} "
              f"| {fmt(m['recall'])} | {fmt(m['f1'])} | "
              + " | ".join(fmt(m["per_type"][t]["f1"]) for t in types) + f" | {fps:.1f} |")
    a, b = errors.values()
    rel = np.abs(a - b) / np.maximum(np.abs(a), 1e-9)
    print(f"\nper-frame error, bf16 vs fp32: median relative difference {np.median(rel):.2e}, "
          f"max {rel.max():.2e}")


if __name__ == "__main__":
    main()

"""Choose a detector honestly: score x threshold candidates re-evaluated from stored errors
of finished runs, on development data-set seeds; the chosen one is then confirmed once on
held-out seeds that played no part in the choice.

Every candidate is evaluated in memory from a run's errors.npz (no retraining, nothing
written), by the same ``evaluate`` and with the config that ``task=test from_run=RUN
score=<score> threshold=<threshold>`` would compose: the bootstrap interval over test
videos, TPR at 5 % FPR, the FPR at the fitted threshold, event recall and false alarms per
hour. The table is sorted by mean AUROC over the given runs; cells whose intervals overlap
the best one are marked "not separable".

    python benchmarks/select_detector.py RUN_DIR [RUN_DIR ...] [--candidates rmse/dual ...]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.evaluate import evaluate
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.scores import score_key
from common.stored import candidate_cfg

DEFAULT_CANDIDATES = ("rmse/dual", "rmse/adaptive", "detail_ratio/single", "detail_ratio/adaptive",
                      "ssim/dual", "patch_max/single")


def evaluate_candidate(run: RunDir, candidate: str) -> dict | None:
    cfg = candidate_cfg(run.config(), candidate)
    store = run.errors()
    if not store.has("test", score_key(cfg.score)):
        return None  # e.g. colorhist stores one error under every key: skip the duplicates
    return evaluate(cfg, store).metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--candidates", nargs="+", default=list(DEFAULT_CANDIDATES))
    args = ap.parse_args()
    cells: dict[tuple[str, str], list[dict]] = {}
    try:
        for path in args.runs:
            run = RunDir.open(path)
            model = str(run.config().model.name)
            for cand in (["rmse/dual", "rmse/adaptive"] if model == "colorhist" else args.candidates):
                m = evaluate_candidate(run, cand)
                if m is not None:
                    cells.setdefault((model, cand), []).append(m)
    except AnomalyzooError as exc:
        sys.exit(f"error: {exc}")

    def mean(ms, f):
        vals = [f(m) for m in ms if f(m) is not None]
        return float(np.mean(vals)) if vals else None

    rows = []
    for (model, cand), ms in cells.items():
        rows.append({"model": model, "detector": cand, "runs": len(ms),
                     "auroc": mean(ms, lambda m: m["auroc"]),
                     "lo": mean(ms, lambda m: (m.get("auroc_ci") or [None])[0]),
                     "hi": mean(ms, lambda m: (m.get("auroc_ci") or [None, None])[1]),
                     "tpr5": mean(ms, lambda m: (m.get("tpr_at_fpr") or {}).get("0.05")),
                     "fpr": mean(ms, lambda m: m.get("false_positive_rate")),
                     "events": mean(ms, lambda m: m["events"]["recall"]),
                     "fa_h": mean(ms, lambda m: m["events"]["false_alarms_per_hour"]),
                     "per_type": {t: mean(ms, lambda m, t=t: m["per_type"].get(t, {}).get("auroc"))
                                  for t in sorted({t for m in ms for t in m["per_type"]})}})
    rows.sort(key=lambda r: -(r["auroc"] or 0))
    best = rows[0] if rows else None
    f = lambda v, d=3: "n/a" if v is None else f"{v:.{d}f}"  # noqa: E731
    types = sorted({t for r in rows for t in r["per_type"]})
    print("| model | score/threshold | runs | AUROC [95 % CI, mean of runs] | TPR@5 % FPR | FPR at threshold "
          "| event recall | false alarms / h | " + " | ".join(f"AUROC {t}" for t in types) + " | vs best |")
    print("|---|---|---|---|---|---|---|---|" + "---|" * len(types) + "---|")
    for r in rows:
        overlap = (r is not best and best["lo"] is not None and r["hi"] is not None
                   and r["hi"] >= best["lo"])
        mark = "best" if r is best else ("not separable" if overlap else "below")
        print(f"| {r['model']} | {r['detector']} | {r['runs']} | {f(r['auroc'])} [{f(r['lo'])}, "
              f"{f(r['hi'])}] | {f(r['tpr5'])} | {f(r['fpr'])} | {f(r['events'])} | {f(r['fa_h'], 1)} | "
              + " | ".join(f(r["per_type"].get(t)) for t in types) + f" | {mark} |")


if __name__ == "__main__":
    main()

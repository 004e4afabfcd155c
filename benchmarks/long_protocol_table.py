"""The long-protocol table: event recall, delay and false alarms per hour, with intervals, for
finished runs on data=saras_long / data=cholec80_long.

    python benchmarks/long_protocol_table.py LABEL=RUN_DIR [LABEL=RUN_DIR ...]

One markdown row per run, from its metrics.json: frame AUROC [bootstrap CI], events caught
[bootstrap CI over spans], median delay [CI], false alarms per hour [Garwood's Poisson
interval] over the hours of normal test video, the FPR at the threshold, the persistence and
hysteresis the events used, and each type's AUROC and events caught. For a threshold=budget
run the budget's own estimate (fitted on calibration only) sits beside the measured rate.
Runs whose warm-ups differ (a temporal model among them, data/clips.py) are re-evaluated from
their stored errors on common frames (anomalyzoo/report/common_frames.py), so every row is
scored on the same frames.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from anomalyzoo.report.common_frames import evaluate_on_common, run_warmup
from anomalyzoo.runs.rundir import RunDir


def _ci(pair, digits: int = 2) -> str:
    return f"[{pair[0]:.{digits}f}, {pair[1]:.{digits}f}]"


def row(label: str, m: dict) -> tuple[str, str]:
    ev = m["events"]
    delay = ev["delay_s"]
    threshold = m.get("threshold") or {}
    est = ""
    if threshold.get("name") == "budget":
        est = (f" (budget {threshold['budget_per_hour']:g} / h, estimated "
               f"{threshold['rate_per_hour']:.2f} {_ci(threshold['rate_interval'])})")
    main = (f"| {label} | {m['auroc']:.3f} {_ci(m['auroc_ci'], 3)} | "
            f"{ev['detected']} / {ev['spans']} {_ci(ev['recall_ci'])} | "
            f"{delay['median']:.1f} s {_ci(delay['median_ci'], 1)} | "
            f"**{ev['false_alarms_per_hour']:.1f}** {_ci(ev['false_alarms_per_hour_ci'], 1)}{est} | "
            f"{100 * m['false_positive_rate']:.1f} % | {ev['open_frames']} / {ev['close_frames']} | "
            f"{ev['normal_hours']:.2f} h |")
    types = "; ".join(f"{t} {d['auroc']:.2f}, {ev['per_type'][t]['detected']}/{ev['per_type'][t]['spans']}"
                      for t, d in sorted(m["per_type"].items()) if t in ev["per_type"])
    return main, f"| {label} | {types} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="LABEL=RUN_DIR (the label without \"=\")")
    args = ap.parse_args()
    mains, types, labels, runs = [], [], [], []
    for text in args.runs:
        label, sep, path = text.partition("=")
        metrics = Path(path) / "metrics.json"
        if not sep or not metrics.is_file():
            sys.exit(f"error: {text!r}: want LABEL=RUN_DIR of a finished run ({metrics} missing)")
        labels.append(label)
        runs.append(json.loads(metrics.read_text()))
    dirs = [RunDir(t.partition("=")[2]) for t in args.runs]
    if len({run_warmup(d) for d in dirs}) > 1:
        evaluations, common = evaluate_on_common(dirs)
        runs = [e.metrics for e in evaluations]
        print(f"Every run on the same test frames: the first {common} native frames of each "
              f"test video left out for all (the longest clip's warm-up).\n")
    for label, metrics in zip(labels, runs):
        a, b = row(label, metrics)
        mains.append(a)
        types.append(b)
    print("| run | frame AUROC [95 % CI] | events caught [CI] | median delay [CI] | false alarms / h "
          "[95 % Poisson] | FPR at threshold | open / close frames | normal video |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(mains))
    print()
    print("| run | per type: AUROC, events caught |")
    print("|---|---|")
    print("\n".join(types))


if __name__ == "__main__":
    main()

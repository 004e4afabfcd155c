"""Frame-only and temporal detectors side by side, every one scored on the same test frames.

    python benchmarks/temporal_table.py LABEL=RUN_DIR [LABEL=RUN_DIR ...] [--json OUT.json]

The runs are one data set's (one protocol, one data seed). A temporal model cannot score the
first frames of a video (its clip would reach before the video began), so every run is
re-evaluated from its stored errors, with its own score and threshold, on the frames the run
with the longest warm-up scored (anomalyzoo/report/common_frames.py); the table says how many
frames that leaves out. Per run: frame AUROC [bootstrap CI over videos], TPR at 5 % FPR,
precision / recall / F1 beside the flag-all F1, the FPR at the threshold, events caught
[CI over events], median detection delay [CI], false alarms per hour [Garwood's Poisson
interval], then each type's AUROC [CI] and events caught. ``--json`` writes the same values.

``--fpr F ...`` adds each detector's events at a common operating point, free of its
calibrated threshold: the threshold at which a fraction F of the test's normal frames is
flagged (the (1 - F) quantile of its signed scores on them), with the run's own persistence
and hysteresis: events caught, false alarms per hour [Garwood] and median delay there. This
places the threshold with the test labels, as TPR at a fixed FPR does: it compares what the
scores can do, not what a threshold fitted on calibration did. (Scanning for "the fewest
false alarms at a recall" instead is degenerate: one alarm held over a whole video catches
every event and counts as no false alarm.)
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from anomalyzoo.decision.alarm_budget import poisson_interval
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.common_frames import evaluate_on_common, on_common_frames, run_warmup
from anomalyzoo.report.events_eval import event_metrics
from anomalyzoo.runs.rundir import RunDir


def _ci(pair, digits: int = 2) -> str:
    return "[n/a]" if not pair else f"[{pair[0]:.{digits}f}, {pair[1]:.{digits}f}]"


def summary(m: dict) -> dict:
    ev = m["events"]
    return {
        "auroc": m["auroc"], "auroc_ci": m.get("auroc_ci"),
        "tpr@5%": (m.get("tpr_at_fpr") or {}).get("0.05"),
        "precision": m["precision"], "recall": m["recall"], "f1": m["f1"],
        "flag_all_f1": m["flag_all"]["f1"], "fpr": m["false_positive_rate"],
        "events": ev["detected"], "spans": ev["spans"], "recall_ci": ev.get("recall_ci"),
        "delay_s": ev["delay_s"].get("median"), "delay_ci": ev["delay_s"].get("median_ci"),
        "fa_per_hour": ev["false_alarms_per_hour"], "fa_ci": ev.get("false_alarms_per_hour_ci"),
        "per_type": {t: {"auroc": d["auroc"], "auroc_ci": d.get("auroc_ci"),
                         "events": ev["per_type"].get(t, {}).get("detected"),
                         "spans": ev["per_type"].get(t, {}).get("spans")}
                     for t, d in sorted(m["per_type"].items())},
        "frames": m["frames"],
    }


def at_fpr(e, fps, fpr: float, open_frames: int, close_frames: int) -> dict:
    """Events with the threshold that flags ``fpr`` of the normal test frames."""
    cut = np.quantile(e.scores[e.labels == 0], 1 - fpr)
    ev = event_metrics(e.videos, e.frames, e.types, e.labels, (e.scores > cut).astype(np.int64),
                       e.scores, fps, open_frames, close_frames)
    hours = ev["normal_hours"]
    return {"events": ev["detected"], "spans": ev["spans"], "fa_per_hour": ev["false_alarms_per_hour"],
            "fa_ci": [v / hours for v in poisson_interval(ev["false_alarms"])],
            "delay_s": ev["delay_s"].get("median")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="LABEL=RUN_DIR (the label without \"=\")")
    ap.add_argument("--json", type=Path, help="also write the values here")
    ap.add_argument("--fpr", type=float, nargs="*", default=[],
                    help="frame FPRs on the test normals at which to report each score's events")
    args = ap.parse_args()
    labels, runs = [], []
    for text in args.runs:
        label, sep, path = text.partition("=")
        if not sep or not (Path(path) / "metrics.json").is_file():
            sys.exit(f"error: {text!r}: want LABEL=RUN_DIR of a finished run")
        labels.append(label)
        runs.append(RunDir(path))
    try:
        evaluations, common = evaluate_on_common(runs)
    except AnomalyzooError as exc:
        sys.exit(f"error: {exc}")
    rows = {label: summary(e.metrics) for label, e in zip(labels, evaluations)}
    for (label, e), run in zip(zip(labels, evaluations), runs):
        ev = e.metrics["events"]
        fps = on_common_frames(run.errors(), run_warmup(run), common).meta("test").get("fps")
        rows[label]["at_fpr"] = {str(f): at_fpr(e, fps, f, ev["open_frames"], ev["close_frames"])
                                 for f in args.fpr}
    n = next(iter(rows.values()))["frames"]
    same = all(np.array_equal(e.videos, evaluations[0].videos)
               and np.array_equal(e.frames, evaluations[0].frames) for e in evaluations)
    print((f"Every run on the same {n} test frames" if same else
           "Every run on the same stretch of each test video (their data strides differ)")
          + f": the first {common} native frames of each test video left out for all (the "
            f"longest clip's warm-up).\n")
    print("| run | frame AUROC [95 % CI] | TPR @ 5 % FPR | P / R / F1 (flag-all F1) | FPR at threshold "
          "| events caught [CI] | median delay [CI] | false alarms / h [CI] |")
    print("|---|---|---|---|---|---|---|---|")
    for label, r in rows.items():
        print(f"| {label} | {r['auroc']:.3f} {_ci(r['auroc_ci'], 3)} | {r['tpr@5%']:.3f} | "
              f"{100 * r['precision']:.1f} / {100 * r['recall']:.1f} / {100 * r['f1']:.1f} "
              f"({100 * r['flag_all_f1']:.1f}) | {100 * r['fpr']:.1f} % | {r['events']} / "
              f"{r['spans']} {_ci(r['recall_ci'])} | {r['delay_s']:.2f} s {_ci(r['delay_ci'])} | "
              f"{r['fa_per_hour']:.1f} {_ci(r['fa_ci'], 1)} |")
    print("\n| run | per type: AUROC [CI], events caught |")
    print("|---|---|")
    for label, r in rows.items():
        cells = "; ".join(f"{t} {d['auroc']:.3f} {_ci(d['auroc_ci'])}, {d['events']}/{d['spans']}"
                          for t, d in r["per_type"].items())
        print(f"| {label} | {cells} |")
    if args.fpr:
        print("\n| run | " + " | ".join(f"at {100 * f:g} % FPR: events, false alarms / h [CI], "
                                         f"median delay" for f in args.fpr) + " |")
        print("|---|" + "---|" * len(args.fpr))
        for label, r in rows.items():
            cells = [f"{op['events']} / {op['spans']}, {op['fa_per_hour']:.1f} {_ci(op['fa_ci'], 1)}, "
                     f"{op['delay_s']:.2f} s" if op['delay_s'] is not None else
                     f"{op['events']} / {op['spans']}, {op['fa_per_hour']:.1f} {_ci(op['fa_ci'], 1)}"
                     for op in (r["at_fpr"][str(f)] for f in args.fpr)]
            print(f"| {label} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps({"common_warmup_native_frames": common, "runs": rows},
                                        indent=1))


if __name__ == "__main__":
    main()

"""Run detector candidates on synthetic data seeds and tabulate them: the protocol by which the
default detector is chosen (docs/results.md states the rule before the runs).

    python benchmarks/detector_protocol.py OUT --sets saras cholec80 --seeds 0 1 \
        [--candidates best feature_gauss padim patchcore colorhist fused] [--table-only]

Each candidate is the bare command ``python -m anomalyzoo model=<candidate> data=<set>
data.synthetic.seed=<seed> run_dir=OUT/<set>_s<seed>/<candidate>`` at its preset's score and
threshold; ``fused`` is ``model=fused`` over that cell's best, feature_gauss and colorhist runs
(fitted on the cell's calibration normals only). A finished run (metrics.json) is not run
again. Every run's wall time and the load average before it go to OUT/walls.csv. The table
reads each run's metrics.json: AUROC with its bootstrap interval, the worst type's AUROC, the
FPR at the threshold, events caught and false alarms per hour; per candidate, the means over
the cells. Within a cell, a row whose interval overlaps the cell's best is "not separable".
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

FUSED_MEMBERS = ("best", "feature_gauss", "colorhist")


def command(candidate: str, data: str, seed: int, cell: Path) -> list[str]:
    base = [sys.executable, "-m", "anomalyzoo", f"data={data}", f"data.synthetic.seed={seed}",
            f"run_dir={cell / candidate}", "trainer.enable_progress_bar=false"]
    if candidate == "fused":
        members = ",".join(str(cell / m) for m in FUSED_MEMBERS)
        return base + ["model=fused", "model.input_size=128", f"model.members=[{members}]"]
    return base + [f"model={candidate}"]


def run_cells(out: Path, sets, seeds, candidates) -> None:
    walls = out / "walls.csv"
    new = not walls.exists()
    with open(walls, "a", newline="") as f:
        writer = csv.writer(f)
        if new:
            writer.writerow(["set", "seed", "candidate", "wall_s", "load_1min_before", "rc"])
        for data in sets:
            for seed in seeds:
                cell = out / f"{data}_s{seed}"
                for cand in candidates:
                    if (cell / cand / "metrics.json").exists():
                        continue
                    load = os.getloadavg()[0]
                    cmd = command(cand, data, seed, cell)
                    print(f"[{time.strftime('%H:%M:%S')}] load {load:.2f}: {' '.join(cmd[1:])}",
                          flush=True)
                    t0 = time.perf_counter()
                    rc = subprocess.run(cmd).returncode
                    wall = time.perf_counter() - t0
                    writer.writerow([data, seed, cand, f"{wall:.1f}", f"{load:.2f}", rc])
                    f.flush()
                    print(f"  {cand}: {wall:.0f} s, exit {rc}", flush=True)


def row(path: Path) -> dict | None:
    try:
        m = json.loads((path / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    types = {t: v.get("auroc") for t, v in (m.get("per_type") or {}).items()}
    ev = m.get("events") or {}
    return {"auroc": m.get("auroc"), "ci": m.get("auroc_ci"), "types": types,
            "worst": min((v for v in types.values() if v is not None), default=None),
            "fpr": m.get("false_positive_rate"), "caught": ev.get("detected"),
            "spans": ev.get("spans"), "fa_h": ev.get("false_alarms_per_hour")}


def table(out: Path, sets, seeds, candidates) -> None:
    f = lambda v, d=3: "n/a" if v is None else f"{v:.{d}f}"  # noqa: E731
    print("| cell | candidate | AUROC [95 % CI] | worst type | FPR at threshold | events | "
          "false alarms / h | per type | vs the cell's best |")
    print("|---|---|---|---|---|---|---|---|---|")
    means: dict[str, list[tuple[float, float]]] = {}
    for data in sets:
        for seed in seeds:
            cell = out / f"{data}_s{seed}"
            rows = {c: r for c in candidates if (r := row(cell / c)) is not None}
            if not rows:
                continue
            best = max(rows, key=lambda c: rows[c]["auroc"] or 0)
            lo = (rows[best]["ci"] or [None])[0]
            for cand, r in rows.items():
                mark = "best" if cand == best else (
                    "not separable" if lo is not None and r["ci"] and r["ci"][1] >= lo else "below")
                ci = r["ci"] or [None, None]
                worst_type = min((t for t, v in r["types"].items() if v is not None),
                                 key=lambda t: r["types"][t], default="n/a")
                types = "; ".join(f"{t} {f(v)}" for t, v in sorted(r["types"].items()))
                print(f"| {data} seed {seed} | {cand} | {f(r['auroc'])} [{f(ci[0])}, {f(ci[1])}] | "
                      f"{worst_type} {f(r['worst'])} | {f(r['fpr'] and 100 * r['fpr'], 1)} % | "
                      f"{r['caught']} / {r['spans']} | {f(r['fa_h'], 0)} | {types} | {mark} |")
                if r["auroc"] is not None and r["worst"] is not None:
                    means.setdefault(cand, []).append((r["auroc"], r["worst"]))
    print("\n| candidate | cells | mean AUROC | mean worst-type AUROC |\n|---|---|---|---|")
    for cand, vals in sorted(means.items(), key=lambda kv: -sum(w for _, w in kv[1]) / len(kv[1])):
        print(f"| {cand} | {len(vals)} | {sum(a for a, _ in vals) / len(vals):.3f} | "
              f"{sum(w for _, w in vals) / len(vals):.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--sets", nargs="+", default=["saras", "cholec80"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--candidates", nargs="+",
                    default=["best", "feature_gauss", "padim", "patchcore", "colorhist", "fused"])
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.table_only:
        run_cells(args.out, args.sets, args.seeds, args.candidates)
    table(args.out, args.sets, args.seeds, args.candidates)


if __name__ == "__main__":
    main()

"""The real development protocol: leave one CholecT50 patient out, on the layout that
``benchmarks/real/build.py`` writes.

    python benchmarks/real_protocol.py --root ~/real_dev [--work ~/real_runs] \
        [--candidates best colorhist feature_gauss "$FUSED" "best_v1:model=best data.preprocess_version=1"] \
        [--seeds 0] [--adapt-s 60] [--table-only]

    FUSED='fused:model=fused model.input_size=128 model.members=[{work}/best/s{seed}/{test},{work}/feature_gauss/s{seed}/{test},{work}/colorhist/s{seed}/{test}]'


Fold k trains on three patients, calibrates on the next one and tests on the fifth, so every
patient is unseen once; every fold's test split also holds the DeSmoke-LAP clips and the
dehazing stills (extra smoke tests from other cameras). Each fold is the plain command
``python -m anomalyzoo data=frames data.root=ROOT/frames data.fps=1 data.splits...`` with the
candidate's overrides; a finished fold (metrics.json) is not run again.

What is reported, all at the fold's own operating point and from its scores.csv:

- per type, the AUROC over the unseen patients: every (anomalous frame, normal frame) pair of
  one patient counts once, and pairs never mix patients, so scores of different folds'
  models are never compared with each other;
- per unseen patient, the false-positive rate on its normal frames, and with ``--adapt-s``
  the same under the patient-adaptive threshold (the first seconds of each video as its
  own normal reference);
- the extra smoke tests: hazy stills against the clean stills of the same camera first, then
  smoke clips against those clean stills, and each against the unseen patients' normals.

Intervals are 95 % bootstrap intervals that resample whole sampling runs (consecutive
seconds) within each patient, whole clips and single stills, 1000 times.
"""
from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from anomalyzoo.runs.probe_cache import cpu_model

PATIENTS = ("VID68", "VID70", "VID73", "VID74", "VID75")
HEADLINE_TYPES = ("bleeding", "smoke", "camera_out", "blocked_view", "defocus")
RESAMPLES, LEVEL = 1000, 0.95


# ---------------------------------------------------------------------------- the folds


def folds() -> list[dict[str, list[str]]]:
    """Fold k: test patient k, calib patient k+1, train the other three."""
    out = []
    for k, test in enumerate(PATIENTS):
        calib = PATIENTS[(k + 1) % len(PATIENTS)]
        out.append({"train": [p for p in PATIENTS if p not in (test, calib)],
                    "calib": [calib], "test": [test]})
    return out


def candidate_overrides(spec: str, **fold) -> tuple[str, list[str]]:
    """``best`` -> model=best; ``name:override override ...`` -> those overrides, where
    ``{work}``, ``{seed}`` and ``{test}`` name this fold's runs (a fused detector over the
    fold's member runs: ``model.members=[{work}/best/s{seed}/{test},...]``)."""
    name, sep, rest = spec.partition(":")
    overrides = rest.split() if sep else [f"model={name}"]
    return name, [o.format(**fold) for o in overrides] if fold else overrides


def read_kinds(frames: Path) -> dict[str, str]:
    path = frames / "sources.csv"
    if not path.is_file():
        raise SystemExit(f"{path}: not found; build the layout with benchmarks/real/build.py")
    with open(path, newline="") as f:
        return {row["video"]: row["kind"] for row in csv.DictReader(f)}


def fold_command(frames: Path, overrides: list[str], fold: dict, extras: list[str], seed: int,
                 run_dir: Path) -> list[str]:
    split = lambda ids: "[" + ",".join(ids) + "]"  # noqa: E731
    return [sys.executable, "-m", "anomalyzoo", "data=frames", f"data.root={frames}",
            "data.fps=1", *overrides, f"data.splits.train={split(fold['train'])}",
            f"data.splits.calib={split(fold['calib'])}",
            f"data.splits.test={split(fold['test'] + extras)}", f"seed={seed}",
            f"run_dir={run_dir}", "trainer.enable_progress_bar=false", "bootstrap.resamples=0"]


def run_folds(root: Path, work: Path, candidates: list[str], seeds: list[int]) -> None:
    frames = root / "frames"
    kinds = read_kinds(frames)
    extras = sorted(v for v, k in kinds.items() if k != "patient")
    walls = work / "walls.csv"
    new = not walls.exists()
    work.mkdir(parents=True, exist_ok=True)
    with open(walls, "a", newline="") as f:
        writer = csv.writer(f)
        if new:
            writer.writerow(["candidate", "seed", "test_patient", "wall_s", "load_1min_before", "rc"])
        for spec in candidates:
            for seed in seeds:
                for fold in folds():
                    name, overrides = candidate_overrides(spec, work=work, seed=seed,
                                                          test=fold["test"][0])
                    run_dir = work / name / f"s{seed}" / fold["test"][0]
                    if (run_dir / "metrics.json").exists():
                        continue
                    load = os.getloadavg()[0]
                    cmd = fold_command(frames, overrides, fold, extras, seed, run_dir)
                    print(f"[{time.strftime('%H:%M:%S')}] load {load:.2f}: {name} seed {seed} "
                          f"test {fold['test'][0]}", flush=True)
                    t0 = time.perf_counter()
                    rc = subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode
                    wall = time.perf_counter() - t0
                    writer.writerow([name, seed, fold["test"][0], f"{wall:.1f}", f"{load:.2f}", rc])
                    f.flush()
                    print(f"  {wall:.0f} s, exit {rc}", flush=True)


# ---------------------------------------------------------------------------- the metrics


def read_scores(run_dir: Path) -> dict[str, np.ndarray]:
    with open(run_dir / "scores.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return {"video": np.array([r["video"] for r in rows]),
            "frame": np.array([int(r["frame"]) for r in rows]),
            "score": np.array([float(r["score"]) for r in rows]),
            "type": np.array([r["type"] for r in rows]),
            "prediction": np.array([int(r["prediction"]) for r in rows])}


def clusters(videos: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """A resampling unit per row: a run of consecutive frame numbers of one video."""
    order = np.lexsort((frames, videos))
    unit = np.empty(len(videos), np.int64)
    current = -1
    for i, j in enumerate(order):
        if i == 0 or videos[j] != videos[order[i - 1]] or frames[j] != frames[order[i - 1]] + 1:
            current += 1
        unit[j] = current
    return unit


def pair_counts(pos: np.ndarray, neg: np.ndarray) -> tuple[float, float]:
    """(pairs where the anomalous frame scores higher, ties half; all pairs)."""
    if len(pos) == 0 or len(neg) == 0:
        return 0.0, 0.0
    neg = np.sort(neg)
    below = np.searchsorted(neg, pos, side="left")
    ties = np.searchsorted(neg, pos, side="right") - below
    return float(below.sum() + 0.5 * ties.sum()), float(len(pos) * len(neg))


def groups(units: np.ndarray) -> list[np.ndarray]:
    """The rows of each cluster."""
    order = np.argsort(units, kind="stable")
    cuts = np.flatnonzero(np.diff(units[order])) + 1
    return np.split(order, cuts)


class Strata:
    """Positive and negative scores per stratum (a fold), each with its clusters, so an AUROC
    over strata and its cluster bootstrap come from one place."""

    def __init__(self):
        self.parts: list[tuple[np.ndarray, list, np.ndarray, list]] = []

    def add(self, pos, pos_units, neg, neg_units) -> None:
        if len(pos) and len(neg):
            self.parts.append((np.asarray(pos), groups(np.asarray(pos_units)),
                               np.asarray(neg), groups(np.asarray(neg_units))))

    def auroc(self, rng=None) -> float:
        hit = total = 0.0
        for pos, pos_groups, neg, neg_groups in self.parts:
            if rng is not None:
                pos, neg = drawn(pos, pos_groups, rng), drawn(neg, neg_groups, rng)
            h, t = pair_counts(pos, neg)
            hit, total = hit + h, total + t
        return hit / total if total else float("nan")

    def interval(self, seed: int = 0) -> tuple[float, float]:
        return bootstrap(self.auroc, seed)

    @property
    def n_pos(self) -> int:
        return sum(len(p[0]) for p in self.parts)


def drawn(values: np.ndarray, clusters_rows: list[np.ndarray], rng) -> np.ndarray:
    """``values`` resampled by whole clusters, with replacement."""
    picked = rng.integers(0, len(clusters_rows), len(clusters_rows))
    return values[np.concatenate([clusters_rows[i] for i in picked])]


def bootstrap(statistic, seed: int = 0) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    values = np.array([statistic(rng) for _ in range(RESAMPLES)])
    values = values[np.isfinite(values)]
    if not len(values):
        return float("nan"), float("nan")
    tail = 100 * (1 - LEVEL) / 2
    return float(np.percentile(values, tail)), float(np.percentile(values, 100 - tail))


def rate_interval(flags: np.ndarray, units: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """The share of flagged rows, with its cluster bootstrap interval."""
    if not len(flags):
        return float("nan"), float("nan"), float("nan")
    rows = groups(units)
    lo, hi = bootstrap(lambda rng: float(np.mean(drawn(flags, rows, rng))), seed)
    return float(np.mean(flags)), lo, hi


def fold_tables(runs: dict[str, dict], kinds: dict[str, str]):
    """-> per-type Strata, per-patient FPR and per-type recall, extra smoke Strata, for one
    candidate and seed."""
    types: dict[str, Strata] = defaultdict(Strata)
    extra: dict[str, Strata] = defaultdict(Strata)
    fpr, flagged = {}, defaultdict(list)
    for patient, s in runs.items():
        units = clusters(s["video"], s["frame"])
        own = s["video"] == patient
        normal = own & (s["type"] == "normal")
        for t in set(s["type"][own]) - {"normal"}:
            pos = own & (s["type"] == t)
            types[t].add(s["score"][pos], units[pos], s["score"][normal], units[normal])
            flagged[t].append(s["prediction"][pos])
        anomalous = own & (s["type"] != "normal") & (s["type"] != "censored")
        types["all (censored left out)"].add(s["score"][anomalous], units[anomalous],
                                            s["score"][normal], units[normal])
        fpr[patient] = {"rate": rate_interval(s["prediction"][normal], units[normal]),
                        "normals": int(normal.sum())}
        kind = np.array([kinds.get(v, "?") for v in s["video"]])
        hazy = (kind == "still") & np.char.startswith(s["video"], "haze_hazy")
        clean = (kind == "still") & ~np.char.startswith(s["video"], "haze_hazy")
        clip = kind == "smoke_clip"
        for name, pos, neg in (("hazy stills vs clean stills (same camera)", hazy, clean),
                               ("smoke clips vs clean stills", clip, clean),
                               ("hazy stills vs unseen patient's normals", hazy, normal),
                               ("smoke clips vs unseen patient's normals", clip, normal)):
            extra[name].add(s["score"][pos], units[pos], s["score"][neg], units[neg])
    recall = {t: float(np.mean(np.concatenate(v))) for t, v in flagged.items()}
    return types, {"fpr": fpr, "recall": recall}, extra


def adapted(run_dir: Path, s: dict[str, np.ndarray], adapt_s: float) -> dict[str, np.ndarray]:
    """The rows of ``s`` scored under the patient-adaptive threshold: the run's stored errors
    re-evaluated with ``threshold.adapt_reference_s`` (what ``task=test from_run=RUN
    threshold.adapt_reference_s=S`` computes), nothing retrained or written."""
    from anomalyzoo.report.evaluate import evaluate
    from anomalyzoo.runs.rundir import RunDir

    run = RunDir.open(run_dir)
    cfg = run.config()
    cfg.threshold.adapt_reference_s = float(adapt_s)
    cfg.bootstrap.resamples = 0
    ev = evaluate(cfg, run.errors())
    row = {(str(v), int(f)): k for k, (v, f) in enumerate(zip(ev.videos, ev.frames))}
    rows = np.array([row[(v, int(f))] for v, f in zip(s["video"], s["frame"])])
    return {**s, "score": ev.scores[rows], "prediction": ev.predictions[rows]}


# ---------------------------------------------------------------------------- the table


def fmt(v: float, d: int = 3) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{d}f}"


def ci(lo_hi) -> str:
    return f"[{fmt(lo_hi[0])}, {fmt(lo_hi[1])}]"


def collect(root: Path, work: Path, candidates: list[str], seeds: list[int],
            adapt_s: float | None) -> dict:
    """(candidate label, seed) -> fold_tables, the adaptive variant beside each candidate."""
    kinds = read_kinds(root / "frames")
    results = {}
    for spec in candidates:
        name, _ = candidate_overrides(spec)
        for seed in seeds:
            dirs = {p: work / name / f"s{seed}" / p for p in PATIENTS}
            runs = {p: read_scores(d) for p, d in dirs.items() if (d / "scores.csv").exists()}
            if len(runs) < len(PATIENTS):
                print(f"{name} seed {seed}: {len(runs)} of {len(PATIENTS)} folds done; left out")
                continue
            results[(name, seed)] = fold_tables(runs, kinds)
            if adapt_s is not None:
                moved = {p: adapted(dirs[p], runs[p], adapt_s) for p in PATIENTS}
                results[(f"{name} + adaptive ({adapt_s:g} s)", seed)] = fold_tables(moved, kinds)
    return results


def table(root: Path, work: Path, candidates: list[str], seeds: list[int],
          adapt_s: float | None) -> None:
    results = collect(root, work, candidates, seeds, adapt_s)
    if not results:
        return
    type_names = [t for t in (*HEADLINE_TYPES, "censored", "all (censored left out)")
                  if any(t in r[0] for r in results.values())]
    headline = [t for t in HEADLINE_TYPES if t in type_names]
    print("\n### Per type: AUROC over the unseen patients [95 % CI] (anomalous frames)\n")
    print("| candidate | seed | " + " | ".join(type_names) + " | mean of the headline types |")
    print("|---|---|" + "---|" * (len(type_names) + 1))
    for (name, seed), (types, _, _) in results.items():
        cells = [f"{fmt(types[t].auroc())} {ci(types[t].interval())} ({types[t].n_pos})"
                 if t in types else "n/a" for t in type_names]
        mean = np.mean([types[t].auroc() for t in headline if t in types])
        print(f"| {name} | {seed} | " + " | ".join(cells) + f" | {fmt(mean)} |")
    print("\n### At the operating point: false-positive rate on each unseen patient's normal "
          "frames [95 % CI], and the share of each type's frames flagged\n")
    print("| candidate | seed | " + " | ".join(PATIENTS) + " | mean FPR | " +
          " | ".join(f"{t} flagged" for t in headline) + " |")
    print("|---|---|" + "---|" * (len(PATIENTS) + 1 + len(headline)))
    for (name, seed), (_, op, _) in results.items():
        rates = [op["fpr"][p] for p in PATIENTS]
        cells = [f"{100 * r['rate'][0]:.1f} % [{100 * r['rate'][1]:.1f}, {100 * r['rate'][2]:.1f}] "
                 f"of {r['normals']}" for r in rates]
        mean = 100 * np.mean([r["rate"][0] for r in rates])
        flagged = [f"{100 * op['recall'][t]:.0f} %" if t in op["recall"] else "n/a"
                   for t in headline]
        print(f"| {name} | {seed} | " + " | ".join(cells) + f" | {mean:.1f} % | " +
              " | ".join(flagged) + " |")
    print("\n### Extra smoke tests: AUROC [95 % CI] over the folds' models\n")
    names = list(next(iter(results.values()))[2])
    print("| candidate | seed | " + " | ".join(names) + " |\n|---|---|" + "---|" * len(names))
    for (name, seed), (_, _, extra) in results.items():
        print(f"| {name} | {seed} | " +
              " | ".join(f"{fmt(extra[n].auroc())} {ci(extra[n].interval())}" for n in names) + " |")


def machine_line() -> str:
    return f"{cpu_model()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--root", type=Path, required=True, help="OUT of benchmarks/real/build.py")
    ap.add_argument("--work", type=Path, default=None, help="run directories (ROOT/runs)")
    ap.add_argument("--candidates", nargs="+", default=["best"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--adapt-s", type=float, default=None,
                    help="also the patient-adaptive threshold with this reference (seconds)")
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args()
    work = args.work or args.root / "runs"
    print(f"# real protocol, {time.strftime('%Y-%m-%d %H:%M')}, {machine_line()}")
    t0 = time.perf_counter()
    if not args.table_only:
        run_folds(args.root, work, args.candidates, args.seeds)
    table(args.root, work, args.candidates, args.seeds, args.adapt_s)
    print(f"\n{time.perf_counter() - t0:.0f} s; {machine_line()}")


if __name__ == "__main__":
    main()

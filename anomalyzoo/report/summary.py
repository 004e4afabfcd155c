"""One results table for a multirun sweep: summary.csv, summary.md and summary.png.

Reads every job directory of a sweep (``<sweep>/<n>/`` with ``.hydra/overrides.yaml``
and either ``metrics.json`` or ``failed.json``) and writes, in the sweep directory:

- ``summary.csv``: one row per run -- the overrides that vary across the sweep
  (one column each), status and error, headline metrics, per-type F1, parameter
  count, training time and inference frames per second;
- ``summary.md``: the same runs, and a table of cells (runs grouped by their
  overrides minus ``seed``) with mean ± std over seeds;
- ``summary.png``: AUROC and F1 per cell with std error bars.

Runs by ``anomalyzoo.report.sweep_callback`` at the end of every multirun, or by hand:
``python -m anomalyzoo.report.summary SWEEP_DIR``.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

from omegaconf import OmegaConf

from anomalyzoo.atomic import atomic_file, atomic_write_text
from anomalyzoo.report.files import write_csv, write_json

FAILED = "failed.json"
SEED = "seed"
HEADLINE = ("auroc", "aupr", "precision", "recall", "f1")
COST = ("parameters", "train_time_s", "infer_fps")
# Overrides that say how a run was made, not which cell it belongs to.
NOT_A_CELL = ("from_run", "task")


def write_failure(run_dir: Path, exc: BaseException) -> Path:
    """Record a failed run so the sweep table shows it with its error."""
    return write_json(Path(run_dir) / FAILED, {
        "error": f"{type(exc).__name__}: {exc}",
        "traceback": "".join(traceback.format_exception(exc)),
    })


@dataclass
class Run:
    name: str                        # the job's directory name (Hydra's job number)
    overrides: dict[str, str]        # key -> value, in command-line order
    status: str                      # ok | failed | incomplete
    error: str
    values: dict[str, float | None]  # headline metrics, f1/<type>, cost columns


def _parse_overrides(lines: list[str]) -> dict[str, str]:
    pairs = (line.split("=", 1) for line in lines if "=" in line)
    return {k.lstrip("+~"): v for k, v in pairs}


def _overrides(job_dir: Path) -> dict[str, str]:
    own = _parse_overrides(list(OmegaConf.load(job_dir / ".hydra" / "overrides.yaml")))
    source = Path(own.get("from_run", "")) / ".hydra" / "overrides.yaml"
    if "from_run" in own and source.is_file():
        # task=test re-evaluations inherit the trained run's cell (model, seed, ...),
        # so a threshold comparison groups over seeds like the training sweep did.
        inherited = _parse_overrides(list(OmegaConf.load(source)))
        return {**inherited, **{k: v for k, v in own.items() if k not in NOT_A_CELL}}
    return own


def _values(metrics: dict) -> dict[str, float | None]:
    values = {k: metrics.get(k) for k in HEADLINE}
    for t, m in sorted(metrics.get("per_type", {}).items()):
        values[f"f1/{t}"] = m.get("f1")
    values["parameters"] = metrics.get("params", {}).get("parameters")
    values["train_time_s"] = metrics.get("train_time_s")
    values["infer_fps"] = metrics.get("infer_fps")
    return values


def read_run(job_dir: Path) -> Run:
    job_dir = Path(job_dir)
    overrides = _overrides(job_dir)
    if (job_dir / "metrics.json").is_file():
        metrics = json.loads((job_dir / "metrics.json").read_text())
        return Run(job_dir.name, overrides, "ok", "", _values(metrics))
    if (job_dir / FAILED).is_file():
        error = json.loads((job_dir / FAILED).read_text())["error"]
        return Run(job_dir.name, overrides, "failed", error, {})
    return Run(job_dir.name, overrides, "incomplete", "no metrics.json or failed.json", {})


def find_runs(sweep_dir: Path) -> list[Run]:
    jobs = [p.parent.parent for p in Path(sweep_dir).glob("*/.hydra/overrides.yaml")]
    jobs.sort(key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name))
    return [read_run(j) for j in jobs]


def varying_keys(runs: list[Run]) -> list[str]:
    """Override keys whose value differs between runs (or is missing from some)."""
    keys = list(dict.fromkeys(k for r in runs for k in r.overrides))
    return [k for k in keys if len({r.overrides.get(k) for r in runs}) > 1 and k not in NOT_A_CELL]


def value_columns(runs: list[Run]) -> list[str]:
    types = sorted({k for r in runs for k in r.values if k.startswith("f1/")})
    return [*HEADLINE, *types, *COST]


def run_rows(runs: list[Run]) -> list[dict]:
    """One flat dict per run: the columns of summary.csv."""
    keys, cols = varying_keys(runs), value_columns(runs)
    return [{"run": r.name, **{k: r.overrides.get(k, "") for k in keys},
             "overrides": " ".join(f"{k}={v}" for k, v in r.overrides.items()),
             "status": r.status, "error": r.error, **{c: r.values.get(c) for c in cols}}
            for r in runs]


def read_summary_csv(path: Path) -> list[dict]:
    """summary.csv back as rows, numbers as floats and blanks as None."""
    def convert(v: str):
        if v == "":
            return None
        try:
            return float(v)
        except ValueError:
            return v
    with open(path, newline="") as f:
        return [{k: convert(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _mean_std(xs: list[float]) -> tuple[float | None, float | None]:
    if not xs:
        return None, None
    mean = sum(xs) / len(xs)
    if len(xs) == 1:
        return mean, None
    return mean, math.sqrt(sum((x - mean) ** 2 for x in xs) / (len(xs) - 1))  # sample std


def group_rows(rows: list[dict], cell_keys: list[str], value_cols: list[str]) -> list[dict]:
    """Cells of rows sharing ``cell_keys``: n, n_ok and <col>_mean / <col>_std over ok runs."""
    cells: dict[tuple, list[dict]] = {}
    for row in rows:
        cells.setdefault(tuple(row.get(k) for k in cell_keys), []).append(row)
    out = []
    for cell, members in cells.items():
        ok = [m for m in members if m["status"] == "ok"]
        group = {**dict(zip(cell_keys, cell)), "n": len(members), "n_ok": len(ok)}
        for c in value_cols:
            mean, std = _mean_std([float(m[c]) for m in ok if m.get(c) is not None])
            group[f"{c}_mean"], group[f"{c}_std"] = mean, std
        out.append(group)
    return out


def _fmt(col: str, v) -> str:
    if v is None or v == "":
        return ""
    if not isinstance(v, (int, float)):
        return str(v)
    if col == "parameters":
        return f"{int(v):,}"
    if col in ("train_time_s", "infer_fps"):
        return f"{v:.1f}"
    return f"{v:.3f}"


def _md_cell(text: str, limit: int = 160) -> str:
    text = text.replace("|", "\\|").replace("\n", " ")
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows)]


def render_markdown(sweep_dir: Path, runs: list[Run], rows: list[dict], groups: list[dict],
                    cell_keys: list[str]) -> str:
    keys, cols = varying_keys(runs), value_columns(runs)
    counts = {s: sum(r.status == s for r in runs) for s in ("ok", "failed", "incomplete")}
    common = {k: v for k, v in (runs[0].overrides.items() if runs else []) if k not in keys}
    lines = [f"# Sweep summary: `{sweep_dir}`", "",
             f"{len(runs)} runs: {counts['ok']} ok, {counts['failed']} failed, "
             f"{counts['incomplete']} incomplete.", ""]
    if common:
        lines += ["Common overrides: " + " ".join(f"`{k}={v}`" for k, v in common.items()), ""]
    lines += [f"## Cells: mean ± std over `{SEED}`" if SEED in keys else "## Cells", ""]
    cell_rows = []
    for g in groups:
        stats = []
        for c in cols:
            mean, std = g[f"{c}_mean"], g[f"{c}_std"]
            stats.append(_fmt(c, mean) + (f" ± {_fmt(c, std)}" if std is not None else ""))
        cell_rows.append([str(g[k]) for k in cell_keys] + [f"{g['n_ok']}/{g['n']}"] + stats)
    lines += _md_table([*cell_keys, "ok runs", *cols], cell_rows)
    lines += ["", "## Runs", ""]
    lines += _md_table(["run", *keys, "status", *cols, "error"],
                       [[row["run"], *(row[k] for k in keys), row["status"],
                         *(_fmt(c, row[c]) for c in cols), row["error"]] for row in rows])
    return "\n".join(lines) + "\n"


def plot_cells(groups: list[dict], cell_keys: list[str], path: Path,
               metrics: tuple[str, ...] = ("auroc", "f1")) -> Path | None:
    """Bars of each metric per cell with std error bars; None when no run succeeded."""
    groups = [g for g in groups if g["n_ok"]]
    if not groups:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = ["\n".join(f"{k}={g[k]}" for k in cell_keys) or "all runs" for g in groups]
    fig, axes = plt.subplots(1, len(metrics), figsize=(max(4.0, 1.1 * len(groups)) * len(metrics), 4),
                             squeeze=False)
    for ax, m in zip(axes[0], metrics):
        means = [g[f"{m}_mean"] or 0.0 for g in groups]
        errs = [g[f"{m}_std"] or 0.0 for g in groups]
        ax.bar(range(len(groups)), means, yerr=errs, capsize=4, color="tab:blue")
        ax.set_xticks(range(len(groups)), labels, fontsize=8)
        ax.set_ylim(0, 1)
        ax.set_title(f"{m.upper()} (mean ± std over {SEED}s)")
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    with atomic_file(path, suffix=".png") as tmp:  # matplotlib picks the format by suffix
        fig.savefig(tmp)
    plt.close(fig)
    return path


def summarize(sweep_dir: str | Path) -> dict[str, Path]:
    """Write summary.csv, summary.md and summary.png into ``sweep_dir``; returns their paths."""
    sweep_dir = Path(sweep_dir)
    runs = find_runs(sweep_dir)
    rows = run_rows(runs)
    cell_keys = [k for k in varying_keys(runs) if k != SEED]
    groups = group_rows(rows, cell_keys, value_columns(runs))
    header = list(rows[0]) if rows else ["run", "overrides", "status", "error"]
    paths = {"csv": write_csv(sweep_dir / "summary.csv", header,
                              ([("" if row[h] is None else row[h]) for h in header] for row in rows)),
             "md": atomic_write_text(sweep_dir / "summary.md",
                                     render_markdown(sweep_dir, runs, rows, groups, cell_keys))}
    figure = plot_cells(groups, cell_keys, sweep_dir / "summary.png")
    if figure is not None:
        paths["png"] = figure
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m anomalyzoo.report.summary",
                                     description="Rebuild the results table of a sweep directory.")
    parser.add_argument("sweep_dir", type=Path)
    args = parser.parse_args(argv)
    if not args.sweep_dir.is_dir():
        print(f"error: {args.sweep_dir}: not a directory", file=sys.stderr)
        return 2
    paths = summarize(args.sweep_dir)
    print(paths["md"].read_text())
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

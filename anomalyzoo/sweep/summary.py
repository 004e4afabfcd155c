"""The results table of a multirun sweep, rendered from its runs: summary.csv, .md and .png.

sweep/results.py finds the job directories and reads them into
``Run`` records; this module only turns those records into rows, cells and files:

- ``summary.csv``: one row per run -- the overrides that vary across the sweep
  (one column each), status and error, headline metrics with their 95 % bootstrap
  interval (``<metric>_ci_lo`` / ``_ci_hi``), TPR at fixed FPRs, per-type F1 (with
  ``f1_ci_lo/<type>`` / ``f1_ci_hi/<type>``), parameter count, training time and
  inference frames per second; blank where a run has no such value;
- ``summary.md``: the same runs, and a table of cells (runs grouped by their
  overrides minus the seed axes) with mean ± std over seeds, the bootstrap interval
  beside it, and the cells whose AUROC intervals overlap (not separable);
- ``summary.png``: AUROC and F1 per cell with std error bars.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from anomalyzoo.report.bootstrap import CI_METRICS
from anomalyzoo.runs.writing import atomic_write_text, save_figure, write_csv

# Both seeds repeat a cell rather than define one: training (init, batches) and the synthetic data.
SEEDS = ("seed", "data.synthetic.seed")
COST = ("parameters", "train_time_s", "infer_fps")
# Overrides that say how a run was made, not which cell it belongs to.
NOT_A_CELL = ("from_run", "task")
SEPARATION = "auroc"  # the metric whose intervals decide which cells a sweep can tell apart


@dataclass
class Run:
    name: str                  # the job's directory name (Hydra's job number)
    overrides: dict[str, str]  # key -> value, in command-line order
    status: str                # ok | failed | incomplete
    error: str
    metrics: dict              # the metrics the run wrote; {} unless ok


def ci_columns(col: str) -> tuple[str, str] | None:
    """The csv columns of ``col``'s interval: auroc -> auroc_ci_lo/hi, f1/smoke ->
    f1_ci_lo/smoke (not f1/..., which readers take for another per-type F1),
    tpr@fpr=0.01 -> tpr_ci_lo@fpr=0.01; None for columns without one (cost)."""
    metric, sep, rest = col.partition("/") if "/" in col else col.partition("@")
    if metric not in (*CI_METRICS, "tpr"):
        return None
    return tuple(f"{metric}_ci_{end}{sep}{rest}" for end in ("lo", "hi"))


def _interval(value) -> tuple[float | None, float | None]:
    """``[lo, hi]`` as a run records it; (None, None) for runs written before intervals."""
    if isinstance(value, (list, tuple)) and len(value) == 2 and all(
            isinstance(v, (int, float)) for v in value):
        return float(value[0]), float(value[1])
    return None, None


def run_values(metrics: dict) -> dict[str, float | None]:
    """A run's value columns (headline, TPR@FPR, per-type F1, cost) and their intervals."""
    values: dict[str, float | None] = {}

    def put(col: str, value, interval) -> None:
        values[col] = value
        values.update(zip(ci_columns(col), _interval(interval)))

    for m in CI_METRICS:
        put(m, metrics.get(m), metrics.get(f"{m}_ci"))
    tpr_ci = metrics.get("tpr_at_fpr_ci") or {}
    for fpr, tpr in sorted((metrics.get("tpr_at_fpr") or {}).items(), key=lambda kv: float(kv[0])):
        put(f"tpr@fpr={fpr}", tpr, tpr_ci.get(fpr))
    for t, m in sorted(metrics.get("per_type", {}).items()):
        put(f"f1/{t}", m.get("f1"), m.get("f1_ci"))
    values["parameters"] = metrics.get("params", {}).get("parameters")
    values["train_time_s"] = metrics.get("train_time_s")
    values["infer_fps"] = metrics.get("infer_fps")
    return values


def varying_keys(runs: list[Run]) -> list[str]:
    """Override keys whose value differs between runs (or is missing from some)."""
    keys = list(dict.fromkeys(k for r in runs for k in r.overrides))
    return [k for k in keys if len({r.overrides.get(k) for r in runs}) > 1 and k not in NOT_A_CELL]


def value_columns(runs: list[Run]) -> list[str]:
    """The metric columns of the tables, intervals left out: they go beside their metric."""
    found = {k for r in runs for k in run_values(r.metrics)}
    tprs = sorted((k for k in found if k.startswith("tpr@fpr=")), key=lambda k: float(k[8:]))
    types = sorted(k for k in found if k.startswith("f1/"))
    return [*CI_METRICS, *tprs, *types, *COST]


def run_rows(runs: list[Run]) -> list[dict]:
    """One flat dict per run: the columns of summary.csv."""
    keys = varying_keys(runs)
    cols = [c for col in value_columns(runs) for c in (col, *(ci_columns(col) or ()))]
    rows = []
    for r in runs:
        values = run_values(r.metrics)
        rows.append({"run": r.name, **{k: r.overrides.get(k, "") for k in keys},
                     "overrides": " ".join(f"{k}={v}" for k, v in r.overrides.items()),
                     "status": r.status, "error": r.error, **{c: values.get(c) for c in cols}})
    return rows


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
    """Mean and sample std; no std from a single value."""
    if not xs:
        return None, None
    a = np.asarray(xs, dtype=float)
    return float(a.mean()), (float(a.std(ddof=1)) if len(a) > 1 else None)


def _cell_interval(ok: list[dict], col: str) -> tuple[float, float] | None:
    """The cell's interval of ``col``: a single seed's own bootstrap interval; over several
    seeds the mean of their lower and of their upper bounds -- a rough band, not a bootstrap
    over seeds and videos together, but enough to see which cells a sweep cannot tell apart.
    None unless every run with a value has an interval (old runs have none)."""
    lo_col, hi_col = ci_columns(col) or (None, None)
    with_value = [m for m in ok if m.get(col) is not None]
    if lo_col is None or not with_value:
        return None
    bounds = [(m.get(lo_col), m.get(hi_col)) for m in with_value]
    if any(lo is None or hi is None for lo, hi in bounds):
        return None
    lo, hi = np.mean(bounds, axis=0)
    return float(lo), float(hi)


def group_rows(rows: list[dict], cell_keys: list[str], value_cols: list[str]) -> list[dict]:
    """Cells of rows sharing ``cell_keys``: n, n_ok and, over ok runs, <col>_mean, <col>_std
    and <col>_ci ((lo, hi), or None without intervals)."""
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
            group[f"{c}_ci"] = _cell_interval(ok, c)
        out.append(group)
    return out


def not_separable(groups: list[dict], metric: str = SEPARATION) -> list[list[int] | None]:
    """For each cell, the indices of the other cells whose ``metric`` interval overlaps its
    own (the sweep cannot tell them apart); None for a cell without an interval."""
    spans = [g.get(f"{metric}_ci") for g in groups]

    def overlap(a, b) -> bool:
        return b is not None and a[0] <= b[1] and b[0] <= a[1]

    return [None if a is None else [j for j, b in enumerate(spans) if j != i and overlap(a, b)]
            for i, a in enumerate(spans)]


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


def _stat(group: dict, col: str) -> str:
    """``mean ± std (lo–hi)`` of one cell's column; ``(n/a)`` where intervals are missing."""
    mean, std = group[f"{col}_mean"], group[f"{col}_std"]
    text = _fmt(col, mean) + (f" ± {_fmt(col, std)}" if std is not None else "")
    if mean is not None and ci_columns(col):
        ci = group[f"{col}_ci"]
        text += " (n/a)" if ci is None else f" ({_fmt(col, ci[0])}–{_fmt(col, ci[1])})"
    return text


def _md_cell(text: str, limit: int = 160) -> str:
    text = text.replace("|", "\\|").replace("\n", " ")
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows)]


def render_markdown(sweep_dir: Path, runs: list[Run], rows: list[dict], groups: list[dict],
                    cell_keys: list[str]) -> str:
    keys, cols = varying_keys(runs), value_columns(runs)
    seeds = [k for k in keys if k in SEEDS]
    counts = {s: sum(r.status == s for r in runs) for s in ("ok", "failed", "incomplete")}
    common = {k: v for k, v in (runs[0].overrides.items() if runs else []) if k not in keys}
    lines = [f"# Sweep summary: `{sweep_dir}`", "",
             f"{len(runs)} runs: {counts['ok']} ok, {counts['failed']} failed, "
             f"{counts['incomplete']} incomplete.", ""]
    if common:
        lines += ["Common overrides: " + " ".join(f"`{k}={v}`" for k, v in common.items()), ""]
    warmup = {r.metrics.get("common_warmup_native_frames") for r in runs} - {None}
    if warmup:  # sweep/results.on_common_frames re-evaluated the runs
        lines += [f"Every run is scored on the same test frames: the first {max(warmup)} native "
                  f"frames of each test video, before the longest clip's first full clip, are "
                  f"left out for all of them (report/common_frames.py).", ""]
    over = ", ".join(f"`{k}`" for k in seeds)
    lines += [f"## Cells: mean ± std over {over}" if seeds else "## Cells", ""]
    apart = not_separable(groups)
    cell_rows = [[str(i + 1), *(str(g[k]) for k in cell_keys), f"{g['n_ok']}/{g['n']}",
                  *(_stat(g, c) for c in cols),
                  "n/a" if near is None else ", ".join(str(j + 1) for j in near) or "—"]
                 for i, (g, near) in enumerate(zip(groups, apart))]
    lines += _md_table(["#", *cell_keys, "ok runs", *cols, f"{SEPARATION} not separable from"],
                       cell_rows)
    lines += ["", "(lo–hi): the 95 % bootstrap interval over test videos; over several seeds the "
              "mean of their bounds; n/a for runs written without intervals. "
              f"*Not separable from*: the cells (by #) whose {SEPARATION} intervals overlap "
              "this cell's.", "", "## Runs", ""]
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
        ax.set_title(f"{m.upper()} (mean ± std over seeds)")
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)
    return path


def write_summary(sweep_dir: str | Path, runs: list[Run]) -> dict[str, Path]:
    """Write summary.csv, summary.md and summary.png of ``runs`` into ``sweep_dir``."""
    sweep_dir = Path(sweep_dir)
    rows = run_rows(runs)
    cell_keys = [k for k in varying_keys(runs) if k not in SEEDS]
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

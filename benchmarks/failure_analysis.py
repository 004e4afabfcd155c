"""Which member of the fused detector catches each anomaly type, and why: one figure per type
of each member's score over one event, and a table of each member's per-type AUROC and events.

    python benchmarks/failure_analysis.py NAME=RUN_DIR [NAME=RUN_DIR ...] --out docs/figures/failure_saras.png
        [--two-sided NAME ...] [--table docs/failure_saras.md]

Each RUN_DIR is a finished run on the same data (its own score, as in its config). Every
member's errors become a robust z on that run's calibration normals only (median, 1.4826 x
MAD: benchmarks/common/stored.robust_z, the fused model's own normalisation), so one axis holds
them all; the dashed line is each member's 99th calibration percentile, the single policy's
threshold. The event shown per type is chosen by a fixed rule, not by eye: the test video of
that type at the median of the first member's mean in-span z (a typical event for the
default, neither its best nor its worst). "caught" counts a type's events with any in-span
frame above that member's line, and the table's last row says how often normal test frames
cross it too (a member whose line new videos cross "catches" events by chance). No test
label enters a threshold.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.metrics import _auroc
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.scores import score_key
from common.stored import fuse_check, robust_z

LINE_PERCENTILE = 99.0


def spans(meta: dict[str, np.ndarray]) -> list[tuple[str, str, np.ndarray]]:
    """(video, type, frame positions in the split) of each labelled span, in video order."""
    out = []
    for video in dict.fromkeys(meta["videos"]):
        where = np.flatnonzero(meta["videos"] == video)
        labels = meta["labels"][where]
        edges = np.flatnonzero(np.diff(np.r_[0, labels, 0]))
        for start, stop in zip(edges[::2], edges[1::2]):
            out.append((str(video), str(meta["types"][where[start]]), where[start:stop]))
    return out


def analyse(members: dict[str, dict[str, np.ndarray]], meta: dict[str, np.ndarray]) -> dict:
    names = list(members)
    lines = {n: float(np.percentile(z["calib"], LINE_PERCENTILE)) for n, z in members.items()}
    normal = meta["labels"] == 0
    events = spans(meta)
    rows, shown = {}, {}
    for kind in sorted({t for _, t, _ in events}):
        of_type = [e for e in events if e[1] == kind]
        rows[kind] = {}
        keep = normal | ((meta["types"] == kind) & (meta["labels"] == 1))
        for n in names:
            test = members[n]["test"]
            caught = sum(bool((test[idx] > lines[n]).any()) for _, _, idx in of_type)
            rows[kind][n] = {"auroc": _auroc(test[keep], meta["labels"][keep]),
                             "caught": caught, "events": len(of_type)}
        first = members[names[0]]["test"]
        means = np.array([first[idx].mean() for _, _, idx in of_type])
        shown[kind] = of_type[int(np.argsort(means)[len(means) // 2])]
    # an event "caught" means little when the member's line is crossed by normal frames too
    fpr = {n: float((members[n]["test"][normal] > lines[n]).mean()) for n in names}
    return {"lines": lines, "rows": rows, "shown": shown, "fpr": fpr}


def figure(members, meta, result, out: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = list(result["shown"])
    fig, axes = plt.subplots(len(kinds), 1, figsize=(8, 2.3 * len(kinds)), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, kind in zip(axes[:, 0], kinds):
        video, _, idx = result["shown"][kind]
        where = np.flatnonzero(meta["videos"] == video)
        t = meta["frames"][where] / meta["fps"][where]
        for colour, (name, z) in zip(colours, members.items()):
            ax.plot(t, z["test"][where], color=colour, lw=1.2, label=name)
            ax.axhline(result["lines"][name], color=colour, lw=0.8, ls="--")
        ax.axvspan(meta["frames"][idx[0]] / meta["fps"][idx[0]],
                   meta["frames"][idx[-1]] / meta["fps"][idx[-1]], color="0.85", zorder=0)
        cells = ", ".join(f"{n} {r['auroc']:.2f}" for n, r in result["rows"][kind].items())
        ax.set_title(f"{kind} ({video}); AUROC over the type: {cells}", fontsize=8)
        ax.set_ylabel("robust z")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    axes[-1, 0].set_xlabel("time in the test video (s); grey: the event; dashed: each "
                           f"member's p{LINE_PERCENTILE:g} of calibration")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def table(result) -> str:
    names = list(next(iter(result["rows"].values())))
    head = "| type | " + " | ".join(f"{n}: AUROC, events caught" for n in names) + " |"
    lines = [head, "|---" * (len(names) + 1) + "|"]
    for kind, row in result["rows"].items():
        cells = [f"{r['auroc']:.3f}, {r['caught']} / {r['events']}" for r in row.values()]
        lines.append(f"| {kind} | " + " | ".join(cells) + " |")
    lines.append("| normal test frames over the line | "
                 + " | ".join(f"{100 * result['fpr'][n]:.1f} %" for n in names) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("members", nargs="+", help="NAME=RUN_DIR, the default first")
    ap.add_argument("--two-sided", nargs="*", default=[], help="members entering as |z|")
    ap.add_argument("--out", type=Path, required=True, help="the figure (.png)")
    ap.add_argument("--table", type=Path, help="also write the markdown table here")
    ap.add_argument("--title", default="")
    args = ap.parse_args()
    try:
        runs = {}
        for text in args.members:
            name, sep, path = text.partition("=")
            if not sep or not name:
                raise AnomalyzooError(f"a member is NAME=RUN_DIR, got {text!r}", key="members")
            runs[name] = RunDir.open(Path(path))
        stores = fuse_check([(run, "", False) for run in runs.values()])
        members = {n: robust_z(store, score_key(run.config().score), n in args.two_sided)
                   for (n, run), store in zip(runs.items(), stores)}
        meta = stores[0].meta("test")
        result = analyse(members, meta)
        figure(members, meta, result, args.out, args.title)
    except AnomalyzooError as exc:
        sys.exit(f"error: {exc}")
    text = table(result)
    print(text)
    print(f"figure: {args.out}")
    if args.table:
        args.table.write_text(text + "\n")


if __name__ == "__main__":
    main()

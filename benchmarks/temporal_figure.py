"""Where time helps: each detector's error around the start and the end of each type's events.

    python benchmarks/temporal_figure.py --out docs/figures \\
        --set saras default=RUN framepred=RUN motion_gauss=RUN \\
        --set cholec80 default=RUN framepred=RUN motion_gauss=RUN

One figure per anomaly type (``<prefix>_<type>.png``), one row per data set that has the type:
the mean robust z of each detector's error (``(error - median) / (1.4826 MAD)`` of its own
calibration errors, as model=fused normalises its members) over the type's test events,
aligned at the event's first frame (left) and at its last frame (right), with the 95 %
interval of the mean over events. The dashed line is each detector's threshold as a z. Only
frames every detector scored are drawn (a temporal model has none before its first full
clip). Reads each run's errors.npz and config (its own score); nothing is recomputed.
"""
from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from anomalyzoo.report.common_frames import run_warmup  # noqa: E402
from anomalyzoo.runs.rundir import RunDir  # noqa: E402
from anomalyzoo.scores import score_key  # noqa: E402
from anomalyzoo.vocabulary import NORMAL  # noqa: E402
from common.stored import robust_scale  # noqa: E402

WINDOW_S = (3.0, 6.0)   # seconds drawn before and after the aligned frame (--window)


def detector_z(run: RunDir) -> dict:
    """A run's test errors as robust z on its calibration errors, with its frames and events."""
    store, cfg, metrics = run.errors(), run.config(), run.metrics()
    key = score_key(cfg.score)
    center, scale = robust_scale(store.errors("calib", key))  # the fused model's normalisation
    meta = store.meta("test")
    high = (metrics.get("threshold") or {}).get("high")
    return {"z": (store.errors("test", key) - center) / scale, "videos": meta["videos"],
            "frames": meta["frames"], "types": meta["types"], "fps": meta.get("fps"),
            "line": None if high is None else (high - center) / scale,
            "warmup": run_warmup(run)}


def events(d: dict):
    """(video, type, first row, last row) of each event: a maximal run of one anomaly type."""
    for v in dict.fromkeys(d["videos"].tolist()):
        rows = np.flatnonzero(d["videos"] == v)
        types = d["types"][rows]
        start = None
        for i, t in enumerate(list(types) + [NORMAL]):
            if start is not None and t != types[start]:
                yield v, str(types[start]), rows[start], rows[i - 1]
                start = None
            if start is None and t != NORMAL and i < len(types):
                start = i


def aligned(d: dict, row_of: dict, video: str, at_frame: int, fps: float, step: int,
            window=WINDOW_S):
    """z at each time offset (s) from native frame ``at_frame`` of ``video``, NaN where unscored."""
    offsets = np.arange(int(-window[0] * fps / step), int(window[1] * fps / step) + 1) * step
    out = np.full(len(offsets), np.nan)
    for k, off in enumerate(offsets):
        row = row_of.get((video, at_frame + off))
        if row is not None:
            out[k] = d["z"][row]
    return offsets / fps, out


def plot_type(kind: str, sets: dict, out: Path, window=WINDOW_S, prefix: str = "temporal") -> Path:
    rows = [(name, dets) for name, dets in sets.items()
            if any(t == kind for _, t, _, _ in events(next(iter(dets.values()))))]
    fig, axes = plt.subplots(len(rows), 2, figsize=(11, 3.2 * len(rows)), squeeze=False)
    for (set_name, dets), ax_row in zip(rows, axes):
        ref = next(iter(dets.values()))
        fps = float(ref["fps"][0]) if ref["fps"] is not None else 25.0
        step = int(np.median(np.diff(ref["frames"][ref["videos"] == ref["videos"][0]])))
        common = max(d["warmup"] for d in dets.values())
        spans = [e for e in events(ref) if e[1] == kind]
        for label, d in dets.items():
            row_of = {(v, int(f)): i for i, (v, f) in enumerate(zip(d["videos"], d["frames"]))}
            first = {v: int(d["frames"][d["videos"] == v].min()) for v in set(d["videos"].tolist())}
            for ax, edge in zip(ax_row, ("start", "end")):
                curves = []
                for v, _, r0, r1 in spans:
                    frame = int(ref["frames"][r0 if edge == "start" else r1])
                    t, z = aligned(d, row_of, v, frame, fps, step, window)
                    # only frames every detector scored: after the longest clip's warm-up
                    z[(frame + t * fps) < first[v] + common - d["warmup"]] = np.nan  # native
                    curves.append(z)
                curves = np.array(curves)
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # offsets no event reaches
                    mean = np.nanmean(curves, 0)
                    n = np.sum(~np.isnan(curves), 0)
                    half = 1.96 * np.nanstd(curves, 0) / np.sqrt(np.maximum(n, 1))
                line = ax.plot(t, mean, label=label)[0]
                ax.fill_between(t, mean - half, mean + half, color=line.get_color(), alpha=0.2)
                if d["line"] is not None:
                    ax.axhline(d["line"], color=line.get_color(), ls="--", lw=0.8)
        for ax, edge in zip(ax_row, ("start", "end")):
            ax.axvline(0, color="k", lw=0.8)
            ax.set_title(f"{set_name}: {kind}, at the {edge} ({len(spans)} events)", fontsize=10)
            ax.set_xlabel(f"seconds from the event's {'first' if edge == 'start' else 'last'} frame")
            ax.set_ylabel("robust z on calibration")
            ax.set_yscale("symlog", linthresh=3)
        ax_row[0].legend(fontsize=8)
    fig.tight_layout()
    path = out / f"{prefix}_{kind}.png"
    fig.savefig(path, dpi=72)
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--set", nargs="+", action="append", required=True,
                    metavar="NAME LABEL=RUN", help="a data set's name, then its runs")
    ap.add_argument("--window", type=float, nargs=2, default=WINDOW_S, metavar=("BEFORE", "AFTER"),
                    help="seconds drawn before and after the aligned frame")
    ap.add_argument("--prefix", default="temporal", help="file names: PREFIX_<type>.png")
    args = ap.parse_args()
    sets = {}
    for name, *runs in args.set:
        sets[name] = {label: detector_z(RunDir(path))
                      for label, _, path in (r.partition("=") for r in runs)}
    kinds = sorted({t for dets in sets.values() for _, t, _, _ in events(next(iter(dets.values())))})
    args.out.mkdir(parents=True, exist_ok=True)
    for kind in kinds:
        print(plot_type(kind, sets, args.out, tuple(args.window), args.prefix))


if __name__ == "__main__":
    main()

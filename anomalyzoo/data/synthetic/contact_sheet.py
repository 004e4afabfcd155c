"""A labelled grid of generated frames, to judge the generator by eye.

    python -m anomalyzoo.data.synthetic.contact_sheet --out docs/contact_sheet.png

Row 1: normal frames from different videos. Then one row per anomaly type: the
frame before onset, an onset frame, the full-strength frame at the default
intensity, and the same frame at intensity 0.5 and 2.0.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from anomalyzoo.runs.writing import save_figure

from .anomalies import Span
from .params import DEFAULTS, SUPPORTED_TYPES
from .render import STYLES, Scene
from .writer import LAYOUT_SEED

LEAD, LENGTH = 30, 60  # frames before the span, span length
N_FRAMES = LEAD + LENGTH + 10


def render_frames(layout: str, seed: tuple[int, ...], indices: list[int], spans=(),
                  intensity: float = 1.0) -> list[np.ndarray]:
    """The frames at ``indices`` of one video with the given spans, as RGB."""
    cfg = DEFAULTS[layout]
    scene = Scene(seed, STYLES[layout], (cfg["width"], cfg["height"]), cfg["fps"], N_FRAMES,
                  list(spans), intensity)
    wanted = {}
    for i, frame in enumerate(scene.frames()):
        if i in indices:
            wanted[i] = cv2.cvtColor(frame.image, cv2.COLOR_BGR2RGB)
        if i >= max(indices):
            break
    return [wanted[i] for i in indices]


def peak_frame(kind: str) -> int:
    """Where the effect is strongest: bleeding keeps growing until 3/4 of its span."""
    return LEAD + int(LENGTH * (0.75 if kind == "bleeding" else 0.5))


def build_grid(layout: str, seed: int) -> tuple[list[list[np.ndarray]], list[str], list[list[str]]]:
    base = (seed, LAYOUT_SEED[layout])
    normal_at = [10 + 18 * v for v in range(5)]
    rows = [[render_frames(layout, (*base, 100 + v), [i])[0] for v, i in enumerate(normal_at)]]
    row_names = ["normal"]
    titles = [[f"video {v + 1}, frame {i}" for v, i in enumerate(normal_at)]]
    for k, kind in enumerate(SUPPORTED_TYPES):
        span = [Span(kind, LEAD, LEAD + LENGTH - 1)]
        video = (*base, 200 + k)
        onset, peak = LEAD + 3, peak_frame(kind)
        row = render_frames(layout, video, [LEAD - 1, onset, peak], span)
        row += [render_frames(layout, video, [peak], span, intensity=x)[0] for x in (0.5, 2.0)]
        rows.append(row)
        row_names.append(kind)
        titles.append([f"before onset (frame {LEAD - 1})", f"onset (+{onset - LEAD} frames)",
                       "full strength", "full, intensity 0.5", "full, intensity 2.0"])
    return rows, row_names, titles


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", choices=sorted(DEFAULTS), default="cholec80")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("docs/contact_sheet.png"))
    args = parser.parse_args(argv)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, row_names, titles = build_grid(args.layout, args.seed)
    n_rows, n_cols = len(rows), len(rows[0])
    h, w = rows[0][0].shape[:2]
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(n_cols * 2.6, n_rows * 2.6 * h / w + 0.6),
                             squeeze=False)
    for r in range(n_rows):
        for c in range(n_cols):
            ax = axes[r][c]
            ax.imshow(rows[r][c])
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(titles[r][c], fontsize=7)
            if c == 0:
                ax.set_ylabel(row_names[r], fontsize=9)
    fig.suptitle(f"synthetic {args.layout} (seed {args.seed}, {w}x{h})", fontsize=10)
    fig.tight_layout()
    try:
        save_figure(fig, args.out, dpi=110, format="png")
    finally:
        plt.close(fig)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""How much of the view synthetic bleeding covers at its peak, over many events.

Renders each event's video twice, with and without its bleeding span, and counts the
pixels of the visible disk that the pool changes by more than 25 grey levels in some
channel at the frame where the pool is largest (3/4 into its span). A model-free check
of the generator against FIELD.md ("can cover a sizeable part of the view").

    python benchmarks/bleeding_extent.py [--events 16]
"""
from __future__ import annotations

import argparse

import numpy as np

from anomalyzoo.data.synthetic.anomalies import Span
from anomalyzoo.data.synthetic.contact_sheet import LEAD, LENGTH, peak_frame, render_frames
from anomalyzoo.data.synthetic.params import DEFAULTS
from anomalyzoo.data.synthetic.render import STYLES, Scene


def covered_share(event: int) -> float:
    cfg = DEFAULTS["cholec80"]
    seed = (event, 1, 300 + event)
    peak = peak_frame("bleeding")
    bled = render_frames("cholec80", seed, [peak], [Span("bleeding", LEAD, LEAD + LENGTH - 1)])[0]
    clean = render_frames("cholec80", seed, [peak])[0]
    optics = Scene(seed, STYLES["cholec80"], (cfg["width"], cfg["height"]), cfg["fps"], 10, [],
                   1.0).optics
    (cx, cy), r = optics.centre, optics.radius
    yy, xx = np.mgrid[:bled.shape[0], :bled.shape[1]]
    disk = (xx - cx) ** 2 + (yy - cy) ** 2 < r ** 2
    changed = (np.abs(bled.astype(int) - clean.astype(int)).max(-1) > 25) & disk
    return float(changed.sum() / disk.sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=16)
    args = ap.parse_args()
    shares = np.array([covered_share(e) for e in range(args.events)])
    print(f"bleeding cover at its peak over {args.events} events: median {np.median(shares):.3f}, "
          f"min {shares.min():.3f}, max {shares.max():.3f}")
    print("per event:", " ".join(f"{s:.3f}" for s in shares))


if __name__ == "__main__":
    main()

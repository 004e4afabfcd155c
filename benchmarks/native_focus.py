"""Does the focus measured at the native size separate blur that the 64/128 px frame hides?

Frame-level AUROC of ``-ln(1 + measure)`` (which ranks frames as model=focus's error does,
models/focus.py) for blurred frames against normal frames, with the measure taken on the
native frame and on the same frame prepared as a model sees it (data/preprocess.
preprocess_frame at 128 and 64 px). Two measures: the variance of the Laplacian of the luma
(data/preprocess.focus_measure, model=focus's) and the high-frequency energy ratio, the
Laplacian's variance over the luma's (less sensitive to brightness and contrast, more to
content).

Default: a small synthetic set rendered in memory (``--videos`` scenes of ``--frames`` frames at
``--size``, each with one ``defocus`` span; frames outside it are the normals). ``--root``: a
data=frames layout (one folder of images per video, ``anomalies.csv`` with type ``blur``),
measured straight from the image files; frames of other anomaly types are left out.

    python benchmarks/native_focus.py [--videos 12] [--frames 40] [--size 774x434]
    python benchmarks/native_focus.py --root DIR [--type blur] [--every 1]
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import cv2
import numpy as np

from anomalyzoo.data.annotations import label_frames, read_anomalies
from anomalyzoo.data.preprocess import focus_measure, native_luma, preprocess_frame
from anomalyzoo.data.sources.frames import read_sequence
from anomalyzoo.data.synthetic.anomalies import Span
from anomalyzoo.data.synthetic.render import STYLES, Scene
from anomalyzoo.report.metrics import _auroc
from anomalyzoo.runs.probe_cache import cpu_model
from anomalyzoo.vocabulary import NORMAL

SIZES = ("native", 128, 64)


def energy_ratio(bgr: np.ndarray) -> float:
    luma = native_luma(bgr)
    _, spread = cv2.meanStdDev(luma)
    return focus_measure(luma) / max(float(spread[0, 0]) ** 2, 1e-6)


MEASURES = {"laplacian variance": focus_measure, "energy ratio": energy_ratio}


def at_size(bgr: np.ndarray, size) -> np.ndarray:
    """The frame as measured: native, or prepared as a model sees it (back to BGR)."""
    if size == "native":
        return bgr
    return cv2.cvtColor(preprocess_frame(bgr, size), cv2.COLOR_RGB2BGR)


def synthetic(videos: int, frames: int, size: tuple[int, int]):
    """(BGR frame, 1 if inside its video's defocus span) for a few rendered scenes."""
    start, end = frames // 4, frames - frames // 4 - 1
    for v in range(videos):
        style = STYLES["saras" if v % 2 else "cholec80"]
        scene = Scene((7, v), style, size, 25.0, frames, [Span("defocus", start, end)], 1.0)
        for i, frame in enumerate(scene.frames()):
            yield frame.image, int(start <= i <= end)


def from_root(root: Path, kind: str, every: int):
    """(BGR image, label) per image of a data=frames layout, its videos and frame numbers read
    as data=frames reads them; other anomaly types left out."""
    csv = root / "anomalies.csv"
    spans = read_anomalies(csv) if csv.is_file() else []
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        seq = read_sequence(folder, fps=1.0).strided(every)  # fps: only times, unused here
        labels, types = label_frames(spans, folder.name, seq.frame_index)
        for path, label, t in zip(seq.paths, labels, types):
            if t not in (NORMAL, kind):
                continue
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if bgr is not None:
                yield bgr, int(label)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, help="a data=frames layout (default: synthetic)")
    ap.add_argument("--type", default="blur", help="anomaly type of --root's blurred frames")
    ap.add_argument("--every", type=int, default=1, help="every n-th image of --root's videos")
    ap.add_argument("--videos", type=int, default=12)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="774x434", help="synthetic native WxH")
    args = ap.parse_args()
    print(f"CPU: {cpu_model()}, {os.cpu_count()} logical cores; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    t0 = time.perf_counter()
    if args.root:
        source, what = from_root(args.root, args.type, args.every), f"{args.root} ({args.type})"
    else:
        w, h = (int(x) for x in args.size.split("x"))
        source = synthetic(args.videos, args.frames, (w, h))
        what = f"synthetic defocus, {args.videos} videos x {args.frames} frames at {w}x{h}"
    scores = {(m, s): [] for m in MEASURES for s in SIZES}
    labels, shape, native_s = [], None, 0.0
    for bgr, label in source:
        labels.append(label)
        shape = bgr.shape
        for size in SIZES:
            frame = at_size(bgr, size)
            for name, measure in MEASURES.items():
                t = time.perf_counter()
                scores[name, size].append(-np.log1p(measure(frame)))
                if size == "native" and name == "laplacian variance":
                    native_s += time.perf_counter() - t
    labels = np.asarray(labels)
    if labels.min(initial=1) == labels.max(initial=0):
        raise SystemExit(f"{what}: needs both normal and {args.type} frames")
    print(f"{what}: {int(labels.sum())} anomalous, {int((labels == 0).sum())} normal frames; "
          f"native {shape[1]}x{shape[0]}; {time.perf_counter() - t0:.1f} s")
    print(f"laplacian variance at native size: {1e3 * native_s / len(labels):.2f} ms a frame "
          f"(grey conversion included)")
    print(f"{'AUROC of -ln(1 + measure)':28s}" + "".join(f"{str(s):>10s}" for s in SIZES))
    for name in MEASURES:
        print(f"{name:28s}" + "".join(f"{_auroc(scores[name, s], labels):10.3f}" for s in SIZES))


if __name__ == "__main__":
    main()

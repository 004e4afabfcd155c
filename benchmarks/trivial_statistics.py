"""Can a trivial global statistic separate the synthetic anomalies? (It should not, mostly.)

Generates both default datasets (or reads them from --root/cholec80 and
--root/saras), decodes every 5th frame of the test videos and reports, per
anomaly type, the frame-level AUROC of mean brightness, mean R/G/B, global
contrast (std) and sharpness (mean |gradient|, native and at 128 px) for that
type's frames against the normal frames of the same test videos. Cells read "AUROC / max(AUROC, 1-AUROC)", since the direction is
unknown. camera_out is dark in reality too, so a high value there is expected.

    python benchmarks/trivial_statistics.py [--root DIR] [--stride 5]
"""
from __future__ import annotations

import argparse
import csv
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import torch
from torchmetrics.functional import auroc

from anomalyzoo.data.synthetic import generate

STATISTICS = ("brightness", "mean R", "mean G", "mean B", "contrast (std)", "sharpness",
              "sharpness 128 px")


def sharpness(grey: np.ndarray) -> float:
    """Mean absolute horizontal + vertical grey-level difference (the detail measure of
    score=detail_ratio, without a model)."""
    return float(np.abs(np.diff(grey, axis=1)).mean() + np.abs(np.diff(grey, axis=0)).mean())


def frame_statistics(bgr: np.ndarray) -> list[float]:
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    b, g, r = (bgr[..., c].mean() for c in range(3))
    small = cv2.resize(grey, (128, 128), interpolation=cv2.INTER_AREA)  # the model's input
    return [float(grey.mean()), float(r), float(g), float(b), float(grey.std()),
            sharpness(grey), sharpness(small)]


def test_frames(root: Path, stride: int):
    """Yield (type or 'normal', statistics) for every stride-th frame of each test video."""
    spans = defaultdict(list)
    with open(root / "anomalies.csv") as f:
        for row in csv.DictReader(f):
            spans[row["video"]].append((int(row["start_frame"]), int(row["end_frame"]), row["type"]))
    for video in sorted(spans):
        path = next(p for p in root.rglob(f"{video}.mp4"))
        capture = cv2.VideoCapture(str(path))
        index = 0
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            if index % stride == 0:
                kind = next((t for s, e, t in spans[video] if s <= index <= e), "normal")
                yield kind, frame_statistics(frame)
            index += 1
        capture.release()


def table_rows(layout: str, root: Path, stride: int) -> list[str]:
    by_type = defaultdict(list)
    for kind, stats in test_frames(root, stride):
        by_type[kind].append(stats)
    normal = np.array(by_type.pop("normal"))
    rows = []
    for kind in sorted(by_type):
        anomalous = np.array(by_type[kind])
        target = torch.cat([torch.zeros(len(normal)), torch.ones(len(anomalous))]).long()
        cells = []
        for s in range(len(STATISTICS)):
            values = np.concatenate([normal[:, s], anomalous[:, s]])
            # Rescale into [0, 1]: auroc would read other values as logits and squash them.
            values = (values - values.min()) / (np.ptp(values) + 1e-12)
            a = float(auroc(torch.tensor(values, dtype=torch.float32), target, task="binary"))
            cells.append(f"{a:.2f} / {max(a, 1 - a):.2f}")
        rows.append(f"| {layout} | {kind} | {len(anomalous)} | {len(normal)} | " + " | ".join(cells) + " |")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, help="holds cholec80/ and saras/; generated if missing")
    parser.add_argument("--stride", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = args.root or Path(tmp)
        notes, rows = [], []
        for layout in ("cholec80", "saras"):
            root = base / layout
            if not (root / "anomalies.csv").exists():
                start = time.perf_counter()
                generate(layout, root)
                notes.append(f"generated {layout} in {time.perf_counter() - start:.1f} s")
            rows += table_rows(layout, root, args.stride)
    print("| layout | type | anomalous frames | normal frames | " + " | ".join(STATISTICS) + " |")
    print("|---|---|---|---|" + "---|" * len(STATISTICS))
    print("\n".join(rows))
    if notes:
        print("\n" + "; ".join(notes))


if __name__ == "__main__":
    main()

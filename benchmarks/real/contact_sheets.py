"""Contact sheets of the CholecT50 validation frames, for labelling by eye.

    python benchmarks/real/contact_sheets.py --from ~/real_src --out sheets/

Each sheet is a grid of half-size frames in time order, each captioned with its
video and frame number (seconds at 1 fps). A red caption marks the first frame
after a gap in the sampling, so a span is never drawn across one by mistake.
``--frames VID68:740-832`` draws only those frames at full size, to settle a
disagreement.
"""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import cv2
import numpy as np

CHOLECT50 = Path("cholect50-val/cholect50-challenge-val/videos")
VIDEOS = ("VID68", "VID70", "VID73", "VID74", "VID75")
DUPLICATE = re.compile(r" \(\d+\)$")  # 'name (1).png': a copy the repository holds twice


def frame_files(root: Path, video: str) -> list[tuple[int, Path]]:
    folder = root / CHOLECT50 / video
    if not folder.is_dir():
        raise SystemExit(f"{folder}: not found; clone keellylu/cholect50-val under --from")
    return sorted((int(p.stem), p) for p in folder.glob("*.png") if not DUPLICATE.search(p.stem))


def captioned(path: Path, text: str, scale: float, after_gap: bool) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    colour = (0, 0, 255) if after_gap else (255, 255, 255)
    cv2.rectangle(image, (0, 0), (150, 24), (0, 0, 0), -1)
    cv2.putText(image, text, (4, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour, 2)
    return image


def grid(tiles: list[np.ndarray], columns: int) -> np.ndarray:
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // columns)
    sheet = np.zeros((rows * (h + 4), columns * (w + 4), 3), np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * (h + 4):r * (h + 4) + h, c * (w + 4):c * (w + 4) + w] = tile
    return sheet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--from", dest="root", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--columns", type=int, default=4)
    ap.add_argument("--per-sheet", type=int, default=20)
    ap.add_argument("--frames", default=None, help="VIDnn:first-last, drawn at full size")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.frames:
        video, span = args.frames.split(":")
        first, last = map(int, span.split("-"))
        files = [(n, p) for n, p in frame_files(args.root, video) if first <= n <= last]
        for n, p in files:
            cv2.imwrite(str(args.out / f"{video}_{n:06d}.png"),
                        captioned(p, f"{video} {n}", 1.0, False))
        print(f"{len(files)} frames -> {args.out}")
        return
    for video in VIDEOS:
        files = frame_files(args.root, video)
        gaps = {n for (m, _), (n, _) in zip(files, files[1:]) if n != m + 1}
        for s in range(0, len(files), args.per_sheet):
            part = files[s:s + args.per_sheet]
            tiles = [captioned(p, f"{video} {n}", 0.5, n in gaps) for n, p in part]
            name = args.out / f"{video}_{part[0][0]:06d}-{part[-1][0]:06d}.png"
            cv2.imwrite(str(name), grid(tiles, args.columns))
        print(f"{video}: {len(files)} frames, {len(gaps)} gaps")


if __name__ == "__main__":
    main()

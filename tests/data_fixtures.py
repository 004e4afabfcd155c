"""Tiny on-disk datasets for the data-layer tests, written with cv2 in milliseconds.

Frame ``i`` of every fixture video encodes ``i`` in two flat grey halves (i % 15 on
the left, i // 15 on the right, 16 grey levels apart, far above codec error), so
``frame_ids`` tells which native frame a decoded, resized frame was.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.config import CONF_DIR

CONF_DATA = Path(CONF_DIR) / "data"
SIZE = (48, 32)  # width, height: not square, so the resize is exercised


def encode_frame(i: int) -> np.ndarray:
    img = np.empty((SIZE[1], SIZE[0], 3), np.uint8)
    img[:, : SIZE[0] // 2] = 8 + 16 * (i % 15)
    img[:, SIZE[0] // 2:] = 8 + 16 * (i // 15)
    return img


def frame_ids(frames: np.ndarray) -> list[int]:
    """Native frame index of each decoded ``[N, S, S, 3]`` frame (any size S >= 4)."""
    quarter = frames.shape[2] // 4
    left = frames[:, :, :quarter].reshape(len(frames), -1).mean(axis=1)
    right = frames[:, :, -quarter:].reshape(len(frames), -1).mean(axis=1)
    return [int(a) + 15 * int(b) for a, b in zip(np.rint((left - 8) / 16), np.rint((right - 8) / 16))]


def write_video(path: Path, n_frames: int, fps: float = 25.0, fourcc: str = "mp4v") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, SIZE)
    assert writer.isOpened(), path
    for i in range(n_frames):
        writer.write(encode_frame(i))
    writer.release()
    return path


def write_frames(folder: Path, numbers, pattern: str = "{:06d}.png") -> Path:
    """A folder of frame images: frame ``n`` as ``pattern.format(n)``, encoding ``n``."""
    folder.mkdir(parents=True, exist_ok=True)
    for n in numbers:
        cv2.imwrite(str(folder / pattern.format(n)), encode_frame(n))
    return folder


def write_anomalies(path: Path, rows: list[tuple]) -> Path:
    lines = ["video,start_frame,end_frame,type"] + [",".join(map(str, r)) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_cholec80(root: Path, lengths: dict[str, int], anomalies: list[tuple] = (),
                   phase_rows: dict[str, int] | None = None) -> Path:
    """``lengths``: video id -> frames; ``phase_rows`` overrides a phase file's row count."""
    for video, n in lengths.items():
        write_video(root / "videos" / f"{video}.mp4", n)
        rows = (phase_rows or {}).get(video, n)
        phases = ["Preparation" if i < rows // 2 else "CalotTriangleDissection" for i in range(rows)]
        (root / "phase_annotations").mkdir(parents=True, exist_ok=True)
        (root / "phase_annotations" / f"{video}-phase.txt").write_text(
            "Frame\tPhase\n" + "".join(f"{i}\t{p}\n" for i, p in enumerate(phases)))
        (root / "tool_annotations").mkdir(parents=True, exist_ok=True)
        (root / "tool_annotations" / f"{video}-tool.txt").write_text(
            "Frame\tGrasper\tBipolar\tHook\tScissors\tClipper\tIrrigator\tSpecimenBag\n"
            + "".join(f"{i}\t1\t0\t0\t0\t0\t0\t{int(i > 0)}\n" for i in range(0, n, 25)))
    write_anomalies(root / "anomalies.csv", list(anomalies))
    return root


def write_saras(root: Path, train: dict[str, int], test: dict[str, int],
                anomalies: list[tuple] = ()) -> Path:
    for folder, clips in (("train", train), ("test", test)):
        (root / folder).mkdir(parents=True, exist_ok=True)
        for stem, n in clips.items():
            write_video(root / folder / f"{stem}.mp4", n)
    write_anomalies(root / "anomalies.csv", list(anomalies))
    return root


def write_folder(root: Path, n_normal: int, anomalous: dict[str, int]) -> Path:
    for folder, n in [("normal", n_normal)] + [(f"anomalous/{k}", n) for k, n in anomalous.items()]:
        (root / folder).mkdir(parents=True, exist_ok=True)
        for i in range(n):
            cv2.imwrite(str(root / folder / f"img_{i:03d}.png"), encode_frame(i))
    return root


def data_cfg(name: str, cache_dir: Path, image_size: int = 16, **overrides) -> DictConfig:
    """The shipped ``conf/data/<name>.yaml`` with a small image size and test overrides."""
    cfg = OmegaConf.load(CONF_DATA / f"{name}.yaml")
    return OmegaConf.merge(cfg, {"image_size": image_size, "cache_dir": str(cache_dir), **overrides})


def snapshot(root: Path) -> dict[str, tuple[str, int]]:
    """Content hash and mtime of every file under root, to prove nothing was touched."""
    return {str(p.relative_to(root)): (hashlib.sha1(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}

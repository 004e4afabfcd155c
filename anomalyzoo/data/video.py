"""OpenCV video decoding: probing, and iterating frames with a stride.

Every failure to read a video becomes an AnomalyzooError naming the file, so a
bad recording is reported before training instead of as a cv2 traceback.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from anomalyzoo.errors import AnomalyzooError


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    frame_count: int     # frames at the native rate
    fps: float
    width: int
    height: int


def _open(path: Path) -> cv2.VideoCapture:
    if not path.is_file():
        raise AnomalyzooError("video file does not exist", path=path)
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise AnomalyzooError("cannot open video: the file is corrupt, truncated, "
                              "empty or in an unsupported format", path=path)
    return cap


def probe(path: Path) -> VideoInfo:
    """Frame count, fps and size; checks that at least one frame decodes."""
    path = Path(path)
    cap = _open(path)
    try:
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if not cap.read()[0]:
            raise AnomalyzooError("video has no decodable frames", path=path)
        if count <= 0:  # some containers carry no frame count: count by grabbing
            count = 1
            while cap.grab():
                count += 1
    finally:
        cap.release()
    if not fps > 0:
        raise AnomalyzooError("video reports no frame rate", path=path)
    return VideoInfo(path, count, fps, width, height)


def iter_frames(path: Path, stride: int = 1) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(native frame index, BGR frame)`` for every ``stride``-th frame.

    Skipped frames are only grabbed, not retrieved: grab() advances the decoder
    without the costly colour conversion and copy into a numpy array.
    """
    if stride < 1:
        raise AnomalyzooError(f"stride must be >= 1, got {stride}", key="data.stride")
    path = Path(path)
    cap = _open(path)
    try:
        index = 0
        while cap.grab():
            if index % stride == 0:
                ok, frame = cap.retrieve()
                if not ok:
                    raise AnomalyzooError(f"frame {index} cannot be decoded", path=path)
                yield index, frame
            index += 1
    finally:
        cap.release()
    if index == 0:
        raise AnomalyzooError("video has no decodable frames", path=path)

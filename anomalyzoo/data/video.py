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
from anomalyzoo.runs.reading import require_regular_file


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    frame_count: int     # frames at the native rate
    fps: float
    width: int
    height: int


def _open(path: Path) -> cv2.VideoCapture:
    require_regular_file(path, "video file")  # FFmpeg would wait forever on a FIFO
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise AnomalyzooError("cannot open video: the file is corrupt, truncated, "
                              "empty or in an unsupported format", path=path)
    return cap


def _short(path: Path, decoded: int, declared: int) -> AnomalyzooError:
    # an error, not a warning: the shortened clip would silently drop its tail's labels
    # and frames, and the stream treats the same file as broken off
    return AnomalyzooError(f"decodes only {decoded} of the {declared} frames it declares: "
                           f"truncated or corrupt", path=path)


def probe(path: Path) -> VideoInfo:
    """Frame count, fps and size; checks that the first and the declared last frame decode."""
    path = Path(path)
    cap = _open(path)
    try:
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if not cap.read()[0]:
            raise AnomalyzooError("video has no decodable frames", path=path)
        if count <= 0 or not _last_frame_decodes(cap, count):
            # no count in the container, or the seek failed (seeks can miss): count them all
            decoded = _count_frames(path)
            if decoded < count:
                raise _short(path, decoded, count)
            count = decoded
    finally:
        cap.release()
    if not fps > 0:
        raise AnomalyzooError("video reports no frame rate", path=path)
    return VideoInfo(path, count, fps, width, height)


def _last_frame_decodes(cap: cv2.VideoCapture, count: int) -> bool:
    """One seek to the declared last frame: cheap, unlike grabbing every frame."""
    return count == 1 or (cap.set(cv2.CAP_PROP_POS_FRAMES, count - 1) and cap.grab())


def _count_frames(path: Path) -> int:
    cap = _open(path)
    try:
        count = 0
        while cap.grab():
            count += 1
    finally:
        cap.release()
    return count


def iter_frames(path: Path, stride: int = 1) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(native frame index, BGR frame)`` for every ``stride``-th frame.

    Skipped frames are only grabbed, not retrieved: grab() advances the decoder
    without the costly colour conversion and copy into a numpy array.
    """
    if stride < 1:
        raise AnomalyzooError(f"stride must be >= 1, got {stride}", key="data.stride")
    path = Path(path)
    cap = _open(path)
    declared = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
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
    if index < declared:  # probe() checked the ends only: a damaged middle can stop decoding too
        raise _short(path, index, declared)

"""Video decoding: probing, and iterating frames with a stride.

Two decoders, both FFmpeg: OpenCV's, which hands over a full-size BGR frame (preprocessing
versions 1 and 2), and PyAV's, which hands over the decoder's own frame (YUV for H.264) so
that preprocessing version 3 scales and converts it once, at the model's size
(data/preprocess.py). Every failure to read a video becomes an AnomalyzooError naming the
file, so a bad recording is reported before training instead of as a traceback.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import av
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


CANNOT_OPEN = "cannot open video: the file is corrupt, truncated, empty or in an unsupported format"


class PyAVCapture:
    """A video file decoded by PyAV, read like a ``cv2.VideoCapture`` (isOpened, grab,
    retrieve, get, release) so the cache and the stream read both decoders alike.

    retrieve() hands over the decoded ``av.VideoFrame`` itself: nothing is converted until
    preprocess_frame scales it, so the full-size BGR conversion and copy OpenCV makes of
    every frame is never made (docs/benchmarks.md, "Preprocessing version 3: PyAV's decoder"). One decoder
    thread: the cache decodes one video per core and the stream one per source, beside the
    model."""

    def __init__(self, path):
        try:
            # tags that are not UTF-8 (a Latin-1 title) are replaced, not a crash
            self._container = av.open(str(path), metadata_errors="replace")
        except (av.FFmpegError, OSError):
            self._container = None
            return
        streams = self._container.streams.video
        if not streams:
            self.release()
            return
        self._stream = streams[0]
        self._stream.codec_context.thread_count = 1
        self._frames = self._container.decode(self._stream)
        self._frame = None
        # the first frame, decoded now: its display rotation gives the size OpenCV reports
        self._first = self._next()

    def isOpened(self) -> bool:
        return self._container is not None

    def grab(self) -> bool:
        """Decode the next frame; False at the end or at data FFmpeg cannot decode (where
        OpenCV's grab() stops too: the caller then reports the frames it got as short)."""
        if self._first is not None:
            self._frame, self._first = self._first, None
        else:
            self._frame = self._next()
        return self._frame is not None

    def _next(self):
        try:
            return next(self._frames)
        except (StopIteration, av.FFmpegError):
            return None

    def retrieve(self):
        return self._frame is not None, self._frame

    def get(self, prop: int) -> float:
        """The cv2.CAP_PROP_* values the readers ask for, worked out as OpenCV's FFmpeg
        backend does (the average rate first; the size after the display rotation), so both
        decoders declare the same frame count, rate and size."""
        stream = self._stream
        fps = float(stream.average_rate or stream.guessed_rate or 0)
        if prop == cv2.CAP_PROP_FPS:
            return fps
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT):
            w, h = stream.codec_context.width, stream.codec_context.height
            if self._quarter_turned():
                w, h = h, w
            return float(w if prop == cv2.CAP_PROP_FRAME_WIDTH else h)
        if prop == cv2.CAP_PROP_FRAME_COUNT:
            if stream.frames:
                return float(stream.frames)
            seconds = (self._container.duration or 0) / av.time_base
            if seconds <= 0 and stream.duration:
                seconds = float(stream.duration * stream.time_base)
            return float(int(seconds * fps + 0.5))  # no count in the container: its duration's
        raise ValueError(f"PyAVCapture.get: property {prop} is not provided")

    def _quarter_turned(self) -> bool:
        """Whether the display rotation turns the picture by 90 or 270 degrees: the frames
        say (PyAV exposes no getter for the stream's own tag)."""
        frame = self._first if self._first is not None else self._frame
        return frame is not None and round(frame.rotation / 90) % 2 == 1

    def release(self) -> None:
        if self._container is not None:
            self._container.close()
            self._container = None


class ImageSequenceCapture:
    """A video shipped as ordered images (data=frames), read like a ``cv2.VideoCapture``:
    grab() steps to the next image, retrieve() reads it (BGR, as OpenCV reads a camera), and
    ``frame_index`` holds each image's native index, from its file name, so a reader stamps
    frames with their own times and sees the gaps in the sampling."""

    def __init__(self, paths: list[Path], frame_index: np.ndarray, fps: float):
        self.paths, self.frame_index, self.fps = list(paths), np.asarray(frame_index), fps
        self._next_position = 0
        first = cv2.imread(str(self.paths[0]), cv2.IMREAD_COLOR) if self.paths else None
        self._size = (0, 0) if first is None else (first.shape[1], first.shape[0])

    def isOpened(self) -> bool:
        return bool(self.paths)

    def grab(self) -> bool:
        if self._next_position >= len(self.paths):
            return False
        self._next_position += 1
        return True

    def retrieve(self):
        path = self.paths[self._next_position - 1]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise AnomalyzooError("cannot read image (corrupt or unsupported)", path=path)
        return True, image

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_FPS:
            return float(self.fps)
        if prop == cv2.CAP_PROP_FRAME_COUNT:
            return float(len(self.paths))
        if prop in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT):
            return float(self._size[0] if prop == cv2.CAP_PROP_FRAME_WIDTH else self._size[1])
        raise ValueError(f"ImageSequenceCapture.get: property {prop} is not provided")

    def release(self) -> None:
        self._next_position = len(self.paths)


def open_video(path: Path, *, pyav: bool = False, key: str | None = None):
    """An opened capture of the file at ``path`` (PyAV's for preprocessing version 3, else
    OpenCV's), or one line naming the file (and ``key``)."""
    cap = PyAVCapture(path) if pyav else cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise AnomalyzooError(CANNOT_OPEN, path=path, key=key)
    return cap


def _open(path: Path, *, pyav: bool = False):
    require_regular_file(path, "video file")  # FFmpeg would wait forever on a FIFO
    return open_video(path, pyav=pyav)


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


def iter_frames(path: Path, stride: int = 1, *, pyav: bool = False) -> Iterator[tuple[int, object]]:
    """Yield ``(native frame index, frame)`` for every ``stride``-th frame: a BGR array from
    OpenCV, or with ``pyav`` the decoder's ``av.VideoFrame`` (preprocessing version 3).

    Skipped frames are only grabbed, not retrieved: grab() advances the decoder
    without the costly colour conversion and copy into a numpy array.
    """
    if stride < 1:
        raise AnomalyzooError(f"stride must be >= 1, got {stride}", key="data.stride")
    path = Path(path)
    cap = _open(path, pyav=pyav)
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

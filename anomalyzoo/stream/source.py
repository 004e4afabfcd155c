"""The frame source: a background thread decoding a video file, a folder of ordered images
(data=frames) or a camera into a bounded queue.

Decoding and resizing run here while the model runs on the main thread (cv2
releases the GIL), so the two overlap. In ``realtime`` mode the reader keeps
the source's pace and, when the queue is full because inference fell behind,
drops the frame and counts it; in ``offline`` mode it waits instead, so every
frame is scored.
"""
from __future__ import annotations

import math
import queue
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import av
import cv2
import numpy as np

from anomalyzoo.data.preprocess import (PREPROCESS_VERSION, checked_version, focus_measure,
                                        preprocess_frame, uses_pyav)
from anomalyzoo.data.clips import nominal_step
from anomalyzoo.data.video import ImageSequenceCapture, open_video
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import MIN_PACE_FPS
from anomalyzoo.runs.reading import require_regular_file
from anomalyzoo.decision.events import DEFAULT_FPS


@dataclass
class Frame:
    index: int          # native frame index in the source
    timestamp: float    # seconds: media time for files, since start for cameras
    captured: float     # time.perf_counter() when decoded, for latency
    image: np.ndarray   # uint8 RGB [S, S, 3], preprocessed as for training
    source: int = 0     # which of a multi-source stream's sources (stream/sources.py)
    # the decoded frame's native focus (preprocess.focus_measure, float32 as the frame cache
    # keeps it), for a model that reads it (models/focus.py); None: not measured
    focus: float | None = None


@dataclass
class End:
    """The last item: why the source stopped (``error`` is None for a clean end)."""
    error: AnomalyzooError | None = None
    source: int = 0


# OpenCV's own range: an index plus a backend's offset (CAP_V4L2 = 200 ... CAP_OBSENSOR = 2600)
MAX_CAMERA_INDEX = 9999


def camera_index(source) -> int | None:
    """An int-like source (``0``, ``"1"``) names a camera; anything else is a file path."""
    text = str(source).strip()
    # ASCII digits only: str.isdigit() takes '²', which int() then refuses with a traceback
    return int(text) if re.fullmatch(r"[+-]?[0-9]{1,18}", text) else None


def checked_camera(cam: int) -> int:
    """A camera index OpenCV can be handed: a negative one crashes it (a segfault in
    ``cv2.VideoCapture(-1)``), a huge one overflows its C int."""
    if not 0 <= cam <= MAX_CAMERA_INDEX:
        raise AnomalyzooError(f"a camera index is 0 to {MAX_CAMERA_INDEX} (0 is the first "
                              f"camera), got {cam}", key="source")
    return cam


def checked_pace(pace_fps) -> float | None:
    """``stream.pace_fps``: None (the file's own fps) or a finite rate >= MIN_PACE_FPS."""
    if pace_fps is None:
        return None
    if (isinstance(pace_fps, bool) or not isinstance(pace_fps, (int, float))
            or not math.isfinite(pace_fps) or pace_fps < MIN_PACE_FPS):
        raise AnomalyzooError(f"must be null (the file's fps) or a finite number of frames/s "
                              f">= {MIN_PACE_FPS}, got {pace_fps!r}: a slower replay would wait "
                              f"minutes or more for each frame", key="stream.pace_fps")
    return float(pace_fps)


def open_capture(source, *, pyav: bool = False, folder=None) -> tuple[cv2.VideoCapture,
                                                                       int | None,
                                                                       float | None, str]:
    """-> (capture, expected frame count or None, fps or None, a name for messages). A file is
    decoded by PyAV with ``pyav`` (preprocessing version 3, data/video.py); a camera always
    by OpenCV, to BGR. A folder of images is read by ``folder`` (data/sources/frames.py:
    folder -> its images in time order, their native indices and fps), which only
    data=frames gives: its ``data.fps`` is the rate the frame numbers count."""
    if source is None:
        raise AnomalyzooError("task=stream needs source=<video file or camera index>", key="source")
    cam = camera_index(source)
    if cam is not None:
        cap = cv2.VideoCapture(checked_camera(cam))
        if not cap.isOpened():
            raise AnomalyzooError(f"camera index {cam} cannot be opened (no such device, or it "
                                  f"is busy)", key="source")
        fps = cap.get(cv2.CAP_PROP_FPS)
        return cap, None, fps if fps > 0 else None, f"camera {cam}"
    path = Path(str(source)).expanduser()
    if path.is_dir():
        if folder is None:
            raise AnomalyzooError(f"{path} is a folder: a folder of images replays at data.fps, "
                                  f"which only data=frames sets (add data=frames data.fps=<the "
                                  f"rate the frame numbers count>)", key="source")
        seq = folder(path)
        return (ImageSequenceCapture(seq.paths, seq.frame_index, seq.fps), len(seq.paths),
                seq.fps, str(path))
    if path.is_char_device():  # /dev/video0: a camera is named by its index here
        raise AnomalyzooError("a device, not a video file; for a camera pass its index, "
                              "e.g. source=0", path=path, key="source")
    require_regular_file(path, "video file", "source")  # a FIFO would block the reader forever
    cap = open_video(path, pyav=pyav, key="source")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    fps = cap.get(cv2.CAP_PROP_FPS)
    return cap, count if count > 0 else None, fps if fps > 0 else None, str(path)


class FrameReader(threading.Thread):
    """Reads every ``stride``-th frame, preprocesses it (at the deployed model's
    ``preprocess_version``: the one it was trained on) and queues it. ``frames``: a queue
    shared with other readers (a multi-source stream, stream/sources.py), whose frames carry
    ``source_id``; else its own of ``queue_size``. ``slots``: this reader's share of a shared
    queue (a semaphore of ``queue_size``, released by whoever takes its frame out), so one
    source's burst never fills the others' room. ``folder``: how a folder of images is read
    (``open_capture``); its frames carry the indices of their file names, the stride counts
    images, and a realtime replay keeps the pace of those indices, gaps included.
    ``measure_focus``: each frame also carries its native focus, measured here on the decoded
    frame before the resize, as the frame cache measures it (set for a model that reads it;
    no cost to any other)."""

    def __init__(self, source, image_size: int, *, stride: int = 1, realtime: bool = False,
                 queue_size: int = 8, pace_fps: float | None = None,
                 preprocess_version: int = PREPROCESS_VERSION, source_id: int = 0,
                 frames: queue.Queue | None = None, slots: threading.Semaphore | None = None,
                 folder=None, measure_focus: bool = False):
        super().__init__(name=f"anomalyzoo-frame-reader-{source_id}", daemon=True)
        if stride < 1:
            raise AnomalyzooError(f"must be >= 1, got {stride}", key="stream.stride")
        self.preprocess_version = checked_version(preprocess_version)  # before the source opens
        pace_fps = checked_pace(pace_fps)
        self.cap, self.expected, fps, self.name = open_capture(
            source, pyav=uses_pyav(self.preprocess_version), folder=folder)
        # native index of each image of a frame sequence; a file's or camera's is its position
        self.frame_index = (self.cap.frame_index if isinstance(self.cap, ImageSequenceCapture)
                            else None)
        self.frame_size = (int(self.cap.get(cv2.CAP_PROP_FRAME_WIDTH)) or 854,
                           int(self.cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) or 480)  # native w, h
        self.is_camera = self.expected is None and camera_index(source) is not None
        self.fps = fps or DEFAULT_FPS
        self.image_size, self.stride, self.realtime = image_size, stride, realtime
        # a camera paces itself; a file replayed in realtime is paced to its fps (or pace_fps)
        self.pace = None if (not realtime or self.is_camera) else float(pace_fps or self.fps)
        self.queue: queue.Queue = frames if frames is not None else queue.Queue(
            maxsize=max(1, int(queue_size)))
        self.source_id, self.slots = source_id, slots
        self.measure_focus = measure_focus
        self.dropped = 0
        self.read = 0               # native frames read, scored or not
        self._stop_event = threading.Event()

    @property
    def frame_step(self) -> int:
        """Native frames between this reader's consecutive frames: the stride, or a frame
        sequence's nominal step at that stride (data/clips.py)."""
        if self.frame_index is None:
            return self.stride
        return nominal_step(self.frame_index[::self.stride])

    def _native(self, position: int) -> int:
        if self.frame_index is None:
            return position
        return int(self.frame_index[min(position, len(self.frame_index) - 1)])

    def stop(self, timeout: float = 2.0) -> None:
        """Stop reading and wait (up to ``timeout`` s, a camera's grab may hang) for the thread
        to release the source: a thread still inside the decoder when the process exits can
        abort it."""
        self._stop_event.set()
        if self.is_alive():
            self.join(timeout)

    def _put(self, item) -> None:
        """Wait for room in the queue, but never past stop(): nobody reads after it."""
        while not self._stop_event.is_set():
            try:
                self.queue.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def run(self) -> None:
        start = time.perf_counter()
        try:
            index = 0  # position in the source; its native index is _native(index)
            first = self._native(0)
            while not self._stop_event.is_set():
                if self.pace is not None:
                    delay = start + (self._native(index) - first) / self.pace - time.perf_counter()
                    if delay > 0 and self._stop_event.wait(delay):
                        break
                if not self.cap.grab():
                    self._finish(index)
                    return
                self.read = index + 1
                if index % self.stride == 0:
                    self._emit(self._native(index), start)
                index += 1
        except AnomalyzooError as exc:
            self._put(End(exc if exc.path else AnomalyzooError(exc.message, path=self.name,
                                                               key=exc.key or "source"),
                          self.source_id))
        except Exception as exc:  # noqa: BLE001 - a dead reader without End hangs the consumer
            self._put(End(AnomalyzooError(f"reading stopped: {type(exc).__name__}: {exc}",
                                          path=self.name, key="source"), self.source_id))
        finally:
            self.cap.release()

    def _emit(self, index: int, start: float) -> None:
        ok, decoded = self.cap.retrieve()
        if not ok:
            raise AnomalyzooError(f"frame {index} cannot be decoded", path=self.name, key="source")
        now = time.perf_counter()
        timestamp = now - start if self.is_camera else index / self.fps
        image = preprocess_frame(decoded, self.image_size, self.preprocess_version)
        focus = float(np.float32(focus_measure(decoded))) if self.measure_focus else None
        frame = Frame(index, timestamp, now, image, self.source_id, focus)
        if not self.realtime:
            if self._slot(wait=True):
                self._put(frame)  # offline: wait for the model, never drop
            return
        if not self._slot(wait=False):
            self.dropped += 1  # this source's share of a shared queue is full
            return
        try:
            self.queue.put_nowait(frame)
        except queue.Full:
            if self.slots is not None:
                self.slots.release()  # not queued after all: its share stays free
            self.dropped += 1  # the model fell behind the source: drop, do not lag

    def _slot(self, wait: bool) -> bool:
        """Room for one more frame of this source in a shared queue (always, in its own);
        waiting, never past stop()."""
        if self.slots is None:
            return True
        if not wait:
            return self.slots.acquire(blocking=False)
        while not self._stop_event.is_set():
            if self.slots.acquire(timeout=0.1):
                return True
        return False

    def _finish(self, index: int) -> None:
        if self.is_camera:
            self._put(End(AnomalyzooError(f"{self.name} stopped delivering frames after "
                                          f"{index}", key="source"), self.source_id))
        elif index == 0:
            self._put(End(AnomalyzooError("video has no decodable frames", path=self.name),
                          self.source_id))
        elif self.expected is not None and index < self.expected:
            self._put(End(AnomalyzooError(f"video broke off at frame {index} of "
                                          f"{self.expected}: truncated or corrupt",
                                          path=self.name), self.source_id))
        else:
            self._put(End(None, self.source_id))

    def batches(self, batch_size: int):
        """Yield lists of up to ``batch_size`` frames: the first waits, the rest are whatever is
        already queued, so a batch never adds latency. Ends with the source's End item."""
        return queued_batches(self.queue, batch_size)


def queued_batches(frames: queue.Queue, batch_size: int):
    """FrameReader.batches over any queue of Frame items ended by an End item."""
    while True:
        item = frames.get()
        batch = []
        while isinstance(item, Frame):
            batch.append(item)
            if len(batch) == batch_size:
                break
            try:
                item = frames.get_nowait()
            except queue.Empty:
                break
        if batch:
            yield batch
        if isinstance(item, End):
            yield item
            return


class SyntheticFeed(threading.Thread):
    """A FrameReader stand-in for measuring: decodes one JPEG of a ``frame_size`` picture
    over and over (decode + preprocess_frame, the reader thread's work) for ``seconds``.
    ``pace`` frames/s with drops when the queue is full (realtime), else as fast as the
    consumer takes them (offline). At a version whose video files PyAV decodes, PyAV's
    MJPEG decoder hands over its YUV frame, so the feed times that version's swscale path as
    the reader runs it on a file, not the BGR path a camera takes."""

    def __init__(self, image_size: int, frame_size: tuple[int, int], seconds: float, *,
                 pace: float | None = None, queue_size: int = 8,
                 preprocess_version: int = PREPROCESS_VERSION):
        super().__init__(name="anomalyzoo-synthetic-feed", daemon=True)
        w, h = frame_size
        rng = np.random.default_rng(0)  # smooth texture: JPEG-decodes like video content
        picture = cv2.resize(rng.integers(0, 256, (max(h // 8, 1), max(w // 8, 1), 3), np.uint8),
                             (w, h), interpolation=cv2.INTER_CUBIC)
        self.jpeg = cv2.imencode(".jpg", picture)[1]
        self.jpeg_bytes = self.jpeg.tobytes()
        self.image_size, self.seconds, self.pace = image_size, seconds, pace
        self.preprocess_version = checked_version(preprocess_version)
        self.queue: queue.Queue = queue.Queue(maxsize=max(1, int(queue_size)))
        self.dropped = 0

    def _decoded(self, decoder):
        """One decode of the JPEG: PyAV's frame when ``decoder`` is given, else OpenCV's BGR."""
        if decoder is None:
            return cv2.imdecode(self.jpeg, cv2.IMREAD_COLOR)
        frames = decoder.decode(av.Packet(self.jpeg_bytes))
        if len(frames) != 1:
            raise AnomalyzooError(f"PyAV's MJPEG decoder gave {len(frames)} frames for one JPEG")
        return frames[0]

    def run(self) -> None:
        try:
            self._feed()
        except Exception as exc:  # noqa: BLE001 - a dead feed without End hangs the probe
            self.queue.put(End(AnomalyzooError(f"the probe's frame feed stopped: "
                                               f"{type(exc).__name__}: {exc}", key="infer.path")))
            return
        self.queue.put(End())

    def _feed(self) -> None:
        decoder = None
        if uses_pyav(self.preprocess_version):
            decoder = av.CodecContext.create("mjpeg", "r")
            decoder.thread_count = 1  # as PyAVCapture decodes a file
        start, index = time.perf_counter(), 0
        while time.perf_counter() - start < self.seconds:
            if self.pace is not None:
                delay = start + index / self.pace - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            image = preprocess_frame(self._decoded(decoder), self.image_size,
                                     self.preprocess_version)
            frame = Frame(index, index / (self.pace or DEFAULT_FPS), time.perf_counter(), image)
            index += 1
            if self.pace is None:
                self.queue.put(frame)
                continue
            try:
                self.queue.put_nowait(frame)
            except queue.Full:
                self.dropped += 1

    def batches(self, batch_size: int):
        return queued_batches(self.queue, batch_size)

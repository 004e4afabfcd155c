"""Several sources in one stream: ``source=[left.mp4,right.mp4]`` or ``source=[0,1]``.

One FrameReader thread per source decodes into one shared queue, so the model (one
process, one copy) takes whatever frames of any source are ready as one batch. Each
reader keeps its own pace and counts its own drops; a frame says which source it came
from (``Frame.source``, the source's index in the list). The stream ends when every
source has ended, or at the first source that breaks (the others are stopped: a rig with
one camera gone is not the rig the model was meant to watch).
"""
from __future__ import annotations

import queue
import threading

from omegaconf import ListConfig

from anomalyzoo.data.preprocess import PREPROCESS_VERSION
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.stream.source import End, FrameReader, checked_pace, queued_batches

MAX_SOURCES = 16  # decoder threads on one machine's cores; more is a mistake in the list


def source_list(setting) -> list:
    """``source`` as a list of sources: one file or camera, or a list of them."""
    if isinstance(setting, (list, tuple, ListConfig)):
        sources = list(setting)
        if not sources:
            raise AnomalyzooError("an empty list of sources", key="source")
        if len(sources) > MAX_SOURCES:
            raise AnomalyzooError(f"{len(sources)} sources; at most {MAX_SOURCES} in one stream",
                                  key="source")
        for i, item in enumerate(sources):
            if item is None or isinstance(item, (list, tuple, ListConfig, dict)):
                raise AnomalyzooError(f"source {i} must be a video file or a camera index, got "
                                      f"{item!r}", key="source")
        return sources
    return [setting]


class MultiSource:
    """The stream's frames from one or more FrameReaders (their arguments as FrameReader's);
    quacks like one FrameReader (start, stop, batches, dropped, read, fps, frame_size)."""

    def __init__(self, sources: list, image_size: int, *, stride: int = 1,
                 realtime: bool = False, queue_size: int = 8, pace_fps: float | None = None,
                 preprocess_version: int = PREPROCESS_VERSION, folder=None,
                 measure_focus: bool = False):
        pace_fps = checked_pace(pace_fps)  # a setting of the stream, not of source i: said so
        share = max(1, int(queue_size))
        # one queue, each source's frames in it held to its own share (a semaphore the
        # reader takes and batches() gives back), and room for every source's End
        frames: queue.Queue = queue.Queue(maxsize=(share + 1) * len(sources))
        self.readers: list[FrameReader] = []
        try:
            for i, source in enumerate(sources):
                self.readers.append(FrameReader(source, image_size, stride=stride,
                                                realtime=realtime, queue_size=queue_size,
                                                pace_fps=pace_fps,
                                                preprocess_version=preprocess_version,
                                                source_id=i, frames=frames,
                                                slots=threading.Semaphore(share),
                                                measure_focus=measure_focus,
                                                folder=folder))
        except BaseException as exc:  # release the sources already open (cameras) on any failure
            for reader in self.readers:
                reader.cap.release()
            if len(sources) == 1 or not isinstance(exc, AnomalyzooError):
                raise
            raise AnomalyzooError(f"source {len(self.readers)}: {exc.message}", path=exc.path,
                                  line=exc.line, key=exc.key) from None
        self.queue = frames
        first = self.readers[0]
        self.frame_size, self.fps, self.is_camera = first.frame_size, first.fps, first.is_camera
        self.names = [r.name for r in self.readers]
        self.name = self.names[0] if len(self.names) == 1 else " + ".join(self.names)
        self.live = set(range(len(self.readers)))  # the sources that have not ended yet

    def __len__(self) -> int:
        return len(self.readers)

    @property
    def frame_step(self) -> int:
        """Native frames between a source's consecutive frames (FrameReader.frame_step): what a
        temporal model's ring buffer expects; the sources must agree on it."""
        steps = sorted({r.frame_step for r in self.readers})
        if len(steps) > 1:
            raise AnomalyzooError(f"the sources' frames lie {' or '.join(map(str, steps))} "
                                  f"native frames apart; stream sources sampled alike",
                                  key="source")
        return steps[0]

    @property
    def multi(self) -> bool:
        return len(self.readers) > 1

    @property
    def dropped(self) -> int:
        return sum(r.dropped for r in self.readers)

    @property
    def read(self) -> int:
        return sum(r.read for r in self.readers)

    def start(self) -> None:
        for reader in self.readers:
            reader.start()

    def stop(self, timeout: float = 2.0) -> None:
        for reader in self.readers:
            reader._stop_event.set()
        for reader in self.readers:
            reader.stop(timeout)

    def batches(self, batch_size: int):
        """Batches of up to ``batch_size`` ready frames of any source; one End at the end:
        the first source's error, or a clean End once every source has ended."""
        live = self.live
        while True:
            for item in queued_batches(self.queue, batch_size):
                if not isinstance(item, End):
                    for frame in item:  # out of the queue: its source may queue another
                        self.readers[frame.source].slots.release()
                    yield item
                    continue
                live.discard(item.source)
                if item.error is not None or not live:
                    yield item
                    return
                break  # queued_batches stops after an End: start it again for the rest

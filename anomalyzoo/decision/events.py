"""Hysteresis: per-frame labels -> anomaly events that one noisy frame cannot open or close.

An event opens after ``open_frames`` consecutive anomalous scored frames (it
starts at the first of them) and closes after ``close_frames`` consecutive
normal ones (it ends at the last anomalous frame before them). An event still
open when the stream stops closes at its last anomalous frame too, and says why
the stream stopped: the source ended, or the user interrupted it (Ctrl-C).
"""
from __future__ import annotations

from dataclasses import dataclass

from anomalyzoo.errors import AnomalyzooError
# why an event closes: events.csv's closed_by (runs/stream_files.py owns that file's format)
from anomalyzoo.runs.stream_files import END_OF_STREAM, INTERRUPTED, NORMAL_FRAMES

# seconds of a frame = native index / fps; a source that reports no fps is taken to run at this
# (the stream's reader and the offline event scoring assume the same)
DEFAULT_FPS = 25.0


@dataclass
class Event:
    event: int
    start_frame: int
    end_frame: int
    start_time: float
    end_time: float
    peak_frame: int
    peak_score: float
    frames: int = 0          # anomalous scored frames inside the event
    closed_by: str = ""      # one of CLOSED_BY
    source: int | str | None = None  # a multi-source stream's: the source's index, or JOINT

    def row(self) -> list:
        """events.csv's row; a multi-source stream's has the source as its last column."""
        row = [self.event, self.start_frame, self.end_frame, round(self.start_time, 4),
               round(self.end_time, 4), self.peak_frame, round(self.peak_score, 6),
               self.frames, self.closed_by]
        return row if self.source is None else row + [self.source]


class EventNumbers:
    """Event numbers shared by a stream's trackers: unique in its events.csv whatever the
    source (the dashboard finds an event's images by its number)."""

    def __init__(self):
        self.last = 0

    def next(self) -> int:
        self.last += 1
        return self.last


class EventTracker:
    """One sequence of labels -> its events; ``source`` tags them in a multi-source stream,
    ``numbers`` (shared by the stream's trackers) numbers them, else they count from 1."""

    def __init__(self, open_frames: int = 1, close_frames: int = 1, *,
                 source: int | str | None = None, numbers: EventNumbers | None = None):
        for key, value in (("stream.open_frames", open_frames), ("stream.close_frames", close_frames)):
            if int(value) < 1:
                raise AnomalyzooError(f"must be >= 1, got {value}", key=key)
        self.open_frames, self.close_frames = int(open_frames), int(close_frames)
        self.current: Event | None = None
        self.pending: list[tuple[int, float, float]] = []  # anomalous run not yet an event
        self.normal_run = 0
        self.count = 0  # this tracker's events so far
        self.source, self.numbers = source, numbers or EventNumbers()

    @property
    def active(self) -> bool:
        return self.current is not None

    def update(self, frame: int, time: float, label: int, score: float) -> Event | None:
        """Feed one scored frame; returns an event when this frame closes one."""
        if self.current is None:
            if not label:
                self.pending.clear()
                return None
            self.pending.append((frame, time, score))
            if len(self.pending) >= self.open_frames:
                self._open()
            return None
        if label:
            self.normal_run = 0
            self._extend(frame, time, score)
            return None
        self.normal_run += 1
        if self.normal_run >= self.close_frames:
            return self._close(NORMAL_FRAMES)
        return None

    def finish(self, closed_by: str = END_OF_STREAM) -> Event | None:
        """The stream stopped (``END_OF_STREAM`` or ``INTERRUPTED``): an open event closes at
        its last anomalous frame, saying so."""
        if closed_by not in (END_OF_STREAM, INTERRUPTED):
            raise ValueError(f"a stream stops by {END_OF_STREAM!r} or {INTERRUPTED!r}, "
                             f"not {closed_by!r}")
        return self._close(closed_by) if self.current is not None else None

    def _open(self) -> None:
        self.count += 1
        frame, time, score = self.pending[0]
        self.current = Event(self.numbers.next(), frame, frame, time, time, frame, score,
                             source=self.source)
        for frame, time, score in self.pending:
            self._extend(frame, time, score)
        self.pending.clear()
        self.normal_run = 0

    def _extend(self, frame: int, time: float, score: float) -> None:
        ev = self.current
        ev.end_frame, ev.end_time, ev.frames = frame, time, ev.frames + 1
        if score > ev.peak_score:
            ev.peak_frame, ev.peak_score = frame, score

    def _close(self, why: str) -> Event:
        event, self.current = self.current, None
        event.closed_by = why
        self.normal_run = 0
        return event

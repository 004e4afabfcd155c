"""The stream's decision logic, one frame at a time: fitted threshold -> smoothing -> events.

``Detector.step(frame, time, error)`` is pure of I/O and clocks: the same errors
give the same records and events, which is what the unit tests and the offline
event scoring rely on. ``stream/task.py`` is the wiring around it (source,
inference path, writers, console).
"""
from __future__ import annotations

from dataclasses import dataclass

from anomalyzoo.decision.events import END_OF_STREAM, Event, EventTracker
from anomalyzoo.decision.thresholds import ThresholdPolicy, video_scorer


@dataclass(frozen=True)
class Step:
    """One scored frame: the stream.jsonl fields, and the event this frame closed, if any."""

    frame: int
    time: float
    error: float
    score: float      # the policy's score: > 0 is anomalous
    smoothed: float
    label: int        # 1 when the smoothed score is > 0
    event: int | None  # the open event's number, None outside events
    closed: Event | None = None
    source: int | None = None  # a multi-source stream's source index

    def record(self) -> dict:
        """stream.jsonl's fields; a multi-source stream's say their source."""
        record = {"frame": self.frame, "time": round(self.time, 4), "error": round(self.error, 6),
                  "score": round(self.score, 6), "smoothed": round(self.smoothed, 6),
                  "label": self.label, "event": self.event}
        return record if self.source is None else {"source": self.source, **record}


def hysteresis(policy: ThresholdPolicy, open_frames, close_frames) -> tuple[int, int]:
    """The events' (open_frames, close_frames): the policy's own when it fitted them
    (``threshold=budget``), else the configured ``stream.*``. The offline event scoring and
    the stream both ask here, so they raise the same alarms."""
    own = policy.hysteresis()
    return own if own is not None else (int(open_frames), int(close_frames))


class Detector:
    """One source's decisions. ``tracker`` None: labels only, the events raised elsewhere
    (decision/joint.py, a multi-source stream's joint events)."""

    def __init__(self, policy: ThresholdPolicy, smoother, tracker: EventTracker | None,
                 source: int | None = None):
        self.policy, self.smoother, self.tracker, self.source = policy, smoother, tracker, source
        # one video: a sequential policy keeps its history here, a patient reference
        # (threshold.adapt_reference_s) its reference errors and shift, as offline
        self.score = video_scorer(policy)

    def step(self, frame: int, time: float, error: float) -> Step:
        score = float(self.score(error, time))
        smoothed = float(self.smoother(score))
        label = int(smoothed > 0)
        if self.tracker is None:
            return Step(frame, time, float(error), score, smoothed, label, None, None, self.source)
        # the event's peak is the raw score: smoothing decides, it does not rewrite the peak
        closed = self.tracker.update(frame, time, label, score)
        event = self.tracker.current.event if self.tracker.active else None
        return Step(frame, time, float(error), score, smoothed, label, event, closed, self.source)

    def finish(self, closed_by: str = END_OF_STREAM) -> Event | None:
        """The stream stopped, at its end or interrupted (``events.INTERRUPTED``): closes the
        open event at its last anomalous frame."""
        return None if self.tracker is None else self.tracker.finish(closed_by)

    @property
    def active(self) -> bool:
        return self.tracker is not None and self.tracker.active

    @property
    def events(self) -> int:
        return 0 if self.tracker is None else self.tracker.count

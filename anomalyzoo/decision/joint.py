"""``stream.events=joint``: one event stream for all of a multi-source stream's sources.

The sources' frames with one native index are one *rig frame* (the two views of a stereo
endoscope at one instant). A rig frame is anomalous when any source's frame is (its score
the highest of theirs), and one EventTracker over the rig frames raises the events, so an
anomaly seen by both cameras is one alarm, not two. Each source keeps its own threshold
state and smoothing (decision/detector.Detector without a tracker).

A rig frame is decided once every source still streaming has delivered a frame at or past
its index (a frame one source dropped is decided without it). Its sources' records are
held until then, so every stream.jsonl record carries the joint event it belongs to.
Offline every rig frame waits for all sources, so the events do not depend on which
decoder was faster. In realtime at most ``MAX_PENDING`` rig frames wait (a stalled source
delays the others no further); a frame that arrives after its rig frame was decided is
recorded with that rig frame's event and does not change it (the tracker sees each index
once, in order).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

from anomalyzoo.decision.detector import Step
from anomalyzoo.decision.events import END_OF_STREAM, Event, EventTracker

JOINT = "joint"      # events.csv's source of a joint event
MAX_PENDING = 64     # realtime: rig frames held back waiting for a slower source
LATE_MEMORY = 4 * MAX_PENDING  # decided rig frames whose event a late frame can still be given


@dataclass
class Held:
    """One source's scored frame, waiting for its rig frame to be decided."""
    step: Step
    latency_ms: float
    image: object = None   # what the observer is handed with it (None: no images wanted)
    recon: object = None


class JointEvents:
    def __init__(self, tracker: EventTracker, live: Callable[[], set[int]],
                 max_pending: int | None = MAX_PENDING):
        """``live``: the indices of the sources still streaming (stream/sources.MultiSource);
        ``max_pending``: None waits for every source (offline)."""
        self.tracker, self.live, self.max_pending = tracker, live, max_pending
        self.pending: dict[int, list[Held]] = {}
        self.latest: dict[int, int] = {}  # source -> the last native index it delivered
        self.decided: dict[int, int | None] = {}  # recent decided rig frames -> their event

    def add(self, held: Held) -> list[tuple[list[Held], Event | None]]:
        """One source's frame -> the rig frames now decided, oldest first: their frames (each
        step with its joint event) and the event that rig frame closed, if any."""
        step = held.step
        self.latest[step.source] = max(step.frame, self.latest.get(step.source, -1))
        if step.frame <= self.last_decided:  # decided without it: a late frame of a slow source
            held.step = replace(step, event=self.decided.get(step.frame))
            return [([held], None)]
        self.pending.setdefault(step.frame, []).append(held)
        waiting_on = [self.latest.get(s, -1) for s in self.live()]
        ready = min(waiting_on) if waiting_on else max(self.pending)
        out = []
        for index in sorted(self.pending):
            if index > ready and (self.max_pending is None or len(self.pending) <= self.max_pending):
                break
            out.append(self._decide(index))
        return out

    @property
    def last_decided(self) -> int:
        return next(reversed(self.decided), -1)

    def finish(self, closed_by: str = END_OF_STREAM) -> tuple[list[tuple[list[Held], Event | None]],
                                                             Event | None]:
        """The stream stopped: every held rig frame decided, then the open event closed."""
        decided = [self._decide(index) for index in sorted(self.pending)]
        return decided, self.tracker.finish(closed_by)

    def _decide(self, index: int) -> tuple[list[Held], Event | None]:
        frames = self.pending.pop(index)
        label = int(any(h.step.label for h in frames))
        score = max(h.step.score for h in frames)
        closed = self.tracker.update(index, min(h.step.time for h in frames), label, score)
        event = self.tracker.current.event if self.tracker.active else None
        for h in frames:
            h.step = replace(h.step, event=event)
        self.decided[index] = event  # decided in increasing order: the last key is the newest
        if len(self.decided) > LATE_MEMORY:
            del self.decided[next(iter(self.decided))]
        return frames, closed

    @property
    def active(self) -> bool:
        return self.tracker.active

    @property
    def events(self) -> int:
        return self.tracker.count

"""Watching a stream without steering it: what the live dashboard (and any other view) gets.

``stream/task.py`` calls these as frames are scored. An observer must return at
once (queue, drop, never block): the stream's pace is the model's, not the viewer's.
An observer that raises is switched off with one warning; scoring and the output
files go on.
"""
from __future__ import annotations

import numpy as np

from anomalyzoo.decision.detector import Step
from anomalyzoo.decision.events import Event


class StreamObserver:
    def started(self, info: dict) -> None:
        """Once, before the first frame: source, mode, model, infer path, threshold, stride..."""

    def wants_images(self, step: Step) -> bool:
        """Whether ``frame`` should receive this frame's images (thumbnails may be rate-limited)."""
        return False

    def frame(self, step: Step, latency_ms: float, image: np.ndarray | None,
              recon: np.ndarray | None) -> None:
        """Every scored frame; ``image``/``recon`` are uint8 ``[S, S, 3]`` when wants_images said so."""

    def event(self, event: Event) -> None:
        """An event that just closed (its start, end, peak frame and score)."""

    def status(self, status: dict) -> None:
        """After every batch: fps, frames scored and dropped, elapsed seconds, open event."""

    def finished(self, summary: dict) -> None:
        """Once, with what stream_summary.json holds; the source has stopped."""


class Guarded(StreamObserver):
    """Runs an observer; the first exception switches it off with a warning."""

    def __init__(self, inner: StreamObserver, log):
        self.inner, self.log, self.on = inner, log, True

    def _call(self, name: str, *args):
        if not self.on:
            return None
        try:
            return getattr(self.inner, name)(*args)
        except Exception as exc:  # noqa: BLE001 - a viewer must never stop the scoring
            self.on = False
            self.log.warning("stream observer %s failed in %s (%s); streaming on without it",
                             type(self.inner).__name__, name, exc)
            return None

    def started(self, info):
        self._call("started", info)

    def wants_images(self, step):
        return bool(self._call("wants_images", step))

    def frame(self, step, latency_ms, image, recon):
        self._call("frame", step, latency_ms, image, recon)

    def event(self, event):
        self._call("event", event)

    def status(self, status):
        self._call("status", status)

    def finished(self, summary):
        self._call("finished", summary)

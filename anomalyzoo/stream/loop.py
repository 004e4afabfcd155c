"""The stream's scoring loop: batches from a source, through a Predictor and the Detector.

One loop for every stream: ``task=stream`` runs it with its writer, dashboard and
console; the measuring ``auto`` (stream/auto_path.py, on a SyntheticFeed) and
benchmarks/inference_paths.py (on a real clip's FrameReader) run it with nothing
attached, so what they time is what the stream does.
"""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from typing import Callable, ContextManager

import numpy as np
import torch

from anomalyzoo.data.clips import CHANNELS, ClipBuffer, ClipSpec
from anomalyzoo.deploy.model import ERROR
from anomalyzoo.deploy.predictor import Predictor
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.decision.detector import Detector
from anomalyzoo.decision.events import Event
from anomalyzoo.decision.joint import Held, JointEvents
from anomalyzoo.stream.observer import StreamObserver
from anomalyzoo.stream.source import End


@dataclass
class Tally:
    """What a stream's summary reports, counted as frames go by: for the whole stream, and
    per source (``lane``) for a multi-source one."""

    scored: int = 0
    warming_up: int = 0    # frames before a temporal model's first full clip: no score, no label
    clip_gaps: int = 0     # of them, frames after a drop whose clip missed a dropped frame
    anomalous: int = 0
    batches: int = 0
    latencies: list = field(default_factory=list)  # ms from decode to scored, per frame
    model_s: float = 0.0                            # seconds spent in the Predictor
    started: float = field(default_factory=time.perf_counter)
    sources: dict = field(default_factory=dict)     # source index -> its own Tally

    def lane(self, source: int) -> "Tally":
        if source not in self.sources:
            self.sources[source] = Tally(started=self.started)
        return self.sources[source]

    def timings(self) -> dict:
        """fps, model fps (frames per second of scoring time), latency p50/p90 in ms."""
        lat, wall = self.latencies, time.perf_counter() - self.started
        if not lat:
            return {"frames": 0}
        return {"fps": len(lat) / max(wall, 1e-9), "model_fps": len(lat) / max(self.model_s, 1e-9),
                "p50_ms": float(np.percentile(lat, 50)), "p90_ms": float(np.percentile(lat, 90)),
                "frames": len(lat)}

    def latency_percentiles(self) -> dict:
        """stream_summary.json's latency_ms_p50 ... p99 (None before the first scored frame)."""
        lat = self.latencies
        return {f"latency_ms_p{q}": float(np.percentile(lat, q)) if lat else None
                for q in (50, 90, 95, 99)}


def to_uint8(recon: torch.Tensor) -> np.ndarray:
    """float ``[B, 3, S, S]`` in [0, 1] -> uint8 ``[B, S, S, 3]``."""
    return (recon.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()


def warming_up_record(frame, with_source: bool = False) -> dict:
    """stream.jsonl's line for a frame before the first full clip: marked, neither scored nor
    labelled (runs/stream_files.py reads it as such); a multi-source stream's says its source."""
    record = {"frame": frame.index, "time": round(frame.timestamp, 4), "warming_up": True,
              "error": None, "score": None, "smoothed": None, "label": None, "event": None}
    return {"source": frame.source, **record} if with_source else record


def score_stream(reader, predict: Predictor, detector: Detector | list[Detector],
                 batch_size: int, tally: Tally, *, clip: ClipSpec | None = None,
                 frame_step: int = 1, writer=None, observer: StreamObserver | None = None,
                 status: Callable[[dict, str, int], None] | None = None,
                 batch_guard: Callable[[], ContextManager] = contextlib.nullcontext,
                 joint: JointEvents | None = None) -> AnomalyzooError | None:
    """Score ``reader``'s batches until it ends; -> its error, or None at a clean end.

    ``detector``: the source's, or one per source of a multi-source stream (stream/sources.py;
    a frame goes to its ``Frame.source``'s), each with its own ring buffer and tally lane;
    ``joint`` (decision/joint.py): the sources' events raised jointly, their records held
    until their rig frame is decided.
    ``clip``: the clip the model scores, its stride in the reader's frames (default: the
    predictor's): a temporal model's frames pass through a ring buffer (data/clips.ClipBuffer;
    ``frame_step``: native frames between the reader's frames) and the first ``clip.span``
    are warming up: written as such, never scored or labelled; so is a frame whose clip
    would hold a frame the reader dropped.
    ``writer`` (stream/writers.StreamWriter) gets every frame and closed event, flushed after
    each batch; ``observer`` sees the scored ones too; ``status`` gets each batch's status, its state
    word and its last frame's index. ``batch_guard`` is entered around each batch (the
    stream's Ctrl-C: a batch is never cut in two)."""
    observer = observer or StreamObserver()
    detectors = detector if isinstance(detector, list) else [detector]
    rings = [ClipBuffer(clip or predict.clip, frame_step) for _ in detectors]

    for batch in reader.batches(batch_size):
        if isinstance(batch, End):
            return batch.error
        with batch_guard():
            clips = [rings[f.source].push(f.image, f.index) for f in batch]
            for frame in (f for f, c in zip(batch, clips) if c is None):
                lane = tally.lane(frame.source)
                gap = lane.scored > 0  # after the source's first clip: a drop's gap
                for counts in (tally, lane):
                    counts.warming_up += 1
                    counts.clip_gaps += gap
                if writer is not None:
                    writer.frame(warming_up_record(frame, len(detectors) > 1))
            batch = [f for f, c in zip(batch, clips) if c is not None]
            if not batch:  # the whole batch warmed the buffer up
                if writer is not None:
                    writer.flush()
                continue
            images = np.stack([c for c in clips if c is not None])
            t = time.perf_counter()
            if batch[0].focus is None:
                scored = predict.images(images)
            else:  # a model that reads it: each frame's (a clip's last) native focus
                scored = predict.images(images, focus=[f.focus for f in batch])
            done = time.perf_counter()
            tally.model_s += done - t
            recon_u8 = None
            for i, (frame, err) in enumerate(zip(batch, scored.errors[ERROR].tolist())):
                step = detectors[frame.source].step(frame.index, frame.timestamp, err)
                latency = (done - frame.captured) * 1e3
                lane = tally.lane(frame.source)
                for counts in (tally, lane):
                    counts.latencies.append(latency)
                    counts.anomalous += step.label
                    counts.scored += 1
                held = Held(step, latency)
                if observer.wants_images(step) and scored.recon is not None:
                    recon_u8 = to_uint8(scored.recon) if recon_u8 is None else recon_u8
                    held.image, held.recon = images[i][..., -CHANNELS:], recon_u8[i]
                if joint is None:
                    _emit(held, step.closed, writer, observer)
                    continue
                _emit_rig_frames(joint.add(held), writer, observer)
            tally.batches += 1
            if writer is not None:
                writer.flush()
            if status is not None:
                elapsed = time.perf_counter() - tally.started
                trackers = [joint.tracker] if joint is not None else \
                    [d.tracker for d in detectors if d.tracker is not None]
                # the open event's own number (numbered across sources), the newest if several
                open_events = [t.current.event for t in trackers if t.active]
                active, events = bool(open_events), max(open_events, default=None)
                state = f"ANOMALY (event {events})" if active else "normal"
                status({"fps": tally.scored / max(elapsed, 1e-9), "frames_scored": tally.scored,
                        "frames_dropped": reader.dropped, "elapsed_s": elapsed,
                        "frames_warming_up": tally.warming_up,
                        "latency_ms": tally.latencies[-1],
                        "event": events if active else None,
                        **({"sources": _lane_status(tally, reader)} if len(detectors) > 1 else {})},
                       state, batch[-1].index)
    return None


def _emit(held: Held, closed: Event | None, writer, observer: StreamObserver) -> None:
    """One scored frame (and the event it closed) to the files and the observer."""
    if closed is not None:
        _event(closed, writer, observer)
    if writer is not None:
        writer.frame({**held.step.record(), "latency_ms": round(held.latency_ms, 3)})
    observer.frame(held.step, held.latency_ms, held.image, held.recon)


def _emit_rig_frames(decided, writer, observer: StreamObserver) -> None:
    for frames, closed in decided:
        for j, held in enumerate(frames):
            _emit(held, closed if j == 0 else None, writer, observer)


def finish_stream(detectors: list[Detector], joint: JointEvents | None, closed_by: str,
                  writer=None, observer: StreamObserver | None = None) -> None:
    """The stream stopped (its end, an error or Ctrl-C: ``closed_by``): the frames a joint
    stream still holds are decided and written, then every open event closes."""
    observer = observer or StreamObserver()
    closed = [d.finish(closed_by) for d in detectors]
    if joint is not None:
        decided, last = joint.finish(closed_by)
        _emit_rig_frames(decided, writer, observer)
        closed.append(last)
    for event in (e for e in closed if e is not None):
        _event(event, writer, observer)


def _event(event: Event, writer, observer: StreamObserver) -> None:
    if writer is not None:
        writer.event(event)
    observer.event(event)


def _lane_status(tally: Tally, reader) -> list[dict]:
    """Each source's frames, drops and last latency, for a multi-source stream's status."""
    out = []
    for i, source in enumerate(reader.readers):
        lane = tally.sources.get(i)
        out.append({"source": i, "name": source.name, "frames_dropped": source.dropped,
                    "frames_scored": lane.scored if lane else 0,
                    "latency_ms": lane.latencies[-1] if lane and lane.latencies else None})
    return out

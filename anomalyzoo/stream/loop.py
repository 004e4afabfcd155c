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
from anomalyzoo.stream.detector import Detector
from anomalyzoo.stream.observer import StreamObserver
from anomalyzoo.stream.source import End


@dataclass
class Tally:
    """What a stream's summary reports, counted as frames go by."""

    scored: int = 0
    warming_up: int = 0    # frames before a temporal model's first full clip: no score, no label
    clip_gaps: int = 0     # of them, frames after a drop whose clip missed a dropped frame
    anomalous: int = 0
    batches: int = 0
    latencies: list = field(default_factory=list)  # ms from decode to scored, per frame
    model_s: float = 0.0                            # seconds spent in the Predictor
    started: float = field(default_factory=time.perf_counter)

    def timings(self) -> dict:
        """fps, model fps (frames per second of scoring time), latency p50/p90 in ms."""
        lat, wall = self.latencies, time.perf_counter() - self.started
        if not lat:
            return {"frames": 0}
        return {"fps": len(lat) / max(wall, 1e-9), "model_fps": len(lat) / max(self.model_s, 1e-9),
                "p50_ms": float(np.percentile(lat, 50)), "p90_ms": float(np.percentile(lat, 90)),
                "frames": len(lat)}


def to_uint8(recon: torch.Tensor) -> np.ndarray:
    """float ``[B, 3, S, S]`` in [0, 1] -> uint8 ``[B, S, S, 3]``."""
    return (recon.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).numpy()


def warming_up_record(frame) -> dict:
    """stream.jsonl's line for a frame before the first full clip: marked, neither scored nor
    labelled (runs/stream_files.py reads it as such)."""
    return {"frame": frame.index, "time": round(frame.timestamp, 4), "warming_up": True,
            "error": None, "score": None, "smoothed": None, "label": None, "event": None}


def score_stream(reader, predict: Predictor, detector: Detector, batch_size: int, tally: Tally,
                 *, clip: ClipSpec | None = None, frame_step: int = 1, writer=None,
                 observer: StreamObserver | None = None,
                 status: Callable[[dict, str, int], None] | None = None,
                 batch_guard: Callable[[], ContextManager] = contextlib.nullcontext
                 ) -> AnomalyzooError | None:
    """Score ``reader``'s batches until it ends; -> its error, or None at a clean end.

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
    ring = ClipBuffer(clip or predict.clip, frame_step)
    for batch in reader.batches(batch_size):
        if isinstance(batch, End):
            return batch.error
        with batch_guard():
            clips = [ring.push(f.image, f.index) for f in batch]
            for frame in (f for f, c in zip(batch, clips) if c is None):
                tally.warming_up += 1
                tally.clip_gaps += tally.scored > 0  # after the first clip: a drop's gap
                if writer is not None:
                    writer.frame(warming_up_record(frame))
            batch = [f for f, c in zip(batch, clips) if c is not None]
            if not batch:  # the whole batch warmed the buffer up
                if writer is not None:
                    writer.flush()
                continue
            images = np.stack([c for c in clips if c is not None])
            t = time.perf_counter()
            scored = predict.images(images)
            done = time.perf_counter()
            tally.model_s += done - t
            recon_u8 = None
            for i, (frame, err) in enumerate(zip(batch, scored.errors[ERROR].tolist())):
                step = detector.step(frame.index, frame.timestamp, err)
                if step.closed is not None:
                    if writer is not None:
                        writer.event(step.closed)
                    observer.event(step.closed)
                latency = (done - frame.captured) * 1e3
                tally.latencies.append(latency)
                if writer is not None:
                    writer.frame({**step.record(), "latency_ms": round(latency, 3)})
                tally.anomalous += step.label
                if observer.wants_images(step) and scored.recon is not None:
                    recon_u8 = to_uint8(scored.recon) if recon_u8 is None else recon_u8
                    observer.frame(step, latency, images[i][..., -CHANNELS:], recon_u8[i])
                else:
                    observer.frame(step, latency, None, None)
            tally.scored += len(batch)
            tally.batches += 1
            if writer is not None:
                writer.flush()
            if status is not None:
                elapsed = time.perf_counter() - tally.started
                state = f"ANOMALY (event {detector.events})" if detector.active else "normal"
                status({"fps": tally.scored / max(elapsed, 1e-9), "frames_scored": tally.scored,
                        "frames_dropped": reader.dropped, "elapsed_s": elapsed,
                        "frames_warming_up": tally.warming_up,
                        "latency_ms": tally.latencies[-1],
                        "event": detector.events if detector.active else None}, state, batch[-1].index)
    return None

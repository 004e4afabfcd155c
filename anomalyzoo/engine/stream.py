"""``task=stream``: score a video file or camera live, smooth in time, emit anomaly events.

    python -m anomalyzoo task=stream from_run=RUN_OR_EXPORT_DIR source=clip.mp4
    python -m anomalyzoo task=stream from_run=DIR source=0 stream.mode=realtime

Frames pass through the run's own preprocessing, score and fitted threshold,
so with ``stream.smoothing=none`` the per-frame labels equal the run's
test-stage predictions on the same video. Outputs (in the hydra run dir):
``stream.jsonl`` (one line per scored frame), ``events.csv`` and
``stream_summary.json``; the first two are flushed after every batch and
kept when the source breaks.
"""
from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig

from anomalyzoo.engine.export import load_deployed
from anomalyzoo.data.preprocess import to_input
from anomalyzoo.engine.infer_paths import build_predictor, resolve_path
from anomalyzoo.engine.rundir import require_from_run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import TASKS
from anomalyzoo.report.files import write_json
from anomalyzoo.stream.events import EventTracker
from anomalyzoo.stream.smoothing import build_smoother
from anomalyzoo.stream.source import End, FrameReader
from anomalyzoo.stream.writers import StreamWriter

log = logging.getLogger(__name__)
MODES = ("realtime", "offline")
SUMMARY_FILE = "stream_summary.json"


class ConsoleLine:
    """fps, latency and state: rewritten in place on a terminal, a log line every few s otherwise."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.every = 0.25 if self.tty else 5.0
        self.last = 0.0

    def update(self, text: str, final: bool = False) -> None:
        now = time.perf_counter()
        if not self.enabled or (now - self.last < self.every and not final):
            return
        self.last = now
        if self.tty:
            sys.stderr.write("\r" + text.ljust(100) + ("\n" if final else ""))
            sys.stderr.flush()
        else:
            log.info("%s", text)


def _check_mode(mode: str) -> str:
    if mode not in MODES:
        raise AnomalyzooError(f"unknown mode '{mode}'; available: {', '.join(MODES)}",
                              key="stream.mode")
    return mode


@TASKS.register("stream")
def stream(cfg: DictConfig) -> dict:
    """Stream ``source`` through the model of ``from_run`` (a run or an export directory)."""
    from_run = require_from_run(cfg, "stream", "run or export directory")
    sc = cfg.stream
    mode = _check_mode(str(sc.mode))
    smoother = build_smoother(str(sc.smoothing), int(sc.window), float(sc.alpha))
    tracker = EventTracker(int(sc.open_frames), int(sc.close_frames))
    model = load_deployed(from_run)
    stride = int(sc.stride) if sc.stride is not None else model.stride
    # open the source first: a missing camera or file fails before any model export or warm-up
    reader = FrameReader(cfg.source, model.image_size, stride=stride, realtime=mode == "realtime",
                         queue_size=int(sc.queue_size), pace_fps=sc.pace_fps)
    path_name = resolve_path(str(cfg.infer.path), model.precision)
    art = model.artifacts_for(path_name)
    art.threads = cfg.get("threads")  # one setting for torch and ONNX Runtime
    path_name, predict = build_predictor(path_name, art)
    batch_size = max(1, int(sc.batch_size))
    for n in sorted({1, batch_size}):  # warm up (compile, ORT allocation) before the clock starts
        predict(to_input(np.zeros((n, model.image_size, model.image_size, 3), np.uint8)))

    out = Path(cfg.run_dir)
    writer = StreamWriter(out)
    console = ConsoleLine(bool(sc.console))
    log.info("streaming %s (%s, stride %d) with %s from %s via infer.path=%s",
             reader.name, mode, stride, model.model_name, model.origin, path_name)
    scored, anomalous, events, latencies = 0, 0, 0, []
    error: AnomalyzooError | None = None
    t0 = time.perf_counter()
    reader.start()
    try:
        for batch in reader.batches(batch_size):
            if isinstance(batch, End):
                error = batch.error
                break
            errors = model.errors(predict, np.stack([f.image for f in batch]))
            scores = model.policy.score(errors)
            done = time.perf_counter()
            for frame, err, score in zip(batch, errors.tolist(), scores.tolist()):
                smoothed = smoother(score)
                label = int(smoothed > 0)
                closed = tracker.update(frame.index, frame.timestamp, label, score)
                if closed is not None:
                    writer.event(closed)
                    events += 1
                latency = (done - frame.captured) * 1e3
                latencies.append(latency)
                writer.frame({"frame": frame.index, "time": round(frame.timestamp, 4),
                              "error": round(err, 6), "score": round(score, 6),
                              "smoothed": round(smoothed, 6), "label": label,
                              "event": tracker.count if tracker.active else None,
                              "latency_ms": round(latency, 3)})
                anomalous += label
            scored += len(batch)
            writer.flush()
            fps = scored / max(time.perf_counter() - t0, 1e-9)
            state = f"ANOMALY (event {tracker.count})" if tracker.active else "normal"
            console.update(f"frame {batch[-1].index} | {fps:6.1f} fps | latency "
                           f"{latencies[-1]:6.1f} ms | dropped {reader.dropped} | {state}")
    finally:
        reader.stop()
        last = tracker.finish()
        if last is not None:
            writer.event(last)
            events += 1
        writer.flush()
        writer.close()
    wall = time.perf_counter() - t0
    summary = {
        "source": reader.name, "mode": mode, "infer_path": path_name, "model": model.model_name,
        "from": str(model.origin), "stride": stride, "batch_size": batch_size,
        "smoothing": str(sc.smoothing), "frames_read": reader.read, "frames_scored": scored,
        "frames_dropped": reader.dropped, "anomalous_frames": anomalous, "events": events,
        "wall_s": wall, "fps": scored / max(wall, 1e-9),
        "latency_ms_p50": float(np.median(latencies)) if latencies else None,
        "latency_ms_p95": float(np.percentile(latencies, 95)) if latencies else None,
        "completed": error is None, "error": None if error is None else str(error),
    }
    write_json(out / SUMMARY_FILE, summary)
    console.update(f"{scored} frames scored, {reader.dropped} dropped, {events} events, "
                   f"{summary['fps']:.1f} fps", final=True)
    if error is not None:
        log.error("stream stopped early; the %d frames scored so far are in %s",
                  scored, writer.frames_path)
        raise error
    log.info("run dir: %s", out)
    return summary

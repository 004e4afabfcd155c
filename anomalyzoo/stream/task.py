"""``task=stream``: score a video file or camera live, smooth in time, emit anomaly events.

    python -m anomalyzoo task=stream from_run=RUN_OR_EXPORT_DIR source=clip.mp4
    python -m anomalyzoo task=stream from_run=DIR source=0 stream.mode=realtime
    python -m anomalyzoo task=stream from_run=DIR 'source=[left.mp4,right.mp4]'

Several sources (stream/sources.py) share one process and one model, their ready frames
batched together; each has its own detector, ring buffer, drops and latency, and raises
its own events (``stream.events=per_source``) or one joint stream of events
(``stream.events=joint``, decision/joint.py). Their records say their source.

Frames pass through the run's own preprocessing, score and fitted threshold,
so with ``stream.smoothing=none`` the per-frame labels equal the run's
test-stage predictions on the same video. Outputs (in the hydra run dir):
``stream.jsonl`` (one line per scored frame), ``events.csv`` and
``stream_summary.json``; the first two are flushed after every batch and
kept when the source breaks.

Ctrl-C is how a camera stream ends: the batch being scored is finished and
written, an open event closes as ``interrupted``, the summary says
``"stopped_by": "interrupt"``, and the command exits 130 with one line.
"""
from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import torch
from omegaconf import DictConfig

from anomalyzoo.data.clips import ClipSpec, checked_span
from anomalyzoo.data.sources.frames import folder_reader
from anomalyzoo.deploy.member_paths import is_fused, member_pins, member_records
from anomalyzoo.deploy.model import ERROR, load_deployed, refuse_degenerate
from anomalyzoo.deploy.paths import AUTO, path_threads, resolve_path
from anomalyzoo.deploy.predictor import FrameScorerView, machine_device, predictor
from anomalyzoo.deploy.scorer_paths import refuse_focus_path
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import check_stream_batch, stream_threads
from anomalyzoo.registry import TASKS
from anomalyzoo.runs.layout import STREAM_SUMMARY as SUMMARY_FILE
from anomalyzoo.runs.owner import claim_run_dir, owns_run_dir
from anomalyzoo.runs.rundir import require_from_run
from anomalyzoo.runs.writing import write_json
from anomalyzoo.stream.auto_path import auto_path, fused_auto_path
from anomalyzoo.decision.detector import Detector, hysteresis
from anomalyzoo.decision.events import DEFAULT_FPS, END_OF_STREAM, EventNumbers, EventTracker, INTERRUPTED
from anomalyzoo.decision.joint import JOINT, MAX_PENDING, JointEvents
from anomalyzoo.stream.loop import Tally, finish_stream, score_stream
from anomalyzoo.stream.observer import Guarded, StreamObserver
from anomalyzoo.decision.smoothing import build_smoother
from anomalyzoo.stream.sources import MultiSource, source_list
from anomalyzoo.stream.writers import StreamWriter
from anomalyzoo.decision.thresholds import FORCE_DEGENERATE, describe

log = logging.getLogger(__name__)
MODES = ("realtime", "offline")


class StreamInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped the stream cleanly, its files complete; the message says where they are.

    A KeyboardInterrupt, so that what catches errors (a sweep recording a failed run, an
    observer's guard) lets it through, and the CLI prints it as one line with exit 130."""


class _CtrlC:
    """SIGINT as a clean stop. While a batch is scored and written, Ctrl-C only marks the
    stop, taken after that batch: the files, the detector and the tally then end on one
    frame. While the stream waits for a frame it stops at once. A second Ctrl-C changes
    nothing. Installed only over Python's own handler in the main thread, so a caller's
    handler, or SIGINT ignored by a shell, stays as it is."""

    def __init__(self):
        self.requested = self.deferring = self._installed = False

    def __enter__(self) -> "_CtrlC":
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            signal.signal(signal.SIGINT, self._handle)
            self._installed = True
        return self

    def __exit__(self, *exc) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, signal.default_int_handler)

    def _handle(self, signum, frame) -> None:
        if self.requested:
            return
        self.requested = True
        if not self.deferring:
            raise KeyboardInterrupt

    def hold(self) -> None:
        """Ctrl-C changes nothing from here on: the scoring loop has ended, and closing the
        files and writing the summary is what a stop would do anyway."""
        self.deferring = True

    @contextmanager
    def batch(self):
        """A batch that Ctrl-C does not cut in two."""
        self.deferring = True
        try:
            yield
        finally:
            self.deferring = False
        if self.requested:
            raise KeyboardInterrupt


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


EVENT_MODES = ("per_source", "joint")


def _events_mode(sc: DictConfig) -> str:
    mode = str(sc.get("events", "per_source"))
    if mode not in EVENT_MODES:
        raise AnomalyzooError(f"unknown mode '{mode}'; available: {', '.join(EVENT_MODES)}",
                              key="stream.events")
    return mode


def _tracker(sc: DictConfig, policy, source, numbers: EventNumbers) -> EventTracker:
    # a policy that fitted its own hysteresis (threshold=budget) keeps it: its alarm rate needs it
    return EventTracker(*hysteresis(policy, sc.open_frames, sc.close_frames), source=source,
                        numbers=numbers)


def _detectors(sc: DictConfig, policy, n_sources: int, realtime: bool, events_mode: str,
               live) -> tuple[list[Detector], JointEvents | None]:
    """One Detector per source (its threshold state, smoothing and, per source, events);
    ``stream.events=joint`` with several sources: one JointEvents raises the events.
    ``live``: the sources still streaming (MultiSource.live), asked only once frames flow."""
    numbers = EventNumbers()  # one numbering: an event's number is unique in the stream
    multi = n_sources > 1
    joint = events_mode == "joint" and multi

    def smoother():
        return build_smoother(str(sc.smoothing), int(sc.window), float(sc.alpha))

    detectors = [Detector(policy, smoother(),
                          None if joint else _tracker(sc, policy, i if multi else None, numbers),
                          i if multi else None) for i in range(n_sources)]
    if not joint:
        return detectors, None
    # offline every rig frame waits for all sources: the events never depend on decode speed
    return detectors, JointEvents(_tracker(sc, policy, JOINT, numbers), live,
                                  MAX_PENDING if realtime else None)


# batch 16 reaches batch 64's per-frame speed (docs/benchmarks.md, "Every path on the AMX Xeon":
# its b16 and b64 columns)
OFFLINE_BATCH = 16


def _batch_size(setting, mode: str, sources: int = 1) -> int:
    """``auto``: in realtime one frame per source (the views of one instant together; a
    larger batch would add latency), OFFLINE_BATCH offline. A batch takes the frames already
    decoded and never waits for more, so it fills only when the model lags."""
    if setting is None or str(setting) == "auto":
        return sources if mode == "realtime" else max(OFFLINE_BATCH, sources)
    try:
        value = int(setting)
    except (TypeError, ValueError):
        value = 0
    if value < 1:
        raise AnomalyzooError(f"must be auto or an integer >= 1, got {setting!r}", key="stream.batch_size")
    return value


def _predictor(cfg: DictConfig, model, batch_size: int, frame_size: tuple[int, int] = (854, 480),
               fps: float = DEFAULT_FPS, sources: int = 1):
    """-> (its Predictor, warmed up (compile, ORT allocation) before the clock starts, how
    ``auto`` chose its path or None). ``auto`` on a CPU measures (stream/auto_path.py);
    elsewhere, and for a model that scores frames from its run directory (which has no ONNX
    graph to measure without exporting one first), it is the reference path; a fused model's
    auto measures each member (stream/auto_path.fused_auto_path). Several
    sources are probed as one feed at their summed rate: the load the model will see."""
    sc = cfg.stream
    # one `threads` setting for torch and ONNX Runtime; unset, torch paths leave the decode
    # thread a core and ONNX Runtime keeps its own (non-spinning) pool: path_threads
    threads = cfg.get("threads")
    path, auto = str(cfg.infer.path), None
    pins = cfg.infer.get("members")
    fused = is_fused(model.artifacts)
    measurable = not (model.scores_frames and model.artifacts.onnx_file is None)
    # a fused model's members are measured one by one, each on its own network (ONNX graphs
    # exported on first use), from its run directory as from its export
    if path == AUTO and not torch.cuda.is_available() and fused:
        path, predict, auto = fused_auto_path(model, threads=threads, batch_size=batch_size,
                                              pins=pins)
    elif fused or pins is not None:  # pins for a model that is not fused: one line, here
        predict = predictor(replace(model.artifacts_for(path), threads=stream_threads(threads)),
                            model.precision, path, {ERROR: model.score_fn}, members=pins)
    elif path == AUTO and not torch.cuda.is_available() and measurable:
        path, predict, auto = auto_path(
            model, threads=threads, batch_size=batch_size, realtime=str(sc.mode) == "realtime",
            pace=float(sc.pace_fps or fps) * sources, budget_ms=_budget(sc.get("latency_budget_ms")),
            queue_size=int(sc.queue_size) * sources, frame_size=frame_size)
    else:  # auto: the reference path (deploy/paths.resolve_path); threads follow its library
        # (bf16_features read for auto only: a named graph path never loads an export's weights)
        named = resolve_path(path, model.precision, machine_device(), model.artifacts.onnx_only,
                             scores_frames=model.scores_frames,
                             bf16_features=path == AUTO and model.bf16_features)
        predict = model.predictor(path, path_threads(threads, named))
    predict.warm_up(model.image_size, (1, batch_size))
    return predict, auto


def stream_clip(model, stride: int) -> ClipSpec:
    """The model's clip with its stride counted in the stream's frames: a clip's frames lie
    ``clip.stride * model.stride`` native frames apart, as in training, whatever
    ``stream.stride`` is; refused when that is not a whole number of streamed frames."""
    clip = model.clip
    native = clip.stride * model.stride
    if not clip.temporal:
        return clip
    if native % stride:
        raise AnomalyzooError(f"the model's clip frames lie {native} native frames apart "
                              f"(model.clip.stride {clip.stride} x data.stride {model.stride}); "
                              f"stream.stride={stride} does not divide that", key="stream.stride")
    return checked_span(ClipSpec(clip.length, native // stride), "stream.stride", "streamed frames")


def _deploy_threshold(model, forced) -> None:
    """The fitted threshold the stream labels frames with, logged with the file it came from;
    one that flags every frame or none (thresholds.degenerate) is refused unless ``forced``."""
    refuse_degenerate(model, forced)
    name = model.threshold.get("name")
    if model.degenerate:
        log.warning("deploying threshold=%s, which %s, as %s=true asks", name, model.degenerate,
                    FORCE_DEGENERATE)
    log.info("deploying %s from %s", describe(model.threshold), model.threshold_from)


def _map_scale(threshold: dict) -> float | None:
    """The anomaly map value shown at full heat: the threshold's high bound, when it has one."""
    high = threshold.get("high")
    return float(high) if isinstance(high, (int, float)) and high > 0 else None


def _budget(setting) -> float | None:
    if setting is None:
        return None
    try:
        value = float(setting)
    except (TypeError, ValueError):
        value = -1.0
    if value <= 0:
        raise AnomalyzooError(f"must be a positive number of ms or null, got {setting!r}",
                              key="stream.latency_budget_ms")
    return value


def _observer(cfg: DictConfig, out: Path) -> StreamObserver:
    """The live dashboard when ``stream.dashboard=true``, else a silent observer."""
    sc = cfg.stream
    if not sc.get("dashboard"):
        return StreamObserver()
    try:
        from anomalyzoo.dashboard.live import LiveDashboard
    except ImportError as exc:
        raise AnomalyzooError(f"the dashboard needs `pip install anomalyzoo[dashboard]` "
                              f"({exc})", key="stream.dashboard") from None
    return Guarded(LiveDashboard(host=str(sc.dashboard_host), port=int(sc.dashboard_port),
                                 run_dir=out), log)


@TASKS.register("stream")
@owns_run_dir
def stream(cfg: DictConfig) -> dict:
    """Stream ``source`` through the model of ``from_run`` (a run or an export directory)."""
    from_run = require_from_run(cfg, "stream", "run or export directory")
    sc = cfg.stream
    mode = _check_mode(str(sc.mode))
    model = load_deployed(from_run, focus_frames=True)  # the readers measure it (below)
    # on its torch path only: refused before the run dir is claimed (a fused model's focus
    # member stays on eager whatever the path: deploy/member_paths.py)
    if model.reads_focus and not is_fused(model.artifacts):
        refuse_focus_path(str(cfg.infer.path), model.model_name)
    _deploy_threshold(model, sc.get("allow_degenerate_threshold", False))
    model.cache_calibration_in(cfg.data.cache_dir)  # an int8 path quantized here, as task=export
    events_mode = _events_mode(sc)
    stride = int(sc.stride) if sc.stride is not None else model.stride
    clip = stream_clip(model, stride)
    sources = source_list(cfg.source)
    batch_size = _batch_size(sc.batch_size, mode, len(sources))
    check_stream_batch(batch_size, model.image_size, clip.length)  # at the run's own frame size
    # open the source first: a missing camera or file fails before any model export or warm-up;
    # offline, the queue holds a full batch or two, so the model can take whole batches
    queue_size = int(sc.queue_size) if mode == "realtime" else max(int(sc.queue_size), 2 * batch_size)
    # the detectors' settings are checked before any source is opened (a camera held open)
    detectors, joint = _detectors(sc, model.policy, len(sources), mode == "realtime",
                                  events_mode, lambda: reader.live)
    reader = MultiSource(sources, model.image_size, stride=stride,
                         realtime=mode == "realtime", queue_size=queue_size, pace_fps=sc.pace_fps,
                         preprocess_version=model.preprocess_version,
                         folder=folder_reader(cfg.data),  # a folder of images: data=frames
                         measure_focus=model.reads_focus)  # model=focus: only then measured
    # never into another run's or stream's directory; claimed before auto's timing probe
    out = claim_run_dir(cfg.run_dir, "stream")
    predict, auto = _predictor(cfg, model, batch_size, reader.frame_size, reader.fps, len(reader))
    path_name, member_list = predict.path, predict.member_paths
    if sc.get("dashboard") and model.scores_frames:  # its anomaly map beside each frame
        predict = FrameScorerView(predict, model.image_size, _map_scale(model.threshold))

    # the dashboard (its extra, its port) before the first file: a refused one leaves no run
    observer = _observer(cfg, out)
    writer = StreamWriter(out, with_source=reader.multi)
    console = ConsoleLine(bool(sc.console))
    log.info("streaming %s (%s, stride %d) with %s from %s via infer.path=%s",
             reader.name, mode, stride, model.model_name, model.origin, path_name)
    observer.started({"source": reader.name, "sources": reader.names,
                      "events_mode": events_mode if reader.multi else None, "mode": mode, "infer_path": path_name,
                      "model": model.model_name, "from": str(model.origin), "stride": stride,
                      "score": model.score_cfg.get("name"), "threshold": model.threshold,
                      "image_size": model.image_size, "view": predict.view})
    stopped_by, error = None, None
    with _CtrlC() as ctrl_c:
        tally = Tally()
        reader.start()

        def status(status: dict, state: str, frame: int) -> None:
            observer.status(status)
            console.update(f"frame {frame} | {status['fps']:6.1f} fps | latency "
                           f"{status['latency_ms']:6.1f} ms | dropped {reader.dropped} | {state}")

        try:
            error = score_stream(reader, predict, detectors, batch_size, tally, clip=clip,
                                 frame_step=reader.frame_step, writer=writer, observer=observer,
                                 status=status, batch_guard=ctrl_c.batch, joint=joint)
            stopped_by = "end" if error is None else "error"
        except KeyboardInterrupt:  # Ctrl-C: the way to stop a camera, a clean stop
            stopped_by = "interrupt"
            log.warning("stream interrupted (Ctrl-C) after %d frames", tally.scored)
        finally:  # Ctrl-C, a broken source or a crash: the frames and events so far stay whole
            ctrl_c.hold()  # until the summary is written
            reader.stop()
            finish_stream(detectors, joint, INTERRUPTED if stopped_by == "interrupt" else END_OF_STREAM,
                          writer, observer)
            writer.flush()
            writer.close()
        events = joint.events if joint is not None else sum(d.events for d in detectors)
        summary = _summary(cfg, reader, mode, path_name, model, stride, clip, batch_size, tally,
                           detectors, events, events_mode, time.perf_counter() - tally.started,
                           auto, stopped_by, error, member_list)
        write_json(out / SUMMARY_FILE, summary)
    observer.finished(summary)
    console.update(f"{tally.scored} frames scored, {reader.dropped} dropped, "
                   f"{events} events, {summary['fps']:.1f} fps", final=True)
    if stopped_by == "interrupt":
        raise StreamInterrupted(f"stream stopped by Ctrl-C after {tally.scored} frames; "
                                f"{writer.frames_path.name}, {writer.events_path.name} and "
                                f"{SUMMARY_FILE} are complete in {out}")
    if error is not None:
        log.error("stream stopped early; the %d frames scored so far are in %s",
                  tally.scored, writer.frames_path)
        raise error
    log.info("run dir: %s", out)
    return summary


def _summary(cfg: DictConfig, reader: MultiSource, mode: str, path_name: str, model, stride: int,
             clip: ClipSpec, batch_size: int, tally: Tally, detectors: list[Detector], events: int,
             events_mode: str, wall: float, auto, stopped_by: str,
             error: AnomalyzooError | None, member_list: list[str] | None = None) -> dict:
    """What stream_summary.json holds: the whole stream's counts, and each source's."""
    return {
        "source": reader.name, "sources": _per_source(reader, tally, detectors),
        "events_mode": events_mode if reader.multi else "per_source", "mode": mode, "infer_path": path_name, "model": model.model_name,
        "from": str(model.origin), "stride": stride, "batch_size": batch_size,
        "preprocess_version": model.preprocess_version,  # the frames' (data/preprocess.py)
        "mean_batch": tally.scored / max(tally.batches, 1),
        "threads": path_threads(cfg.get("threads"), path_name) or "onnxruntime default",
        "smoothing": str(cfg.stream.smoothing), "frames_read": reader.read,
        "frames_scored": tally.scored, "frames_dropped": reader.dropped,
        # a temporal model's clip (data/clips.py), stride in streamed frames, and the frames
        # before its first full clip: marked in stream.jsonl, neither scored nor labelled
        "clip": {**model.clip.as_dict(), "stride_in_stream_frames": clip.stride},
        "frames_warming_up": tally.warming_up,
        "frames_without_clip_after_drops": tally.clip_gaps,  # included in frames_warming_up
        "anomalous_frames": tally.anomalous, "events": events, "wall_s": wall,
        "fps": tally.scored / max(wall, 1e-9), **tally.latency_percentiles(),
        # the source's end, its error, or Ctrl-C ("interrupt"): only the first is complete
        "completed": stopped_by == "end", "stopped_by": stopped_by,
        "error": None if error is None else str(error),
        "infer_auto": auto,  # infer.path=auto: the candidates measured, the prunes, the choice
        "member_paths": _member_paths(cfg, model, auto, member_list),
    }


def _member_paths(cfg: DictConfig, model, auto, paths: list[str] | None) -> list[dict] | None:
    """A fused model's members: each one's path, whether infer.members pinned it, and what
    auto measured (deploy/member_paths.py); None for any other model."""
    if paths is None:
        return None
    if auto is not None and "member_paths" in auto:
        return auto["member_paths"]
    fused = model.artifacts.network()
    return member_records(fused, paths, member_pins(fused, cfg.infer.get("members")))


def _per_source(reader: MultiSource, tally: Tally, detectors: list[Detector]) -> list[dict]:
    """stream_summary.json's ``sources``: each source's frames, drops, events and latency (a
    joint stream's events are the whole stream's, not a source's)."""
    out = []
    for i, (source, detector) in enumerate(zip(reader.readers, detectors)):
        lane = tally.lane(i)
        out.append({"source": i, "name": source.name, "frames_read": source.read,
                    "frames_scored": lane.scored, "frames_dropped": source.dropped,
                    "frames_warming_up": lane.warming_up, "anomalous_frames": lane.anomalous,
                    "events": detector.events, **lane.latency_percentiles()})
    return out

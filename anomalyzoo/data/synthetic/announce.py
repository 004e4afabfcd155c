"""The line said before a synthetic copy's first frame: what is generated, where, about how long.

``announce`` is said by the writer, right before it renders; ``announce_first_use`` lets the
command line say it seconds after it starts, before the training stack's imports and checks
(several seconds more) run ahead of the generator. Either says it once per copy and process.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

from anomalyzoo.errors import AnomalyzooError

from .params import resolve, video_frames

log = logging.getLogger(__name__)

# One worker's CPU time per frame (render + mp4v write) per megapixel of frame, and the CPU
# time a worker process takes to start (its imports): CPU time, not wall time, so that the
# estimate is what idle cores take whatever else ran beside the measurement. Both are what
# `python benchmarks/synthetic_rate.py` prints (its docstring says how it measures them).
SECONDS_PER_MEGAPIXEL_FRAME = 0.0247
WORKER_START_S = 2.6

_said: set[str] = set()


def cores() -> int:
    """The cores this process may run on, as ``anomalyzoo.hardware.cores`` counts them
    (that module imports torch; this one imports none of its own)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def worker_count(workers: int | None, videos: int) -> int:
    """How many processes render ``videos`` videos (``workers`` None: one per core)."""
    return max(1, min(workers or os.cpu_count() or 1, videos))


def estimate_s(cfg: dict) -> float:
    """About how long rendering a resolved ``cfg`` takes on idle cores like the benchmark's:
    its CPU time shared by the workers, as many at once as there are cores."""
    frames = video_frames(cfg)
    workers = worker_count(cfg["workers"], len(frames))
    cpu = sum(frames) * cfg["width"] * cfg["height"] / 1e6 * SECONDS_PER_MEGAPIXEL_FRAME
    return cpu / min(workers, cores()) + (WORKER_START_S if workers > 1 else 0.0)


def announce(layout: str, root: Path, cfg: dict) -> None:
    """Log what rendering a resolved ``cfg`` into ``root`` writes and about how long it takes;
    said once per ``root`` in this process."""
    if str(root) in _said:
        return
    _said.add(str(root))
    frames = video_frames(cfg)
    workers = worker_count(cfg["workers"], len(frames))
    log.info("synthetic %s: generating %d videos (%d frames, %dx%d) into %s, once (later runs "
             "reuse it): about %.0f s with %d worker process%s on idle cores%s", layout,
             len(frames), sum(frames), cfg["width"], cfg["height"], root, estimate_s(cfg),
             workers, "" if workers == 1 else "es", _busy_note())


def _busy_note() -> str:
    """What the estimate leaves out: the other work on the cores now, where it fills them."""
    try:
        load = os.getloadavg()[0]
    except OSError:  # not available here
        return ""
    have = cores()
    return f" (the load average is {load:.1f} on {have} cores now: longer)" if load > have else ""


def announce_first_use(data_cfg: DictConfig) -> None:
    """Announce the synthetic copy ``data_cfg`` reads (``data.root`` null) when it does not exist
    yet. Anything wrong in the config is left for the task to report, with its key."""
    from anomalyzoo.data.sources.roots import SYNTHETIC_LAYOUTS, synthetic_params, synthetic_root

    try:
        layout = data_cfg.get("name")
        if data_cfg.get("root") is not None or layout not in SYNTHETIC_LAYOUTS:
            return
        root = synthetic_root(data_cfg, layout)
        if root.is_dir():
            return
        cfg = resolve(layout, synthetic_params(data_cfg))
    except (AnomalyzooError, OmegaConfBaseException, OSError, TypeError, ValueError):
        return
    announce(layout, root, cfg)

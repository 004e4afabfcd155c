"""Writing a dataset to disk: layouts, annotation files, atomic publish.

Each video is an independent job (its own seed), rendered in parallel child
interpreters (see worker.py); the parent writes the annotation files from what the workers
report, into a temporary sibling directory that is renamed into place last, under a
lock that makes concurrent first-use runs share one copy. Jobs and results cross the
process boundary as JSON, never pickles (docs/security.md).
"""
from __future__ import annotations

import csv
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from anomalyzoo.data.progress import Progress
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.reading import parse_json, read_text
from anomalyzoo.runs.writing import exclusive_lock, make_dir

from .announce import announce, worker_count
from .anomalies import Span
from .params import copy_identity, video_frames
from .render import STYLES, Scene
from .schedule import (assign_types, place_sparse_spans, place_spans,
                       sparse_events_per_video, spans_per_video)
from .workflow import TOOLS

log = logging.getLogger(__name__)

LAYOUT_SEED = {"cholec80": 80, "saras": 5}
# A worker reports its frames on stdout every this many (and at each video's end), one line
# each, prefixed so that stray library output there is never taken for progress.
PROGRESS_EVERY = 25
PROGRESS_PREFIX = "anomalyzoo-progress "


@dataclass(frozen=True)
class VideoJob:
    name: str                     # video id as written in anomalies.csv
    path: str                     # relative to the dataset root
    seed: tuple[int, ...]
    style: str
    frame_size: tuple[int, int]
    fps: float
    n_frames: int
    spans: tuple[Span, ...]
    intensity: float

    @classmethod
    def from_json(cls, d: dict) -> "VideoJob":
        return cls(**{**d, "seed": tuple(d["seed"]), "frame_size": tuple(d["frame_size"]),
                      "spans": tuple(Span(**span) for span in d["spans"])})


@dataclass(frozen=True)
class VideoResult:
    phases: list[tuple[str, int, int]]
    tools: list[frozenset[str]]   # visible tools, one entry per frame

    def to_json(self) -> dict:
        return {"phases": [[str(p), int(a), int(b)] for p, a, b in self.phases],
                "tools": [sorted(t) for t in self.tools]}

    @classmethod
    def from_json(cls, d: dict) -> "VideoResult":
        return cls([tuple(p) for p in d["phases"]], [frozenset(t) for t in d["tools"]])


def render_job(job: VideoJob, root: str,
               on_frames: Callable[[int], None] = lambda n: None) -> VideoResult:
    """Render and write one video; ``on_frames(n)``: n more frames written."""
    scene = Scene(job.seed, STYLES[job.style], job.frame_size, job.fps, job.n_frames,
                  list(job.spans), job.intensity)
    path = Path(root) / job.path
    make_dir(path.parent)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), job.fps, job.frame_size)
    if not writer.isOpened():
        raise AnomalyzooError("cv2.VideoWriter could not open an mp4v stream", path=path)
    tools = []
    try:
        for frame in scene.frames():
            writer.write(frame.image)
            tools.append(frame.tools)
            if len(tools) % PROGRESS_EVERY == 0:
                on_frames(PROGRESS_EVERY)
    finally:
        writer.release()
    on_frames(len(tools) % PROGRESS_EVERY)
    return VideoResult(scene.phases, tools)


def render_all(jobs: list[VideoJob], root: Path, workers: int | None,
               progress: Progress) -> list[VideoResult]:
    workers = worker_count(workers, len(jobs))
    if workers <= 1:
        return [render_job(job, str(root), progress.advance) for job in jobs]
    # Deal the longest videos out first so the batches take about equally long.
    order = sorted(range(len(jobs)), key=lambda k: -jobs[k].n_frames)
    batches = [order[b::workers] for b in range(workers)]
    with ThreadPoolExecutor(workers) as pool:
        done = list(pool.map(lambda batch: _render_in_child([jobs[k] for k in batch], root,
                                                            progress), batches))
    results: list[VideoResult] = [None] * len(jobs)  # type: ignore[list-item]
    for batch, batch_results in zip(batches, done):
        for k, result in zip(batch, batch_results):
            results[k] = result
    return results


def _render_in_child(jobs: list[VideoJob], root: Path, progress: Progress) -> list[VideoResult]:
    # JSON, not pickle, both ways: the results file could then change at most some labels,
    # never run code. It sits in a directory only this user can enter (mkdtemp: mode 0700,
    # an unpredictable name), not in the shared data cache, so no one else can plant it.
    # The child's stdout carries only its progress; its stderr goes to a file there, so
    # neither pipe can fill up while the other is read.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    with tempfile.TemporaryDirectory(prefix="anomalyzoo-worker-") as private:
        result_path = Path(private) / "results.json"
        payload = {"jobs": [asdict(job) for job in jobs], "root": str(root),
                   "results": str(result_path)}
        with open(Path(private) / "stderr.txt", "w+b") as err:
            child = subprocess.Popen([sys.executable, "-m", "anomalyzoo.data.synthetic.worker"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err,
                                     env=env)
            with child:
                try:
                    child.stdin.write(json.dumps(payload).encode())
                    child.stdin.close()
                    for line in child.stdout:
                        progress.advance(_progress_frames(line))
                except BaseException:  # as subprocess.run does: no render left running
                    child.kill()
                    raise
            if child.returncode != 0:
                err.seek(0)
                raise RuntimeError("synthetic video worker failed:\n"
                                   + err.read().decode(errors="replace")[-2000:])
        return [VideoResult.from_json(r) for r in parse_json(read_text(result_path))]


def _progress_frames(line: bytes) -> int:
    """The frame count a worker's progress line reports; 0 for any other line."""
    text = line.decode(errors="replace")
    count = text[len(PROGRESS_PREFIX):].strip() if text.startswith(PROGRESS_PREFIX) else ""
    return int(count) if count.isdigit() else 0


def plan_jobs(layout: str, cfg: dict) -> list[VideoJob]:
    rng = np.random.default_rng(np.random.SeedSequence([cfg["seed"], LAYOUT_SEED[layout]]))
    sparse = cfg["schedule"] == "sparse"
    fps = float(cfg["fps"])
    per_video = (sparse_events_per_video(cfg["test_frames"] / fps, cfg["gap_s"], cfg["durations_s"])
                 if sparse else spans_per_video(cfg["test_frames"]))
    test_types = assign_types(rng, cfg["types"], cfg["test_videos"], per_video)
    size = (cfg["width"], cfg["height"])
    jobs = []
    n_normal = cfg["normal_videos"]
    for index, n in enumerate(video_frames(cfg)):
        test = index >= n_normal
        if layout == "cholec80":
            name = f"video{index + 1:02d}"
            path = f"videos/{name}.mp4"
        else:
            name = f"test_{index - n_normal + 1:02d}" if test else f"clip_{index + 1:02d}"
            path = f"{'test' if test else 'train'}/{name}.mp4"
        spans: tuple[Span, ...] = ()
        if test and sparse:
            spans = tuple(place_sparse_spans(rng, n, fps, test_types[index - n_normal],
                                             cfg["gap_s"], cfg["durations_s"]))
        elif test:
            spans = tuple(place_spans(rng, n, test_types[index - n_normal]))
        jobs.append(VideoJob(name, path, (cfg["seed"], LAYOUT_SEED[layout], index), layout, size,
                             fps, n, spans, float(cfg["intensity"])))
    return jobs


def write_annotations(layout: str, root: Path, jobs: list[VideoJob], results: list[VideoResult],
                      fps: float) -> None:
    with open(root / "anomalies.csv", "w", newline="") as f:
        out = csv.writer(f, lineterminator="\n")
        out.writerow(["video", "start_frame", "end_frame", "type"])
        for job in jobs:
            for span in job.spans:
                out.writerow([job.name, span.start, span.end, span.type])
    if layout != "cholec80":
        return
    make_dir(root / "phase_annotations")
    make_dir(root / "tool_annotations")
    tool_step = max(1, int(round(fps)))  # Cholec80 labels tools at 1 fps
    for job, result in zip(jobs, results):
        rows = ["Frame\tPhase"]
        for phase, first, last in result.phases:
            rows += [f"{i}\t{phase}" for i in range(first, last + 1)]
        (root / "phase_annotations" / f"{job.name}-phase.txt").write_text("\n".join(rows) + "\n")
        rows = ["Frame\t" + "\t".join(TOOLS)]
        for i in range(0, job.n_frames, tool_step):
            rows.append(f"{i}\t" + "\t".join(str(int(t in result.tools[i])) for t in TOOLS))
        (root / "tool_annotations" / f"{job.name}-tool.txt").write_text("\n".join(rows) + "\n")


MARKER = ".anomalyzoo-synthetic.json"  # what generated this copy; written last


def _is_copy_of(root: Path, layout: str, cfg: dict) -> bool:
    """``root`` is a complete copy with exactly these parameters (its marker says so)."""
    try:
        return (root / MARKER).read_text() == copy_identity(layout, cfg)
    except (OSError, UnicodeDecodeError):
        return False


def write_dataset(layout: str, root: Path, cfg: dict) -> Path:
    """Render into a staging sibling and rename it onto ``root``, one process at a time.

    Concurrent callers for one ``root`` (a sweep's first runs on a fresh cache)
    queue on a lock beside it. The first renders and publishes; the others then
    find ``root`` complete (it appears in one rename) and return it, as they would
    a copy that existed before they started. They are expected to pass the same
    parameters: the synthetic copy's directory name is a hash of them.
    """
    if _is_copy_of(root, layout, cfg):  # published by a concurrent run after our caller looked
        log.info("synthetic dataset %s was generated by a concurrent run; using it", root)
        return root
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise AnomalyzooError("already exists and is not empty; refusing to overwrite it", path=root)
    make_dir(root.parent)
    with exclusive_lock(root.parent / f".{root.name}.lock"):
        if _is_copy_of(root, layout, cfg):
            log.info("synthetic dataset %s was generated by a concurrent run; using it", root)
            return root
        if root.is_dir() and any(root.iterdir()):
            raise AnomalyzooError("already exists and is not empty; refusing to overwrite it",
                                  path=root)
        staging = root.parent / f".{root.name}.tmp-{os.getpid()}"
        shutil.rmtree(staging, ignore_errors=True)  # debris of an earlier crash with our pid
        make_dir(staging)
        try:
            jobs = plan_jobs(layout, cfg)
            frames = sum(j.n_frames for j in jobs)
            announce(layout, root, cfg)  # before the first frame: generating takes a while
            with Progress(frames, "frame", f"synthetic {layout}") as bar:
                results = render_all(jobs, staging, cfg["workers"], bar)
            write_annotations(layout, staging, jobs, results, cfg["fps"])
            (staging / MARKER).write_text(copy_identity(layout, cfg))  # last: the copy is complete
            if root.exists():
                root.rmdir()  # empty (checked above); os.replace needs it gone or empty
            os.replace(staging, root)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
    # the plan's frames: every one was written, or no copy was published (the bar only
    # counts what the workers' stdout reported)
    log.info("synthetic %s: generated %d videos (%d frames) in %.0f s -> %s", layout, len(jobs),
             frames, bar.seconds, root)
    return root

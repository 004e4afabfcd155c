"""What a frame costs after it is decoded: preprocessing versions 1, 2 and 3, and threaded decode.

    python benchmarks/preprocess_profile.py [--frames 60] [--rounds 9] [--busy]

Writes one synthetic video per resolution (720p, 1080p, 4K; the generator's frames rendered
at 480x270 and upscaled, the camera drifting), H.264 with /usr/bin/ffmpeg's libx264 when it
has one, else OpenCV's mp4v (the output says which). Then, per frame:
  * decode alone: cv2.VideoCapture.read() to BGR, OpenCV's default FFmpeg threads (versions
    1 and 2), and PyAV's decoder to its own YUV frame, 1 thread (version 3; data/video.py);
  * colour conversion alone (BGR->RGB at size^2, as versions 1 and 2 do it);
  * preprocess_frame versions 1 and 2 on OpenCV's BGR frames, and version 3 on PyAV's
    frames of the same video, at sizes 64 and 128, on decoded frames held in memory (no
    decoder thread runs meanwhile), with OpenCV's own thread pool at its default and at 1
    thread (version 3's swscale call always runs on 1 thread);
  * how far versions 2 and 3 are from version 1 on those frames (grey levels, max / mean);
  * decode + preprocess, the reader thread's whole work, per version, each with its decoder,
    and what version 3 adds in the reader (decode + v3 less PyAV's decode alone, per round:
    there the frame is still warm in cache from the decoder);
  * a host probe: a fixed pure-Python loop, ms per call. Shared cloud cores change speed
    within minutes (a busy hyperthread sibling, the host's clock; docs/benchmarks.md has a
    host that does);
    the probe's range over the rounds shows how far it moved during the run;
  * version 3 by host state: for --state-seconds per resolution and size, short chunks of
    PyAV decode, v3 and decode + v3 in turn, each between two host probes. A chunk counts
    as "full speed" when both its probes are within 1.25x of the run's fastest probe, as
    "slowed" when both are 1.6x or more, and is left out otherwise (the host changed
    between them, or both fell between the bounds), so each state's medians come from
    chunks that ran wholly in it. "Full speed" is relative to this run's fastest probe
    (printed): a run slowed throughout would call its chunks full speed, so compare that
    probe across runs (docs/benchmarks.md gives its full-speed range on one host). Probes are
    timed on the wall clock, chunks in core time: a chunk whose process was descheduled
    reads slowed though its core time did not change.
Every measurement of one resolution and size runs once per round, in turn, for --rounds
rounds, so a change in the host's speed falls on all of them alike; cells are medians over
rounds. Decode timings include opening the file, spread over --frames.
Wall-ms (perf_counter) and core-ms (process_time: every thread of the process, OpenCV's
pool and FFmpeg's decoder threads included; on 2 cores the reader shares them with the model).
The last table decodes with OpenCV at FFmpeg's 1 and 2 threads and OpenCV's default
(cv2.CAP_PROP_N_THREADS) and with PyAV at 1 and 2, and with --busy beside a process spinning
on one core, the stand-in for the model: does threaded decode pay on 2 cores?
"""
from __future__ import annotations

import argparse
import itertools
import multiprocessing
import os
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import av
import cv2
import numpy as np

from anomalyzoo.data.preprocess import PREPROCESS_VERSIONS, preprocess_frame, uses_pyav
from anomalyzoo.data.synthetic.render import STYLES, Scene
from anomalyzoo.hardware import cores, cpu_has_bf16
from common.measure import cpu_name, matmul_rates

RESOLUTIONS = {"720p": (1280, 720), "1080p": (1920, 1080), "4K": (3840, 2160)}
SIZES = (64, 128)
FPS = 25.0
HELD = 12  # decoded frames kept in memory per resolution (a 4K frame is 25 MB)
FFMPEG = "/usr/bin/ffmpeg"


def has_libx264() -> bool:
    if not Path(FFMPEG).is_file():
        return False
    encoders = subprocess.run([FFMPEG, "-hide_banner", "-encoders"], capture_output=True, text=True)
    return "libx264" in encoders.stdout


def scene_frames(n: int) -> list[np.ndarray]:
    """The generator's frames at 480x270, one scene, camera drift included."""
    scene = Scene((0,), STYLES["cholec80"], (480, 270), FPS, n, [], 1.0)
    return [f.image for f in scene.frames()]


def write_video(path: Path, frames: list[np.ndarray], size: tuple[int, int], h264: bool) -> None:
    w, h = size
    big = (cv2.resize(f, (w, h), interpolation=cv2.INTER_CUBIC) for f in frames)
    if h264:
        cmd = [FFMPEG, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24",
               "-s", f"{w}x{h}", "-r", str(FPS), "-i", "-", "-c:v", "libx264", "-preset",
               "veryfast", "-pix_fmt", "yuv420p", str(path)]
        with subprocess.Popen(cmd, stdin=subprocess.PIPE) as proc:
            for frame in big:
                proc.stdin.write(frame.tobytes())
            proc.stdin.close()
        if proc.returncode:
            raise SystemExit(f"ffmpeg failed ({proc.returncode}) writing {path}")
        return
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (w, h))
    for frame in big:
        writer.write(frame)
    writer.release()


def interleaved(runs: dict, rounds: int) -> dict[str, list[tuple[float, float]]]:
    """Each of ``runs`` (name -> (fn, items); fn(items) -> items done) once per round, in
    turn; -> per name, each round's (wall-ms, core-ms) per item."""
    out = {name: [] for name in runs}
    for _ in range(rounds):
        for name, (fn, items) in runs.items():
            wall, cpu = time.perf_counter(), time.process_time()
            n = fn(items)
            out[name].append(((time.perf_counter() - wall) / n * 1e3,
                              (time.process_time() - cpu) / n * 1e3))
    return out


def medians(samples: list[tuple[float, float]]) -> tuple[float, float]:
    return (statistics.median(s[0] for s in samples), statistics.median(s[1] for s in samples))


def per_frame(fn, items, repeats: int) -> tuple[float, float]:
    """(wall-ms, core-ms) per item of ``fn`` over ``items``, medians over ``repeats`` passes."""
    return medians(interleaved({"only": (fn, items)}, repeats)["only"])


def probe(_=None) -> int:
    """A fixed amount of pure-Python work: its time tracks the core's speed, nothing else."""
    total = 0
    for i in range(200_000):
        total += i
    return 1


def with_threads(threads: int, fn):
    """``fn`` with OpenCV's pool at ``threads`` while it runs."""
    def run(items):
        before = cv2.getNumThreads()
        cv2.setNumThreads(threads)
        try:
            return fn(items)
        finally:
            cv2.setNumThreads(before)
    return run


def decode_all(path: Path, threads: int | None = None, keep: list | None = None,
               then=None) -> int:
    """Read every frame (``then(bgr)`` each); -> frames read. ``threads``: FFmpeg's, None: default."""
    params = [] if threads is None else [cv2.CAP_PROP_N_THREADS, threads]
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, params)
    n = 0
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        n += 1
        if then is not None:
            then(bgr)
        if keep is not None and len(keep) < HELD:
            keep.append(bgr)
    cap.release()
    return n


def decode_all_pyav(path: Path, threads: int = 1, keep: list | None = None, then=None) -> int:
    """decode_all with PyAV's decoder (preprocessing version 3's), frames left in its format."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.codec_context.thread_count = threads
        n = 0
        for frame in container.decode(stream):
            n += 1
            if then is not None:
                then(frame)
            if keep is not None and len(keep) < HELD:
                keep.append(frame)
    return n


def decoder(version: int):
    return decode_all_pyav if uses_pyav(version) else decode_all


def distance(a: list[np.ndarray], b: list[np.ndarray]) -> tuple[int, float]:
    diff = np.abs(np.stack(a).astype(int) - np.stack(b))
    return int(diff.max()), float(diff.mean())


def each(fn):
    def run(frames):
        for f in frames:
            fn(f)
        return len(frames)
    return run


def decode_speed(path: Path, threads, pyav: bool, busy: bool, repeats: int):
    """Decode alone at FFmpeg's ``threads`` (None: OpenCV's default), with ``busy`` beside a
    process spinning on one core."""
    run = (lambda p: decode_all_pyav(p, threads)) if pyav else (lambda p: decode_all(p, threads))
    if not busy:
        return per_frame(run, path, repeats)
    stop = multiprocessing.Event()
    spinner = multiprocessing.Process(target=spin, args=(stop,), daemon=True)
    spinner.start()
    try:
        return per_frame(run, path, repeats)
    finally:
        stop.set()
        spinner.join()


def spin(stop) -> None:
    while not stop.is_set():
        pass


def print_criterion(criterion, rounds: int) -> None:
    """Version 3 against the <= 1 core-ms goal: its rounds, and the host's speed in them."""
    print(f"\n### Version 3 after decode, core-ms per frame, over {rounds} rounds\n")
    print("In the reader: decode + v3 less decode alone, per round (the frame still warm from "
          "the decoder; a difference of two noisy totals). Host probe: the fixed Python loop's "
          "time in the same rounds; its range shows how far the host's speed moved meanwhile.\n")
    print("| video | size | PyAV decode alone | v3, median [min, max] | v3 in the reader "
          "| host probe, ms [min, max] |")
    print("|---|---|---|---|---|---|")
    for name, s, got in criterion:
        v3 = [c for _, c in got[3, 1]]
        speed = [c for _, c in got["probe"]]
        added = [t - d for (_, t), (_, d) in zip(got["total", 3], got["decode pyav"])]
        print(f"| {name} | {s} | {medians(got['decode pyav'])[1]:.2f} "
              f"| {statistics.median(v3):.2f} [{min(v3):.2f}, {max(v3):.2f}] "
              f"| {statistics.median(added):.2f} "
              f"| {statistics.median(speed):.1f} [{min(speed):.1f}, {max(speed):.1f}] |")


FULL_SPEED, SLOWED = 1.25, 1.6  # probe time against the run's fastest: the two states' bounds
# frames per bracketed chunk: a few milliseconds at 720p, a fraction of a second at 4K,
# short enough that most chunks run in one host state (the table counts the rest)
CHUNK = 6


def timed_probe() -> float:
    wall = time.perf_counter()
    probe()
    return (time.perf_counter() - wall) * 1e3


def pyav_chunks(path: Path, then=None):
    """Endless chunks of CHUNK frames from PyAV's decoder (1 thread), reopening the file at
    its end: each ``next()`` decodes one chunk, applying ``then`` to each frame."""
    while True:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.codec_context.thread_count = 1
            n = 0
            for frame in container.decode(stream):
                if then is not None:
                    then(frame)
                n += 1
                if n == CHUNK:
                    yield n
                    n = 0
            if n:
                yield n


def held_chunks(held: list, then):
    """Endless chunks of CHUNK frames held in memory, ``then`` applied to each."""
    for i in itertools.cycle(range(0, len(held), CHUNK)):
        chunk = held[i:i + CHUNK]
        for frame in chunk:
            then(frame)
        yield len(chunk)


def by_host_state(path: Path, held: list, size: int, seconds: float) -> list[tuple]:
    """(probe before, probe after, what, core-ms per frame) for chunks of decode, v3 and
    decode + v3, in turn, for ``seconds``."""
    runs = {"decode": pyav_chunks(path),
            "v3": held_chunks(held, lambda f: preprocess_frame(f, size, 3)),
            "decode + v3": pyav_chunks(path, then=lambda f: preprocess_frame(f, size, 3))}
    out, end = [], time.perf_counter() + seconds
    try:
        while time.perf_counter() < end:
            for what, chunks in runs.items():
                before = timed_probe()
                cpu = time.process_time()
                n = next(chunks)
                cost = (time.process_time() - cpu) / n * 1e3
                out.append((before, timed_probe(), what, cost))
    finally:
        for chunks in runs.values():
            chunks.close()  # closes the decoders' open files
    return out


def print_host_states(states, seconds: float) -> None:
    """Version 3 and decode alone, each in the host's full-speed and slowed states."""
    fastest = min(min(a, b) for _, _, samples in states for a, b, _, _ in samples)
    print(f"\n### Version 3 by host state, core-ms per frame ({seconds:.0f} s per row)\n")
    print(f"Chunks of {CHUNK} frames, each between two host probes. Full speed: both probes "
          f"within {FULL_SPEED}x of the run's fastest ({fastest:.1f} ms); slowed: both "
          f"{SLOWED}x or more; other chunks (across a change, or between the bounds) are left "
          f"out. In the reader: decode + v3 less decode alone, medians of the state's chunks. "
          f"n: chunks of the state, the fewest of the three measurements; left out: chunks "
          f"of all three measurements together.\n")
    print("| video | size | host state | n | probe, ms | PyAV decode alone | v3 "
          "| v3 in the reader | left out, of all chunks |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, s, samples in states:
        between = sum(1 for a, b, _, _ in samples
                      if max(a, b) > FULL_SPEED * fastest and min(a, b) < SLOWED * fastest)
        left_out = f"{between} of {len(samples)}"
        for state, keep in (("full speed", lambda a, b: max(a, b) <= FULL_SPEED * fastest),
                            ("slowed", lambda a, b: min(a, b) >= SLOWED * fastest)):
            got = {w: [c for a, b, what, c in samples if what == w and keep(a, b)]
                   for w in ("decode", "v3", "decode + v3")}
            probes = [x for a, b, _, _ in samples if keep(a, b) for x in (a, b)]
            n = min(len(v) for v in got.values())
            if n == 0:
                print(f"| {name} | {s} | {state} | 0 | | | | | {left_out} |")
                continue
            med = {w: statistics.median(v) for w, v in got.items()}
            print(f"| {name} | {s} | {state} | {n} | {statistics.median(probes):.1f} "
                  f"| {med['decode']:.2f} | {med['v3']:.2f} "
                  f"| {med['decode + v3'] - med['decode']:.2f} | {left_out} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60, help="frames per video")
    parser.add_argument("--rounds", "--repeats", type=int, default=9,
                        help="interleaved rounds (and passes of the thread-count table)")
    parser.add_argument("--state-seconds", type=float, default=20.0,
                        help="seconds per resolution and size for the host-state table (0: none)")
    parser.add_argument("--busy", action="store_true",
                        help="also decode beside a process spinning on one core")
    args = parser.parse_args()
    h264 = has_libx264()
    default_threads = cv2.getNumThreads()
    print(f"CPU: {cpu_name()}, {cores()} cores; OpenCV {cv2.__version__}, "
          f"cv2.getNumThreads() = {default_threads}; load average before: "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    rates = matmul_rates(0.5, cpu_has_bf16())
    print(f"matmul in this run: fp32 2048^3 {rates['fp32']:.0f} GFLOP/s, bf16 {rates['bf16_n']}^3 "
          f"{rates['bf16']:.0f} GFLOP/s ({'native' if cpu_has_bf16() else 'emulated'} bf16)")
    codec = ("H.264 (ffmpeg libx264, veryfast, yuv420p)" if h264
             else f"mp4v (OpenCV's writer: no libx264 at {FFMPEG})")
    print(f"videos: {codec}, {args.frames} frames each, medians of {args.rounds} interleaved "
          f"rounds\n")
    frames = scene_frames(args.frames)
    tmp = Path(tempfile.mkdtemp(prefix="preprocess_profile_"))
    rows, decode_rows, criterion, states = [], [], [], []
    try:
        for name, size in RESOLUTIONS.items():
            path = tmp / f"{name}.mp4"
            write_video(path, frames, size, h264)
            held = {"bgr": [], "pyav": []}
            decode_all(path, keep=held["bgr"])
            decode_all_pyav(path, keep=held["pyav"])
            for s in SIZES:
                small = [cv2.resize(f, (s, s), interpolation=cv2.INTER_AREA) for f in held["bgr"]]
                runs = {"decode bgr": (decode_all, path), "decode pyav": (decode_all_pyav, path),
                        "cvt": (each(lambda f: cv2.cvtColor(f, cv2.COLOR_BGR2RGB)), small),
                        "probe": (probe, None)}
                images = {}
                for v in PREPROCESS_VERSIONS:
                    kept = held["pyav" if uses_pyav(v) else "bgr"]
                    prepare = each(lambda f, v=v: preprocess_frame(f, s, v))
                    for threads in (default_threads, 1) if not uses_pyav(v) else (1,):
                        runs[v, threads] = (with_threads(threads, prepare), kept)
                    runs["total", v] = (lambda p, v=v: decoder(v)(
                        p, then=lambda f: preprocess_frame(f, s, v)), path)
                    images[v] = [preprocess_frame(f, s, v) for f in kept]
                got = interleaved(runs, args.rounds)
                cost = {k: medians(got[k]) for k in runs}
                apart = {v: distance(images[v], images[1]) for v in PREPROCESS_VERSIONS}
                rows.append((name, size, s, cost, apart))
                criterion.append((name, s, got))
                if args.state_seconds > 0:
                    states.append((name, s, by_host_state(path, held["pyav"], s,
                                                          args.state_seconds)))
            for threads in (1, 2, None):
                for pyav in (False, True):
                    if pyav and threads is None:
                        continue
                    for busy in (False, True) if args.busy else (False,):
                        decode_rows.append((name, "PyAV" if pyav else "OpenCV", threads, busy,
                                            decode_speed(path, threads, pyav, busy, args.rounds)))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    t = default_threads
    print("### Per frame after decode (ms; wall / core)\n")
    print("Versions 1 and 2 take OpenCV's BGR frame, version 3 PyAV's YUV frame of the same video. "
          "Apart: the version against version 1, grey levels, max / mean.\n")
    print(f"| video | size | decode, OpenCV to BGR | decode, PyAV to YUV | BGR->RGB at size² "
          f"| v1 ({t} cv2 threads) | v2 ({t} cv2 threads) | v1 (1 thread) | v2 (1 thread) "
          f"| v3 (1 thread) | v2 apart | v3 apart | decode + v1 | decode + v2 | decode + v3 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    def cell(x):
        return f"{x[0]:.2f} / {x[1]:.2f}"
    for name, (w, h), s, cost, apart in rows:
        print(f"| {name} {w}×{h} | {s} | {cell(cost['decode bgr'])} | {cell(cost['decode pyav'])} "
              f"| {cell(cost['cvt'])} | {cell(cost[1, t])} | {cell(cost[2, t])} "
              f"| {cell(cost[1, 1])} | {cell(cost[2, 1])} | {cell(cost[3, 1])} "
              f"| {apart[2][0]} / {apart[2][1]:.2f} | {apart[3][0]} / {apart[3][1]:.2f} "
              f"| {cell(cost['total', 1])} | {cell(cost['total', 2])} | {cell(cost['total', 3])} |")
    print_criterion(criterion, args.rounds)
    if states:
        print_host_states(states, args.state_seconds)
    print("\n### Decode alone by decoder and thread count (ms per frame; wall / core)\n")
    print("| video | decoder | threads | beside a busy core | wall-ms | core-ms |")
    print("|---|---|---|---|---|---|")
    for name, which, threads, busy, (wall, core) in decode_rows:
        print(f"| {name} | {which} | {'default' if threads is None else threads} "
              f"| {'yes' if busy else 'no'} | {wall:.2f} | {core:.2f} |")
    print(f"\nload average after: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()

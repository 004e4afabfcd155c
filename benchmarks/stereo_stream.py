"""Two 1080p60 (or one 1080p25) H.264 sources scored in realtime by one stream, on this machine's cores.

    python benchmarks/stereo_stream.py [--model resae] [--run DIR ...] [--paths openvino_bf16,onnx]
                                       [--seconds 20] [--fps 60] [--sources 2] [--size 1920x1080]
                                       [--rounds 3] [--preprocess-version 2,3] [--auto-cache]
    python benchmarks/stereo_stream.py --run FUSED_RUN --run BEST_RUN --sources 1 --fps 25

--run DIR (repeatable): a trained run directory or export, loaded as the stream loads it
(deploy/model.load_deployed), its rows beside the others' in the same tables (--model's
random-weight rows only when --model is given too). A fused run (models/fused.py) runs each
member on the path named where it runs it (deploy/member_paths.py), and gains the path
``auto``: the stream's own per-member choice (stream/auto_path.fused_auto_path, probed in
each child at that condition's batch, in a fresh probe cache unless --auto-cache).
--sources 1 is the single-source realtime case (one 1080p25 feed: --fps 25).

A path may name its intra-op threads, PATH@N (onnx@1: ONNX Runtime on one thread); without
it, the stream's own default (deploy/paths.path_threads).

A stereo endoscope delivers two views at 1080p and 50-60 fps as H.264. This writes two such
files with Debian's ffmpeg, else PyAV (libx264, yuv420p, a keyframe a second): the shared 854x480 test
clip (benchmarks/common/video.py) upscaled, the right view shifted by a 24 px disparity.
(--sources 1: the left view only). Then, per model and inference path, each in a fresh process:
  * realtime: the files replayed at --fps through one multi-source stream
    (stream/sources.MultiSource: one reader thread per source into one queue, the
    stream's own loop, stream/loop.score_stream, one Detector per source, batch auto = 1
    frame... plus whatever other frames are ready, as task=stream's realtime batching);
    per source p50/p90/p99 latency (decoded -> scored) and drops, alone and beside one busy
    process (`python -c 'while True: pass'`);
  * offline: one 1080p source through the stream at batch 16 against its decode-only rate
    (the FrameReader alone), and the pipeline ceiling for all the sources:
    cores / (decode core-ms/frame + model core-ms/frame), capped by decode alone.
Medians over --rounds interleaved rounds; the load average before and after is printed,
and the CPU with its fp32/bf16 matmul rates. --model: random weights (benchmarks/common/streaming.py
bench_model): timing does not depend on what the network learnt.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `python -m anomalyzoo` does, before torch

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

import numpy as np
import torch

from anomalyzoo.data.preprocess import PREPROCESS_VERSION
from anomalyzoo.deploy.member_paths import is_fused
from anomalyzoo.deploy.model import load_deployed
from anomalyzoo.deploy.paths import path_threads
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cores, cpu_has_bf16
from anomalyzoo.decision.detector import Detector
from anomalyzoo.decision.events import EventTracker
from anomalyzoo.stream.loop import Tally, score_stream
from anomalyzoo.decision.smoothing import build_smoother
from anomalyzoo.stream.sources import MultiSource
from common.measure import cpu_name, loadavg, matmul_rates
from common.streaming import (auto_choice, bench_model, ceiling, drained, fused_auto, network,
                              path_predictor)
from common.video import upscaled, video_size, write_test_video

DISPARITY = 24  # px the right view is shifted by
LANES = {1: ("single",), 2: ("left", "right")}
OFFLINE = 16  # the stream's offline batch


def write_h264(path: Path, frames: list[np.ndarray], fps: float, shift: int = 0) -> Path:
    """``frames`` (BGR, already at the output size) as H.264 (libx264, yuv420p, veryfast,
    crf 20, a keyframe a second): Debian's ffmpeg where installed, else PyAV's own libx264."""
    frames = (np.ascontiguousarray(np.roll(f, shift, axis=1) if shift else f) for f in frames)
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        return write_h264_pyav(path, frames, fps)
    first = next(frames)
    h, w = first.shape[:2]
    enc = subprocess.Popen([ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24",
                            "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", "-c:v", "libx264",
                            "-preset", "veryfast", "-crf", "20", "-pix_fmt", "yuv420p",
                            "-g", str(int(fps)), str(path)], stdin=subprocess.PIPE)
    for frame in (first, *frames):
        enc.stdin.write(frame.tobytes())
    enc.stdin.close()
    if enc.wait() != 0:
        sys.exit(f"error: ffmpeg failed writing {path}")
    return path


def write_h264_pyav(path: Path, frames, fps: float) -> Path:
    """The same encoding through PyAV (the decoder of preprocessing version 3)."""
    import av  # noqa: PLC0415 - only where Debian's ffmpeg is missing

    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001),
                                      options={"preset": "veryfast", "crf": "20",
                                               "g": str(int(fps))})
        stream.pix_fmt = "yuv420p"
        for i, frame in enumerate(frames):
            if i == 0:
                stream.height, stream.width = frame.shape[:2]
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="bgr24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def stereo_pair(work: Path, seconds: float, fps: float, size: tuple[int, int],
                sources: int = 2) -> list[Path]:
    """The left view, and the right one (shifted by DISPARITY) when ``sources`` is 2."""
    n = int(seconds * fps)
    small = work / "clip_854x480.mp4"
    write_test_video(small, min(n, 300))
    base = list(upscaled(small, size))
    frames = [base[i % len(base)] for i in range(n)]  # looped to the length asked for
    return [write_h264(work / name, frames, fps, shift)
            for name, shift in (("left.mp4", 0), ("right.mp4", DISPARITY))[:sources]]


def _detectors(model, n: int) -> list[Detector]:
    return [Detector(model.policy, build_smoother("none", 1, 0.0), EventTracker(1, 1), i)
            for i in range(n)]


def run_stream(model, predict, sources: list[Path], *, realtime: bool, fps: float, batch: int):
    reader = MultiSource(sources, model.image_size, realtime=realtime,
                         queue_size=8 if realtime else max(8, 2 * batch), pace_fps=fps,
                         preprocess_version=model.preprocess_version,
                         measure_focus=model.reads_focus)
    tally, cpu = Tally(), time.process_time()
    reader.start()
    try:
        error = score_stream(reader, predict, _detectors(model, len(sources)), batch, tally)
    finally:
        reader.stop()
    if error is not None:
        raise error
    return reader, tally, time.process_time() - cpu


def decode_only(sources: list[Path], size: int, version: int) -> tuple[float, float]:
    """The readers alone (decode + preprocess, offline): (frames/s, core-ms/frame)."""
    fps, core_s = drained(MultiSource(sources, size, queue_size=16, preprocess_version=version))
    return fps, core_s * 1e3


def model_core_ms(predict, size: int, channels: int, batch: int, calls: int = 20) -> float:
    x = np.zeros((batch, size, size, channels), np.uint8)
    focus = np.ones(batch) if predict.reads_focus else None
    for _ in range(3):
        predict.images(x, focus=focus)
    cpu = time.process_time()
    for _ in range(calls):
        predict.images(x, focus=focus)
    return (time.process_time() - cpu) / (calls * batch) * 1e3


def child_model(args, work: Path, first: Path):
    """The model this child scores with: ``--run``'s, else --model's with random weights."""
    if args.run:
        return load_deployed(args.run[0], focus_frames=True)
    net, size = network(args.model)
    return bench_model(args.model, net, size, work, first, None)


def child(args) -> None:
    """One model, one path, one condition, in this fresh process: its numbers as one JSON line."""
    work = Path(args.work)
    sources = [work / "left.mp4", work / "right.mp4"][:args.sources]
    model = replace(child_model(args, work, sources[0]), preprocess_version=args.preprocess_version)
    size, channels = model.image_size, model.clip.channels
    path, _, threads = args.child.partition("@")  # PATH@N: N intra-op threads
    batch = OFFLINE if args.offline else len(sources)  # task=stream's batch auto
    out: dict = {}
    if path == "auto":  # a fused run: the stream's own per-member choice, at this batch
        out["auto"], predict, record = fused_auto(model, int(threads) if threads else None, batch,
                                                  args.auto_cache)
        out["auto_members"] = auto_choice(record)
    else:
        predict = path_predictor(model, path, path_threads(int(threads) if threads else None, path))
    predict.warm_up(size, (1, len(sources), OFFLINE))  # compile / allocate before the clock
    if args.offline:
        decode_fps, decode_ms = decode_only(sources[:1], size, model.preprocess_version)
        _, tally, _ = run_stream(model, predict, sources[:1], realtime=False, fps=args.fps, batch=OFFLINE)
        out.update(decode_fps=decode_fps, decode_core_ms=decode_ms, offline_fps=tally.timings()["fps"],
                   all_decode_fps=decode_only(sources, size, model.preprocess_version)[0],
                   model_core_ms_b1=model_core_ms(predict, size, channels, 1),
                   model_core_ms_bn=model_core_ms(predict, size, channels, len(sources)))
    else:
        reader, tally, _ = run_stream(model, predict, sources, realtime=True, fps=args.fps,
                                      batch=len(sources))
        out["sources"] = [{"dropped": r.dropped, "read": r.read, "scored": tally.lane(i).scored,
                           **{f"p{q}": float(np.percentile(tally.lane(i).latencies, q))
                              for q in (50, 90, 99)}} for i, r in enumerate(reader.readers)]
        out["mean_batch"] = tally.scored / max(tally.batches, 1)
    print(json.dumps(out))


def entries(args) -> list[tuple[str, list[str], list[str]]]:
    """-> (label, the child's model arguments, its paths) per --run and --model; a fused
    run's paths gain ``auto``."""
    paths = args.paths.split(",")
    if not cpu_has_bf16():
        paths = [p for p in paths if "bf16" not in p]
    out = []
    for run in args.run:
        try:
            model = load_deployed(run, focus_frames=True)
        except AnomalyzooError as exc:
            sys.exit(f"error: --run {run}: {exc}")
        fused = is_fused(model.artifacts)
        named = [p for p in paths if p != "auto"]  # auto here is a fused run's per-member choice
        out.append((f"{model.model_name} ({run.name})", ["--run", str(run)],
                    named + (["auto"] if fused else [])))
    if args.model:
        out.append((args.model, ["--model", args.model], [p for p in paths if p != "auto"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="a model= name, random weights (default "
                    "resae without --run)")
    ap.add_argument("--run", action="append", type=Path, default=[], metavar="DIR",
                    help="a trained run directory or export (repeatable)")
    ap.add_argument("--sources", type=int, choices=sorted(LANES), default=2,
                    help="1: the left view alone (one 1080p25 feed with --fps 25); 2: stereo")
    ap.add_argument("--auto-cache", action="store_true",
                    help="a fused run's auto reads and writes the user's probe cache, as "
                         "task=stream does (default: a fresh one per child: auto measures)")
    ap.add_argument("--paths", default="openvino_bf16,openvino,onnx",
                    help="comma-separated inference paths, each PATH or PATH@N (N intra-op threads)")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--size", type=video_size, default=(1920, 1080))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--preprocess-version", default=str(PREPROCESS_VERSION),
                    help="data/preprocess.py's versions the readers run, comma-separated, each "
                         "interleaved with the paths (e.g. 2,3: OpenCV's decoder and 2x2 means "
                         "against PyAV's decoder and swscale)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--work", help=argparse.SUPPRESS)
    ap.add_argument("--offline", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.model is None and not args.run:
        args.model = "resae"
    if args.child:
        args.preprocess_version = int(args.preprocess_version)
        return child(args)
    for p in args.paths.split(","):
        _, at, threads = p.partition("@")
        if at and not (threads.isdigit() and int(threads) >= 1):
            ap.error(f"--paths {p}: N in PATH@N is a thread count >= 1")
    versions = [int(v) for v in args.preprocess_version.split(",")]
    benches = entries(args)
    work = Path(tempfile.mkdtemp(prefix="anomalyzoo-stereo-"))
    w, h = args.size
    n, lanes = args.sources, LANES[args.sources]
    stereo_pair(work, args.seconds, args.fps, args.size, n)
    rates = matmul_rates(0.5, cpu_has_bf16())
    print(f"{'Stereo' if n == 2 else 'Single-source'} stream: {', '.join(b[0] for b in benches)}; "
          f"{'two' if n == 2 else 'one'} {w}×{h} H.264 source{'s' if n == 2 else ''} at {args.fps:g} fps, "
          f"{args.seconds:g} s each, realtime, one process, preprocessing version "
          f"{', '.join(map(str, versions))}; {cpu_name()}, {cores()} cores, native "
          f"bf16: {cpu_has_bf16()}; matmul ({torch.get_num_threads()} threads) fp32 "
          f"{rates['fp32']:.0f} GFLOP/s, bf16 {rates['bf16']:.0f} GFLOP/s. Medians of {args.rounds} interleaved rounds, each a "
          f"fresh process. Load average before: {loadavg()}\n")
    conditions = [(b, p, v, busy, False) for b, _, paths in benches for p in paths for v in versions
                  for busy in (False, True)] + \
                 [(b, p, v, False, True) for b, _, paths in benches for p in paths for v in versions]
    child_args = {b: a for b, a, _ in benches}
    results: dict = {c: [] for c in conditions}
    for _ in range(args.rounds):
        for cond in conditions:
            bench, path, version, busy, offline = cond
            load = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
            try:
                done = subprocess.run([sys.executable, __file__, "--child", path, "--work", str(work),
                                       *child_args[bench], "--fps", str(args.fps),
                                       "--sources", str(n), "--preprocess-version", str(version),
                                       *(["--offline"] if offline else []),
                                       *(["--auto-cache"] if args.auto_cache else [])],
                                      capture_output=True, text=True)
            finally:
                if load is not None:
                    load.kill()
                    load.wait()
            if done.returncode != 0:
                print(f"# {cond}: failed: {done.stderr.strip()[-400:]}", file=sys.stderr, flush=True)
                continue
            results[cond].append(json.loads(done.stdout.strip().splitlines()[-1]))
            print(f"# {cond}: {results[cond][-1]}", file=sys.stderr, flush=True)
    med = statistics.median
    print("| model | path | preprocessing | competing load | source | p50 ms | p90 ms | p99 ms "
          "| dropped / frames | mean batch |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for bench, path, version, busy, offline in conditions:
        runs = results[(bench, path, version, busy, offline)]
        if offline or not runs:
            continue
        for i, name in enumerate(lanes):
            s = [r["sources"][i] for r in runs]
            print(f"| {bench} | {path} | v{version} | {'1 busy process' if busy else 'none'} | {name} | "
                  f"{med(x['p50'] for x in s):.1f} | {med(x['p90'] for x in s):.1f} | "
                  f"{med(x['p99'] for x in s):.1f} | {med(x['dropped'] for x in s):.0f} / "
                  f"{s[0]['read']} | {med(r['mean_batch'] for r in runs):.2f} |")
    print(f"\n| model | path | preprocessing | decode-only 1 source, fps (core-ms/frame) | offline 1 "
          f"source b{OFFLINE}, fps (÷ decode-only) | decode-only {n} source(s), fps | model core-ms/frame "
          f"b1 / b{n} | {n}-source ceiling, frames/s |")
    print("|---|---|---|---|---|---|---|---|")
    for bench, path, version in ((b, p, v) for b, _, paths in benches for p in paths for v in versions):
        runs = results[(bench, path, version, False, True)]
        if not runs:
            continue
        m = {k: med(r[k] for r in runs) for k in runs[0] if isinstance(runs[0][k], (int, float))}
        all_ceiling = ceiling(m["all_decode_fps"], m["decode_core_ms"] / 1e3, m["model_core_ms_bn"] / 1e3)
        print(f"| {bench} | {path} | v{version} | {m['decode_fps']:.1f} ({m['decode_core_ms']:.2f}) | "
              f"{m['offline_fps']:.1f} ({m['offline_fps'] / m['decode_fps']:.2f}) | "
              f"{m['all_decode_fps']:.1f} | {m['model_core_ms_b1']:.2f} / {m['model_core_ms_bn']:.2f} "
              f"| {all_ceiling:.1f} |")
    chosen = {}  # what auto chose in each child (it probes in each): the distinct choices
    for (bench, path, _, busy, offline), runs in results.items():
        for r in runs:
            if "auto" in r:
                where = "offline" if offline else f"realtime{', busy' if busy else ''}"
                chosen.setdefault((bench, r["auto"], r["auto_members"]), set()).add(where)
    for (bench, label, members), where in chosen.items():
        print(f"\n{bench} auto ({', '.join(sorted(where))}) = {label}: {members}")
    print(f"\nGoal: {n} × {args.fps:g} = {n * args.fps:g} frames/s, 0 dropped, p99 ≤ "
          f"{1e3 / args.fps:.1f} ms alone, ≤ {2e3 / args.fps:.1f} ms beside a busy process. "
          f"Load average after: {loadavg()}")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

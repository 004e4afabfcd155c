"""Two 1080p60 H.264 sources scored in realtime by one stream, on this machine's cores.

    python benchmarks/stereo_stream.py [--model resae] [--paths openvino_bf16,onnx]
                                       [--seconds 20] [--fps 60] [--size 1920x1080] [--rounds 3]
                                       [--preprocess-version 2,3]

A path may name its intra-op threads, PATH@N (onnx@1: ONNX Runtime on one thread); without
it, the stream's own default (deploy/paths.path_threads).

A stereo endoscope delivers two views at 1080p and 50-60 fps as H.264. This writes two such
files with Debian's ffmpeg (libx264, yuv420p, a keyframe a second): the shared 854x480 test
clip (benchmarks/decode_cache.py) upscaled, the right view shifted by a 24 px disparity.
Then, per inference path, each in a fresh process:
  * realtime: both files replayed at --fps through one multi-source stream
    (stream/sources.MultiSource: one reader thread per source into one queue, the
    stream's own loop, stream/loop.score_stream, one Detector per source, batch auto = 1
    frame... plus whatever other frames are ready, as task=stream's realtime batching);
    per source p50/p90/p99 latency (decoded -> scored) and drops, alone and beside one busy
    process (`python -c 'while True: pass'`);
  * offline: one 1080p source through the stream at batch 16 against its decode-only rate
    (the FrameReader alone), and the pipeline ceiling for two sources:
    cores / (decode core-ms/frame + model core-ms/frame), capped by decode alone.
Medians over --rounds interleaved rounds; the load average before and after is printed,
and the CPU with its fp32/bf16 matmul rates. Random weights (benchmarks/inference_paths.py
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
from pathlib import Path

import numpy as np
import torch

from anomalyzoo.data.preprocess import PREPROCESS_VERSION
from anomalyzoo.deploy.paths import path_threads
from anomalyzoo.hardware import cores, cpu_has_bf16
from anomalyzoo.stream.detector import Detector
from anomalyzoo.stream.events import EventTracker
from anomalyzoo.stream.loop import Tally, score_stream
from anomalyzoo.stream.smoothing import build_smoother
from anomalyzoo.stream.sources import MultiSource

sys.path.insert(0, str(Path(__file__).resolve().parent))
from decode_cache import write_test_video  # noqa: E402
from inference_paths import (bench_model, ceiling, cpu_name, drained, loadavg,  # noqa: E402
                             matmul_rates, network, path_predictor, upscaled, video_size)

DISPARITY = 24  # px the right view is shifted by


def write_h264(path: Path, frames: list[np.ndarray], fps: float, shift: int = 0) -> Path:
    """``frames`` (BGR, already at the output size) as H.264 via ffmpeg's libx264."""
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        sys.exit("error: needs Debian's ffmpeg (apt-get install ffmpeg) to encode H.264")
    h, w = frames[0].shape[:2]
    enc = subprocess.Popen([ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24",
                            "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", "-c:v", "libx264",
                            "-preset", "veryfast", "-crf", "20", "-pix_fmt", "yuv420p",
                            "-g", str(int(fps)), str(path)], stdin=subprocess.PIPE)
    for frame in frames:
        enc.stdin.write(np.ascontiguousarray(np.roll(frame, shift, axis=1) if shift else frame).tobytes())
    enc.stdin.close()
    if enc.wait() != 0:
        sys.exit(f"error: ffmpeg failed writing {path}")
    return path


def stereo_pair(work: Path, seconds: float, fps: float, size: tuple[int, int]) -> tuple[Path, Path]:
    n = int(seconds * fps)
    small = work / "clip_854x480.mp4"
    write_test_video(small, min(n, 300))
    base = list(upscaled(small, size))
    frames = [base[i % len(base)] for i in range(n)]  # looped to the length asked for
    return (write_h264(work / "left.mp4", frames, fps),
            write_h264(work / "right.mp4", frames, fps, DISPARITY))


def _detectors(model, n: int) -> list[Detector]:
    return [Detector(model.policy, build_smoother("none", 1, 0.0), EventTracker(1, 1), i)
            for i in range(n)]


def run_stream(model, predict, sources: list[Path], *, realtime: bool, fps: float, batch: int):
    reader = MultiSource(sources, model.image_size, realtime=realtime,
                         queue_size=8 if realtime else max(8, 2 * batch), pace_fps=fps,
                         preprocess_version=model.preprocess_version)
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
    for _ in range(3):
        predict.images(x)
    cpu = time.process_time()
    for _ in range(calls):
        predict.images(x)
    return (time.process_time() - cpu) / (calls * batch) * 1e3


def child(args) -> None:
    """One path, one condition, in this fresh process: its numbers as one JSON line."""
    work, sources = Path(args.work), [Path(args.work) / "left.mp4", Path(args.work) / "right.mp4"]
    net, size = network(args.model)
    model = replace(bench_model(args.model, net, size, work, sources[0], None),
                    preprocess_version=args.preprocess_version)
    path, _, threads = args.child.partition("@")  # PATH@N: N intra-op threads
    predict = path_predictor(model, path, path_threads(int(threads) if threads else None, path))
    for b in (1, 2, 16):  # compile / allocate every batch size before the clock
        predict.images(np.zeros((b, size, size, 3), np.uint8))
    out: dict = {}
    if args.offline:
        decode_fps, decode_ms = decode_only(sources[:1], size, model.preprocess_version)
        _, tally, _ = run_stream(model, predict, sources[:1], realtime=False, fps=args.fps, batch=16)
        out.update(decode_fps=decode_fps, decode_core_ms=decode_ms, offline_fps=tally.timings()["fps"],
                   pair_decode_fps=decode_only(sources, size, model.preprocess_version)[0],
                   model_core_ms_b1=model_core_ms(predict, size, 3, 1),
                   model_core_ms_b2=model_core_ms(predict, size, 3, 2))
    else:
        reader, tally, _ = run_stream(model, predict, sources, realtime=True, fps=args.fps, batch=2)
        out["sources"] = [{"dropped": r.dropped, "read": r.read, "scored": tally.lane(i).scored,
                           **{f"p{q}": float(np.percentile(tally.lane(i).latencies, q))
                              for q in (50, 90, 99)}} for i, r in enumerate(reader.readers)]
        out["mean_batch"] = tally.scored / max(tally.batches, 1)
    print(json.dumps(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="resae")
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
    if args.child:
        args.preprocess_version = int(args.preprocess_version)
        return child(args)
    paths = args.paths.split(",")
    for p in paths:
        _, at, threads = p.partition("@")
        if at and not (threads.isdigit() and int(threads) >= 1):
            ap.error(f"--paths {p}: N in PATH@N is a thread count >= 1")
    versions = [int(v) for v in args.preprocess_version.split(",")]
    if not cpu_has_bf16():
        paths = [p for p in paths if "bf16" not in p]
    work = Path(tempfile.mkdtemp(prefix="anomalyzoo-stereo-"))
    w, h = args.size
    stereo_pair(work, args.seconds, args.fps, args.size)
    rates = matmul_rates(0.5, cpu_has_bf16())
    print(f"Stereo stream: {args.model}, two {w}×{h} H.264 sources at {args.fps:g} fps, "
          f"{args.seconds:g} s each, realtime, one process, preprocessing version "
          f"{', '.join(map(str, versions))}; {cpu_name()}, {cores()} cores, native "
          f"bf16: {cpu_has_bf16()}; matmul ({torch.get_num_threads()} threads) fp32 "
          f"{rates['fp32']:.0f} GFLOP/s, bf16 {rates['bf16']:.0f} GFLOP/s. Medians of {args.rounds} interleaved rounds, each a "
          f"fresh process. Load average before: {loadavg()}\n")
    conditions = [(p, v, busy, False) for p in paths for v in versions for busy in (False, True)] + \
                 [(p, v, False, True) for p in paths for v in versions]
    results: dict = {c: [] for c in conditions}
    for _ in range(args.rounds):
        for cond in conditions:
            path, version, busy, offline = cond
            load = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
            try:
                done = subprocess.run([sys.executable, __file__, "--child", path, "--work", str(work),
                                       "--model", args.model, "--fps", str(args.fps),
                                       "--preprocess-version", str(version),
                                       *(["--offline"] if offline else [])],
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
    print("| path | preprocessing | competing load | source | p50 ms | p90 ms | p99 ms "
          "| dropped / frames | mean batch |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path, version, busy, offline in conditions:
        runs = results[(path, version, busy, offline)]
        if offline or not runs:
            continue
        for i, name in enumerate(("left", "right")):
            s = [r["sources"][i] for r in runs]
            print(f"| {path} | v{version} | {'1 busy process' if busy else 'none'} | {name} | "
                  f"{med(x['p50'] for x in s):.1f} | {med(x['p90'] for x in s):.1f} | "
                  f"{med(x['p99'] for x in s):.1f} | {med(x['dropped'] for x in s):.0f} / "
                  f"{s[0]['read']} | {med(r['mean_batch'] for r in runs):.2f} |")
    print("\n| path | preprocessing | decode-only 1 source, fps (core-ms/frame) | offline 1 "
          "source b16, fps (÷ decode-only) | decode-only 2 sources, fps | model core-ms/frame "
          "b1 / b2 | 2-source ceiling, frames/s |")
    print("|---|---|---|---|---|---|---|")
    for path, version in ((p, v) for p in paths for v in versions):
        runs = results[(path, version, False, True)]
        if not runs:
            continue
        m = {k: med(r[k] for r in runs) for k in runs[0]}
        pair_ceiling = ceiling(m["pair_decode_fps"], m["decode_core_ms"] / 1e3,
                               m["model_core_ms_b2"] / 1e3)
        print(f"| {path} | v{version} | {m['decode_fps']:.1f} ({m['decode_core_ms']:.2f}) | {m['offline_fps']:.1f} "
              f"({m['offline_fps'] / m['decode_fps']:.2f}) | {m['pair_decode_fps']:.1f} | "
              f"{m['model_core_ms_b1']:.2f} / {m['model_core_ms_b2']:.2f} | {pair_ceiling:.1f} |")
    print(f"\nGoal: 2 × {args.fps:g} = {2 * args.fps:g} frames/s, 0 dropped, p99 ≤ "
          f"{1e3 / args.fps:.1f} ms alone, ≤ {2e3 / args.fps:.1f} ms beside a busy process. "
          f"Load average after: {loadavg()}")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

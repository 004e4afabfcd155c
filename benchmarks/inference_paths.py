"""How fast does a network run on each inference path, alone and in the stream, on this machine?

    python benchmarks/inference_paths.py [--model resae|resae_lite] [--video-size 854x480]
                                         [--threads N] [--budget-s 2] [--video-frames 150]
                                         [--paths eager,channels_last,...]
    python benchmarks/inference_paths.py --latency [--paths channels_last,bf16_weights,onnx] [--rounds 3]

One markdown table from one run. Each path (anomalyzoo/deploy/paths.py, built through the
one inference entry, DeployedModel.predictor) scores the random-weight network at batch 1,
16 and 64, timed as the median ms/frame over as many calls as fit in --budget-s (at least
3), with the process's CPU time per frame beside it (core-seconds: what the path takes from
the cores the decoder also needs). Alongside:
  * GFLOP/frame from torch.utils.flop_counter.FlopCounterMode (a conv's MACs x 2);
  * the matmul rates measured in this run: fp32 2048^3 and bf16 (bf16 at 512^3 where the
    CPU has no native bf16: emulated, a 2048^3 takes minutes);
  * end-to-end stream fps: a cv2-drawn 25 fps mp4 through the stream's own loop
    (stream/loop.score_stream: the reader thread's decode + preprocess_frame, the Predictor
    and a Detector on the model's policy, nothing attached: no writer, no dashboard),
    offline, at batch 1 and at the stream's offline micro-batch (stream.batch_size=auto),
    each beside its pipeline ceiling:
    cores / (decode core-s/frame + the path's model core-s/frame at that batch), capped by
    the decode-only rate, both measured in this run;
  * the speed-up over eager fp32 measured in the same run.
Threads default to the stream's: torch and OpenVINO paths every core but the decoder's, ONNX
Runtime its own default (deploy/paths.path_threads). The default --paths leave out the paths
that cannot run here as named (openvino without its package, openvino_bf16 without native bf16).
OMP_WAIT_POLICY=PASSIVE as the CLI sets it, unless the environment has a value.
bf16 paths run at batch 1 only (one call) without native bf16 (emulated: minutes otherwise).

--latency: the realtime (25 fps, batch 1) latency p50/p90/p99 per path, per OpenMP wait
policy and thread count, alone and beside one busy process, each in a fresh process; the
latency is the stream's own (decoded -> scored, per frame, from the same loop).
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `python -m anomalyzoo` does, before torch

import argparse
import copy
import functools
import importlib.util
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch
from omegaconf import DictConfig
from torch.utils.flop_counter import FlopCounterMode

from anomalyzoo.config import compose
from anomalyzoo.data.clips import ClipBuffer, clip_of
from anomalyzoo.data.preprocess import PREPROCESS_VERSION, to_input
from anomalyzoo.deploy.model import DeployedModel
from anomalyzoo.deploy.paths import INFER_PATHS, Artifacts, path_threads
from anomalyzoo.deploy.predictor import Predictor
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cores, cpu_has_bf16, stream_threads
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.models.zoo import build_network
from anomalyzoo.stream.detector import Detector
from anomalyzoo.stream.events import EventTracker
from anomalyzoo.stream.loop import Tally, score_stream
from anomalyzoo.stream.smoothing import build_smoother
from anomalyzoo.stream.source import End, FrameReader
from anomalyzoo.stream.task import OFFLINE_BATCH

sys.path.insert(0, str(Path(__file__).resolve().parent))
from decode_cache import write_test_video  # noqa: E402  (the shared 854x480 test clip)

CPU_PATHS = ["eager", "channels_last", "fused", "bf16", "bf16_weights", "compile", "compile_bf16",
             "onnx", "int8", "openvino", "openvino_bf16"]
GPU_PATHS = ["cuda", "cuda_fp16", "cuda_bf16"]
BF16_PATHS = ("bf16", "bf16_weights", "compile_bf16")
# refused where they cannot run as named (openvino_bf16 without native bf16): left out by default
OPTIONAL = {"openvino": "openvino", "openvino_bf16": "openvino"}
BATCHES = (1, OFFLINE_BATCH, 64)


@functools.lru_cache(maxsize=None)
def model_config(model: str) -> DictConfig:
    """``model=<model>`` as the command line composes it (plugin models included)."""
    return compose([f"model={model}"]).model


def runnable(path: str, native_bf16: bool) -> bool:
    """Whether ``path`` runs here as named: its package installed, and openvino_bf16 on native
    bf16 only (refused elsewhere); the default --paths skip the others."""
    if path in OPTIONAL and importlib.util.find_spec(OPTIONAL[path]) is None:
        return False
    return path != "openvino_bf16" or native_bf16


def network(model: str = "resae") -> tuple[torch.nn.Module, int]:
    """The model's network with seed-0 random weights (a FrameScorer's pretrained backbone
    keeps its weights: the speed is the same), and its input size."""
    cfg = model_config(model)
    torch.manual_seed(0)
    return build_network(cfg).eval(), int(cfg.input_size)


def fitted(net: FrameScorer, images: np.ndarray) -> FrameScorer:
    """A FrameScorer fitted on ``images`` (uint8 RGB [N, S, S, 3]): it scores only once fitted."""
    with torch.no_grad():
        for chunk in np.array_split(images, max(1, len(images) // 16)):
            net.observe(to_input(chunk))
        net.fit_observed()
    return net


def forward(net):
    return net.frame_errors if isinstance(net, FrameScorer) else net


def gflop_per_frame(net, size: int) -> float:
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        forward(net)(torch.rand(1, clip_of(net).channels, size, size))
    return counter.get_total_flops() / 1e9


def timed(fn, budget_s: float, min_calls: int = 3, warmup: int = 2) -> tuple[float, float]:
    """-> (median wall s per call, mean process CPU s per call) over as many calls as fit."""
    for _ in range(warmup):
        fn()
    times, start, cpu = [], time.perf_counter(), time.process_time()
    while len(times) < min_calls or time.perf_counter() - start < budget_s:
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
        if len(times) >= 200:
            break
    return statistics.median(times), (time.process_time() - cpu) / len(times)


def median_time(fn, budget_s: float, min_calls: int = 3, warmup: int = 2) -> float:
    return timed(fn, budget_s, min_calls, warmup)[0]


def matmul_gflops(n: int, dtype: torch.dtype, budget_s: float) -> float:
    a, b = torch.rand(n, n).to(dtype), torch.rand(n, n).to(dtype)
    return 2 * n ** 3 / median_time(lambda: a @ b, budget_s, min_calls=1, warmup=1) / 1e9


def matmul_rates(budget_s: float, native_bf16: bool) -> dict:
    """fp32 2048^3 and bf16 matmul GFLOP/s (bf16 at 512^3 when emulated, with fp32 at 512^3)."""
    fp32 = matmul_gflops(2048, torch.float32, budget_s)
    n = 2048 if native_bf16 else 512
    return {"fp32": fp32, "bf16": matmul_gflops(n, torch.bfloat16, budget_s), "bf16_n": n,
            "fp32_same_n": fp32 if n == 2048 else matmul_gflops(n, torch.float32, budget_s)}


def write_video(path: Path, frames: int, size: tuple[int, int]) -> Path:
    """The shared 854x480 clip, resized to ``size`` (w, h) when another size is asked for."""
    if size == (854, 480):
        write_test_video(path, frames)
        return path
    small = path.with_name("clip_854x480.mp4")
    write_test_video(small, frames)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, size)
    for frame in upscaled(small, size):
        out.write(frame)
    out.release()
    return path


def upscaled(path: Path, size: tuple[int, int]):
    """Each frame of the video at ``path``, resized to ``size`` (w, h) by INTER_CUBIC."""
    cap = cv2.VideoCapture(str(path))
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield cv2.resize(frame, size, interpolation=cv2.INTER_CUBIC)
    finally:
        cap.release()


def streamed(model: DeployedModel, predict: Predictor, reader: FrameReader, batch: int) -> Tally:
    """``reader`` scored to its end by the stream's own loop (stream/loop.py), with a Detector
    on the model's policy and nothing attached: what task=stream runs, without its files."""
    detector = Detector(model.policy, build_smoother("none", 1, 0.0), EventTracker(1, 1))
    tally = Tally()  # its clock starts here, before the reader's first decode
    reader.start()
    try:
        error = score_stream(reader, predict, detector, batch, tally)
    finally:
        reader.stop()
    if error is not None:
        raise error
    return tally


def stream_fps(model: DeployedModel, predict: Predictor, video: Path, batch: int = 1
               ) -> tuple[float, float]:
    """(frames/s, process CPU s/frame) of the stream, offline, at ``batch`` (as
    stream.batch_size: only frames already decoded join a batch)."""
    reader = FrameReader(video, model.image_size, stride=1, realtime=False,
                         queue_size=max(8, 2 * batch), preprocess_version=model.preprocess_version)
    cpu = time.process_time()
    tally = streamed(model, predict, reader, batch)
    return tally.timings().get("fps", 0.0), (time.process_time() - cpu) / max(tally.scored, 1)


def decode_cost(video: Path, size: int) -> tuple[float, float]:
    """Decode + preprocess alone: (frames/s, core-s/frame), the median of 3 passes."""
    runs = [drained(FrameReader(video, size, stride=1, realtime=False, queue_size=8))
            for _ in range(3)]
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def drained(reader) -> tuple[float, float]:
    """Start a reader (FrameReader, MultiSource) and read it to its end, nothing scored:
    (frames/s, core-s/frame)."""
    start, cpu, n = time.perf_counter(), time.process_time(), 0
    reader.start()
    for frames in reader.batches(64):
        if isinstance(frames, End):
            break
        n += len(frames)
    return n / (time.perf_counter() - start), (time.process_time() - cpu) / n


def ceiling(decode_fps: float, decode_cs: float, model_cs: float) -> float:
    """The pipeline ceiling: cores / (decode + model core-s/frame), capped by decode alone."""
    return min(decode_fps, cores() / (decode_cs + model_cs))


def realtime_latencies(model: DeployedModel, predict: Predictor, video: Path, fps: float = 25.0):
    """Per-frame latency (decoded -> scored, ms) of a realtime replay at ``fps``, batch 1, as the
    stream measures it (the same loop); -> (latencies, frames dropped)."""
    reader = FrameReader(video, model.image_size, stride=1, realtime=True, queue_size=8, pace_fps=fps,
                         preprocess_version=model.preprocess_version)
    return streamed(model, predict, reader, 1).latencies, reader.dropped


def _first_frames(video: Path, size: int, n: int):
    reader = FrameReader(video, size, stride=1, realtime=False, queue_size=n + 1)
    reader.start()
    frames = []
    for batch in reader.batches(n):
        if isinstance(batch, End) or len(frames) >= n:
            break
        frames.extend(batch)
    reader.stop()
    return frames[:n]


def bench_model(name: str, net, size: int, work: Path, video: Path, threads: int | None) -> DeployedModel:
    """Random weights as a deployed model (score rmse, a dual band), int8 calibrated on the
    clip's first frames (a temporal model's: its clips of them, data/clips.py)."""
    ring = ClipBuffer(clip_of(net))
    clips = [ring.push(f.image, f.index) for f in _first_frames(video, size, 64 + clip_of(net).span)]
    clips = [c for c in clips if c is not None]
    if not clips:
        sys.exit(f"error: the clip has no frame beyond the model's warm-up of "
                 f"{clip_of(net).span}: use a longer --video-frames")
    calib = np.stack(clips)
    return DeployedModel(name, size, 1, {"name": "rmse"}, {"name": "dual", "low": 40.0, "high": 60.0},
                         Artifacts(net, size, calib_images=calib, threads=threads, workdir=work),
                         origin=work, weights_from=work, precision="32-true",
                         preprocess_version=PREPROCESS_VERSION)  # a new run's


def path_predictor(model: DeployedModel, path: str, threads: int | None,
                   net: torch.nn.Module | None = None) -> Predictor:
    """The model's Predictor on ``path`` (DeployedModel.predictor: the stream's entry), on a
    fresh copy of the network when given (channels_last and CUDA convert it in place)."""
    if net is not None:
        model = replace(model, artifacts=replace(model.artifacts, net=net))
    return model.predictor(path, threads)


# (label, OMP_WAIT_POLICY or None for libgomp's default, intra-op threads: all cores or cores - 1)
LATENCY_CONFIGS = [("default wait, all cores", None, "all"),
                   ("PASSIVE, all cores", "PASSIVE", "all"),
                   ("PASSIVE, cores − 1 (stream default for torch paths)", "PASSIVE", "budget")]


def latency_child(args) -> None:
    """One realtime replay in this (fresh) process; prints its latency percentiles as JSON."""
    work = Path(tempfile.mkdtemp(prefix="anomalyzoo-bench-"))
    video = write_video(work / "clip.mp4", args.video_frames, args.video_size)
    net, size = network(args.model)
    model = bench_model(args.model, net, size, work, video, args.threads)
    if isinstance(net, FrameScorer):  # it scores only once fitted, as in main()
        fitted(net, model.artifacts.calib_images)
    predict = path_predictor(model, args.latency_child, args.threads)
    for _ in range(3):  # compile / allocate before the clock
        predict.images(np.zeros((1, size, size, clip_of(net).channels), np.uint8))
    lat, dropped = realtime_latencies(model, predict, video)
    print(json.dumps({"n": len(lat), "dropped": dropped, "threads": torch.get_num_threads(),
                      **{f"p{q}": float(np.percentile(lat, q)) for q in (50, 90, 99)}}))


def latency_table(args) -> None:
    """Realtime (25 fps, batch 1) latency per path and thread/wait setting, each in a fresh
    process (libgomp reads OMP_WAIT_POLICY when it loads), alone and beside one busy process;
    --rounds interleaved rounds (the machine's other load drifts), medians over rounds."""
    paths = args.paths.split(",") if args.paths else ["channels_last", "bf16_weights", "onnx"]
    w, h = args.video_size
    print(f"Realtime latency: {args.model}, {w}×{h} at 25 fps, batch 1, {args.video_frames} frames; "
          f"one busy process = `python -c 'while True: pass'` on the same {cores()} cores. "
          f"{cpu_name()}, torch {torch.__version__}. Medians of {args.rounds} interleaved rounds. "
          f"Load average before: {loadavg()}\n")
    settings = [(path, busy, cfg) for path in paths for busy in (False, True) for cfg in LATENCY_CONFIGS]
    results = {i: [] for i in range(len(settings))}
    for _ in range(args.rounds):
        for i, (path, busy, (label, policy, threads)) in enumerate(settings):
            env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
            if policy:
                env["OMP_WAIT_POLICY"] = policy
            n = cores() if threads == "all" else stream_threads(None)
            load = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
            try:
                done = subprocess.run([sys.executable, __file__, "--latency-child", path,
                                       "--threads", str(n), "--model", args.model,
                                       "--video-frames", str(args.video_frames),
                                       "--video-size", f"{w}x{h}"],
                                      env=env, capture_output=True, text=True)
            finally:
                if load is not None:
                    load.kill()
                    load.wait()
            if done.returncode != 0:  # one crashed replay must not lose the table
                print(f"# {path} busy={busy} {label}: failed ({done.returncode}): "
                      f"{done.stderr.strip()[-300:]}", file=sys.stderr, flush=True)
                continue
            results[i].append(json.loads(done.stdout.strip().splitlines()[-1]))
            print(f"# {path} busy={busy} {label}: {results[i][-1]}", file=sys.stderr, flush=True)
    print("| path | threads / OpenMP wait | competing load | p50 ms | p90 ms | p99 ms | dropped |")
    print("|---|---|---|---|---|---|---|")
    for i, (path, busy, (label, _, _)) in enumerate(settings):
        if not results[i]:
            print(f"| {path} | {label} | {'1 busy process' if busy else 'none'} | failed | | | |")
            continue
        med = {k: statistics.median(r[k] for r in results[i]) for k in ("p50", "p90", "p99", "dropped")}
        print(f"| {path} | {results[i][0]['threads']} / {label} | {'1 busy process' if busy else 'none'} "
              f"| {med['p50']:.1f} | {med['p90']:.1f} | {med['p99']:.1f} | {med['dropped']:.0f} |")
    print(f"\nLoad average after: {loadavg()}")


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines()
                    if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return platform.processor() or "unknown CPU"


def loadavg() -> str:
    return ", ".join(f"{v:.1f}" for v in os.getloadavg())


def video_size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="resae", help="any model= name: resae (128 px, the paper's), resae_lite (64 px), a FrameScorer (feature_gauss, padim, patchcore, colorhist: eager and onnx), or a temporal model (framepred; motion_gauss: eager and onnx), which scores clips through the stream's ring buffer")
    ap.add_argument("--threads", type=int, default=None,
                    help="intra-op threads (default: the stream's, cores - 1)")
    ap.add_argument("--budget-s", type=float, default=2.0, help="timing budget per measurement")
    ap.add_argument("--video-frames", type=int, default=150)
    ap.add_argument("--video-size", type=video_size, default=(854, 480), help="WxH of the test clip")
    ap.add_argument("--paths", default=None, help="comma-separated subset of paths")
    ap.add_argument("--latency", action="store_true",
                    help="only the realtime latency table (fresh process per setting, ±1 busy process)")
    ap.add_argument("--rounds", type=int, default=3, help="--latency: interleaved rounds (medians)")
    ap.add_argument("--latency-child", metavar="PATH", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.latency_child:
        return latency_child(args)
    if args.latency:
        return latency_table(args)
    threads = stream_threads(args.threads)
    torch.set_num_threads(threads)
    native_bf16 = cpu_has_bf16()
    load_before = loadavg()

    net, size = network(args.model)
    scores_frames = isinstance(net, FrameScorer)
    # a FrameScorer runs in fp32 on eager or its ONNX graph only (deploy/scorer_paths.py)
    all_paths = (["eager", "onnx"] if scores_frames
                 else CPU_PATHS + (GPU_PATHS if torch.cuda.is_available() else []))
    if args.paths:
        paths = args.paths.split(",")
        unknown = [p for p in paths if p not in INFER_PATHS]
        if unknown:
            sys.exit(f"error: unknown --paths {unknown}; available: {', '.join(INFER_PATHS.list())}")
    else:
        paths = [p for p in all_paths if runnable(p, native_bf16)]
    rates = matmul_rates(args.budget_s, native_bf16)
    work = Path(tempfile.mkdtemp(prefix="anomalyzoo-bench-"))
    video = write_video(work / "clip.mp4", args.video_frames, args.video_size)
    decode_fps, decode_cs = decode_cost(video, size)
    model = bench_model(args.model, net, size, work, video, threads)
    if scores_frames:  # fitted on the clip's first frames, as a run fits on normal frames
        fitted(net, model.artifacts.calib_images)
    gflop = gflop_per_frame(net, size)

    rows, base = [], None
    for name in paths:
        t_build = time.perf_counter()
        # each path may convert the module in place (NHWC, CUDA): a fresh copy each
        try:
            predict = path_predictor(model, name, path_threads(args.threads, name),
                                     net=copy.deepcopy(net) if scores_frames else network(args.model)[0])
        except AnomalyzooError as exc:  # a path refused here (openvino_bf16 without native bf16)
            print(f"# {name}: skipped: {exc}", file=sys.stderr, flush=True)
            continue
        predict.images(model.artifacts.calib_images[:1])  # first call: compiles / allocates
        row = {"path": name, "setup_s": time.perf_counter() - t_build}
        emulated = name in BF16_PATHS and not native_bf16
        for batch in BATCHES:
            if emulated and batch > 1:
                row[batch] = None
                continue
            images = np.random.default_rng(batch).integers(
                0, 256, (batch, size, size, clip_of(net).channels), dtype=np.uint8)
            wall, cpu = timed(lambda: predict.images(images), 0.0 if emulated else args.budget_s,
                              min_calls=1 if emulated else 3, warmup=1 if emulated else 2)
            row[batch] = (wall / batch, cpu / batch)
        for batch in (1, OFFLINE_BATCH):
            if emulated:
                row[f"stream{batch}"] = None
                continue
            fps, _ = stream_fps(model, predict, video, batch)
            row[f"stream{batch}"] = (fps, ceiling(decode_fps, decode_cs, row[batch][1]))
        rows.append(row)
        base = row if name == "eager" else base
        print(f"# {name}: {row}", file=sys.stderr, flush=True)
    print_table(args, rows, base, gflop, rates, threads, native_bf16, decode_fps, decode_cs, size,
                load_before)


def print_table(args, rows, base, gflop, rates, threads, native_bf16, decode_fps, decode_cs, size,
                load_before):
    def fmt(v, spec):
        return "–" if v is None else format(v, spec)

    w, h = args.video_size
    print(f"Machine: {cpu_name()}, {cores()} cores, {threads} intra-op threads for torch and OpenVINO paths "
          f"({'the same' if args.threads else 'its default'} for ONNX Runtime), OMP_WAIT_POLICY="
          f"{os.environ.get('OMP_WAIT_POLICY')}, torch {torch.__version__}, native bf16: {native_bf16}; "
          f"load average before {load_before}, after {loadavg()} (other processes share these "
          f"cores: timings are medians)")
    print(f"{args.model} {size}x{size}: {gflop:.3f} GFLOP/frame (FlopCounterMode). Matmul rates in "
          f"this run: fp32 2048^3 {rates['fp32']:.1f} GFLOP/s, bf16 {rates['bf16_n']}^3 "
          f"{rates['bf16']:.1f} GFLOP/s" + ("" if native_bf16 else
                                           f" (fp32 {rates['bf16_n']}^3 {rates['fp32_same_n']:.1f}: "
                                           f"bf16 is emulated, {rates['fp32_same_n'] / rates['bf16']:.0f}x slower)"))
    print(f"Decode + preprocess alone ({w}×{h} mp4 → {size}², reader thread, no model): "
          f"{decode_fps:.1f} frames/s, {decode_cs * 1e3:.2f} core-ms/frame")
    print()
    print(f"| path | b1 ms/frame | b{OFFLINE_BATCH} ms/frame | b64 ms/frame | b64 frames/s | b64 GFLOP/s "
          f"(÷fp32 mm, ÷bf16 mm) | model core-ms/frame b1 / b{OFFLINE_BATCH} | stream b1 fps "
          f"(ceiling, %) | stream b{OFFLINE_BATCH} fps (ceiling, %) | e2e b{OFFLINE_BATCH} vs eager | setup s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ms = {b: None if r[b] is None else r[b][0] * 1e3 for b in BATCHES}
        g64 = None if r[64] is None else gflop / r[64][0]

        def stream(key):
            if r[key] is None:
                return "–"
            fps, ceil = r[key]
            return f"{fps:.1f} ({ceil:.0f}, {100 * fps / ceil:.0f} %)"

        speed = None if (r[f"stream{OFFLINE_BATCH}"] is None or base is None) else \
            r[f"stream{OFFLINE_BATCH}"][0] / base[f"stream{OFFLINE_BATCH}"][0]
        cs = " / ".join(fmt(None if r[b] is None else r[b][1] * 1e3, ".2f") for b in (1, OFFLINE_BATCH))
        print(f"| {r['path']} | {fmt(ms[1], '.2f')} | {fmt(ms[OFFLINE_BATCH], '.2f')} | {fmt(ms[64], '.2f')} "
              f"| {fmt(None if r[64] is None else 1 / r[64][0], '.1f')} | {fmt(g64, '.1f')} "
              f"({fmt(None if g64 is None else g64 / rates['fp32'], '.2f')}, "
              f"{fmt(None if g64 is None else g64 / rates['bf16'], '.2f')}) | {cs} | {stream('stream1')} "
              f"| {stream(f'stream{OFFLINE_BATCH}')} | {fmt(speed, '.2f')}× | {r['setup_s']:.1f} |")
    if not native_bf16:
        print("\nbf16 paths: no native bf16 on this CPU (no AVX512-BF16/AMX); measured at batch 1 with "
              "one call only, larger batches and streaming skipped; infer.path=auto never picks them here.")


if __name__ == "__main__":
    main()

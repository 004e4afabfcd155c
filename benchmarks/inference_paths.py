"""How fast does a network run on each inference path, alone and in the stream, on this machine?

    python benchmarks/inference_paths.py [--model resae|resae_lite] [--video-size 854x480]
                                         [--threads N] [--budget-s 2] [--video-frames 150]
                                         [--paths eager,channels_last,...]
    python benchmarks/inference_paths.py --run RUN_OR_EXPORT [--run ...] [--model NAME] [...]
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

--run DIR (repeatable): trained run directories or exports instead of random weights, loaded
as the stream loads them (deploy/model.load_deployed), their rows in the same table (a first
column names each; --model adds its random-weight rows beside them when given). Each run's
rows are its paths: a Reconstructor's as --model's, a FrameScorer's scorer paths
(deploy/scorer_paths.py), a fused detector's (models/fused.py) infer.path values, each member
on that path where it runs it, else on eager (deploy/member_paths.py): FUSED_PATHS as runnable
here, the bf16 ones on native bf16 only. A fused run gains one row, ``auto``: the per-member
choice of the stream's own measuring auto (stream/auto_path.fused_auto_path, at --auto-batch;
probing now in a fresh probe cache, or in the user's with --auto-cache, as the stream does),
with each member's path printed; under the table, each member's
ms/frame on its path at batch 16 in every fused row (stream/auto_path.time_member).

--latency: the realtime (25 fps, batch 1) latency p50/p90/p99 per path, per OpenMP wait
policy and thread count, alone and beside one busy process, each in a fresh process; the
latency is the stream's own (decoded -> scored, per frame, from the same loop).
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `python -m anomalyzoo` does, before torch

import argparse
import copy
import importlib.util
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from anomalyzoo.data.clips import clip_of
from anomalyzoo.data.preprocess import to_input
from anomalyzoo.decision.detector import Detector
from anomalyzoo.decision.events import EventTracker
from anomalyzoo.decision.smoothing import build_smoother
from anomalyzoo.deploy.member_paths import MembersScorer, is_fused, member_size
from anomalyzoo.deploy.model import DeployedModel, load_deployed
from anomalyzoo.deploy.paths import BF16, INFER_PATHS, path_threads
from anomalyzoo.deploy.predictor import Predictor
from anomalyzoo.deploy.scorer_paths import scorer_path_names
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cores, cpu_has_bf16, stream_threads
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.stream.auto_path import time_member
from anomalyzoo.stream.loop import Tally, score_stream
from anomalyzoo.stream.source import FrameReader
from anomalyzoo.stream.task import OFFLINE_BATCH
from common.measure import cpu_name, loadavg, matmul_rates, timed
from common.streaming import (auto_choice, bench_model, ceiling, drained, fused_auto, network,
                              path_predictor)
from common.video import video_size, write_video

CPU_PATHS = ["eager", "channels_last", "fused", "bf16", "bf16_weights", "compile", "compile_bf16",
             "onnx", "int8", "openvino", "openvino_bf16"]
GPU_PATHS = ["cuda", "cuda_fp16", "cuda_bf16"]
# refused where they cannot run as named (openvino_bf16 without native bf16): left out by default
OPTIONAL = {"openvino": "openvino", "openvino_bf16": "openvino"}
BATCHES = (1, OFFLINE_BATCH, 64)
# a fused detector's infer.path values: each member on the path where it runs it, else on eager
FUSED_PATHS = ["eager", "channels_last", "fused", "onnx", "openvino", "bf16", "bf16_weights",
               "openvino_bf16"]
MEMBER_TIMING_S = 0.5  # per member and fused row: its ms/frame on its path, batch 16


def runnable(path: str, native_bf16: bool) -> bool:
    """Whether ``path`` runs here as named: its package installed, and openvino_bf16 on native
    bf16 only (refused elsewhere); the default --paths skip the others."""
    if path in OPTIONAL and importlib.util.find_spec(OPTIONAL[path]) is None:
        return False
    return path != "openvino_bf16" or native_bf16


def fitted(net: FrameScorer, images: np.ndarray) -> FrameScorer:
    """A FrameScorer fitted on ``images`` (uint8 RGB [N, S, S, 3]): it scores only once fitted."""
    with torch.no_grad():
        for chunk in np.array_split(images, max(1, len(images) // 16)):
            net.observe(to_input(chunk))
        net.fit_observed()
    return net


def forward(net):
    return net.frame_errors if isinstance(net, FrameScorer) else net


def gflop_per_frame(net, size: int, focus: bool = False) -> float:
    """``focus``: the model reads each frame's native focus too (models/focus.py)."""
    x = torch.rand(1, clip_of(net).channels, size, size)
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        forward(net)(*((x, torch.ones(1, dtype=torch.float64)) if focus else (x,)))
    return counter.get_total_flops() / 1e9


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
                         queue_size=max(8, 2 * batch), preprocess_version=model.preprocess_version,
                         measure_focus=model.reads_focus)
    cpu = time.process_time()
    tally = streamed(model, predict, reader, batch)
    return tally.timings().get("fps", 0.0), (time.process_time() - cpu) / max(tally.scored, 1)


def decode_cost(video: Path, size: int) -> tuple[float, float]:
    """Decode + preprocess alone: (frames/s, core-s/frame), the median of 3 passes."""
    runs = [drained(FrameReader(video, size, stride=1, realtime=False, queue_size=8))
            for _ in range(3)]
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


def realtime_latencies(model: DeployedModel, predict: Predictor, video: Path, fps: float = 25.0):
    """Per-frame latency (decoded -> scored, ms) of a realtime replay at ``fps``, batch 1, as the
    stream measures it (the same loop); -> (latencies, frames dropped)."""
    reader = FrameReader(video, model.image_size, stride=1, realtime=True, queue_size=8, pace_fps=fps,
                         preprocess_version=model.preprocess_version)
    return streamed(model, predict, reader, 1).latencies, reader.dropped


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


class Bench(NamedTuple):
    """One thing benchmarked: a random-weight --model or a --run, with its paths (a NamedTuple:
    tests load this script without registering it as a module, which a dataclass needs)."""

    label: str
    model: DeployedModel
    fresh_net: Callable[[], torch.nn.Module | None]  # a fresh network per path (None: ONNX only)
    paths: list[str]
    fused: bool = False
    from_run: bool = False


def named_paths(requested: str | None, fallback: list[str], native_bf16: bool) -> list[str]:
    """--paths when given (checked against the registry), else ``fallback`` as runnable here."""
    if requested:
        paths = requested.split(",")
        unknown = [p for p in paths if p not in INFER_PATHS]
        if unknown:
            sys.exit(f"error: unknown --paths {unknown}; available: {', '.join(INFER_PATHS.list())}")
        return paths
    return [p for p in fallback if runnable(p, native_bf16)]


def model_bench(args, threads: int, video: Path, work: Path, native_bf16: bool) -> Bench:
    """--model: the random-weight network (a FrameScorer fitted on the clip's first frames)."""
    net, size = network(args.model)
    scores_frames = isinstance(net, FrameScorer)
    # a FrameScorer runs in fp32 on eager or its ONNX graph only (deploy/scorer_paths.py)
    all_paths = (["eager", "onnx"] if scores_frames
                 else CPU_PATHS + (GPU_PATHS if torch.cuda.is_available() else []))
    model = bench_model(args.model, net, size, work, video, threads)
    if scores_frames:  # fitted on the clip's first frames, as a run fits on normal frames
        fitted(net, model.artifacts.calib_images)
    # each path may convert the module in place (NHWC, CUDA): a fresh copy each
    fresh = (lambda: copy.deepcopy(net)) if scores_frames else (lambda: network(args.model)[0])
    return Bench(args.model, model, fresh, named_paths(args.paths, all_paths, native_bf16))


def run_bench(directory: Path, args, native_bf16: bool) -> Bench:
    """--run: a trained run directory or an export, loaded as the stream loads it."""
    try:
        model = load_deployed(directory, focus_frames=True)
    except AnomalyzooError as exc:
        sys.exit(f"error: --run {directory}: {exc}")
    net = None if model.artifacts.onnx_only else model.artifacts.network()
    fused = is_fused(model.artifacts)
    if net is None:  # a version-1 export: its ONNX graph only
        fallback = ["onnx"]
    elif fused:
        fallback = [p for p in FUSED_PATHS if native_bf16 or "bf16" not in p]
    elif model.scores_frames:  # its scorer paths at either precision (deploy/scorer_paths.py)
        fallback = list(dict.fromkeys(scorer_path_names(net, "32-true") +
                                      scorer_path_names(net, "bf16-mixed")))
        fallback = [p for p in fallback if native_bf16 or "bf16" not in p or p == model.reference_path]
    else:
        fallback = CPU_PATHS + (GPU_PATHS if torch.cuda.is_available() else [])
    label = f"{model.model_name} ({Path(directory).name})"
    return Bench(label, model, (lambda: None) if net is None else (lambda: copy.deepcopy(net)),
                 named_paths(args.paths, fallback, native_bf16), fused=fused, from_run=True)


def sample_images(bench: Bench, batch: int) -> np.ndarray:
    size = bench.model.image_size
    return np.random.default_rng(batch).integers(
        0, 256, (batch, size, size, bench.model.clip.channels), dtype=np.uint8)


def member_timings(predict: Predictor, image_size: int) -> list[tuple[str, str, float]] | None:
    """A fused Predictor's members: (model, path, ms/frame on it at batch 16), None otherwise."""
    scorer = getattr(predict, "_score_frames", None)
    if not isinstance(scorer, MembersScorer):
        return None
    return [(m.model_name, path, time_member(run, m, member_size(image_size, m), OFFLINE_BATCH,
                                             MEMBER_TIMING_S))
            for m, run, path in zip(scorer.fused.members, scorer.runs, scorer.paths)]


def emulates_bf16(name: str) -> bool:
    """A CPU path that runs bf16 emulated on a CPU without native bf16 (bf16, bf16_weights,
    compile_bf16); one declared native_bf16 (openvino_bf16) is refused there instead."""
    declared = INFER_PATHS.declaration(name)
    return (declared is not None and declared.precision == BF16 and declared.device == "cpu"
            and not declared.native_bf16)


def path_row(bench: Bench, name: str, predict: Predictor, setup_s: float, args, native_bf16: bool,
             video: Path, decode: tuple[float, float]) -> dict:
    """One path's row: ms and core-ms per frame at each batch, stream fps beside its ceiling."""
    focus = (lambda n: np.ones(n)) if predict.reads_focus else (lambda n: None)
    predict.images(sample_images(bench, 1), focus=focus(1))  # first call: compiles / allocates
    row = {"bench": bench.label, "path": name, "setup_s": setup_s}
    emulated = emulates_bf16(name) and not native_bf16
    for batch in BATCHES:
        if emulated and batch > 1:
            row[batch] = None
            continue
        images, f = sample_images(bench, batch), focus(batch)
        wall, cpu = timed(lambda: predict.images(images, focus=f), 0.0 if emulated else args.budget_s,
                          min_calls=1 if emulated else 3, warmup=1 if emulated else 2)
        row[batch] = (wall / batch, cpu / batch)
    for batch in (1, OFFLINE_BATCH):
        if emulated:
            row[f"stream{batch}"] = None
            continue
        fps, _ = stream_fps(bench.model, predict, video, batch)
        row[f"stream{batch}"] = (fps, ceiling(*decode, row[batch][1]))
    row["members"] = member_timings(predict, bench.model.image_size)
    return row


def bench_rows(bench: Bench, args, native_bf16: bool, video: Path, decode) -> list[dict]:
    rows = []
    for name in bench.paths:
        t_build = time.perf_counter()
        try:
            predict = path_predictor(bench.model, name, path_threads(args.threads, name),
                                     net=bench.fresh_net())
        except AnomalyzooError as exc:  # a path refused here (openvino_bf16 without native bf16)
            print(f"# {bench.label} {name}: skipped: {exc}", file=sys.stderr, flush=True)
            continue
        rows.append(path_row(bench, name, predict, time.perf_counter() - t_build, args,
                             native_bf16, video, decode))
        print(f"# {bench.label} {name}: {rows[-1]}", file=sys.stderr, flush=True)
    if bench.fused and not torch.cuda.is_available():
        rows.append(auto_row(bench, args, native_bf16, video, decode))
    return rows


def auto_row(bench: Bench, args, native_bf16: bool, video: Path, decode) -> dict:
    """The stream's measuring auto for a fused run (stream/auto_path.fused_auto_path): each
    member on the path it chooses, timed as the other rows; its choice printed."""
    threads = torch.get_num_threads()
    t_build = time.perf_counter()
    label, predict, record = fused_auto(bench.model, args.threads, args.auto_batch, args.auto_cache)
    setup_s = time.perf_counter() - t_build
    torch.set_num_threads(threads)  # auto sets the torch paths' threads; the other rows ran on these
    choice = auto_choice(record)
    print(f"# {bench.label} auto (batch {args.auto_batch}) chose {label}: {choice}; fused score "
          f"deviates from all-eager by {record['fused_parity_rel_deviation']:.1e}",
          file=sys.stderr, flush=True)
    row = path_row(bench, "auto", predict, setup_s, args, native_bf16, video, decode)
    row["auto"] = f"{label} (probe batch {args.auto_batch}: {choice})"
    print(f"# {bench.label} auto: {row}", file=sys.stderr, flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="any model= name: resae (128 px, the paper's; the default without --run), resae_lite (64 px), a FrameScorer (feature_gauss, padim, patchcore, colorhist: eager and onnx), or a temporal model (framepred; motion_gauss: eager and onnx), which scores clips through the stream's ring buffer")
    ap.add_argument("--run", action="append", type=Path, default=[], metavar="DIR",
                    help="a trained run directory or export (repeatable): its rows, trained weights")
    ap.add_argument("--auto-batch", type=int, default=1,
                    help="--run of a fused model: the batch its auto row is chosen at (the "
                         "stream's: 1 realtime with one source, 16 offline)")
    ap.add_argument("--auto-cache", action="store_true",
                    help="the auto row reads and writes the user's probe cache, as task=stream "
                         "does (default: a fresh one, so auto measures in this run)")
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
    if args.model is None and not args.run:
        args.model = "resae"
    if args.latency_child:
        return latency_child(args)
    if args.latency:
        if args.run:
            ap.error("--latency takes --model only (random weights)")
        return latency_table(args)
    threads = stream_threads(args.threads)
    torch.set_num_threads(threads)
    native_bf16 = cpu_has_bf16()
    load_before = loadavg()

    rates = matmul_rates(args.budget_s, native_bf16)
    work = Path(tempfile.mkdtemp(prefix="anomalyzoo-bench-"))
    video = write_video(work / "clip.mp4", args.video_frames, args.video_size)
    benches = [run_bench(d, args, native_bf16) for d in args.run]
    if args.model:
        benches.append(model_bench(args, threads, video, work, native_bf16))
    decodes: dict[int, tuple[float, float]] = {}
    rows, headers = [], []
    for bench in benches:
        size = bench.model.image_size
        if size not in decodes:
            decodes[size] = decode_cost(video, size)
        net = bench.fresh_net()
        gflop = None if net is None else gflop_per_frame(net, size, bench.model.reads_focus)
        headers.append((bench, gflop))
        rows += [{**r, "gflop": gflop} for r in bench_rows(bench, args, native_bf16, video, decodes[size])]
    print_table(args, rows, headers, rates, threads, native_bf16, decodes, load_before)


def print_table(args, rows, headers, rates, threads, native_bf16, decodes, load_before):
    def fmt(v, spec):
        return "–" if v is None else format(v, spec)

    w, h = args.video_size
    print(f"Machine: {cpu_name()}, {cores()} cores, {threads} intra-op threads for torch and OpenVINO paths "
          f"({'the same' if args.threads else 'its default'} for ONNX Runtime), OMP_WAIT_POLICY="
          f"{os.environ.get('OMP_WAIT_POLICY')}, torch {torch.__version__}, native bf16: {native_bf16}; "
          f"load average before {load_before}, after {loadavg()} (other processes share these "
          f"cores: timings are medians)")
    rates_line = (f"Matmul rates in this run: fp32 2048^3 {rates['fp32']:.1f} GFLOP/s, bf16 "
                  f"{rates['bf16_n']}^3 {rates['bf16']:.1f} GFLOP/s" + (
                      "" if native_bf16 else
                      f" (fp32 {rates['bf16_n']}^3 {rates['fp32_same_n']:.1f}: bf16 is emulated, "
                      f"{rates['fp32_same_n'] / rates['bf16']:.0f}x slower)"))
    for bench, gflop in headers:
        size = bench.model.image_size
        origin = f" from {bench.model.origin} (precision {bench.model.precision})" if bench.from_run else ""
        print(f"{bench.label} {size}x{size}{origin}: {fmt(gflop, '.3f')} GFLOP/frame (FlopCounterMode).")
    print(rates_line)
    for size, (decode_fps, decode_cs) in decodes.items():
        print(f"Decode + preprocess alone ({w}×{h} mp4 → {size}², reader thread, no model): "
              f"{decode_fps:.1f} frames/s, {decode_cs * 1e3:.2f} core-ms/frame")
    print()
    many = len(headers) > 1 or any(b.from_run for b, _ in headers)
    first = "| run / model " if many else ""
    print(f"{first}| path | b1 ms/frame | b{OFFLINE_BATCH} ms/frame | b64 ms/frame | b64 frames/s | b64 GFLOP/s "
          f"(÷fp32 mm, ÷bf16 mm) | model core-ms/frame b1 / b{OFFLINE_BATCH} | stream b1 fps "
          f"(ceiling, %) | stream b{OFFLINE_BATCH} fps (ceiling, %) | e2e b{OFFLINE_BATCH} vs eager | setup s |")
    print(("|---" if many else "") + "|---|---|---|---|---|---|---|---|---|---|---|")
    bases = {r["bench"]: r for r in rows if r["path"] == "eager"}
    for r in rows:
        ms = {b: None if r[b] is None else r[b][0] * 1e3 for b in BATCHES}
        gflop, base = r["gflop"], bases.get(r["bench"])
        g64 = None if r[64] is None or gflop is None else gflop / r[64][0]

        def stream(key):
            if r[key] is None:
                return "–"
            fps, ceil = r[key]
            return f"{fps:.1f} ({ceil:.0f}, {100 * fps / ceil:.0f} %)"

        key = f"stream{OFFLINE_BATCH}"
        speed = None if (r[key] is None or base is None or base[key] is None) else r[key][0] / base[key][0]
        cs = " / ".join(fmt(None if r[b] is None else r[b][1] * 1e3, ".2f") for b in (1, OFFLINE_BATCH))
        lead = f"| {r['bench']} " if many else ""
        print(f"{lead}| {r['path']} | {fmt(ms[1], '.2f')} "
              f"| {fmt(ms[OFFLINE_BATCH], '.2f')} | {fmt(ms[64], '.2f')} "
              f"| {fmt(None if r[64] is None else 1 / r[64][0], '.1f')} | {fmt(g64, '.1f')} "
              f"({fmt(None if g64 is None else g64 / rates['fp32'], '.2f')}, "
              f"{fmt(None if g64 is None else g64 / rates['bf16'], '.2f')}) | {cs} | {stream('stream1')} "
              f"| {stream(key)} | {fmt(speed, '.2f')}× | {r['setup_s']:.1f} |")
    members = [r for r in rows if r.get("members")]
    if members:
        print(f"\nFused members, each on its path (ms/frame at batch {OFFLINE_BATCH}, the model alone, "
              f"median over {MEMBER_TIMING_S:g} s):")
        for r in members:
            print(f"- {r['bench']} {r['path']}: " + "; ".join(
                f"{i} {model} on {path} {ms:.2f}" for i, (model, path, ms) in enumerate(r["members"])))
    for r in rows:
        if "auto" in r:
            print(f"\n{r['bench']} auto = {r['auto']} (stream/auto_path.fused_auto_path)")
    if not native_bf16:
        print("\nbf16 paths: no native bf16 on this CPU (no AVX512-BF16/AMX); measured at batch 1 with "
              "one call only, larger batches and streaming skipped; infer.path=auto never picks them here.")


if __name__ == "__main__":
    main()

"""How fast does the paper model (resae, 128x128) run on each inference path, on this machine?

    python benchmarks/inference_paths.py [--threads N] [--budget-s 8] [--video-frames 150]
                                         [--paths eager,channels_last,...]

One markdown table from one run. Each path (anomalyzoo/engine/infer_paths.py) is timed
on random-weight resae at batch 1 (streaming) and batch 64 (offline), as the median
ms/frame over as many calls as fit in --budget-s (at least 3). Alongside:
  * GFLOP/frame from torch.utils.flop_counter.FlopCounterMode (a conv's MACs x 2);
  * the machine's practical ceiling: fp32 2048^3 and bf16 matmuls measured in this run
    (bf16 at 512^3 where the CPU has no native bf16: emulated, a 2048^3 takes minutes);
  * end-to-end streaming fps: a cv2-drawn 854x480 25 fps mp4 through the stream task's
    reader thread (decode + preprocess_frame) and scoring, offline mode, batch 1;
  * the speed-up over eager fp32 measured in the same run.
bf16 runs only at batch 1 without native bf16 (a 64-frame batch would take minutes).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from torch.utils.flop_counter import FlopCounterMode

from anomalyzoo.engine.build import build_network
from anomalyzoo.engine.export import DeployedModel
from anomalyzoo.engine.hardware import cpu_has_bf16
from anomalyzoo.engine.infer_paths import Artifacts, build_predictor
from anomalyzoo.registry import load_all
from anomalyzoo.stream.source import End, FrameReader

sys.path.insert(0, str(Path(__file__).resolve().parent))
from decode_cache import write_test_video  # noqa: E402  (the shared 854x480 test clip)

CONF = str(Path(__file__).resolve().parent.parent / "conf")
SIZE = 128
CPU_PATHS = ["eager", "channels_last", "fused", "bf16", "compile", "onnx", "int8"]
GPU_PATHS = ["cuda", "cuda_fp16", "cuda_bf16"]


def paper_network() -> torch.nn.Module:
    load_all()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=["model=resae"])
    torch.manual_seed(0)
    return build_network(cfg.model).eval()


def gflop_per_frame(net) -> float:
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        net(torch.rand(1, 3, SIZE, SIZE))
    return counter.get_total_flops() / 1e9


def median_time(fn, budget_s: float, min_calls: int = 3, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times, start = [], time.perf_counter()
    while len(times) < min_calls or time.perf_counter() - start < budget_s:
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
        if len(times) >= 200:
            break
    return statistics.median(times)


def matmul_gflops(n: int, dtype: torch.dtype, budget_s: float) -> float:
    a, b = torch.rand(n, n).to(dtype), torch.rand(n, n).to(dtype)
    return 2 * n ** 3 / median_time(lambda: a @ b, budget_s, min_calls=1, warmup=1) / 1e9


def stream_fps(model: DeployedModel | None, predict, video: Path) -> float:
    """Frames/s through the stream task's reader thread and scoring, offline, batch 1.
    ``model=None`` times decode + preprocessing alone: the ceiling for any path."""
    reader = FrameReader(video, SIZE, stride=1, realtime=False, queue_size=8)
    start, scored = time.perf_counter(), 0
    reader.start()
    for batch in reader.batches(1):
        if isinstance(batch, End):
            break
        if model is not None:
            model.policy.score(model.errors(predict, np.stack([f.image for f in batch])))
        scored += len(batch)
    return scored / (time.perf_counter() - start)


def realtime_latencies(model: DeployedModel, predict, video: Path, fps: float = 25.0):
    """Per-frame latency (decoded -> scored, ms) of a realtime replay at ``fps``, batch 1, as the
    stream task measures it; -> (latencies, frames dropped)."""
    reader = FrameReader(video, SIZE, stride=1, realtime=True, queue_size=8, pace_fps=fps)
    latencies = []
    reader.start()
    for batch in reader.batches(1):
        if isinstance(batch, End):
            break
        model.errors(predict, np.stack([f.image for f in batch]))
        done = time.perf_counter()
        latencies += [(done - f.captured) * 1e3 for f in batch]
    return latencies, reader.dropped


def bench_model(net, work: Path, video: Path, threads: int | None) -> DeployedModel:
    """Random-weight resae as a deployed model (score rmse, a dual band), int8 calibrated on
    the clip's first frames."""
    calib = np.stack([f.image for f in _first_frames(video, 64)])
    return DeployedModel("resae", SIZE, 1, {"name": "rmse"}, {"name": "dual", "low": 40.0, "high": 60.0},
                         Artifacts(net, SIZE, calib_images=calib, threads=threads, workdir=work),
                         origin=work, weights_from=work, precision="32-true")


# (label, OMP_WAIT_POLICY or None for libgomp's default, intra-op threads: all cores or cores - 1)
LATENCY_CONFIGS = [("default wait, all cores", None, "all"),
                   ("PASSIVE, all cores", "PASSIVE", "all"),
                   ("PASSIVE, cores − 1 (stream default)", "PASSIVE", "budget")]


def latency_child(path: str, threads: int, frames: int) -> None:
    """One realtime replay in this (fresh) process; prints its latency percentiles as JSON."""
    work = Path(tempfile.mkdtemp(prefix="anomalyzoo-bench-"))
    video = work / "clip_854x480.mp4"
    write_test_video(video, frames)
    model = bench_model(paper_network(), work, video, threads)
    _, predict = build_predictor(path, model.artifacts)
    for _ in range(3):  # compile / allocate before the clock
        model.errors(predict, np.zeros((1, SIZE, SIZE, 3), np.uint8))
    lat, dropped = realtime_latencies(model, predict, video)
    print(json.dumps({"n": len(lat), "dropped": dropped, "threads": torch.get_num_threads(),
                      **{f"p{q}": float(np.percentile(lat, q)) for q in (50, 90, 99)}}))


def latency_table(paths: list[str], frames: int) -> None:
    """Realtime (25 fps, batch 1) latency per path and thread/wait setting, each in a fresh
    process (libgomp reads OMP_WAIT_POLICY when it loads), alone and beside one busy process."""
    from anomalyzoo.engine.hardware import cores

    print(f"\nRealtime latency, 854×480 at 25 fps, batch 1, {frames} frames; one busy process = "
          f"`python -c 'while True: pass'` on the same {cores()} cores. Load average before: "
          f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}\n")
    print("| path | threads / OpenMP wait | load | p50 ms | p90 ms | p99 ms | dropped |")
    print("|---|---|---|---|---|---|---|")
    for path in paths:
        for busy in (False, True):
            for label, policy, threads in LATENCY_CONFIGS:
                env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
                if policy:
                    env["OMP_WAIT_POLICY"] = policy
                n = cores() if threads == "all" else max(1, cores() - 1)
                load = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
                try:
                    out = subprocess.run([sys.executable, __file__, "--latency-child", path,
                                          "--threads", str(n), "--video-frames", str(frames)],
                                         env=env, capture_output=True, text=True, check=True).stdout
                finally:
                    if load is not None:
                        load.kill()
                        load.wait()
                r = json.loads(out.strip().splitlines()[-1])
                print(f"| {path} | {r['threads']} / {label} | {'1 busy process' if busy else 'none'} "
                      f"| {r['p50']:.1f} | {r['p90']:.1f} | {r['p99']:.1f} | {r['dropped']} |", flush=True)
    print(f"\nLoad average after: {', '.join(f'{v:.1f}' for v in os.getloadavg())}")


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines()
                    if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return platform.processor() or "unknown CPU"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=None, help="intra-op threads (default: torch's)")
    ap.add_argument("--budget-s", type=float, default=8.0, help="timing budget per measurement")
    ap.add_argument("--video-frames", type=int, default=150)
    ap.add_argument("--paths", default=None, help="comma-separated subset of paths")
    ap.add_argument("--latency", action="store_true",
                    help="only the realtime latency table (fresh process per setting, ±1 busy process)")
    ap.add_argument("--latency-child", metavar="PATH", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.latency_child:
        return latency_child(args.latency_child, args.threads, args.video_frames)
    if args.latency:
        return latency_table(args.paths.split(",") if args.paths else ["eager", "bf16", "onnx"],
                             args.video_frames)
    if args.threads:
        torch.set_num_threads(args.threads)
    threads = torch.get_num_threads()
    paths = args.paths.split(",") if args.paths else CPU_PATHS + (GPU_PATHS if torch.cuda.is_available() else [])
    native_bf16 = cpu_has_bf16()

    net = paper_network()
    gflop = gflop_per_frame(net)
    fp32_peak = matmul_gflops(2048, torch.float32, args.budget_s)
    bf16_n = 2048 if native_bf16 else 512
    bf16_peak = matmul_gflops(bf16_n, torch.bfloat16, args.budget_s)
    fp32_same_n = fp32_peak if bf16_n == 2048 else matmul_gflops(bf16_n, torch.float32, args.budget_s)

    work = Path(tempfile.mkdtemp(prefix="anomalyzoo-bench-"))
    video = work / "clip_854x480.mp4"
    write_test_video(video, args.video_frames)
    calib = np.stack([f.image for f in _first_frames(video, 64)])
    decode_fps = stream_fps(None, None, video)
    model = DeployedModel("resae", SIZE, 1, {"name": "rmse"}, {"name": "dual", "low": 40.0, "high": 60.0},
                          Artifacts(net, SIZE, calib_images=calib, threads=threads, workdir=work),
                          origin=work, weights_from=work, precision="32-true")

    rows, base = [], {}
    for name in paths:
        t_build = time.perf_counter()
        net_copy = paper_network()  # each path may convert the module in place (NHWC, CUDA)
        _, predict = build_predictor(name, replace(model.artifacts, net=net_copy))
        model.errors(predict, calib[:1])  # first call: compiles / allocates
        row = {"path": name, "setup_s": time.perf_counter() - t_build}
        for batch in (1, 64):
            if name == "bf16" and not native_bf16 and batch == 64:
                row[batch] = None
                continue
            images = np.random.default_rng(batch).integers(0, 256, (batch, SIZE, SIZE, 3), dtype=np.uint8)
            budget = 0.0 if name == "bf16" and not native_bf16 else args.budget_s
            min_calls = 1 if name == "bf16" and not native_bf16 else 3
            row[batch] = median_time(lambda: model.errors(predict, images), budget,
                                     min_calls=min_calls, warmup=1 if budget == 0 else 2) / batch
        skip_stream = name == "bf16" and not native_bf16
        row["stream"] = None if skip_stream else stream_fps(model, predict, video)
        rows.append(row)
        if name == "eager":
            base = row
        print(f"# {name}: b1 {row[1] * 1e3:.2f} ms/frame, b64 {row[64]} s/frame, "
              f"stream {row['stream']} fps, setup {row['setup_s']:.1f} s", file=sys.stderr)

    print_table(rows, base, gflop, fp32_peak, bf16_peak, bf16_n, fp32_same_n, threads, native_bf16,
                decode_fps)


def _first_frames(video: Path, n: int):
    reader = FrameReader(video, SIZE, stride=1, realtime=False, queue_size=n + 1)
    reader.start()
    frames = []
    for batch in reader.batches(n):
        if isinstance(batch, End) or len(frames) >= n:
            break
        frames.extend(batch)
    reader.stop()
    return frames[:n]


def print_table(rows, base, gflop, fp32_peak, bf16_peak, bf16_n, fp32_same_n, threads, native_bf16,
                decode_fps):
    def fmt(v, spec):
        return "–" if v is None else format(v, spec)

    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"Machine: {cpu_name()}, {os.cpu_count()} cores, {threads} intra-op threads, torch "
          f"{torch.__version__}, native bf16: {native_bf16}, load average at the end {load} "
          f"(other processes share these cores: timings are medians)")
    print(f"resae 128x128: {gflop:.3f} GFLOP/frame (FlopCounterMode). Matmul ceiling in this run: "
          f"fp32 2048^3 {fp32_peak:.1f} GFLOP/s; bf16 {bf16_n}^3 {bf16_peak:.2f} GFLOP/s "
          f"(fp32 {bf16_n}^3 {fp32_same_n:.1f} GFLOP/s: bf16 is {fp32_same_n / bf16_peak:.0f}x slower)"
          if not native_bf16 else
          f"resae 128x128: {gflop:.3f} GFLOP/frame. Matmul: fp32 {fp32_peak:.1f}, bf16 {bf16_peak:.1f} GFLOP/s")
    print(f"Decode + preprocess alone (reader thread, no model): {decode_fps:.1f} frames/s")
    print()
    print("| path | b1 ms/frame | b1 frames/s | b64 ms/frame | b64 frames/s | b1 GFLOP/s (÷fp32 mm, ÷bf16 mm) "
          "| b64 GFLOP/s (÷fp32 mm) | stream e2e fps (854×480 mp4, b1) | speed-up b1 / b64 / e2e vs eager "
          "| setup s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        b1, b64 = r[1], r[64]
        g1 = gflop / b1
        g64 = None if b64 is None else gflop / b64
        speed = (f"{base[1] / b1:.2f}× / {fmt(None if b64 is None else base[64] / b64, '.2f')}× / "
                 f"{fmt(None if r['stream'] is None else r['stream'] / base['stream'], '.2f')}×")
        print(f"| {r['path']} | {b1 * 1e3:.2f} | {1 / b1:.1f} | {fmt(None if b64 is None else b64 * 1e3, '.2f')} "
              f"| {fmt(None if b64 is None else 1 / b64, '.1f')} | {g1:.1f} ({g1 / fp32_peak:.2f}, "
              f"{g1 / bf16_peak:.2f}) | {fmt(g64, '.1f')} ({fmt(None if g64 is None else g64 / fp32_peak, '.2f')}) "
              f"| {fmt(r['stream'], '.1f')} | {speed} | {r['setup_s']:.1f} |")
    if not native_bf16:
        print("\nbf16: no native bf16 on this CPU (no AVX512-BF16/AMX); measured at batch 1 with one call "
              "only, batch 64 and streaming skipped; infer.path=auto never picks it here.")


if __name__ == "__main__":
    main()

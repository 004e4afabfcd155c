"""How fast do frames reach the model: decoding 854x480 video vs reading the frame cache.

    python benchmarks/decode_cache.py [--frames 500] [--repeats 3] [--size 128]

Writes the shared cv2-drawn 854x480, 25 fps mp4 (benchmarks/common/video.py: moving texture
and a moving "instrument"), then times, each as the median over --repeats runs:
  * baseline: decode + preprocess_frame at the newest preprocessing version (its decoder:
    PyAV's for version 3), no cache;
  * cache build (first pass): the same, streamed into a fresh FrameCache entry;
  * cache build at stride 25 (1 fps): grab() skips the frames it does not keep;
  * cache read: memmap batches of 64 copied into a float [B,3,S,S] torch tensor,
    in order and in shuffled order (as a training DataLoader reads).
Cache reads come from the OS page cache (the entry was just written): this is the
steady state of epoch 2 onwards, not a cold disk read.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import av
import cv2
import numpy as np
import torch

from anomalyzoo.data import video as video_io
from anomalyzoo.data.cache import FrameCache
from anomalyzoo.data.preprocess import PREPROCESS_VERSION, preprocess_frame, uses_pyav
from common.video import HEIGHT, WIDTH, write_test_video

BATCH = 64


def median_seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, default=128)
    args = parser.parse_args()
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = tmp / "bench.mp4"
        write_test_video(path, args.frames)
        fresh = iter(range(10**6))

        def baseline():
            for _, frame in video_io.iter_frames(path, 1, pyav=uses_pyav(PREPROCESS_VERSION)):
                preprocess_frame(frame, args.size)

        def build(stride):
            return lambda: FrameCache(tmp / f"cache{next(fresh)}", args.size, stride).video(path)

        frames = FrameCache(tmp / "read", args.size, 1).video(path).frames
        order = np.random.default_rng(0).permutation(len(frames))

        def read(shuffled: bool):
            def run():
                for start in range(0, len(frames), BATCH):
                    idx = np.sort(order[start:start + BATCH]) if shuffled else slice(start, start + BATCH)
                    batch = torch.from_numpy(np.array(frames[idx]))  # copy out of the memmap
                    batch.permute(0, 3, 1, 2).float().div_(255.0)
            return run

        base = median_seconds(baseline, args.repeats)
        rows = [
            ("baseline: decode + resize, no cache", base),
            ("cache build, first pass (stride 1)", median_seconds(build(1), args.repeats)),
            ("cache build, stride 25 (1 fps; per source frame)", median_seconds(build(25), args.repeats)),
            ("cache read, sequential batches of 64", median_seconds(read(False), args.repeats)),
            ("cache read, shuffled batches of 64", median_seconds(read(True), args.repeats)),
        ]

    print(f"{args.frames} frames {WIDTH}x{HEIGHT} mp4v -> {args.size}x{args.size}, "
          f"median of {args.repeats}, preprocessing version {PREPROCESS_VERSION}, OpenCV "
          f"{cv2.__version__}, PyAV {av.__version__}, torch {torch.__version__}\n")
    print("| path | median s | frames/s | x baseline |")
    print("|---|---:|---:|---:|")
    for name, seconds in rows:
        print(f"| {name} | {seconds:.3f} | {args.frames / seconds:,.0f} | {base / seconds:.2f} |")


if __name__ == "__main__":
    main()

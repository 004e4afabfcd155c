"""How long does the synthetic generator take per frame on one core (render + mp4v write)?

    python benchmarks/synthetic_rate.py [--layout saras] [--videos 2] [--repeats 3]

Renders, in this process on one OpenCV thread (as each generator worker does), the first
--videos normal and the first --videos test videos of the layout's default plan, and prints
the median CPU time per frame and per megapixel-frame (CPU, not wall time: on a shared
machine it is what one idle core would take; the wall time is printed beside it). The
generator's announcement
(anomalyzoo/data/synthetic/announce.py ``SECONDS_PER_MEGAPIXEL_FRAME``) is this figure, so
its "about N s" is what the generator takes on a machine like this one. Also prints the time
one worker process takes to start (imports) before it renders its first frame.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2

from anomalyzoo.data.synthetic.params import resolve
from anomalyzoo.data.synthetic.writer import plan_jobs, render_job


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", default="saras")
    parser.add_argument("--videos", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    cfg = resolve(args.layout, {})
    jobs = plan_jobs(args.layout, cfg)
    normal = [j for j in jobs if not j.spans][:args.videos]
    test = [j for j in jobs if j.spans][:args.videos]
    chosen = normal + test
    frames = sum(j.n_frames for j in chosen)
    megapixels = cfg["width"] * cfg["height"] / 1e6
    cpu, wall = [], []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            start, start_cpu = time.perf_counter(), time.process_time()
            for job in chosen:
                render_job(job, tmp)
            cpu.append(time.process_time() - start_cpu)
            wall.append(time.perf_counter() - start)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import anomalyzoo.data.synthetic.worker"], check=True,
                   cwd=Path(__file__).resolve().parents[1])
    startup = time.perf_counter() - start
    per_frame = statistics.median(cpu) / frames
    print(f"| layout | frames ({len(normal)} normal + {len(test)} test videos) | size | "
          f"CPU ms / frame | CPU s / megapixel-frame | wall ms / frame | worker start s |")
    print("|---|---|---|---|---|---|---|")
    print(f"| {args.layout} | {frames} | {cfg['width']}x{cfg['height']} | {per_frame * 1e3:.1f} | "
          f"{per_frame / megapixels:.4f} | {statistics.median(wall) / frames * 1e3:.1f} | "
          f"{startup:.1f} |")


if __name__ == "__main__":
    main()

"""How long does the synthetic generator take per frame on one core (render + mp4v write)?

    python benchmarks/synthetic_rate.py [--layout saras] [--normal 2] [--repeats 3]

Renders, in this process on one OpenCV thread (as each generator worker does), the first
--normal normal videos and the first test video of each anomaly type of the layout's default
plan, and prints the CPU time per frame of each kind, then the plan's frame-weighted mean per
frame and per megapixel-frame (CPU, not wall time: on a shared machine it is what one idle
core would take; the wall time is printed beside it). The generator's announcement
(anomalyzoo/data/synthetic/announce.py ``SECONDS_PER_MEGAPIXEL_FRAME``) is that mean, so its
"about N s" is what the generator takes on idle cores like these. Also prints the CPU time
one worker process takes to start (its imports) before it renders its first frame.
"""
from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
from common.measure import cpu_name, loadavg

from anomalyzoo.data.synthetic.params import resolve
from anomalyzoo.data.synthetic.writer import plan_jobs, render_job


def cpu_per_frame(job, repeats: int) -> tuple[float, float]:
    """-> (median CPU s, median wall s) per frame of rendering ``job``."""
    cpu, wall = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            start, start_cpu = time.perf_counter(), time.process_time()
            render_job(job, tmp)
            cpu.append(time.process_time() - start_cpu)
            wall.append(time.perf_counter() - start)
    return statistics.median(cpu) / job.n_frames, statistics.median(wall) / job.n_frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", default="saras")
    parser.add_argument("--normal", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    cfg = resolve(args.layout, {})
    jobs = plan_jobs(args.layout, cfg)
    kinds = {f"normal {j.name}": j for j in [j for j in jobs if not j.spans][:args.normal]}
    for job in jobs:
        kind = f"test, {job.spans[0].type}" if job.spans else None
        if kind and kind not in kinds:
            kinds[kind] = job
    rates = {kind: cpu_per_frame(job, args.repeats) for kind, job in kinds.items()}
    normal = statistics.mean(cpu for kind, (cpu, _) in rates.items() if kind.startswith("normal"))
    test = statistics.mean(cpu for kind, (cpu, _) in rates.items() if kind.startswith("test"))
    normal_frames = sum(j.n_frames for j in jobs if not j.spans)
    test_frames = sum(j.n_frames for j in jobs if j.spans)
    mean = (normal * normal_frames + test * test_frames) / (normal_frames + test_frames)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", "import anomalyzoo.data.synthetic.worker"], check=True,
                   cwd=Path(__file__).resolve().parents[1])
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    startup = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    megapixels = cfg["width"] * cfg["height"] / 1e6
    print(f"CPU: {cpu_name()}; load average {loadavg()}; {args.layout} {cfg['width']}x"
          f"{cfg['height']}, medians of {args.repeats}\n")
    print("| video | CPU ms / frame | wall ms / frame |")
    print("|---|---|---|")
    for kind, (cpu, wall) in rates.items():
        print(f"| {kind} | {cpu * 1e3:.1f} | {wall * 1e3:.1f} |")
    print(f"\nthe default plan ({normal_frames} normal + {test_frames} test frames): "
          f"{mean * 1e3:.1f} CPU ms / frame, {mean / megapixels:.4f} CPU s / megapixel-frame; "
          f"a worker's start (its imports) takes {startup:.1f} CPU s")


if __name__ == "__main__":
    main()

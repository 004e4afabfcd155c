"""Does the live dashboard slow the stream? fps with it off, on, and on with a browser watching.

    python benchmarks/dashboard_overhead.py [--models tiny_ae,resae_lite] [--frames 1500]
                                            [--repeats 5] [--threads 1]

One markdown table from one run. Each model is trained for one epoch on a tiny generated
SARAS layout (weights do not change the cost), then ``task=stream`` scores the shared
854x480 25 fps clip (benchmarks/common/video.py) in offline mode (as fast as it can:
any per-frame cost of the dashboard shows in full), batch 1, stride 1, three ways:
  * off: ``stream.dashboard=false``;
  * on, no browser: the server runs, nobody watches;
  * on + browser: headless Chromium (Debian's chromium + chromium-driver, via selenium)
    has the page open before the first frame and redraws it throughout.
The three runs alternate within each repeat, and the table shows the median fps of the
repeats and its ratio to "off" in this run. tiny_ae is the worst case (hundreds of
frames/s, so bookkeeping per frame weighs most); resae_lite is a deployable model. The
browser shares the machine's cores with the stream, as it would on a one-box deployment.
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from anomalyzoo.config import compose
from anomalyzoo.dashboard import live
from anomalyzoo.data.synthetic import generate
from anomalyzoo.tasks import run
from common.measure import cpu_name
from common.video import write_test_video

WAYS = ("off", "on, no browser", "on + browser")


def train(model: str, data: Path, out: Path) -> Path:
    run(compose([f"model={model}", f"data.root={data}", "data.stride=2", "data.calib_videos=1",
                 f"data.cache_dir={out / 'cache'}", f"run_dir={out / 'run'}",
                 "trainer.max_epochs=1", "trainer.enable_progress_bar=false"]))
    return out / "run"


def browser():
    from selenium import webdriver

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium")
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1280,1000"):
        opts.add_argument(arg)
    return webdriver.Chrome(options=opts,
                            service=webdriver.ChromeService(executable_path=shutil.which("chromedriver")))


class Watched(live.LiveDashboard):
    """The dashboard with a browser on the page before the stream's clock starts."""

    driver = None

    def started(self, info):
        super().started(info)
        if self.driver is not None:
            self.driver.get(self.url)
            end = time.monotonic() + 20
            while not self.server.hub.clients and time.monotonic() < end:
                time.sleep(0.02)
            if not self.server.hub.clients:
                raise RuntimeError("the browser did not connect")

    def finished(self, summary):
        super().finished(summary)
        self.close()  # frees the port and the thread before the next repeat


def browser_cpu_s() -> float:
    """CPU seconds used so far by every chromium process (renderer, GPU, browser)."""
    total = 0.0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        name, fields = text[text.index("(") + 1:text.rindex(")")], text[text.rindex(")") + 2:].split()
        if "chrom" in name:
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def stream_fps(from_run: Path, clip: Path, out: Path, way: str, threads: int, driver) -> dict:
    """fps, this process's CPU ms per frame (stream, reader and server threads), browser cores."""
    Watched.driver = driver if way == "on + browser" else None
    overrides = ["task=stream", f"from_run={from_run}", f"source={clip}", f"run_dir={out}",
                 "stream.console=false", f"threads={threads}", "infer.path=eager",
                 "stream.stride=1", "stream.mode=offline", "stream.batch_size=1",
                 f"stream.dashboard={way != 'off'}", "stream.dashboard_port=0"]
    cpu, browser_cpu = time.process_time(), browser_cpu_s()
    summary = run(compose(overrides))
    cpu, browser_cpu = time.process_time() - cpu, browser_cpu_s() - browser_cpu
    if way == "on + browser":
        driver.get("about:blank")
    # (process time includes the model's load and warm-up: the same in every way)
    return {"fps": summary["fps"], "cpu_ms": 1e3 * cpu / summary["frames_scored"],
            "browser": browser_cpu / summary["wall_s"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="tiny_ae,resae_lite")
    ap.add_argument("--frames", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        sys.exit("needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)")
    live.LiveDashboard = Watched  # stream/task.py imports the class when the stream starts
    torch.set_num_threads(args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="dashboard_overhead_"))
    data = generate("saras", tmp / "saras", width=64, height=64, normal_videos=4, test_videos=1,
                    frames=40, test_frames=40, workers=1)
    clip = tmp / "clip.mp4"
    write_test_video(clip, args.frames)
    driver = browser()
    rows = []
    try:
        for model in args.models.split(","):
            from_run = train(model, data, tmp / model)
            fps = {way: [] for way in WAYS}
            for r in range(args.repeats):
                for i, way in enumerate(WAYS):  # a stream directory each: one run per directory
                    fps[way].append(stream_fps(from_run, clip, tmp / model / f"s{r}-{i}", way,
                                               args.threads, driver))
            rows.append((model, {way: {k: statistics.median(m[k] for m in v) for k in v[0]}
                                 for way, v in fps.items()}, fps))
    finally:
        driver.quit()
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"CPU: {cpu_name()}, {os.cpu_count()} logical cores; torch {torch.__version__}, "
          f"{args.threads} intra-op thread(s); {args.frames} frames of 854x480 per stream, "
          f"offline, batch 1; median of {args.repeats} repeats\n")
    print("| model | off fps | on, no browser fps (÷off) | on + browser fps (÷off) | "
          "CPU ms/frame off / on / browser | browser cores busy | fps of each repeat (off / on / browser) |")
    print("|---|---|---|---|---|---|---|")
    for model, med, raw in rows:
        off, on, seen = (med[w] for w in WAYS)
        spread = " / ".join(",".join(f"{m['fps']:.0f}" for m in raw[w]) for w in WAYS)
        print(f"| {model} | {off['fps']:.1f} | {on['fps']:.1f} ({on['fps'] / off['fps']:.3f}) "
              f"| {seen['fps']:.1f} ({seen['fps'] / off['fps']:.3f}) "
              f"| {off['cpu_ms']:.2f} / {on['cpu_ms']:.2f} / {seen['cpu_ms']:.2f} "
              f"| {seen['browser']:.2f} | {spread} |")


if __name__ == "__main__":
    main()

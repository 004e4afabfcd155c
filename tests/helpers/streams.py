"""Streaming a run or an export over a tiny video, and comparing what it scored with the run's
test stage (scores.csv)."""
import csv
import json
from pathlib import Path

import pytest
from conftest import compose_cfg

from anomalyzoo.tasks import run
from anomalyzoo.stream.observer import StreamObserver

# the test video whose stage rows the export and fused tests compare a stream with
VIDEO = "test_2"

# bf16 keeps 8 mantissa bits (a relative step of 2^-8 per value); a frame's error averages
# thousands of such values, so bf16 and fp32 errors of one frame agree to this fraction
# (measured: 2e-4 at 32x32 between bf16 at batch 16 and fp32 at batch 1)
BF16_REL_TOLERANCE = 2e-3


def stream_run(from_dir, source, out: Path, *overrides) -> dict:
    # one intra-op thread: tiny models on a shared 2-core CI box run faster without OpenMP
    # contention; eager unless a test picks a path (auto would export ONNX first, seconds)
    path = [] if any(o.startswith("infer.path=") for o in overrides) else ["infer.path=eager"]
    return run(compose_cfg(["task=stream", f"from_run={from_dir}", f"source={source}",
                            f"run_dir={out}", "stream.console=false", "threads=1",
                            *path, *overrides]))


def export_run(trained: Path, out: Path) -> Path:
    """task=export of ``trained`` into ``out``."""
    run(compose_cfg(["task=export", f"from_run={trained}", f"run_dir={out}"]))
    return out


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def stage_rows(trained_run, video):
    with open(trained_run / "scores.csv") as f:
        return [r for r in csv.DictReader(f) if r["video"] == video]


def stage_of(trained: Path, video: str = VIDEO) -> tuple[dict[int, float], dict[int, int]]:
    """The test stage's ({frame: error}, {frame: prediction}) of one video."""
    rows = stage_rows(trained, video)
    return ({int(r["frame"]): float(r["error"]) for r in rows},
            {int(r["frame"]): int(r["prediction"]) for r in rows})


def scores_csv(run_dir) -> dict[tuple[str, int], float]:
    """{(video, frame): error} of every row of a run's scores.csv."""
    with open(run_dir / "scores.csv") as f:
        return {(r["video"], int(r["frame"])): float(r["error"]) for r in csv.DictReader(f)}


def run_precision(run: Path) -> str:
    return json.loads((run / "metrics.json").read_text())["params"]["precision"]


def assert_stream_matches_stage(rows, expected, rel_tol: float, threshold: dict):
    assert [r["frame"] for r in rows] == [int(e["frame"]) for e in expected]
    bounds = [v for k, v in threshold.items() if k in ("high", "low") and v is not None]
    for r, e in zip(rows, expected):
        error = float(e["error"])
        tol = rel_tol * abs(error)
        assert r["error"] == pytest.approx(error, abs=max(tol, 1e-3))
        assert r["time"] == pytest.approx(r["frame"] / 25.0)
        # a label may differ only for a frame closer to a threshold than the error tolerance
        if all(abs(error - b) > tol for b in bounds):
            assert r["label"] == int(e["prediction"])


class Recorder(StreamObserver):
    """Records what a viewer sees; images every 3rd frame, like a rate-limited dashboard."""

    def __init__(self, fail_on_frame=None):
        self.calls, self.frames, self.images, self.events = [], [], [], []
        self.fail_on_frame = fail_on_frame

    def started(self, info):
        self.calls.append(("started", info))

    def wants_images(self, step):
        return step.frame % 3 == 0

    def frame(self, step, latency_ms, image, recon):
        if step.frame == self.fail_on_frame:
            raise ConnectionResetError("browser went away")
        self.frames.append(step.record())
        if image is not None:
            self.images.append((image.shape, image.dtype, recon.shape, recon.dtype))

    def event(self, event):
        self.events.append(event.row())

    def finished(self, summary):
        self.calls.append(("finished", summary))

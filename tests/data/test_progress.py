"""What a long step says: generation is announced before its first frame and summed up when
done, a load's cache decode and a closed-form fit each log one line with the right counts
(no line per video), and a worker's progress lines add up to the frames it wrote."""
from __future__ import annotations

import io
import json
import logging
import re
from pathlib import Path

import pytest
import torch
from conftest import compose_cfg
from data_fixtures import data_cfg, write_saras

from anomalyzoo.__main__ import announce_generation
from anomalyzoo.data import build_splits
from anomalyzoo.data.progress import Progress
from anomalyzoo.data.sources.roots import synthetic_root
from anomalyzoo.data.synthetic import generate, worker, writer
from anomalyzoo.data.synthetic.announce import announce_first_use, estimate_s
from anomalyzoo.data.synthetic.params import resolve
from anomalyzoo.registry import MODELS

# 2 normal videos of 8 frames, 1 test video of 24: 40 frames at 32 x 32, in this process
SMALL = dict(width=32, height=32, normal_videos=2, test_videos=1, frames=8, test_frames=24,
             workers=1)


class DiskAtEachLine(logging.Handler):
    """Each record's message with the videos that were on disk under ``where`` as it was
    logged: which lines came before the first frame, and which after the last."""

    def __init__(self, where: Path):
        super().__init__(logging.DEBUG)
        self.where, self.lines = where, []

    def emit(self, record):
        self.lines.append((record.getMessage(), sorted(p.name for p in self.where.rglob("*.mp4"))))


@pytest.fixture
def synthetic_lines(tmp_path):
    logger = logging.getLogger("anomalyzoo.data.synthetic")
    handler, level = DiskAtEachLine(tmp_path), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    yield handler.lines
    logger.removeHandler(handler)
    logger.setLevel(level)


def test_generation_is_announced_before_its_first_frame_and_summed_up_when_done(
        tmp_path, synthetic_lines):
    root = tmp_path / "saras"
    generate("saras", root, **SMALL)
    (first, on_disk_then), (last, on_disk_at_end) = synthetic_lines[0], synthetic_lines[-1]
    assert on_disk_then == []  # said before any frame was written
    assert f"generating 3 videos (40 frames, 32x32) into {root}, once" in first
    seconds = float(re.search(r"about (\d+) s with 1 worker process on idle cores", first).group(1))
    assert seconds == round(estimate_s(resolve("saras", SMALL)))
    assert last.startswith("synthetic saras: generated 3 videos (40 frames) in ")
    assert last.endswith(f"-> {root}")
    assert on_disk_at_end == ["clip_01.mp4", "clip_02.mp4", "test_01.mp4"]
    assert len(synthetic_lines) == 2  # nothing per video


def test_the_command_line_announces_a_missing_copy_once_and_the_generator_does_not_repeat_it(
        tmp_path, synthetic_lines):
    cfg = data_cfg("saras", tmp_path / "cache", image_size=16, calib_videos=1,
                   synthetic={"seed": 0, "intensity": 1.0, **SMALL})
    root = synthetic_root(cfg, "saras")
    announce_first_use(cfg)
    assert len(synthetic_lines) == 1 and str(root) in synthetic_lines[0][0]
    assert not root.exists()  # said only: the task generates it
    build_splits(cfg)  # generates the copy: its summary line, not a second announcement
    assert [line for line, _ in synthetic_lines][1].startswith("synthetic saras: generated 3 ")
    announce_first_use(cfg)  # the copy exists now
    assert len(synthetic_lines) == 2


def test_the_command_line_says_it_before_loading_anything_and_only_for_a_fit(
        tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "cache"))
    sizes = [f"+data.synthetic.{key}={value}" for key, value in SMALL.items()]
    for quiet in (["task=stream", *sizes], ["-m", *sizes], ["model=nope", *sizes]):
        announce_generation(quiet)  # no fit, a Hydra flag, a config only the task composes
        assert capsys.readouterr().out == ""
    announce_generation(sizes)
    line = capsys.readouterr().out
    assert re.fullmatch(r"\[\d{4}-\d\d-\d\d [\d:,]+\]\[anomalyzoo\.data\.synthetic\.announce\]\[INFO\] - "
                        r"synthetic saras: generating 3 videos \(40 frames, 32x32\) into "
                        + re.escape(str(tmp_path / "cache" / "synthetic")) + r"/saras-\w+, .*\n",
                        line)
    assert not (tmp_path / "cache").exists()  # said only


def test_a_load_decodes_under_one_summary_line_and_none_per_video(tmp_path, caplog, capsys):
    root = write_saras(tmp_path / "saras", train={"clip_01": 20, "clip_02": 20, "clip_03": 20},
                       test={"test_01": 30}, anomalies=[("test_01", 5, 10, "smoke")])
    cfg = data_cfg("saras", tmp_path / "cache", root=str(root), calib_videos=1)
    caplog.set_level(logging.DEBUG, logger="anomalyzoo.data.cache")
    build_splits(cfg)
    lines = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "anomalyzoo.data.cache"]
    info = [m for level, m in lines if level >= logging.INFO]
    # stride 2: 10 frames from each 20-frame clip, 15 from the 30-frame test clip
    assert len(info) == 1, info
    assert re.fullmatch(rf"frame cache: decoded 4 videos \(45 frames at 16 px\) in \d+ s -> "
                        rf"{re.escape(str(tmp_path / 'cache' / 'frames'))}", info[0])
    assert sum(m.startswith("frame cache: decoding ") for level, m in lines
               if level == logging.DEBUG) == 4  # the per-video lines are DEBUG's
    assert capsys.readouterr().err == ""  # stderr is no terminal here: no bar
    caplog.clear()
    build_splits(cfg)  # every entry cached: nothing decoded, nothing said
    assert not [r for r in caplog.records
                if r.name == "anomalyzoo.data.cache" and r.levelno >= logging.INFO]


def test_a_worker_reports_every_frame_it_writes_and_stray_output_counts_for_nothing(
        tmp_path, monkeypatch, capsys):
    # 2 videos of 30 and 24 frames: a report every 25 frames, and each video's remainder
    cfg = resolve("saras", {**SMALL, "normal_videos": 1, "frames": 30})
    jobs = writer.plan_jobs("saras", cfg)
    results = tmp_path / "results.json"
    payload = {"jobs": [writer.asdict(job) for job in jobs], "root": str(tmp_path / "out"),
               "results": str(results)}
    monkeypatch.setattr("sys.stdin", io.StringIO(json.dumps(payload)))
    worker.main()
    lines = capsys.readouterr().out.encode().splitlines(keepends=True)
    assert [writer._progress_frames(line) for line in lines] == [25, 5, 24]
    assert len(json.loads(results.read_text())) == 2
    assert writer._progress_frames(b"some library's own output 25\n") == 0
    assert writer._progress_frames(b"anomalyzoo-progress many\n") == 0


def test_a_bar_counts_from_every_thread_and_is_off_where_stderr_is_no_terminal(capsys):
    with Progress(10, "video", "test", initial=3) as bar:
        bar.advance(2)
        bar.advance()
    assert bar.count == 6
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("model, overrides, fitted", [
    ("colorhist", [], r"a Gaussian to 6 frames' \d+-dim features"),
    ("padim", ["model.input_size=32", "model.backbone=efficientnet_lite0_random",
               "model.layers=[stage2,stage3]", "model.dims=32"],
     r"64 per-position Gaussians \(32 dims\) to 6 frames"),
    ("patchcore", ["model.input_size=32", "model.backbone=efficientnet_lite0_random",
                   "model.coreset_size=8", "model.patches_per_frame=4"],
     r"a bank of 8 patches chosen from 24 \(up to 4 per frame\)"),
])
def test_a_closed_form_fit_logs_one_line_with_its_counts(model, overrides, fitted, caplog):
    torch.set_num_threads(1)  # tiny tensors (conftest gives the thread count back)
    torch.manual_seed(0)
    net = MODELS.get(model)(compose_cfg([f"model={model}", *overrides]).model)
    caplog.set_level(logging.INFO, logger="anomalyzoo.models")
    with torch.no_grad():
        for _ in range(2):
            net.observe(torch.rand(3, 3, 32, 32))
        net.fit_observed()
    lines = [r.getMessage() for r in caplog.records if r.name.startswith("anomalyzoo.models")]
    assert len(lines) == 1, lines
    assert re.fullmatch(rf"model={model}: fitted {fitted} in \d+\.\d s", lines[0])

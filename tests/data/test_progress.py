"""What a long step says: generation is announced before its first frame and summed up when
done, a load's cache decode and a closed-form fit each log one line with the right counts
(no line per video; none for a load that fails), a worker's progress lines add up to the
frames it wrote, and a line logged under a shown bar is written once, through tqdm."""
from __future__ import annotations

import io
import json
import logging
import re
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import compose_cfg
from data_fixtures import data_cfg, write_folder, write_saras
from omegaconf import OmegaConf

from anomalyzoo.__main__ import announce_generation
from anomalyzoo.data import build_splits
from anomalyzoo.data import video as video_io
from anomalyzoo.data.generate_task import generate as generate_task
from anomalyzoo.data.progress import Progress
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.data.sources.roots import synthetic_root
from anomalyzoo.data.synthetic import announce, generate, worker, writer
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


class BarCountingNothing(Progress):
    def advance(self, n: int = 1) -> None:
        pass


def test_generation_is_announced_before_its_first_frame_and_summed_up_when_done(
        tmp_path, synthetic_lines, monkeypatch):
    root = tmp_path / "saras"
    # the summary counts the plan's frames, not the progress the workers reported
    monkeypatch.setattr(writer, "Progress", BarCountingNothing)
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


def test_task_generate_logs_the_generators_summary_only(tmp_path, caplog):
    cfg = OmegaConf.create({"data": data_cfg("saras", tmp_path / "cache", root=str(tmp_path / "out"),
                                             synthetic={"seed": 0, "intensity": 1.0, **SMALL})})
    caplog.set_level(logging.INFO, logger="anomalyzoo")
    assert generate_task(cfg) == {"root": str(tmp_path / "out")}
    lines = [r.getMessage() for r in caplog.records if r.name.startswith("anomalyzoo")]
    assert [line.split(":")[0] for line in lines] == ["synthetic saras"] * 2, lines
    assert "generating 3 videos" in lines[0] and "generated 3 videos (40 frames)" in lines[1]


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
    for quiet in (["task=stream", *sizes], ["-m", *sizes], ["model=nope", *sizes],
                  ["data.image_size=5000", *sizes]):
        # no fit, a Hydra flag, a config only the task composes, a size the run refuses
        announce_generation(quiet)
        assert capsys.readouterr().out == ""
    announce_generation(sizes)
    line = capsys.readouterr().out
    assert re.fullmatch(r"\[\d{4}-\d\d-\d\d [\d:,]+\]\[anomalyzoo\.data\.synthetic\.announce\]\[INFO\] - "
                        r"synthetic saras: generating 3 videos \(40 frames, 32x32\) into "
                        + re.escape(str(tmp_path / "cache" / "synthetic")) + r"/saras-\w+, .*\n",
                        line)
    assert not (tmp_path / "cache").exists()  # said only


def test_the_early_announcement_says_nothing_whatever_goes_wrong_in_it(
        tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "cache"))

    def broken(data_cfg):
        raise RuntimeError("a bug in the early step")

    monkeypatch.setattr(announce, "announce_first_use", broken)
    announce_generation([f"+data.synthetic.{key}={value}" for key, value in SMALL.items()])
    assert capsys.readouterr() == ("", "")  # no traceback: the command goes on to its own checks
    assert announce.log.handlers == [] and announce.log.level == logging.NOTSET


def saras_videos(tmp_path: Path):
    # stride 2: 10 frames from each 20-frame clip, 15 from the 30-frame test clip
    root = write_saras(tmp_path / "saras", train={"clip_01": 20, "clip_02": 20, "clip_03": 20},
                       test={"test_01": 30}, anomalies=[("test_01", 5, 10, "smoke")])
    return data_cfg("saras", tmp_path / "cache", root=str(root), calib_videos=1)


def folder_images(tmp_path: Path):
    # 10 normal images: 7 train, 2 calib, 1 test; an empty type folder is no entry
    root = write_folder(tmp_path / "images", 10, {"scratch": 3, "empty": 0})
    return data_cfg("folder", tmp_path / "cache", root=str(root))


@pytest.mark.parametrize("source, decoded", [
    (saras_videos, r"4 videos \(45 frames at 16 px\)"),
    (folder_images, r"4 image lists \(13 frames at 16 px\)"),
])
def test_a_load_decodes_under_one_summary_line_and_none_per_entry(source, decoded, tmp_path,
                                                                  caplog, capsys):
    cfg = source(tmp_path)
    caplog.set_level(logging.DEBUG, logger="anomalyzoo.data.cache")
    build_splits(cfg)
    lines = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == "anomalyzoo.data.cache"]
    info = [m for level, m in lines if level >= logging.INFO]
    assert len(info) == 1, info
    assert re.fullmatch(rf"frame cache: decoded {decoded} in \d+ s -> "
                        rf"{re.escape(str(tmp_path / 'cache' / 'frames'))}", info[0])
    assert sum(m.startswith("frame cache: decoding ") for level, m in lines
               if level == logging.DEBUG) == 4  # the per-entry lines are DEBUG's
    assert capsys.readouterr().err == ""  # stderr is no terminal here: no bar
    caplog.clear()
    build_splits(cfg)  # every entry cached: nothing decoded, nothing said
    assert not [r for r in caplog.records
                if r.name == "anomalyzoo.data.cache" and r.levelno >= logging.INFO]


def test_a_failed_load_logs_no_summary_and_no_decode_outlives_it(tmp_path, caplog, monkeypatch):
    root = write_saras(tmp_path / "saras", train={"clip_01": 4, "clip_02": 4, "clip_03": 4},
                       test={"test_01": 4}, anomalies=[])
    cfg = data_cfg("saras", tmp_path / "cache", root=str(root), calib_videos=1)
    finished = []
    real = video_io.iter_frames

    def frames(path, *args, **kwargs):
        if path.stem == "clip_02":  # fails once clip_01 is decoded, while clip_03 decodes
            time.sleep(0.1)
            raise AnomalyzooError("cannot decode", path=path)
        if path.stem == "clip_03":
            time.sleep(0.3)
        yield from real(path, *args, **kwargs)
        finished.append(path.stem)

    monkeypatch.setattr(video_io, "iter_frames", frames)
    monkeypatch.setattr("anomalyzoo.data.sources.base.cores", lambda: 2)
    caplog.set_level(logging.INFO, logger="anomalyzoo.data.cache")
    with pytest.raises(AnomalyzooError, match="cannot decode"):
        build_splits(cfg)
    assert {"clip_01", "clip_03"} <= set(finished)  # under way at the error: ended before it
    # neither a summary of clip_01's decode nor a line of clip_03's, which ended after the error
    assert [r.getMessage() for r in caplog.records if r.name == "anomalyzoo.data.cache"] == []


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_line_logged_under_a_shown_bar_is_written_once_through_tqdm(monkeypatch):
    monkeypatch.setattr(sys, "stderr", Terminal())  # the bar is shown on a terminal only
    out = Terminal()
    monkeypatch.setattr(sys, "stdout", out)
    console, file_log = logging.StreamHandler(sys.stdout), logging.StreamHandler(io.StringIO())
    console.setFormatter(logging.Formatter("[%(levelname)s] - %(message)s"))
    root = logging.getLogger()
    monkeypatch.setattr(root, "handlers", [console, file_log])
    monkeypatch.setattr(root, "level", logging.INFO)
    bar = Progress(4, "video", "frame cache")
    assert root.handlers[0] is file_log and root.handlers[1] is not console  # tqdm's now
    logging.getLogger("anomalyzoo.test").info("a warning from a decode thread")
    bar.advance(4)
    bar.close()
    assert root.handlers == [console, file_log]  # given back when the bar goes
    assert out.getvalue() == "[INFO] - a warning from a decode thread\n"
    assert file_log.stream.getvalue() == "a warning from a decode thread\n"
    assert "frame cache" in sys.stderr.getvalue()  # the bar was drawn there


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

"""Faults from outside the code: Ctrl-C on a stream, a full disk, special files in place of
data, malformed rows in the files the replay dashboard reads.

A full disk is injected (a write that fills up part-way, as the kernel's does) so these
tests run anywhere; where this process may mount a tmpfs (root), the same cases also run
against a real full filesystem. Every special-file case runs in a thread with a deadline,
so a regression that blocks on a FIFO fails the test instead of hanging the suite.
"""
from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf
from conftest import compose_cfg, deadline, wait_for_first_frame
from data_fixtures import SIZE, data_cfg, write_folder, write_saras, write_video

from anomalyzoo.dashboard.replay import snapshot_of
from anomalyzoo.data import build_splits
from anomalyzoo.data.cache import FrameCache
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.weights import load_checkpoint
from anomalyzoo.runs import stream_files
from anomalyzoo.runs.reading import read_json_object
from anomalyzoo.runs.writing import save_npz, write_csv, write_json
from anomalyzoo.stream import task as stream_task
from anomalyzoo.stream import writers
from anomalyzoo.decision.detector import Detector
from anomalyzoo.decision.events import END_OF_STREAM, EventTracker, INTERRUPTED
from anomalyzoo.decision.smoothing import build_smoother

ROOT = Path(__file__).resolve().parents[2]
ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def write_noise_video(path: Path, n_frames: int) -> Path:
    """Random frames: the tiny model, trained on flat grey, flags every one of them."""
    rng = np.random.default_rng(0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, SIZE)
    for _ in range(n_frames):
        writer.write(rng.integers(0, 256, (SIZE[1], SIZE[0], 3), dtype=np.uint8))
    writer.release()
    return path


def stream_cfg(from_dir: Path, source, out: Path, *overrides: str):
    return compose_cfg(["task=stream", f"from_run={from_dir}", f"source={source}", f"run_dir={out}",
                        "stream.console=false", "threads=1", "infer.path=eager", *overrides])


def jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def event_rows(path: Path) -> list[list[str]]:
    return [line.split(",") for line in path.read_text().splitlines()[1:]]


# -- Ctrl-C -----------------------------------------------------------------------------------

def test_ctrl_c_on_a_realtime_stream_is_a_clean_stop_with_exit_130(trained_run, tmp_path):
    """The real command, paced like a camera, stopped by SIGINT once frames are on disk."""
    video = write_noise_video(tmp_path / "camera.mp4", 200)  # 10 s at 20 fps: far from its end
    out = tmp_path / "stream"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "anomalyzoo", "task=stream", f"from_run={trained_run}",
         f"source={video}", f"run_dir={out}", "stream.mode=realtime", "stream.pace_fps=20",
         "stream.stride=1", "stream.open_frames=1", "stream.close_frames=1000",
         "infer.path=eager", "threads=1"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_first_frame(proc, out)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=deadline(60))
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr[-2000:]
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted: stream stopped by Ctrl-C"), stderr
    summary = json.loads((out / "stream_summary.json").read_text())
    rows = jsonl(out / "stream.jsonl")
    assert summary["completed"] is False and summary["stopped_by"] == "interrupt"
    assert summary["frames_scored"] == len(rows) and 0 < len(rows) < 200
    assert f"after {len(rows)} frames" in lines[0]
    events = event_rows(out / "events.csv")
    assert events and events[-1][-1] == INTERRUPTED and int(events[-1][2]) <= rows[-1]["frame"]


# Run in a fresh interpreter: the stream's Ctrl-C handling depends on the process's SIGINT
# state, which a long-lived test worker carries from every test before (a worker died here).
_CTRL_C_MID_BATCH = r'''
import json, signal, sys
from omegaconf import OmegaConf
from anomalyzoo.stream import task as stream_task
from anomalyzoo.stream.observer import StreamObserver
from anomalyzoo.tasks import run


class CtrlCAt(StreamObserver):
    # presses Ctrl-C (a real SIGINT to this process) while frame `at` is handled
    def __init__(self, at):
        self.at, self.frames = at, []

    def frame(self, step, latency_ms, image, recon):
        self.frames.append(step.frame)
        if step.frame == self.at:
            signal.raise_signal(signal.SIGINT)


seen = CtrlCAt(at=9)
stream_task._observer = lambda cfg, out: seen
try:
    run(OmegaConf.create(sys.stdin.read()))
    error = None
except stream_task.StreamInterrupted as exc:
    error = str(exc)
print(json.dumps({"frames": seen.frames, "error": error,
                  "handed_back": signal.getsignal(signal.SIGINT) is signal.default_int_handler}))
'''


def _in_a_fresh_interpreter(code: str, cfg, cwd: Path) -> dict:
    """Run ``code`` on the composed ``cfg`` (its stdin) in a new Python; its last stdout line,
    a JSON object, is what it saw."""
    proc = subprocess.run([sys.executable, "-c", code], input=OmegaConf.to_yaml(cfg),
                          capture_output=True, text=True, cwd=cwd, timeout=deadline(120),
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_ctrl_c_mid_batch_finishes_the_batch_and_closes_the_event_as_interrupted(
        trained_run, tmp_path):
    video = write_noise_video(tmp_path / "clip.mp4", 60)
    out = tmp_path / "stream"
    cfg = stream_cfg(trained_run, video, out, "stream.batch_size=4", "stream.stride=1",
                     "stream.open_frames=1", "stream.close_frames=100")
    seen = _in_a_fresh_interpreter(_CTRL_C_MID_BATCH, cfg, tmp_path)
    rows = jsonl(out / "stream.jsonl")
    summary = json.loads((out / "stream_summary.json").read_text())
    # the batch holding frame 9 was scored, written and shown whole, and nothing after it
    assert seen["frames"] == [r["frame"] for r in rows] == list(range(len(rows)))
    assert summary["frames_scored"] == len(rows) and 9 < len(rows) < 60
    assert summary["stopped_by"] == "interrupt" and summary["completed"] is False
    assert seen["error"] and "stopped by Ctrl-C" in seen["error"]
    assert f"after {len(rows)} frames" in seen["error"]
    events = event_rows(out / "events.csv")
    assert len(events) == 1 and events[0][-1] == INTERRUPTED and int(events[0][2]) == rows[-1]["frame"]
    assert seen["handed_back"]  # the stream gave Python's own handler back


class _Above1:
    """A policy whose score is ``error - 1``: anomalous above 1."""

    def scorer(self):
        return lambda error: error - 1.0


def test_an_event_open_at_the_stop_says_why_it_closed():
    for why in (END_OF_STREAM, INTERRUPTED):
        tracker = EventTracker(open_frames=2, close_frames=2)
        for frame, label in enumerate([1, 1, 1, 0]):
            assert tracker.update(frame, frame / 25, label, 1.0) is None
        event = tracker.finish(why)
        assert (event.start_frame, event.end_frame, event.frames, event.closed_by) == (0, 2, 3, why)
        assert tracker.finish(why) is None
    with pytest.raises(ValueError):
        EventTracker().finish("normal frames")  # an open event at the stop never says that
    detector = Detector(_Above1(), build_smoother("none", 1, 0.5), EventTracker(1, 1))
    assert detector.step(0, 0.0, 5.0).event == 1
    assert detector.finish(INTERRUPTED).closed_by == INTERRUPTED


# -- a full disk ------------------------------------------------------------------------------

class FillingUp:
    """``os`` as writers.py sees it, on a disk with ``room`` bytes left: a write that does
    not fit writes what does (a short count, as the kernel's), the next one fails."""

    def __init__(self, room: int):
        self.room = room

    def __getattr__(self, name):
        return getattr(os, name)

    def write(self, fd: int, data: bytes) -> int:
        if self.room == 0:
            raise ENOSPC
        n = min(len(data), self.room)
        self.room -= n
        return os.write(fd, data[:n])


def assert_whole_stream_files(out: Path) -> list[dict]:
    """Both files end on a whole line, every line reads back: what the replay would trust."""
    for name in ("stream.jsonl", "events.csv"):
        data = (out / name).read_bytes()
        assert data == b"" or data.endswith(b"\n"), f"{name} ends in a cut-off record"
    events = stream_files.read_events(out / "events.csv")
    assert all(e["closed_by"] for e in events)
    return stream_files.read_frames(out / "stream.jsonl")


def test_a_full_disk_under_the_stream_leaves_whole_lines(trained_run, tmp_path, monkeypatch, caplog):
    video = write_noise_video(tmp_path / "clip.mp4", 60)
    out = tmp_path / "stream"
    monkeypatch.setattr(writers, "os", FillingUp(room=3000))  # 20-odd records, then full
    with pytest.raises(AnomalyzooError, match="No space left on device") as err:
        run(stream_cfg(trained_run, video, out, "stream.stride=1", "stream.batch_size=1"))
    assert err.value.path == str(out / "stream.jsonl") and "\n" not in str(err.value)
    with caplog.at_level(logging.WARNING):
        rows = assert_whole_stream_files(out)
    assert "cut-off" not in caplog.text  # nothing to skip: the files end whole
    assert 0 < len(rows) < 60 and not (out / "stream_summary.json").exists()


@pytest.fixture
def tiny_disk(tmp_path):
    """``make(size)``: a directory on a tmpfs of that size. Needs mount rights (root, CI);
    skipped elsewhere, where the injected faults above and below cover the same cases."""
    mounted = []

    def make(size: str) -> Path:
        disk = tmp_path / f"disk{len(mounted)}"
        disk.mkdir()
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(disk)],
                             capture_output=True, text=True)
        if res.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
        mounted.append(disk)
        return disk

    yield make
    for disk in mounted:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_a_full_tmpfs_under_the_stream_leaves_whole_lines(trained_run, tmp_path, tiny_disk):
    video = write_noise_video(tmp_path / "clip.mp4", 200)  # ~26 kB of records: the disk holds 12
    out = tiny_disk("12k") / "stream"
    with pytest.raises(AnomalyzooError, match="No space left on device") as err:
        run(stream_cfg(trained_run, video, out, "stream.stride=1"))
    assert err.value.path in (str(out / "stream.jsonl"), str(out / "events.csv"))
    rows = assert_whole_stream_files(out)
    assert 0 < len(rows) < 200 and [r["frame"] for r in rows] == list(range(len(rows)))


class FillingFile:
    """A file opened for writing on a disk with ``room`` bytes left."""

    def __init__(self, f, disk: "FillingUp"):
        self.f, self.disk = f, disk

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()

    def __getattr__(self, name):
        return getattr(self.f, name)

    def write(self, data: bytes) -> int:
        n = min(len(data), self.disk.room)
        self.f.write(data[:n])
        self.disk.room -= n
        if n < len(data):
            raise ENOSPC
        return n


def cache_files(cache_dir: Path) -> list[str]:
    return sorted(p.name for p in cache_dir.rglob("*") if p.is_file())


def test_a_full_disk_under_the_cache_keeps_no_partial_entry(tmp_path, monkeypatch):
    from anomalyzoo.data import cache as cache_module

    video = write_video(tmp_path / "v.mp4", 30)
    disk = FillingUp(room=5000)  # a 16 px frame is 768 bytes: six and a bit fit
    monkeypatch.setattr(cache_module, "open", lambda path, mode: FillingFile(open(path, mode), disk),
                        raising=False)
    cache = FrameCache(tmp_path / "cache", image_size=16, stride=1)
    with pytest.raises(AnomalyzooError, match="No space left on device.*no partial entry") as err:
        cache.video(video)
    assert err.value.key == "data.cache_dir" and err.value.path.endswith(".npy")
    assert cache_files(tmp_path / "cache") == []  # no temp file, no index, no lock
    monkeypatch.undo()  # space again: the next run builds the whole entry
    assert len(cache.video(video).frames) == 30
    assert len(cache_files(tmp_path / "cache")) == 2


def test_a_full_tmpfs_under_the_cache_keeps_no_partial_entry(tmp_path, tiny_disk):
    root = write_saras(tmp_path / "saras", {f"clip_{i}": 40 for i in range(4)}, {"test_1": 40})
    cache_dir = tiny_disk("200k")  # a 40-frame clip at 32 px is 123 kB: one entry fits at most
    with pytest.raises(AnomalyzooError, match="No space left on device") as err:
        build_splits(data_cfg("saras", cache_dir, image_size=32, root=str(root), calib_videos=1,
                              stride=1))
    assert err.value.key == "data.cache_dir"
    cache = FrameCache(cache_dir, 32, 1)
    # Clips decode two at a time (one per core): whether one finished before the disk filled is
    # a race. What is left is whole entries only, each with its index, and no temp file.
    entries = list((cache_dir / "frames").glob("*.npy"))
    assert len(entries) <= 1 and all(len(cache._read(e).frames) == 40 for e in entries)
    assert sorted(cache_files(cache_dir)) == sorted(n for e in entries
                                                    for n in (e.name, e.with_suffix(".json").name))


def fit_cfg(tiny_saras: Path, tmp_path: Path, run_dir: Path):
    return compose_cfg(["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2",
                        "data.calib_videos=1", f"data.cache_dir={tmp_path / 'cache'}",
                        f"run_dir={run_dir}", "trainer.max_epochs=1",
                        "trainer.enable_progress_bar=false", "threads=1"])


def assert_no_untrustworthy_run_files(run_dir: Path) -> None:
    """What a later run reads is whole or absent: checkpoints load, no temp file is left."""
    for ckpt in (run_dir / "checkpoints").glob("*.ckpt"):
        load_checkpoint(ckpt)
    temps = [p for p in run_dir.rglob(".*") if p.suffix in (".tmp", ".npz", ".png")]
    assert not temps, f"temp files left: {temps}"
    if (run_dir / "metrics.json").exists():
        read_json_object(run_dir / "metrics.json")


def test_a_full_disk_under_fit_is_one_line_and_leaves_whole_checkpoints(tiny_saras, tmp_path,
                                                                       monkeypatch):
    written = []
    real_write_bytes = Path.write_bytes

    def full_after_one_checkpoint(self, data):
        if self.parent.name == "checkpoints":
            if written:  # the second checkpoint does not fit
                real_write_bytes(self, data[: len(data) // 2])
                raise ENOSPC
            written.append(self)
        return real_write_bytes(self, data)

    monkeypatch.setattr(Path, "write_bytes", full_after_one_checkpoint)
    run_dir = tmp_path / "run"
    with pytest.raises(AnomalyzooError, match="No space left on device") as err:
        run(fit_cfg(tiny_saras, tmp_path, run_dir))
    assert Path(err.value.path).parent == run_dir / "checkpoints" and "\n" not in str(err.value)
    assert_no_untrustworthy_run_files(run_dir)
    assert len(list((run_dir / "checkpoints").glob("*.ckpt"))) == 1 and not (run_dir / "metrics.json").exists()


def test_a_full_tmpfs_under_fit_is_one_line_and_leaves_whole_checkpoints(tiny_saras, tmp_path,
                                                                        tiny_disk):
    run_dir = tiny_disk("500k") / "run"  # one 350 kB checkpoint fits, the second does not
    with pytest.raises(AnomalyzooError, match="No space left on device") as err:
        run(fit_cfg(tiny_saras, tmp_path, run_dir))
    assert Path(err.value.path).is_relative_to(run_dir)
    assert_no_untrustworthy_run_files(run_dir)


def half_then_full(write_bytes):
    """``Path.write_bytes`` on a disk that fills up half-way through the data."""
    def full(path, data):
        write_bytes(path, data[: len(data) // 2])
        raise ENOSPC
    return full


def npz_cut_short(file, **arrays):
    """``np.savez`` on a disk that fills up after a zip's first bytes."""
    with open(file, "wb") as f:
        f.write(b"PK\x03\x04")
    raise ENOSPC


@pytest.mark.parametrize("write", [
    lambda p: write_json(p, {"auroc": 0.9}),
    lambda p: write_csv(p, ["a"], [[1]]),
    lambda p: save_npz(p, a=np.zeros(3)),
], ids=["metrics.json", "scores.csv", "errors.npz"])
def test_a_failed_result_write_keeps_the_earlier_file(tmp_path, monkeypatch, write):
    path = tmp_path / "result"
    path.write_bytes(b"the earlier, whole version")
    monkeypatch.setattr(Path, "write_bytes", half_then_full(Path.write_bytes))
    monkeypatch.setattr(np, "savez", npz_cut_short)
    with pytest.raises(AnomalyzooError, match="No space left.*left as it was") as err:
        write(path)
    monkeypatch.undo()
    assert err.value.path == str(path) and path.read_bytes() == b"the earlier, whole version"
    assert [p.name for p in tmp_path.iterdir()] == ["result"]


def test_a_failed_checkpoint_write_keeps_the_earlier_checkpoint(tmp_path, monkeypatch):
    from anomalyzoo.engine.checkpointing import AtomicCheckpointIO

    io = AtomicCheckpointIO()
    path = tmp_path / "checkpoints" / "last.ckpt"
    io.save_checkpoint({"state_dict": {"w": np.zeros(2)}, "epoch": 0}, path)
    before = path.read_bytes()
    monkeypatch.setattr(Path, "write_bytes", half_then_full(Path.write_bytes))
    with pytest.raises(AnomalyzooError, match="No space left on device") as err:
        io.save_checkpoint({"state_dict": {"w": np.ones(2)}, "epoch": 1}, path)
    monkeypatch.undo()
    assert err.value.path == str(path) and path.read_bytes() == before
    assert [p.name for p in path.parent.iterdir()] == ["last.ckpt"]


# -- special files ----------------------------------------------------------------------------

def unblock(fifo: Path) -> None:
    """A reader blocked opening ``fifo`` gets a writer, and at once end of file."""
    try:
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
    except OSError:  # nobody is blocked on it
        pass


def fails_fast(call, *fifos: Path, timeout: float = 20.0) -> AnomalyzooError:
    """-> the one-line AnomalyzooError ``call()`` raised. Run in a thread: still running after
    ``timeout`` s means it blocked on a special file, and the test fails rather than hangs."""
    raised = []

    def target():
        try:
            call()
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            raised.append(exc)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        for fifo in fifos:
            unblock(fifo)
        thread.join(5)
        pytest.fail(f"blocked for {timeout} s on a special file")
    assert raised, "no error raised"
    assert isinstance(raised[0], AnomalyzooError), repr(raised[0])
    assert "\n" not in str(raised[0])
    return raised[0]


def test_a_fifo_in_an_image_folder_is_refused_at_once(tmp_path):
    root = write_folder(tmp_path / "imgs", 6, {"scratch": 2})
    fifo = root / "normal" / "img_099.png"
    os.mkfifo(fifo)
    err = fails_fast(lambda: build_splits(data_cfg("folder", tmp_path / "cache", root=str(root))), fifo)
    assert err.path == str(fifo) and "named pipe" in err.message


def test_a_device_linked_into_an_image_folder_is_refused_at_once(tmp_path):
    root = write_folder(tmp_path / "imgs", 6, {})
    (root / "normal" / "zero.png").symlink_to("/dev/zero")
    err = fails_fast(lambda: build_splits(data_cfg("folder", tmp_path / "cache", root=str(root))))
    assert err.path == str(root / "normal" / "zero.png") and "character device" in err.message


@pytest.fixture
def saras(tmp_path) -> Path:
    return write_saras(tmp_path / "saras", {f"clip_{i}": 12 for i in range(3)}, {"test_1": 12},
                       [("test_1", 2, 5, "smoke")])


def test_a_fifo_as_anomalies_csv_is_refused_at_once(saras, tmp_path):
    (saras / "anomalies.csv").unlink()
    os.mkfifo(saras / "anomalies.csv")
    err = fails_fast(lambda: build_splits(data_cfg("saras", tmp_path / "cache", root=str(saras),
                                                   calib_videos=1)), saras / "anomalies.csv")
    assert err.path == str(saras / "anomalies.csv") and "named pipe" in err.message


def test_a_fifo_as_a_video_is_refused_at_once(saras, tmp_path):
    fifo = saras / "train" / "clip_9.mp4"
    os.mkfifo(fifo)
    err = fails_fast(lambda: build_splits(data_cfg("saras", tmp_path / "cache", root=str(saras),
                                                   calib_videos=1)), fifo)
    assert err.path == str(fifo) and "named pipe" in err.message


@pytest.mark.parametrize("entry", ["fifo", "glob", "/dev/zero", "/dev/null"])
def test_a_special_file_in_data_paths_is_refused_at_once(tmp_path, entry):
    write_video(tmp_path / "videos" / "a.mp4", 12)
    write_video(tmp_path / "videos" / "b.mp4", 12)
    fifo = tmp_path / "videos" / "c.mp4"
    os.mkfifo(fifo)
    paths = {"fifo": [str(tmp_path / "videos" / "a.mp4"), str(fifo)],
             "glob": str(tmp_path / "videos" / "*.mp4")}.get(entry, [str(tmp_path / "videos" / "a.mp4"), entry])
    err = fails_fast(lambda: build_splits(data_cfg("videos", tmp_path / "cache", paths=paths)), fifo)
    assert err.path == (entry if entry.startswith("/dev") else str(fifo)) and err.key == "data.paths"
    assert ("character device" if entry.startswith("/dev") else "named pipe") in err.message


@pytest.mark.parametrize("source", ["fifo", "/dev/zero", "/dev/null"])
def test_a_special_file_as_a_stream_source_is_refused_at_once(trained_run, tmp_path, source):
    fifo = tmp_path / "camera.mp4"
    os.mkfifo(fifo)
    path = fifo if source == "fifo" else Path(source)
    err = fails_fast(lambda: run(stream_cfg(trained_run, path, tmp_path / "out")), fifo)
    assert err.path == str(path) and err.key == "source"
    assert ("named pipe" if source == "fifo" else "for a camera pass its index") in err.message


@pytest.mark.parametrize("name, task", [("errors.npz", "test"), ("config.yaml", "test"),
                                        ("config.yaml", "stream"), ("export.json", "stream")])
def test_a_fifo_in_a_run_or_export_directory_is_refused_at_once(trained_run, exported, tiny_saras,
                                                                tmp_path, name, task):
    # a FIFO export.json must not be taken for "no export.json" (a run directory) either
    directory = Path(shutil.copytree(exported if name == "export.json" else trained_run,
                                     tmp_path / "from", ignore=shutil.ignore_patterns("tb", "figures")))
    (directory / name).unlink()
    os.mkfifo(directory / name)
    out = tmp_path / "out"
    cfg = (compose_cfg(["task=test", f"from_run={directory}", f"run_dir={out}"]) if task == "test"
           else stream_cfg(directory, tiny_saras / "test" / "test_1.mp4", out))
    err = fails_fast(lambda: run(cfg), directory / name)
    assert err.path == str(directory / name) and "named pipe" in err.message
    assert not out.exists()  # refused before the task claimed a directory


def test_a_fifo_as_last_ckpt_is_refused_on_resume_not_taken_for_a_fresh_start(trained_run,
                                                                             tiny_saras, tmp_path):
    run_dir = Path(shutil.copytree(trained_run, tmp_path / "run"))
    last = run_dir / "checkpoints" / "last.ckpt"
    last.unlink()
    os.mkfifo(last)
    cfg = compose_cfg(["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2",
                       "data.calib_videos=1", f"data.cache_dir={tmp_path / 'cache'}",
                       f"run_dir={run_dir}", "trainer.max_epochs=1",
                       "trainer.enable_progress_bar=false", "resume=true"])
    err = fails_fast(lambda: run(cfg), last)
    assert err.path == str(last) and err.key == "resume" and "named pipe" in err.message


@pytest.mark.parametrize("special", ["fifo", "/dev/zero", "/dev/null"])
def test_a_special_file_as_a_json_file_is_refused_at_once(tmp_path, special):
    fifo = tmp_path / "metrics.json"
    os.mkfifo(fifo)
    path = fifo if special == "fifo" else Path(special)
    err = fails_fast(lambda: read_json_object(path), fifo)
    assert err.path == str(path) and "not a regular file" in err.message


def test_a_path_holding_a_nul_byte_is_one_line(tmp_path):
    # os.stat raises ValueError for it: a stream summary's "from" can hold one
    with pytest.raises(AnomalyzooError, match="holds a NUL byte"):
        read_json_object(tmp_path / "metrics\x00.json")


@pytest.mark.parametrize("name", ["metrics.json", "scores.csv", "stream.jsonl", "events.csv",
                                  "stream_summary.json"])
def test_a_fifo_in_a_directory_the_dashboard_replays_is_refused_at_once(trained_run, tmp_path, name):
    directory = tmp_path / "dir"
    if name in ("metrics.json", "scores.csv"):
        shutil.copytree(trained_run, directory, ignore=shutil.ignore_patterns("checkpoints", "tb"))
    else:
        write_stream_dir(directory)
    (directory / name).unlink()
    os.mkfifo(directory / name)
    err = fails_fast(lambda: snapshot_of(directory), directory / name)
    assert err.path == str(directory / name) and "named pipe" in err.message


# -- malformed rows in what the replay dashboard reads ----------------------------------------

FRAME = {"frame": 0, "time": 0.0, "error": 1.5, "score": 0.2, "smoothed": 0.2, "label": 1,
         "event": None, "latency_ms": 2.0}
EVENTS_HEADER = "event,start_frame,end_frame,start_time,end_time,peak_frame,peak_score,frames,closed_by"


def write_stream_dir(directory: Path, frames: bytes | None = None, events: bytes | None = None) -> Path:
    """A stream directory as task=stream writes it: 5 frames, one event, a summary."""
    directory.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps({**FRAME, "frame": i, "time": i / 25, "event": 1 if i >= 2 else None})
             for i in range(5)]
    (directory / "stream.jsonl").write_bytes(frames if frames is not None
                                             else ("\n".join(lines) + "\n").encode())
    (directory / "events.csv").write_bytes(events if events is not None else
                                           f"{EVENTS_HEADER}\n1,2,4,0.08,0.16,3,0.9,3,end of stream\n".encode())
    (directory / "stream_summary.json").write_text(json.dumps({"fps": 30.0, "frames_dropped": 0}))
    return directory


def good_lines(n: int = 3) -> str:
    return "".join(json.dumps({**FRAME, "frame": i}) + "\n" for i in range(n))


@pytest.mark.parametrize("content, line, message", [
    (good_lines(2) + "{not json\n" + good_lines(1), 3, "not a JSON record"),
    (good_lines(2) + "\xff\xfe\n", 3, "not UTF-8"),
    (good_lines(1) + json.dumps({**FRAME, "frame": "7"}) + "\n", 2, "'frame' must be an integer"),
    (good_lines(1) + json.dumps({**FRAME, "frame": True}) + "\n", 2, "'frame' must be an integer"),
    (good_lines(1) + json.dumps({**FRAME, "error": "nan"}) + "\n", 2, "'error' must be a finite number"),
    (good_lines(1) + json.dumps({**FRAME, "error": float("nan")}) + "\n", 2, "NaN is not a JSON value"),
    (good_lines(1) + json.dumps({**FRAME, "score": 1e400}) + "\n", 2, "Infinity is not a JSON value"),
    (good_lines(1) + json.dumps({**FRAME, "label": 2}) + "\n", 2, "'label' must be 0 or 1"),
    (good_lines(1) + json.dumps({k: v for k, v in FRAME.items() if k != "score"}) + "\n", 2,
     "record has no score"),
    (good_lines(1) + "[1, 2]\n", 2, "not a JSON object"),
    (good_lines(1) + "\n" + good_lines(1), 2, "not a JSON record"),
], ids=["bad-json", "not-utf8", "string-frame", "bool-frame", "nan-string", "nan", "infinity", "label-2",
        "missing-field", "not-object", "blank-line"])
def test_malformed_stream_jsonl_is_one_line_naming_the_line(tmp_path, content, line, message):
    data = content.encode("latin1") if "not UTF-8" in message else content.encode()
    directory = write_stream_dir(tmp_path / "s", frames=data)
    with pytest.raises(AnomalyzooError, match=message) as err:
        snapshot_of(directory)
    assert (err.value.path, err.value.line) == (str(directory / "stream.jsonl"), line)


def test_random_bytes_as_stream_files_are_one_line(tmp_path):
    noise = np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes()
    for kind in ("frames", "events"):
        directory = write_stream_dir(tmp_path / kind, **{kind: noise + b"\n"})
        with pytest.raises(AnomalyzooError) as err:
            snapshot_of(directory)
        assert err.value.path.endswith(("stream.jsonl", "events.csv")) and err.value.line >= 1


def test_a_cut_off_last_line_of_a_live_stream_is_skipped_with_a_warning(tmp_path, caplog):
    cut = (good_lines(3) + json.dumps(FRAME))[:-7].encode()  # the writer is mid-record
    directory = write_stream_dir(tmp_path / "s", frames=cut,
                                 events=f"{EVENTS_HEADER}\n1,0,2,0.0,0.08,1,0.9,3,normal frames\n2,5,6,0.2,0.2".encode())
    with caplog.at_level(logging.WARNING):
        snap = snapshot_of(directory)
    assert snap["points"]["frame"] == [0, 1, 2] and [e["event"] for e in snap["events"]] == [1]
    assert f"{directory / 'stream.jsonl'}:4: skipped the cut-off last line" in caplog.text
    assert f"{directory / 'events.csv'}:3: skipped the cut-off last line" in caplog.text
    # a whole last record without its newline is a record, not a cut
    whole = write_stream_dir(tmp_path / "w", frames=good_lines(3).rstrip("\n").encode())
    assert snapshot_of(whole)["points"]["frame"] == [0, 1, 2]


@pytest.mark.parametrize("rows, line, message", [
    (["1,2,4,0.08,0.16,3,0.9,3,end of stream", "2,x,4,0.1,0.2,3,0.9,3,normal frames"], 3,
     "'start_frame' must be an integer"),
    (["1,2,4,0.08,nan,3,0.9,3,end of stream"], 2, "'end_time' must be a finite number"),
    (["1,2,4,0.08,inf,3,0.9,3,end of stream"], 2, "'end_time' must be a finite number"),
    (["1,2,4,0.08,0.16,3,0.9,end of stream"], 2, "expected 9 fields, got 8"),
    (["1,2,4,0.08,0.16,3,0.9,3,tired"], 2, "'closed_by' must be one of"),
    (["1,-2,4,0.08,0.16,3,0.9,3,end of stream"], 2, "'start_frame' must be an integer >= 0"),
], ids=["text-frame", "nan", "inf", "missing-column", "unknown-closed-by", "negative"])
def test_malformed_events_csv_is_one_line_naming_the_line(tmp_path, rows, line, message):
    directory = write_stream_dir(tmp_path / "s", events="\n".join([EVENTS_HEADER, *rows, ""]).encode())
    with pytest.raises(AnomalyzooError, match=message) as err:
        snapshot_of(directory)
    assert (err.value.path, err.value.line) == (str(directory / "events.csv"), line)


def test_an_events_csv_without_its_header_names_line_1(tmp_path):
    directory = write_stream_dir(tmp_path / "s", events=b"event,start\n1,2\n")
    with pytest.raises(AnomalyzooError, match="header must be") as err:
        snapshot_of(directory)
    assert err.value.line == 1


@pytest.fixture
def run_copy(trained_run, tmp_path) -> Path:
    return Path(shutil.copytree(trained_run, tmp_path / "run",
                                ignore=shutil.ignore_patterns("checkpoints", "tb", "figures")))


@pytest.mark.parametrize("edit, line, message", [
    (lambda rows: rows[:3] + [rows[3].replace(rows[3].split(",")[2], "nan", 1)] + rows[4:], 4,
     "'error' must be a finite number"),
    (lambda rows: rows[:2] + [rows[2].rsplit(",", 1)[0]] + rows[3:], 3, "expected 7 fields, got 6"),
    (lambda rows: rows[:2] + [rows[2].rsplit(",", 1)[0] + ",yes"] + rows[3:], 3,
     "'prediction' must be 0 or 1"),
    (lambda rows: [rows[0].replace(",score,", ",scroe,")] + rows[1:], 1, "header has no score column"),
    (lambda rows: rows + [rows[-1][: len(rows[-1]) // 2]], None, "expected 7 fields|must be"),
], ids=["nan", "missing-column", "wrong-type", "renamed-column", "cut-off-last-row"])
def test_malformed_scores_csv_is_one_line_naming_the_line(run_copy, edit, line, message):
    rows = (run_copy / "scores.csv").read_text().splitlines()
    (run_copy / "scores.csv").write_text("\n".join(edit(rows)) + "\n")
    with pytest.raises(AnomalyzooError, match=message) as err:
        snapshot_of(run_copy)
    assert err.value.path == str(run_copy / "scores.csv")
    assert err.value.line == (line if line is not None else len(rows) + 1)


@pytest.mark.parametrize("change, message", [
    ({"threshold": [1, 2]}, "'threshold' must be an object"),
    ({"threshold": {"name": "dual", "low": "low", "high": 3.0}}, "'low' must be a finite number"),
    ({"auroc": "0.9"}, "'auroc' must be a finite number or null"),
    ({"per_type": ["smoke"]}, "'per_type' must map"),
], ids=["threshold-list", "threshold-text", "auroc-text", "per-type-list"])
def test_malformed_metrics_json_for_the_page_is_one_line(run_copy, change, message):
    metrics = json.loads((run_copy / "metrics.json").read_text())
    (run_copy / "metrics.json").write_text(json.dumps({**metrics, **change}))
    with pytest.raises(AnomalyzooError, match=message) as err:
        snapshot_of(run_copy)
    assert err.value.path == str(run_copy / "metrics.json") and "\n" not in str(err.value)


def test_nan_in_metrics_json_is_one_line(run_copy):
    text = (run_copy / "metrics.json").read_text()
    (run_copy / "metrics.json").write_text(text.replace('"auroc": ', '"auroc": NaN, "was": ', 1))
    with pytest.raises(AnomalyzooError, match="NaN is not a JSON value") as err:
        snapshot_of(run_copy)
    assert err.value.path == str(run_copy / "metrics.json")


def test_a_refused_dashboard_leaves_no_stream_files(trained_run, tmp_path, monkeypatch):
    def refused(cfg, out):
        raise AnomalyzooError("the dashboard needs `pip install anomalyzoo[dashboard]`",
                              key="stream.dashboard")

    monkeypatch.setattr(stream_task, "_observer", refused)
    out = tmp_path / "stream"
    with pytest.raises(AnomalyzooError, match="dashboard"):
        run(stream_cfg(trained_run, write_noise_video(tmp_path / "clip.mp4", 8), out))
    assert sorted(p.name for p in out.iterdir()) == [".anomalyzoo.lock"]


_CTRL_C_AFTER_THE_LAST_FRAME = r'''
import json, signal, sys
from omegaconf import OmegaConf
from anomalyzoo.stream import task as stream_task
from anomalyzoo.tasks import run

summary = stream_task._summary


def interrupted_summary(*args):
    signal.raise_signal(signal.SIGINT)  # Ctrl-C once the scoring loop has ended
    return summary(*args)


stream_task._summary = interrupted_summary
result = run(OmegaConf.create(sys.stdin.read()))
print(json.dumps({"result": result,
                  "handed_back": signal.getsignal(signal.SIGINT) is signal.default_int_handler}))
'''


def test_ctrl_c_after_the_last_frame_still_writes_the_summary(trained_run, tmp_path):
    out = tmp_path / "stream"
    cfg = stream_cfg(trained_run, write_noise_video(tmp_path / "clip.mp4", 8), out)
    seen = _in_a_fresh_interpreter(_CTRL_C_AFTER_THE_LAST_FRAME, cfg, tmp_path)
    result = seen["result"]
    assert json.loads((out / "stream_summary.json").read_text()) == result
    assert result["stopped_by"] == "end"
    assert seen["handed_back"]

"""data=frames: videos shipped as ordered images, numbered by time, with gaps in the sampling.

Each image of a fixture video encodes its own frame number (data_fixtures.encode_frame), so
``frame_ids`` proves which image a cached or streamed frame was.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import compose_cfg
from data_fixtures import data_cfg, encode_frame, frame_ids, write_anomalies, write_frames

from anomalyzoo.data import build_splits
from anomalyzoo.data.clips import ClipBuffer, ClipSpec, clip_view
from anomalyzoo.data.sources.frames import sequence_reader
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.events_eval import event_metrics, video_alarms
from anomalyzoo.stream.source import End, FrameReader

# frame numbers in seconds at 1 fps: a run, a gap of 4 s, another run (as CholecT50's names)
VID01 = [0, 1, 2, 3, 4, 5, 10, 11, 12, 13]
VID02 = [3, 4, 5, 6]
VID03 = [0, 1, 2, 3, 20, 21, 22, 23]


@pytest.fixture(scope="module")
def frames_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("frames")
    # unpadded names: time order is by number, not by the names' sorted order
    write_frames(root / "VID01", VID01, "frame_{}.png")
    write_frames(root / "VID02", VID02)
    write_frames(root / "VID03", VID03)
    write_anomalies(root / "anomalies.csv", [("VID03", 2, 21, "smoke")])
    return root


def frames_cfg(root: Path, tmp_path: Path, **overrides):
    return data_cfg("frames", tmp_path / "cache", root=str(root), **{"fps": 1, **overrides})


def rows(fs):
    return list(zip(fs.videos.tolist(), fs.frame_index.tolist(), fs.labels.tolist()))


def test_names_give_indices_labels_splits_and_fps(frames_root, tmp_path):
    splits = build_splits(frames_cfg(frames_root, tmp_path, fps=2))
    # default splits as data=videos: test = the labelled video, calib = the last other one
    assert rows(splits["train"]) == [("VID01", n, 0) for n in VID01]
    assert rows(splits["calib"]) == [("VID02", n, 0) for n in VID02]
    assert rows(splits["test"]) == [("VID03", n, int(2 <= n <= 21)) for n in VID03]
    for fs in splits.values():
        assert frame_ids(fs.frames) == fs.frame_index.tolist()  # each row is its named image
        assert fs.time_ordered
    assert splits["test"].fps == {"VID03": 2.0}
    assert set(splits["test"].types.tolist()) == {"normal", "smoke"}


def test_stride_order_and_timestamps(frames_root, tmp_path):
    strided = build_splits(frames_cfg(frames_root, tmp_path, stride=2))["train"]
    assert strided.frame_index.tolist() == VID01[::2]
    assert frame_ids(strided.frames) == VID01[::2]
    # order: the sorted position of the names (frame_10 sorts before frame_2)
    unlabelled = write_anomalies(tmp_path / "none.csv", [])  # the spans count names, not positions
    ordered = build_splits(frames_cfg(frames_root, tmp_path, frame_numbers="order",
                                      anomalies=str(unlabelled)))["train"]
    first = ordered.subset(ordered.videos == "VID01")
    assert first.frame_index.tolist() == list(range(len(VID01)))
    assert frame_ids(first.frames)[:3] == [0, 1, 10]
    table = tmp_path / "times.csv"
    table.write_text("video,file,seconds\n" + "".join(
        f"{v},{p.name},{int(p.stem.split('_')[-1]) * 0.5}\n"
        for v in ("VID01", "VID02", "VID03") for p in sorted((frames_root / v).iterdir())))
    timed = build_splits(frames_cfg(frames_root, tmp_path, fps=4, timestamps=str(table)))
    assert timed["train"].frame_index.tolist() == [2 * n for n in VID01]  # round(s * fps)
    assert frame_ids(timed["train"].frames) == VID01


def test_bad_layouts_are_one_line_naming_the_files(tmp_path):
    root = tmp_path / "root"
    write_frames(root / "A", [1, 2])
    cv2.imwrite(str(root / "A" / "x_0002.png"), encode_frame(2))
    with pytest.raises(AnomalyzooError, match="two images have frame number 2") as err:
        build_splits(frames_cfg(root, tmp_path))
    assert "000002.png" in str(err.value) and "x_0002.png" in str(err.value)
    (root / "A" / "x_0002.png").unlink()
    (root / "B").mkdir()
    with pytest.raises(AnomalyzooError, match="no images") as err:
        build_splits(frames_cfg(root, tmp_path))
    assert str(root / "B") in str(err.value)
    (root / "B").rmdir()
    table = tmp_path / "t.csv"
    table.write_text("video,file,seconds\nA,000001.png,1\n")
    with pytest.raises(AnomalyzooError, match="not listed in") as err:
        build_splits(frames_cfg(root, tmp_path, timestamps=str(table)))
    assert "000002.png" in str(err.value) and err.value.key == "data.timestamps"
    with pytest.raises(AnomalyzooError) as err:
        build_splits(frames_cfg(root, tmp_path, fps=0))
    assert err.value.key == "data.fps"


def test_no_clip_spans_a_gap_and_frames_after_it_warm_up(frames_root, tmp_path):
    train = build_splits(frames_cfg(frames_root, tmp_path))["train"]
    clips = clip_view(train, ClipSpec(length=3))
    # 0 and 1 warm up at the start, 10 and 11 again after the gap: 5 and 10 are adjacent rows
    assert clips.frame_index.tolist() == [2, 3, 4, 5, 12, 13]
    clip = clips.frames[4]  # the clip scored at 12: frames 10, 11, 12, oldest first
    assert frame_ids(np.stack(np.split(clip, 3, axis=-1))) == [10, 11, 12]
    # the stream's ring buffer agrees, frame by frame
    ring = ClipBuffer(ClipSpec(length=3), step=1)
    ready = [ring.push(np.zeros((2, 2, 3), np.uint8), n) is not None for n in VID01]
    assert [n for n, r in zip(VID01, ready) if r] == [2, 3, 4, 5, 12, 13]


def test_event_times_come_from_the_frame_numbers_across_a_gap(frames_root, tmp_path):
    test = build_splits(frames_cfg(frames_root, tmp_path, fps=2))["test"]
    index = test.frame_index
    preds = (index >= 21).astype(np.int64)  # caught only after the gap, 2 rows into the span
    out = event_metrics(test.videos, index, test.types, test.labels, preds,
                        preds.astype(float), np.full(len(index), test.fps["VID03"]), 1, 1)
    # the span opens at frame 2 (1 s at 2 fps), the alarm at frame 21 (10.5 s): 9.5 s, not
    # the 3 rows between them
    assert out["detected"] == 1 and out["delay_s"]["median"] == pytest.approx(9.5)
    events, _ = video_alarms(index, index / 2.0, (index >= 3) & (index <= 21),
                             np.ones(len(index)), 1, 1)
    assert (events[0].start_frame, events[0].end_frame) == (3, 21)
    assert events[0].end_time - events[0].start_time == pytest.approx(9.0)


def test_a_realtime_replay_keeps_the_pace_of_the_names(tmp_path):
    folder = write_frames(tmp_path / "VID01", [0, 1, 10])
    reader = FrameReader(folder, 16, realtime=True, folder=sequence_reader(
        data_cfg("frames", tmp_path, root=str(tmp_path), fps=20)))
    started = time.perf_counter()
    reader.start()
    frames = [f for batch in reader.batches(8) if not isinstance(batch, End) for f in batch]
    took = time.perf_counter() - started
    assert [(f.index, f.timestamp) for f in frames] == [(0, 0.0), (1, 0.05), (10, 0.5)]
    assert frame_ids(np.stack([f.image for f in frames])) == [0, 1, 10]
    assert took >= 0.5  # frame 10 waits for its time, 0.5 s at 20 fps, not 3 / 20 s
    assert reader.frame_step == 1


def test_stream_replays_a_frame_folder_with_the_names_indices(trained_run, tmp_path):
    folder = write_frames(tmp_path / "VID68", [16, 17, 18, 23, 24, 33])
    out = tmp_path / "stream"
    summary = run(compose_cfg(["task=stream", f"from_run={trained_run}", f"source={folder}",
                               f"run_dir={out}", "stream.console=false", "threads=1",
                               "infer.path=eager", "stream.stride=1", "data=frames",
                               "data.fps=2"]))
    frames = [json.loads(line) for line in (out / "stream.jsonl").read_text().splitlines()]
    assert [f["frame"] for f in frames] == [16, 17, 18, 23, 24, 33]
    assert [f["time"] for f in frames] == pytest.approx([8.0, 8.5, 9.0, 11.5, 12.0, 16.5])
    assert summary["frames_scored"] == 6
    with pytest.raises(AnomalyzooError, match="data=frames") as err:
        run(compose_cfg(["task=stream", f"from_run={trained_run}", f"source={folder}",
                         f"run_dir={tmp_path / 'refused'}", "stream.console=false"]))
    assert err.value.key == "source" and not (tmp_path / "refused").exists()


def test_a_frame_folder_streams_as_its_runs_own_path_at_either_precision(run_at_precision,
                                                                         tmp_path):
    """precision=auto trains in bf16 on a CPU with native bf16 and in fp32 without: forced
    here, each run's folder stream under infer.path=auto picks a path of the run's precision
    and scores each frame as the run's own test-stage path does."""
    from anomalyzoo.stream.auto_path import BF16_PATHS, FP32_PATHS, PARITY_REL_TOL

    precision = json.loads((run_at_precision / "metrics.json").read_text())["params"]["precision"]
    own = {"32-true": "eager", "bf16-mixed": "bf16"}[precision]
    folder = write_frames(tmp_path / "VID68", [16, 17, 18, 23, 24, 33])
    rows, paths = {}, {}
    for path in ("auto", own):
        out = tmp_path / path
        summary = run(compose_cfg(["task=stream", f"from_run={run_at_precision}",
                                   f"source={folder}", f"run_dir={out}", "stream.console=false",
                                   "threads=1", f"infer.path={path}", "stream.stride=1",
                                   "stream.smoothing=none", "data=frames", "data.fps=2"]))
        rows[path] = [json.loads(line) for line in (out / "stream.jsonl").read_text().splitlines()]
        paths[path] = summary["infer_path"]
    assert [r["frame"] for r in rows["auto"]] == [16, 17, 18, 23, 24, 33] == \
        [r["frame"] for r in rows[own]]
    family = BF16_PATHS if precision == "bf16-mixed" else FP32_PATHS
    assert paths[own] == own and paths["auto"] in family, paths
    assert [r["error"] for r in rows["auto"]] == pytest.approx(
        [r["error"] for r in rows[own]], rel=2 * PARITY_REL_TOL)

"""Bad input fails in load(), before any decoding, naming the file (and line),
and leaves every file on disk as it was."""
from __future__ import annotations

import os
import shutil

import cv2
import pytest

from anomalyzoo.data import build_splits
from anomalyzoo.errors import AnomalyzooError
from data_fixtures import data_cfg, snapshot, write_anomalies, write_cholec80, write_saras, write_video

SPLITS = {"train": ["video01"], "calib": ["video02"], "test": ["video03"]}


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    return write_cholec80(tmp_path_factory.mktemp("pristine"), {f"video0{i}": 12 for i in (1, 2, 3)},
                          anomalies=[("video03", 2, 5, "smoke")])


@pytest.fixture
def cholec(pristine, tmp_path):
    root = tmp_path / "c80"
    shutil.copytree(pristine, root)
    return root


def fails_cleanly(cfg, root, cache_dir, match: str, where: str):
    """load() raises naming ``where``; root untouched and nothing was decoded."""
    before = snapshot(root)
    with pytest.raises(AnomalyzooError, match=match) as err:
        build_splits(cfg)
    assert where in str(err.value)
    assert snapshot(root) == before
    assert not list(cache_dir.rglob("*.npy"))  # failed during validation, before decoding
    return err.value


def test_missing_root(tmp_path):
    missing = tmp_path / "nowhere"
    with pytest.raises(AnomalyzooError) as err:
        build_splits(data_cfg("saras", tmp_path, root=str(missing)))
    assert "data.root" in str(err.value) and str(missing) in str(err.value)


def test_annotation_row_for_a_missing_video(cholec, tmp_path):
    write_anomalies(cholec / "anomalies.csv", [("video03", 2, 5, "smoke"), ("video42", 0, 1, "smoke")])
    fails_cleanly(data_cfg("cholec80", tmp_path, root=str(cholec), splits=SPLITS), cholec, tmp_path,
                  "'video42' is not in the dataset", f"{cholec / 'anomalies.csv'}:3")


def test_row_past_the_video_end(cholec, tmp_path):
    write_anomalies(cholec / "anomalies.csv", [("video03", 2, 12, "smoke")])
    fails_cleanly(data_cfg("cholec80", tmp_path, root=str(cholec), splits=SPLITS), cholec, tmp_path,
                  "end_frame 12 is past the end", f"{cholec / 'anomalies.csv'}:2")


def test_start_after_end(cholec, tmp_path):
    write_anomalies(cholec / "anomalies.csv", [("video03", 6, 5, "smoke")])
    fails_cleanly(data_cfg("cholec80", tmp_path, root=str(cholec), splits=SPLITS), cholec, tmp_path,
                  "6 > 5", f"{cholec / 'anomalies.csv'}:2")


def test_malformed_csv(cholec, tmp_path):
    (cholec / "anomalies.csv").write_text("video;start;end;type\nvideo03;2;5;smoke\n")
    fails_cleanly(data_cfg("cholec80", tmp_path, root=str(cholec), splits=SPLITS), cholec, tmp_path,
                  "header must be exactly", f"{cholec / 'anomalies.csv'}:1")


def test_unknown_phase_name(cholec, tmp_path):
    phase = cholec / "phase_annotations" / "video02-phase.txt"
    phase.write_text(phase.read_text().replace("Preparation", "Suturing", 1))
    fails_cleanly(data_cfg("cholec80", tmp_path, root=str(cholec), splits=SPLITS), cholec, tmp_path,
                  "unknown phase 'Suturing'", f"{phase}:2")


def test_corrupt_video(cholec, tmp_path):
    video = cholec / "videos" / "video03.mp4"
    video.write_bytes(os.urandom(3000))
    fails_cleanly(data_cfg("cholec80", tmp_path, root=str(cholec), splits=SPLITS), cholec, tmp_path,
                  "cannot open video", str(video))


def test_zero_frame_video(tmp_path):
    rec = tmp_path / "rec"
    write_video(rec / "a.mp4", 6)
    write_video(rec / "b.mp4", 6)
    cv2.VideoWriter(str(rec / "empty.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (32, 32)).release()
    cfg = data_cfg("videos", tmp_path / "cache", paths=[str(rec / "*.mp4"), str(rec / "empty.avi")])
    fails_cleanly(cfg, rec, tmp_path / "cache", "no decodable frames", str(rec / "empty.avi"))


def test_truncated_video_fails_before_decoding(tmp_path):
    rec = tmp_path / "rec"
    write_video(rec / "a.mp4", 6)
    write_video(rec / "cut.avi", 40, fourcc="MJPG")
    (rec / "cut.avi").write_bytes((rec / "cut.avi").read_bytes()[:(rec / "cut.avi").stat().st_size // 2])
    csv = write_anomalies(rec / "labels.csv", [("cut", 30, 35, "smoke")])
    cfg = data_cfg("videos", tmp_path / "cache", paths=[str(rec / "a.mp4"), str(rec / "cut.avi")],
                   anomalies=str(csv))
    fails_cleanly(cfg, rec, tmp_path / "cache", "decodes only .* of the 40 frames it declares",
                  str(rec / "cut.avi"))


def test_video_in_two_splits(cholec, tmp_path):
    cfg = data_cfg("cholec80", tmp_path, root=str(cholec),
                   splits={"train": ["video01"], "calib": ["video03"], "test": ["video03"]})
    err = fails_cleanly(cfg, cholec, tmp_path, "in both 'calib' and 'test'", "data.splits")
    assert err.key == "data.splits"


@pytest.mark.parametrize("name", ["cholec80", "videos"])
@pytest.mark.parametrize("splits, match", [
    ({**SPLITS, "val": ["video02"]}, "unknown split name.* val"),  # a typo would be ignored
    (["video01", "video02"], "expected lists of video ids"),
])
def test_malformed_splits_name_the_key(cholec, tmp_path, name, splits, match):
    cfg = data_cfg(name, tmp_path, root=str(cholec), paths=str(cholec / "videos" / "*.mp4"))
    cfg.splits = splits
    err = fails_cleanly(cfg, cholec, tmp_path, match, "data.splits")
    assert err.key == "data.splits"


def test_saras_csv_row_with_non_integer_frame(tmp_path):
    root = write_saras(tmp_path / "s", {"clip_01": 6, "clip_02": 6}, {"test_01": 6})
    (root / "anomalies.csv").write_text("video,start_frame,end_frame,type\ntest_01,two,4,smoke\n")
    fails_cleanly(data_cfg("saras", tmp_path / "cache", root=str(root), calib_videos=1), root,
                  tmp_path / "cache", "start_frame must be an integer", f"{root / 'anomalies.csv'}:2")


def test_unresolved_config_names_the_key(tmp_path):
    with pytest.raises(AnomalyzooError, match="data.paths"):
        build_splits(data_cfg("videos", tmp_path))

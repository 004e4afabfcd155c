"""The four sources: splits, labels, types, videos and frame indices, with a stride."""
from __future__ import annotations

import logging
import sys
import types as pytypes

import numpy as np
import pytest

from anomalyzoo.data import build_splits, generate_dataset
from anomalyzoo.data import video as video_io
from anomalyzoo.errors import AnomalyzooError
from data_fixtures import (data_cfg, frame_ids, write_cholec80, write_folder, write_saras,
                           write_video)

CHOLEC_SPLITS = {"train": ["video01", "video02"], "calib": ["video03"], "test": ["video04", "video05"]}


@pytest.fixture(scope="module")
def cholec_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("cholec80")
    return write_cholec80(
        root, {f"video0{i}": 20 for i in range(1, 6)},
        anomalies=[("video04", 5, 9, "smoke"), ("video05", 0, 3, "bleeding"),
                   ("video02", 10, 12, "blocked_view")],
        phase_rows={"video01": 21, "video03": 18})  # the real off-by-one, both ways


def rows(fs):
    return list(zip(fs.videos.tolist(), fs.frame_index.tolist(), fs.labels.tolist(), fs.types.tolist()))


def test_cholec80_splits_labels_and_stride(cholec_root, tmp_path):
    cfg = data_cfg("cholec80", tmp_path, root=str(cholec_root), stride=3, splits=CHOLEC_SPLITS)
    with pytest.warns(UserWarning) as warned:
        splits = build_splits(cfg)
    messages = " ".join(str(w.message) for w in warned)
    assert "video01-phase.txt: 21 label rows but the video has 20 frames; dropped 1 label rows" in messages
    assert "video03-phase.txt: 18 label rows but the video has 20 frames; dropped 2 trailing" in messages

    train, calib, test = splits["train"], splits["calib"], splits["test"]
    every3 = list(range(0, 20, 3))
    assert rows(train) == ([("video01", i, 0, "normal") for i in every3]
                           + [("video02", i, 0, "normal") for i in every3 if not 10 <= i <= 12])
    assert rows(calib) == [("video03", i, 0, "normal") for i in range(0, 18, 3)]
    assert rows(test) == ([("video04", i, int(5 <= i <= 9), "smoke" if 5 <= i <= 9 else "normal")
                           for i in every3]
                          + [("video05", i, int(i <= 3), "bleeding" if i <= 3 else "normal")
                             for i in every3])
    for fs in splits.values():
        assert fs.frames.shape[1:] == (16, 16, 3) and fs.frames.dtype == np.uint8
        assert frame_ids(fs.frames) == fs.frame_index.tolist()
    assert test.fps == {"video04": 25.0, "video05": 25.0}
    assert not set(calib.videos) & set(test.videos)
    assert test[0]["image"].shape == (3, 16, 16)


def test_cholec80_default_yaml_splits(tmp_path):
    root = write_cholec80(tmp_path / "c80", {f"video{i:02d}": 6 for i in range(1, 121)})
    splits = build_splits(data_cfg("cholec80", tmp_path / "cache", root=str(root)))
    # the yaml's ranges: train video01..video18, calib video19..video24, test video25..video120
    assert sorted(set(splits["train"].videos)) == [f"video{i:02d}" for i in range(1, 19)]
    assert sorted(set(splits["calib"].videos)) == [f"video{i:02d}" for i in range(19, 25)]
    assert sorted(set(splits["test"].videos)) == sorted(f"video{i:02d}" for i in range(25, 121))
    assert splits["test"].frame_index.tolist() == [0, 2, 4] * 96  # default stride 2


def test_id_ranges_expand_keep_padding_and_refuse_a_mixed_prefix():
    from anomalyzoo.data.sources.base import id_list

    assert id_list(["video08..video11", "extra"], "k") == ["video08", "video09", "video10",
                                                           "video11", "extra"]
    assert id_list("clip_1..clip_3", "k") == ["clip_1", "clip_2", "clip_3"]
    assert id_list(["a.b", "v1.mp4"], "k") == ["a.b", "v1.mp4"]  # not ranges: kept as they are
    for bad in ("video03..video01", "video01..clip03"):
        with pytest.raises(AnomalyzooError, match=r"data.splits.train.*range"):
            id_list([bad], "data.splits.train")


def test_second_load_is_served_from_the_cache(cholec_root, tmp_path, monkeypatch):
    cfg = data_cfg("cholec80", tmp_path, root=str(cholec_root), stride=2, splits=CHOLEC_SPLITS)
    with pytest.warns(UserWarning):
        first = build_splits(cfg)

    def no_decoding(*args, **kwargs):
        raise AssertionError("decoded despite a cache entry")

    monkeypatch.setattr(video_io, "iter_frames", no_decoding)
    with pytest.warns(UserWarning):
        second = build_splits(cfg)
    for name in first:
        np.testing.assert_array_equal(second[name].frames, first[name].frames)
        assert rows(second[name]) == rows(first[name])


def test_saras_calib_clips_come_out_of_train(tmp_path):
    root = write_saras(tmp_path / "saras", {f"clip_0{i}": 10 for i in range(1, 6)},
                       {"test_01": 10, "test_02": 10}, anomalies=[("test_02", 4, 9, "camera_out")])
    splits = build_splits(data_cfg("saras", tmp_path / "cache", root=str(root), calib_videos=2, stride=4))
    assert sorted(set(splits["train"].videos)) == ["clip_01", "clip_02", "clip_03"]
    assert sorted(set(splits["calib"].videos)) == ["clip_04", "clip_05"]
    assert rows(splits["test"]) == [("test_01", 0, 0, "normal"), ("test_01", 4, 0, "normal"),
                                    ("test_01", 8, 0, "normal"), ("test_02", 0, 0, "normal"),
                                    ("test_02", 4, 1, "camera_out"), ("test_02", 8, 1, "camera_out")]
    listed = build_splits(data_cfg("saras", tmp_path / "cache", root=str(root), calib_videos=["clip_01"]))
    assert sorted(set(listed["calib"].videos)) == ["clip_01"]
    assert "clip_01" not in set(listed["train"].videos)
    with pytest.raises(AnomalyzooError, match="data.calib_videos"):
        build_splits(data_cfg("saras", tmp_path / "cache", root=str(root), calib_videos=["test_01"]))


def test_videos_source_globs_and_default_splits(tmp_path):
    rec = tmp_path / "rec"
    write_video(rec / "a.mp4", 8)
    write_video(rec / "b.mp4", 8)
    write_video(rec / "other" / "c.avi", 8, fourcc="MJPG")
    csv = rec / "labels.csv"
    csv.write_text("video,start_frame,end_frame,type\nc,2,3,defocus\n")
    cfg = data_cfg("videos", tmp_path / "cache", paths=[str(rec / "*.mp4"), str(rec / "other" / "c.avi")],
                   anomalies=str(csv), stride=2)
    splits = build_splits(cfg)
    assert set(splits["train"].videos) == {"a"} and set(splits["calib"].videos) == {"b"}
    assert rows(splits["test"]) == [("c", 0, 0, "normal"), ("c", 2, 1, "defocus"),
                                    ("c", 4, 0, "normal"), ("c", 6, 0, "normal")]
    explicit = build_splits(data_cfg("videos", tmp_path / "cache", paths=str(rec / "**" / "*.*[4i]"),
                                     splits={"train": ["a", "b"], "calib": [], "test": ["c"]}))
    assert set(explicit["train"].videos) == {"a", "b"} and len(explicit["calib"]) == 0
    assert explicit["test"].labels.sum() == 0  # no anomalies csv given


def test_folder_source_splits_normals_and_tests_every_anomaly(tmp_path):
    root = write_folder(tmp_path / "imgs", 10, {"smoke": 3, "bleeding": 2})
    cfg = data_cfg("folder", tmp_path / "cache", root=str(root),
                   split_fractions={"train": 0.6, "calib": 0.2, "test": 0.2})
    splits = build_splits(cfg)
    train, calib, test = splits["train"], splits["calib"], splits["test"]
    assert (len(train), len(calib)) == (6, 2)
    normal_positions = sorted(train.frame_index.tolist() + calib.frame_index.tolist()
                              + test.frame_index[test.videos == "normal"].tolist())
    assert normal_positions == list(range(10))
    assert rows(test)[2:] == [("bleeding", 0, 1, "bleeding"), ("bleeding", 1, 1, "bleeding"),
                              ("smoke", 0, 1, "smoke"), ("smoke", 1, 1, "smoke"), ("smoke", 2, 1, "smoke")]
    for fs in splits.values():
        assert frame_ids(fs.frames) == fs.frame_index.tolist()
    assert build_splits(cfg)["train"].frame_index.tolist() == train.frame_index.tolist()  # fixed seed
    strided = build_splits(data_cfg("folder", tmp_path / "cache", root=str(root), stride=2))
    every2 = sorted(np.concatenate([fs.frame_index[fs.videos == "normal"] for fs in strided.values()]))
    assert every2 == [0, 2, 4, 6, 8]


def test_synthetic_copy_is_generated_on_first_use_and_reused(tmp_path, monkeypatch, caplog):
    calls = []

    def fake_generate(layout, root, **params):
        calls.append((layout, params))
        return write_saras(root, {f"clip_0{i}": 6 for i in range(1, 9)}, {"test_01": 6})

    from anomalyzoo.data.synthetic import GENERATOR_VERSION, params  # the key needs both

    monkeypatch.setitem(sys.modules, "anomalyzoo.data.synthetic",
                        pytypes.SimpleNamespace(generate=fake_generate,
                                                GENERATOR_VERSION=GENERATOR_VERSION, params=params))
    cfg = data_cfg("saras", tmp_path)
    with caplog.at_level(logging.WARNING):
        first = build_splits(cfg)
        second = build_splits(cfg)
    assert calls == [("saras", {"seed": 0, "intensity": 1.0})]
    assert "data=saras: no data.root set -> using SYNTHETIC data generated at " + str(tmp_path / "synthetic") in caplog.text
    assert rows(first["test"]) == rows(second["test"])
    assert sorted(set(first["calib"].videos)) == [f"clip_0{i}" for i in range(3, 9)]  # the last 6
    out = generate_dataset(cfg, tmp_path / "explicit")
    assert out == tmp_path / "explicit" and calls[-1][0] == "saras"

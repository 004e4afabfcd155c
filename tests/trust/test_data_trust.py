"""Data sanity (issue 36): a video listed twice in a split is refused, an annotated anomaly in
a train or calibration video is said and left out, and the int8 path of a stream caches its
calibration frames where the command says, not where the run's file says."""
from __future__ import annotations

import logging
import shutil
from pathlib import Path

import pytest
from conftest import compose_cfg
from data_fixtures import data_cfg, frame_ids, write_saras

from anomalyzoo.data import build_splits
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError


def videos_cfg(root: Path, cache: Path, **splits):
    return data_cfg("videos", cache, paths=[str(root / "train" / "*.mp4")], splits=splits)


@pytest.mark.parametrize("make,key,repeated", [
    (lambda root, cache: data_cfg("saras", cache, root=str(root),
                                  calib_videos=["clip_0", "clip_0"]),
     "data.calib_videos", "clip_0"),
    (lambda root, cache: videos_cfg(root, cache, train=["clip_0", "clip_1", "clip_0"],
                                    calib=["clip_2"], test=["clip_3"]),
     "data.splits.train", "clip_0"),
    # a range and a single id that the range already holds
    (lambda root, cache: videos_cfg(root, cache, train=["clip_0"], calib=["clip_1"],
                                    test=["clip_2..clip_3", "clip_3"]),
     "data.splits.test", "clip_3"),
], ids=["saras-calib", "videos-train", "videos-test-range"])
def test_a_video_listed_twice_in_a_split_is_refused(tiny_saras, tmp_path, make, key, repeated):
    """[clip_0,clip_0] used to calibrate on 40 rows of which 20 were unique (and so hid the
    small-sample warning): one line naming the key and the video, before any decoding."""
    with pytest.raises(AnomalyzooError) as err:
        build_splits(make(tiny_saras, tmp_path / "cache"))
    assert err.value.key == key
    assert f"{repeated} listed more than once" in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "cache").exists()  # refused from the plan: nothing decoded


def test_an_anomaly_in_a_train_or_calibration_video_is_said_and_left_out(tmp_path, caplog):
    root = write_saras(tmp_path / "saras", {"clip_0": 20, "clip_1": 20, "clip_2": 20},
                       {"test_1": 20},
                       [("clip_0", 5, 9, "smoke"), ("clip_2", 0, 3, "bleeding"),
                        ("test_1", 2, 5, "smoke")])
    cfg = data_cfg("saras", tmp_path / "cache", root=str(root), stride=1, calib_videos=["clip_2"])
    with caplog.at_level(logging.WARNING):
        splits = build_splits(cfg)
    csv = root / "anomalies.csv"
    said = [r.getMessage() for r in caplog.records if "annotated" in r.getMessage()]
    assert said == [
        f"{csv}:2: frames 5-9 of 'clip_0' are annotated smoke, and 'clip_0' is in the train "
        f"split: those frames are left out of it (it trains or calibrates on normal frames only)",
        f"{csv}:3: frames 0-3 of 'clip_2' are annotated bleeding, and 'clip_2' is in the calib "
        f"split: those frames are left out of it (it trains or calibrates on normal frames only)",
    ]  # the test video's span is what test frames are for: not said
    train, calib, test = splits["train"], splits["calib"], splits["test"]

    def native(fs, video):
        return [int(i) for i, v in zip(fs.frame_index, fs.videos) if v == video]

    assert native(train, "clip_0") == [i for i in range(20) if not 5 <= i <= 9]
    assert native(train, "clip_1") == list(range(20))
    assert native(calib, "clip_2") == list(range(4, 20))
    # the frames themselves, not only their indices: decoded frame i shows i
    assert frame_ids(train.frames[: len(native(train, "clip_0"))]) == native(train, "clip_0")
    assert train.labels.sum() == 0 and calib.labels.sum() == 0
    assert native(test, "test_1") == list(range(20)) and test.labels.sum() == 4


def test_the_int8_stream_caches_frames_where_the_command_says(trained_run, tiny_saras, tmp_path):
    """The run's config.yaml names a cache_dir of another machine (here: a fresh path); the
    stream's int8 quantization reads and caches its calibration frames in the command's
    data.cache_dir, as task=export does, and never creates the run file's."""
    shared = tmp_path / "shared_run"
    shutil.copytree(trained_run, shared, ignore=shutil.ignore_patterns(".anomalyzoo.lock"))
    config = shared / "config.yaml"
    theirs, ours = tmp_path / "their_cache", tmp_path / "our_cache"
    lines = config.read_text().splitlines()
    at = [i for i, line in enumerate(lines) if line.startswith("  cache_dir: ")]
    assert len(at) == 1  # the data group's
    lines[at[0]] = f"  cache_dir: {theirs}"
    config.write_text("\n".join(lines) + "\n")
    out = run(compose_cfg(["task=stream", f"from_run={shared}",
                           f"source={tiny_saras / 'test' / 'test_1.mp4'}",
                           f"run_dir={tmp_path / 'stream'}", "infer.path=int8",
                           f"data.cache_dir={ours}"]))
    assert out["infer_path"] == "int8" and out["frames_scored"] == 30  # 60 frames, stride 2
    assert not theirs.exists()
    assert list((ours / "frames").iterdir())  # the calibration videos' cache entries

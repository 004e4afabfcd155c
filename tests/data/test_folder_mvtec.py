"""data=folder on the MVTec AD / anomalib layout: train/good, test/good, test/<defect>."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from anomalyzoo.data import build_splits
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.vocabulary import NORMAL
from conftest import deadline
from data_fixtures import data_cfg, encode_frame, frame_ids

ROOT = Path(__file__).resolve().parents[2]


def write_images(folder: Path, n: int) -> None:
    """``n`` 32x32 PNGs named 000.png, 001.png, ... as MVTec names them; image i encodes i."""
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        img = cv2.resize(encode_frame(i), (32, 32), interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(folder / f"{i:03d}.png"), img)


def write_mvtec(root: Path, n_train: int = 10, n_good: int = 3,
                defects: dict[str, int] | None = None) -> Path:
    write_images(root / "train" / "good", n_train)
    write_images(root / "test" / "good", n_good)
    for defect, n in (defects if defects is not None else {"crack": 2, "scratch": 2}).items():
        write_images(root / "test" / defect, n)
        mask_dir = root / "ground_truth" / defect
        mask_dir.mkdir(parents=True, exist_ok=True)
        for i in range(n):
            cv2.imwrite(str(mask_dir / f"{i:03d}_mask.png"), np.full((32, 32), 255, np.uint8))
    return root


def splits_of(root: Path, tmp_path: Path, **overrides):
    return build_splits(data_cfg("folder", tmp_path / "cache", root=str(root), **overrides))


def rows(fs):
    return list(zip(fs.videos.tolist(), fs.frame_index.tolist(), fs.labels.tolist(), fs.types.tolist()))


@pytest.fixture
def mvtec(tmp_path) -> Path:
    root = write_mvtec(tmp_path / "bottle")
    (root / "license.txt").write_text("CC BY-NC-SA 4.0\n")      # non-image files are ignored
    (root / "test" / "crack" / "notes.txt").write_text("x\n")
    return root


def test_mvtec_layout_keeps_the_given_split_and_labels_each_defect_folder(mvtec, tmp_path):
    splits = splits_of(mvtec, tmp_path)  # layout: auto
    train, calib, test = splits["train"], splits["calib"], splits["test"]
    assert (len(train), len(calib)) == (8, 2)  # calib_fraction 0.2 of 10 train/good images
    assert sorted(train.frame_index.tolist() + calib.frame_index.tolist()) == list(range(10))
    for fs in (train, calib):
        assert (fs.labels == 0).all() and (fs.types == NORMAL).all()
        assert fs.videos.tolist() == [f"train-good-{i:03d}" for i in fs.frame_index]
    assert rows(test) == [("test-good-000", 0, 0, NORMAL), ("test-good-001", 1, 0, NORMAL),
                          ("test-good-002", 2, 0, NORMAL),
                          ("test-crack-000", 0, 1, "crack"), ("test-crack-001", 1, 1, "crack"),
                          ("test-scratch-000", 0, 1, "scratch"), ("test-scratch-001", 1, 1, "scratch")]
    for fs in splits.values():  # each frame is the decoded image its index names
        assert fs.frames.shape[1:] == (16, 16, 3) and frame_ids(fs.frames) == fs.frame_index.tolist()
    explicit = splits_of(mvtec, tmp_path, layout="mvtec")
    assert explicit["calib"].frame_index.tolist() == calib.frame_index.tolist()  # seeded: repeatable
    assert rows(explicit["test"]) == rows(test)


def test_calib_fraction_and_stride_choose_the_calibration_images(tmp_path):
    root = write_mvtec(tmp_path / "m", n_train=20)
    half = splits_of(root, tmp_path, calib_fraction=0.5)
    assert (len(half["train"]), len(half["calib"])) == (10, 10)
    seeds = {tuple(splits_of(root, tmp_path, seed=s)["calib"].frame_index.tolist()) for s in range(4)}
    assert len(seeds) > 1 and all(len(c) == 4 for c in seeds)  # a seeded choice of round(0.2 * 20)
    tiny = splits_of(root, tmp_path, calib_fraction=0.01)  # rounds to 0 -> at least one image
    assert len(tiny["calib"]) == 1 and len(tiny["train"]) == 19
    strided = splits_of(root, tmp_path, stride=2)
    kept = sorted(strided["train"].frame_index.tolist() + strided["calib"].frame_index.tolist())
    assert kept == list(range(0, 20, 2)) and len(strided["calib"]) == 2
    assert strided["test"].frame_index.tolist() == [0, 2, 0, 0]  # good 0,2; crack 0; scratch 0


@pytest.mark.parametrize("value", [0, 1, 0.0, 1.0, -0.1, 1.5, float("nan"), "0.2", True, None])
def test_bad_calib_fraction_names_the_key(mvtec, tmp_path, value):
    with pytest.raises(AnomalyzooError, match=r"data\.calib_fraction"):
        splits_of(mvtec, tmp_path, calib_fraction=value)


def test_layout_detection_and_its_errors(tmp_path):
    with pytest.raises(AnomalyzooError, match=r"data\.layout.*auto, normal_anomalous, mvtec"):
        splits_of(write_mvtec(tmp_path / "a"), tmp_path, layout="mvtech")
    with pytest.raises(AnomalyzooError, match=r"/a/normal: missing normal/"):
        splits_of(tmp_path / "a", tmp_path, layout="normal_anomalous")
    both = write_mvtec(tmp_path / "both")
    write_images(both / "normal", 3)
    with pytest.raises(AnomalyzooError) as err:
        splits_of(both, tmp_path)
    assert err.value.path == str(both) and "ambiguous" in err.value.message
    assert len(splits_of(both, tmp_path, layout="normal_anomalous")["train"]) == 2  # 0.7 of 3
    (tmp_path / "empty" / "images").mkdir(parents=True)
    with pytest.raises(AnomalyzooError) as err:
        splits_of(tmp_path / "empty", tmp_path)
    assert err.value.path == str(tmp_path / "empty")
    assert "normal/" in err.value.message and "train/good/, test/good/, test/<defect>/" in err.value.message


def break_tree(root: Path, how: str) -> Path:
    """Damage a fresh MVTec tree one way; returns the path the error must name."""
    if how == "empty train/good":
        for p in (root / "train" / "good").iterdir():
            p.unlink()
        return root / "train" / "good"
    if how == "no train/good":
        (root / "train" / "good").rename(root / "train" / "normal")
        return root / "train" / "good"
    if how == "extra train folder":
        write_images(root / "train" / "bad", 1)
        return root / "train"
    if how == "no test/good":
        (root / "test" / "good").rename(root / "test" / "ok")
        return root / "test" / "good"
    if how == "empty test/good":
        for p in (root / "test" / "good").iterdir():
            p.unlink()
        return root / "test" / "good"
    if how == "defect named normal":
        write_images(root / "test" / "normal", 1)
        return root / "test" / "normal"
    if how == "one train image":
        for p in sorted((root / "train" / "good").iterdir())[1:]:
            p.unlink()
        return root / "train" / "good"
    if how == "not an image":  # no image header at all: refused before anything is decoded
        bad = root / "test" / "crack" / "005.png"
        bad.write_bytes(b"this is not a png")
        return bad
    if how == "truncated image":  # a valid PNG signature, then nothing decodable
        bad = root / "train" / "good" / "004.png"
        bad.write_bytes(bad.read_bytes()[:40])
        return bad
    raise AssertionError(how)


@pytest.mark.parametrize("how", ["empty train/good", "no train/good", "extra train folder",
                                 "no test/good", "empty test/good", "defect named normal",
                                 "one train image", "not an image", "truncated image"])
def test_a_broken_tree_names_the_folder_or_file(tmp_path, how):
    root = write_mvtec(tmp_path / "m")
    where = break_tree(root, how)
    with pytest.raises(AnomalyzooError) as err:
        splits_of(root, tmp_path)
    assert err.value.path == str(where), str(err.value)
    assert "\n" not in str(err.value)


def test_cli_runs_end_to_end_on_an_mvtec_tree(tmp_path):
    """The real entry point: data=folder on an MVTec tree, with the closed-form colorhist model
    (8 calibration images: a dual band on fewer than 7 is refused)."""
    root = write_mvtec(tmp_path / "bottle", n_train=40, n_good=4, defects={"crack": 3, "scratch": 2})
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, "-m", "anomalyzoo", "data=folder", "model=colorhist",
                          f"data.root={root}", f"data.cache_dir={tmp_path / 'cache'}",
                          "model.input_size=32", f"run_dir={tmp_path / 'run'}",
                          "trainer.enable_progress_bar=false"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=deadline(240))
    assert res.returncode == 0, res.stderr[-2000:]
    assert "auroc=" in res.stdout.strip().splitlines()[-1]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert (metrics["frames"], metrics["anomalous_frames"]) == (9, 5)
    assert set(metrics["per_type"]) == {"crack", "scratch"}
    assert metrics["per_type"]["crack"]["frames"] == 3
    assert metrics["calibration"]["frames"] == 8
    assert metrics["params"]["data"] == "folder"
    scores = (tmp_path / "run" / "scores.csv").read_text().splitlines()
    assert scores[1].startswith("test-good-000,0,") and len(scores) == 1 + 9
    # one error-over-time figure per video: none for single images
    assert not list((tmp_path / "run" / "figures").glob("error_*.png"))

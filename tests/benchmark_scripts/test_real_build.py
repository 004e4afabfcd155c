"""benchmarks/real/build.py: the real development set's layout, built from a generated
stand-in of the four repositories (tiny frames with the real names), and each refusal."""
import csv
import importlib.util
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

REAL = Path(__file__).resolve().parents[2] / "benchmarks" / "real"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"real_{name}", REAL / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


build = load("build")
TILE = np.full((4, 4, 3), 90, np.uint8)


def fake_sources(root: Path, desmoke: bool = True) -> Path:
    for video, numbers in build.expected_cholect50().items():
        folder = root / build.CHOLECT50_DIR / video
        folder.mkdir(parents=True)
        for n in numbers:
            cv2.imwrite(str(folder / f"{n:06d}.png"), TILE)
        cv2.imwrite(str(folder / f"{numbers[0]:06d} (1).png"), TILE)  # a duplicate: dropped
    if desmoke:
        folder = root / build.DESMOKE_DIR
        folder.mkdir(parents=True)
        for name in build.DESMOKE_CLIPS:
            writer = cv2.VideoWriter(str(folder / name), cv2.VideoWriter_fourcc(*"MJPG"), 2,
                                     (16, 16))
            for _ in range(build.DESMOKE_FRAMES):
                writer.write(np.full((16, 16, 3), 120, np.uint8))
            writer.release()
    return root


def labels(tmp_path: Path, rows) -> Path:
    path = tmp_path / "labels.csv"
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([("video", "start_frame", "end_frame", "type"), *rows])
    return path


def test_the_layout_holds_every_frame_once_with_the_labels(tmp_path):
    src = fake_sources(tmp_path / "src")
    first = build.expected_cholect50()["VID74"][0]
    lab = labels(tmp_path, [("VID74", first, first, "bleeding")])
    written = build.build(src, tmp_path / "out", lab)
    assert written == {"patient": 5, "smoke_clip": 10, "still": 0}  # no dehazing clone: left out
    frames = tmp_path / "out" / "frames"
    vid74 = sorted((frames / "VID74").iterdir())
    assert len(vid74) == len(build.expected_cholect50()["VID74"])
    assert not any("(" in p.name for p in vid74)  # the duplicate copy is dropped
    rows = (frames / "anomalies.csv").read_text().splitlines()
    assert rows[:3] == ["video,start_frame,end_frame,type", f"VID74,{first},{first},bleeding",
                        "desmoke_2,0,49,smoke"] and len(rows) == 12
    assert len(list((frames / "desmoke_2").glob("*.png"))) == 50
    kinds = (frames / "sources.csv").read_text().splitlines()
    assert "VID68,patient" in kinds and "desmoke_17,smoke_clip" in kinds


@pytest.mark.parametrize("spoil", ["extra", "missing", "link", "label"])
def test_anything_else_is_refused_in_one_line(tmp_path, spoil, capsys):
    src = fake_sources(tmp_path / "src", desmoke=False)
    folder = src / build.CHOLECT50_DIR / "VID68"
    first = build.expected_cholect50()["VID68"][0]
    rows = [("VID68", first, first, "smoke")]
    if spoil == "extra":
        cv2.imwrite(str(folder / "notes.png"), TILE)
    elif spoil == "missing":
        (folder / f"{first:06d}.png").unlink()
    elif spoil == "link":
        os.symlink(tmp_path / "elsewhere", folder / "zz.png")
    else:
        rows = [("VID68", first + 100000, first + 100000, "smoke")]
    code = build.main(["--from", str(src), "--out", str(tmp_path / "out"),
                       "--labels", str(labels(tmp_path, rows))])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    expected = {"extra": "notes.png", "missing": "VID68", "link": "zz.png", "label": "labels.csv"}
    assert expected[spoil] in err


def test_the_settled_labels_are_spans_that_never_cross_a_gap():
    agreement = load("agreement")
    known = [("V", 1), ("V", 2), ("V", 4), ("V", 5), ("W", 6)]
    labels = {("V", 1): "smoke", ("V", 2): "smoke", ("V", 4): "smoke", ("V", 5): "bleeding",
              ("W", 6): "normal"}
    assert agreement.spans(labels, known) == [("V", 1, 2, "smoke"), ("V", 4, 4, "smoke"),
                                              ("V", 5, 5, "bleeding")]
    assert agreement.kappa([True, False, False, True], [True, False, False, True]) == 1.0
    assert agreement.kappa([True, False], [False, True]) < 0

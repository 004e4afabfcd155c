"""Build the real development set from local checkouts of four public repositories.

    git clone https://github.com/keellylu/cholect50-val            SRC/cholect50-val
    git clone https://github.com/yiroup20/DeSmoke-LAP              SRC/DeSmoke-LAP
    git clone https://github.com/riddhishb/Laproscopic-Image-Dehazing SRC/Laproscopic-Image-Dehazing
    git clone https://github.com/AutoLaparo/AutoLaparo.github.io   SRC/AutoLaparo.github.io
    python benchmarks/real/build.py --from SRC --out ~/real_dev

Only cholect50-val is required; each other repository is used when present. The script
reads only the folders named in SOURCES, checks that they hold exactly the files this
project labelled (``cholect50_frames.csv`` lists every CholecT50 frame), and refuses
anything else in one line. It writes one ``data=frames`` root (no frame is ever committed
to this project: the licences are non-commercial)::

    OUT/frames/VIDnn/NNNNNN.png          CholecT50 patients: frame number = seconds (fps 1)
    OUT/frames/desmoke_N/NNNNNN.png      DeSmoke-LAP clip N, its frames in order (recorded
                                         at 2 fps: read at fps 1, their clock runs 2x slow)
    OUT/frames/haze_{hazy,clean,veryclean}_N/000000.png   each dehazing still, its own video
    OUT/frames/anomalies.csv             the project's CholecT50 labels
                                         (benchmarks/real/anomalies.csv), every DeSmoke-LAP
                                         frame and every hazy still as smoke
    OUT/frames/sources.csv               video,source,kind (patient | smoke_clip | still)
    OUT/autolaparo/*.mp4                 two 1080p25 hysterectomy clips (normal; for streaming)
    OUT/SOURCES.md                       what came from where, under which licence
"""
from __future__ import annotations

import argparse
import csv
import os
import re
import shutil
import sys
from pathlib import Path

import cv2

HERE = Path(__file__).resolve().parent
CHOLECT50_DIR = "cholect50-val/cholect50-challenge-val/videos"
DESMOKE_DIR = "DeSmoke-LAP/video clips/Input"
DEHAZE_DIR = "Laproscopic-Image-Dehazing/Haze-Removal/Project/Database"
AUTOLAPARO_DIR = "AutoLaparo.github.io/files"
AUTOLAPARO_CLIPS = ("Up-1_2.mp4", "Zoomin_2.mp4")
DESMOKE_CLIPS = tuple(f"input_{n}.avi" for n in (2, 6, 7, 8, 9, 10, 11, 12, 16, 17))
DESMOKE_FRAMES = 50  # each clip: 25 s at 2 fps
DEHAZE_COUNTS = {"hazy": 50, "clean": 35, "veryclean": 20}
DUPLICATE = re.compile(r"^\d{6} \(\d+\)\.png$")  # 'NNNNNN (1).png': a copy held twice
FRAME_NAME = re.compile(r"^\d{6}\.png$")
STILL_NAME = re.compile(r"^\d+\.png$")
SOURCES = f"""# Sources of this folder

| folder | repository | licence |
|---|---|---|
| frames/VIDnn | keellylu/cholect50-val (`{CHOLECT50_DIR}`): the CholecT50 challenge validation set, CAMMA, University of Strasbourg | CC BY-NC-SA 4.0 |
| frames/desmoke_N | yiroup20/DeSmoke-LAP (`{DESMOKE_DIR}`) | BSD-style (see its LICENSE) |
| frames/haze_* | riddhishb/Laproscopic-Image-Dehazing (`{DEHAZE_DIR}`) | none stated: internal use only |
| autolaparo/ | AutoLaparo/AutoLaparo.github.io (`{AUTOLAPARO_DIR}`) | CC BY-NC-SA 4.0 |

Labels (`anomalies.csv`) are anomalyzoo's own: docs/real_labels.md.
"""


class Refused(Exception):
    """One line for the user, naming the file or folder at fault."""


def place(src: Path, dst: Path) -> None:
    """A hard link where the file system allows it (no second copy), else a copy."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def regular_files(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise Refused(f"{folder}: not found (clone the repository under --from)")
    entries = sorted(folder.iterdir())
    for p in entries:
        if p.is_symlink() or not (p.is_file() or p.is_dir()):
            raise Refused(f"{p}: not a regular file; refused")
    return [p for p in entries if p.is_file()]


def expected_cholect50() -> dict[str, list[int]]:
    frames: dict[str, list[int]] = {}
    with open(HERE / "cholect50_frames.csv", newline="") as f:
        for row in csv.DictReader(f):
            frames.setdefault(row["video"], []).append(int(row["frame"]))
    return frames


Row = tuple  # an anomalies.csv row: video, start_frame, end_frame, type


def build_cholect50(src: Path, frames: Path, labels: Path) -> tuple[list[Row], dict[str, str]]:
    expected = expected_cholect50()
    for video, numbers in expected.items():
        folder = src / CHOLECT50_DIR / video
        found = {}
        for p in regular_files(folder):
            if DUPLICATE.match(p.name):
                continue
            if not FRAME_NAME.match(p.name):
                raise Refused(f"{p}: not a CholecT50 frame (NNNNNN.png); refused")
            found[int(p.stem)] = p
        if sorted(found) != sorted(numbers):
            missing = sorted(set(numbers) - set(found))[:3]
            extra = sorted(set(found) - set(numbers))[:3]
            raise Refused(f"{folder}: holds {len(found)} frames, the labels cover {len(numbers)} "
                          f"(missing e.g. {missing}, unexpected e.g. {extra}); refused")
        for p in found.values():
            place(p, frames / video / p.name)
    return read_labels(labels, expected), {v: "patient" for v in expected}


def read_labels(labels: Path, expected: dict[str, list[int]]) -> list[Row]:
    """Every span names a known video, and starts and ends on frames that exist."""
    if not labels.is_file():
        raise Refused(f"{labels}: label file not found")
    rows = []
    with open(labels, newline="") as f:
        for line, row in enumerate(csv.DictReader(f), start=2):
            frames = set(expected.get(row["video"], []))
            if not frames:
                raise Refused(f"{labels}:{line}: unknown video {row['video']!r}")
            for key in ("start_frame", "end_frame"):
                if int(row[key]) not in frames:
                    raise Refused(f"{labels}:{line}: {key} {row[key]} is not a frame of "
                                  f"{row['video']}")
            rows.append((row["video"], int(row["start_frame"]), int(row["end_frame"]), row["type"]))
    return rows


def build_desmoke(src: Path, frames: Path) -> tuple[list[Row], dict[str, str]]:
    folder = src / DESMOKE_DIR
    names = {p.name for p in regular_files(folder)}
    if names != set(DESMOKE_CLIPS):
        raise Refused(f"{folder}: expected exactly {', '.join(DESMOKE_CLIPS)}; found "
                      f"{', '.join(sorted(names))}")
    rows, kinds = [], {}
    for name in DESMOKE_CLIPS:
        video = "desmoke_" + Path(name).stem.split("_")[1]
        cap = cv2.VideoCapture(str(folder / name))
        n = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            (frames / video).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(frames / video / f"{n:06d}.png"), frame)
            n += 1
        cap.release()
        if n != DESMOKE_FRAMES:
            raise Refused(f"{folder / name}: decoded {n} frames, expected {DESMOKE_FRAMES}")
        rows.append((video, 0, n - 1, "smoke"))
        kinds[video] = "smoke_clip"
    return rows, kinds


def build_dehaze(src: Path, frames: Path) -> tuple[list[Row], dict[str, str]]:
    root = src / DEHAZE_DIR
    folders = {"hazy": root, "clean": root / "clean", "veryclean": root / "veryclean"}
    rows, kinds = [], {}
    for kind, folder in folders.items():
        stills = [p for p in regular_files(folder) if p.name != "haze_image_estimate.png"]
        bad = [p for p in stills if not STILL_NAME.match(p.name)]
        if bad:
            raise Refused(f"{bad[0]}: not one of the dehazing stills (N.png); refused")
        if len(stills) != DEHAZE_COUNTS[kind]:
            raise Refused(f"{folder}: {len(stills)} stills, expected {DEHAZE_COUNTS[kind]}")
        for p in stills:
            video = f"haze_{kind}_{int(p.stem):02d}"
            place(p, frames / video / "000000.png")
            kinds[video] = "still"
            if kind == "hazy":
                rows.append((video, 0, 0, "smoke"))
    return rows, kinds


def build_autolaparo(src: Path, out: Path) -> None:
    folder = src / AUTOLAPARO_DIR
    for name in AUTOLAPARO_CLIPS:
        clip = folder / name
        if not clip.is_file() or clip.is_symlink():
            raise Refused(f"{clip}: not found (clone the repository with its video files)")
        place(clip, out / "autolaparo" / name)


OPTIONAL = {"DeSmoke-LAP": build_desmoke, "Laproscopic-Image-Dehazing": build_dehaze}


def build(src: Path, out: Path, labels: Path) -> dict[str, int]:
    """Write the layout; -> videos per kind (and the AutoLaparo clips)."""
    src, out = src.expanduser().resolve(), out.expanduser().resolve()
    if out == src or src in out.parents:
        raise Refused(f"{out}: --out must lie outside --from")
    frames = out / "frames"
    frames.mkdir(parents=True, exist_ok=True)
    rows, kinds = build_cholect50(src, frames, labels)
    for repo, step in OPTIONAL.items():
        if (src / repo).is_dir():
            more_rows, more_kinds = step(src, frames)
            rows += more_rows
            kinds.update(more_kinds)
        else:
            print(f"{src / repo}: not cloned; left out")
    with open(frames / "anomalies.csv", "w", newline="") as f:
        csv.writer(f).writerows([("video", "start_frame", "end_frame", "type"), *rows])
    with open(frames / "sources.csv", "w", newline="") as f:
        csv.writer(f).writerows([("video", "kind"), *sorted(kinds.items())])
    (out / "SOURCES.md").write_text(SOURCES)
    written = {kind: sum(k == kind for k in kinds.values())
               for kind in ("patient", "smoke_clip", "still")}
    if (src / AUTOLAPARO_DIR.split("/")[0]).is_dir():
        build_autolaparo(src, out)
        written["autolaparo clips"] = len(AUTOLAPARO_CLIPS)
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--from", dest="src", type=Path, required=True,
                    help="folder holding the cloned repositories")
    ap.add_argument("--out", type=Path, required=True, help="where to write the layout")
    ap.add_argument("--labels", type=Path, default=HERE / "anomalies.csv",
                    help="the CholecT50 labels (default: the project's own)")
    args = ap.parse_args(argv)
    try:
        written = build(args.src, args.out, args.labels)
    except Refused as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for what, n in written.items():
        print(f"{what} videos: {n}" if "clips" not in what else f"{what}: {n}")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

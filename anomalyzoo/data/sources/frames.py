"""``data=frames``: videos shipped as ordered images, one sub-folder per video.

Layout (CholecT50, CholecSeg8k, m2cai16 and the like)::

    <root>/<video id>/000016.png, 000023.png, 000033.png ...
    <root>/anomalies.csv            optional: video,start_frame,end_frame,type

A frame's native index is the last integer in its file's stem (``frame_numbers: name``),
its sorted position (``order``), or ``round(seconds * fps)`` from a ``timestamps`` CSV
(``video,file,seconds``); ``fps`` is the rate those numbers count, so a frame's time is
index / fps, as for a video file. The sampling may have gaps: a clip never spans one
(data/clips.py), and event times come from the indices, not from row counts. ``stride``
keeps every stride-th image of a video in time order. Splits default as data=videos.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from omegaconf import DictConfig

from anomalyzoo.data import annotations
from anomalyzoo.data.annotations import _csv_rows, label_frames
from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.data.sources.base import (VideoPlan, VideoSource, check_splits, config_value,
                                          declared_splits, default_splits,
                                          read_anomalies_if_present)
from anomalyzoo.data.sources.folder import list_images
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import MAX_FPS
from anomalyzoo.registry import DATASETS

FRAME_NUMBERS = ("name", "order")
MAX_INDEX = 10 ** 18  # 18 digits, as anomalies.csv's frame numbers: they fit int64
TIMESTAMPS_HEADER = ("video", "file", "seconds")
_DIGITS = re.compile(r"[0-9]+")
# video -> file (relative to its folder) -> (seconds, csv line)
Timestamps = dict[str, dict[str, tuple[float, int]]]


@dataclass(frozen=True)
class FrameSequence:
    """One video's images in time order and the native index of each."""
    folder: Path
    paths: list[Path]
    frame_index: np.ndarray   # int64, strictly increasing
    fps: float

    def strided(self, stride: int) -> FrameSequence:
        """Every ``stride``-th image, counted in time order."""
        return FrameSequence(self.folder, self.paths[::stride], self.frame_index[::stride],
                             self.fps)


def positive_fps(cfg: DictConfig) -> float:
    value = config_value(cfg, "fps")
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not 0 < value <= MAX_FPS:  # NaN fails this comparison too
        raise AnomalyzooError(f"must be a number in (0, {MAX_FPS}] (the rate the frame "
                              f"numbers count), got {value!r}", key="data.fps")
    return float(value)


def frame_numbers_setting(cfg: DictConfig) -> str:
    value = config_value(cfg, "frame_numbers", "name")
    if value not in FRAME_NUMBERS:
        raise AnomalyzooError(f"must be one of {', '.join(FRAME_NUMBERS)}, got {value!r}",
                              key="data.frame_numbers")
    return value


def read_timestamps(path: Path, fps: float) -> Timestamps:
    """``video,file,seconds`` rows; seconds finite and >= 0, each file listed once."""
    rows = _csv_rows(path, "timestamps file")
    _, header = next(rows, (1, None))
    if header is None or tuple(h.strip() for h in header) != TIMESTAMPS_HEADER:
        raise AnomalyzooError(f"header must be exactly '{','.join(TIMESTAMPS_HEADER)}'",
                              path=path, line=1)
    table: Timestamps = {}
    for line, row in rows:
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != len(TIMESTAMPS_HEADER):
            raise AnomalyzooError(f"expected 3 comma-separated fields, got {len(row)}",
                                  path=path, line=line)
        video, file, text = (cell.strip() for cell in row)
        try:
            seconds = float(text)
        except ValueError:
            seconds = math.nan
        # NaN fails both comparisons; an index must fit the int64 frame_index arrays
        if not (seconds >= 0 and seconds * fps < MAX_INDEX):
            raise AnomalyzooError(f"seconds must be a number >= 0 whose frame index "
                                  f"(seconds x data.fps) is below {MAX_INDEX:.0e}, got {text!r}",
                                  path=path, line=line)
        files = table.setdefault(video, {})
        if file in files:
            raise AnomalyzooError(f"'{video}/{file}' is listed twice (first on line "
                                  f"{files[file][1]})", path=path, line=line)
        files[file] = (seconds, line)
    return table


def name_number(path: Path) -> int:
    numbers = _DIGITS.findall(path.stem)
    if not numbers:
        raise AnomalyzooError("no frame number in the file name; name the images by frame "
                              "number, or set data.frame_numbers=order or data.timestamps",
                              path=path)
    if int(numbers[-1]) >= MAX_INDEX:
        raise AnomalyzooError(f"frame number {numbers[-1]} has more than 18 digits", path=path)
    return int(numbers[-1])


def read_sequence(folder: Path, fps: float, frame_numbers: str = "name",
                  timestamps: Timestamps | None = None, timestamps_path: Path | None = None
                  ) -> FrameSequence:
    """The images under ``folder`` with their native indices, sorted in time; two images with
    one index, or a folder with none, is one line naming them."""
    images = list_images(folder)
    if not images:
        raise AnomalyzooError("no images in this video's folder", path=folder)
    if timestamps is not None:
        listed = timestamps.get(folder.name, {})
        index = []
        for p in images:
            name = p.relative_to(folder).as_posix()
            if name not in listed:
                raise AnomalyzooError(f"not listed in {timestamps_path} (every image needs "
                                      f"its seconds there)", path=p, key="data.timestamps")
            index.append(int(round(listed[name][0] * fps)))
    elif frame_numbers == "name":
        index = [name_number(p) for p in images]
    else:
        index = list(range(len(images)))
    order = sorted(range(len(images)), key=lambda i: index[i])
    for a, b in zip(order, order[1:]):
        if index[a] == index[b]:
            raise AnomalyzooError(f"two images have frame number {index[a]}: {images[a]} and "
                                  f"{images[b]}", path=folder)
    return FrameSequence(folder, [images[i] for i in order],
                         np.array([index[i] for i in order], np.int64), fps)


def sequence_reader(cfg: DictConfig) -> Callable[[Path], FrameSequence]:
    """Folder -> its FrameSequence under this data config's ``fps``, ``frame_numbers`` and
    ``timestamps`` (every setting checked first)."""
    fps = positive_fps(cfg)
    frame_numbers = frame_numbers_setting(cfg)
    path = config_value(cfg, "timestamps", None, required=False)
    path = Path(str(path)).expanduser() if path else None
    table = read_timestamps(path, fps) if path else None
    return lambda folder: read_sequence(folder, fps, frame_numbers, table, path)


def folder_reader(data_cfg: DictConfig) -> Callable[[Path], FrameSequence] | None:
    """How a stream reads a folder of images: by data=frames's settings, checked when a folder
    is opened (a video file streams whatever they are); None under any other data config,
    where the rate the frame numbers count is unknown (the stream refuses a folder then)."""
    if data_cfg.get("name") != "frames":
        return None
    return lambda folder: sequence_reader(data_cfg)(folder)


@DATASETS.register("frames")
class Frames(VideoSource):
    def plan(self) -> VideoPlan:
        root = Path(str(config_value(self.cfg, "root"))).expanduser()
        if not root.is_dir():
            raise AnomalyzooError("data root does not exist", path=root, key="data.root")
        read = sequence_reader(self.cfg)
        # a hidden folder (.ipynb_checkpoints, .DS_Store's kin) is no video
        folders = {p.name: p for p in sorted(root.iterdir())
                   if p.is_dir() and not p.name.startswith(".")}
        if not folders:
            raise AnomalyzooError("no video folders (one sub-folder of images per video)",
                                  path=root, key="data.root")
        csv_path = config_value(self.cfg, "anomalies", None, required=False)
        spans = (annotations.read_anomalies(Path(str(csv_path)).expanduser()) if csv_path
                 else read_anomalies_if_present(root, "frames"))
        annotations.check_spans(spans, folders, {})
        splits = default_splits(declared_splits(self.cfg), folders, spans)
        check_splits(splits, folders, "data.splits")
        used = dict.fromkeys(v for ids in splits.values() for v in ids)
        sequences = {v: read(folders[v]) for v in used}
        # a span may end at the last native frame of the full sequence, before the stride
        lengths = {v: int(seq.frame_index[-1]) + 1 for v, seq in sequences.items()}
        infos = {v: seq.strided(self.cache.stride) for v, seq in sequences.items()}
        annotations.check_spans(spans, folders, lengths)
        return VideoPlan(infos, splits, spans, lengths)

    def frameset(self, video: str, plan: VideoPlan) -> FrameSet:
        seq: FrameSequence = plan.infos[video]
        # frames from the cache, keyed by the image files; the indices are this plan's own, so
        # a changed frame_numbers or timestamps setting never reads stale ones
        cached = self.cache.images(seq.paths, seq.frame_index, f"frames-{video}")
        labels, types = label_frames(plan.spans, video, seq.frame_index)
        return FrameSet(cached.frames, labels, types, np.full(len(seq.paths), video),
                        seq.frame_index.copy(), {video: seq.fps})

"""The flow every video source shares: validate everything, then decode, then split.

A source's ``plan()`` does all the checking (paths, CSVs, probing each video) and
returns a VideoPlan. Nothing is decoded until the whole plan is valid, so bad
input fails in seconds, before any training, and leaves the disk untouched.
"""
from __future__ import annotations

import itertools
import logging
import re
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from anomalyzoo.data.annotations import AnomalySpan, label_frames, read_anomalies
from anomalyzoo.data.cache import FrameCache
from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.data.preprocess import recorded_version
from anomalyzoo.data.video import VideoInfo
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cores
from anomalyzoo.runs.reading import optional_file, require_regular_file

log = logging.getLogger(__name__)

SPLITS = ("train", "calib", "test")


def config_value(cfg: DictConfig, key: str, default: Any = None, required: bool = True) -> Any:
    """``cfg[key]``; a missing (``???``) or unresolvable value is a user error naming the key."""
    try:
        value = None if OmegaConf.is_missing(cfg, key) else cfg.get(key, default)
    except OmegaConfBaseException as exc:
        raise AnomalyzooError(f"cannot resolve this setting: {exc}", key=f"data.{key}") from None
    if value is None and required:
        raise AnomalyzooError("this setting is required", key=f"data.{key}")
    return value


def int_setting(cfg: DictConfig, key: str, default: int | None = None, minimum: int = 0) -> int:
    """An integer setting ``>= minimum``; a float, a string or a bool is an error naming the key."""
    value = config_value(cfg, key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise AnomalyzooError(f"must be an integer >= {minimum}, got {value!r}", key=f"data.{key}")
    return value


_ID_RANGE = re.compile(r"^([^.\s]*?)(\d+)\.\.([^.\s]*?)(\d+)$")


def expand_id_range(text: str, key: str) -> list[str]:
    """``video01..video18`` -> video01, video02, ..., video18 (same prefix, zero padding kept);
    any other string is one id."""
    match = _ID_RANGE.match(text)
    if match is None:
        return [text]
    prefix, first, prefix_to, last = match.groups()
    if prefix != prefix_to or int(first) > int(last):
        raise AnomalyzooError(f"a range of ids is PREFIXnn..PREFIXmm with nn <= mm, got {text!r}",
                              key=key)
    width = len(first)
    return [f"{prefix}{i:0{width}d}" for i in range(int(first), int(last) + 1)]


def id_list(value: Any, key: str) -> list[str] | None:
    """A YAML list of video ids (or one id), where an entry may be a range
    ``video01..video65``; ``None`` means 'use the default'."""
    if value is None:
        return None
    if isinstance(value, str):
        value = [value]
    if isinstance(value, (list, tuple, ListConfig)):
        ids = [i for v in value for i in expand_id_range(str(v), key)]
        # a video listed twice would be decoded and counted twice: [clip_0,clip_0] calibrates
        # on twice the rows it has, and hides the small-sample warning
        repeated = [i for i, n in Counter(ids).items() if n > 1]
        if repeated:
            raise AnomalyzooError(f"video(s) {', '.join(sorted(repeated))} listed more than "
                                  f"once; list each video once", key=key)
        return ids
    raise AnomalyzooError(f"expected a list of video ids, got {value!r}", key=key)


def declared_splits(cfg: DictConfig) -> dict[str, list[str] | None]:
    """``data.splits`` as split name -> video ids, ``None`` where a split is not given."""
    declared = config_value(cfg, "splits", {}, required=False) or {}
    if not isinstance(declared, Mapping):
        raise AnomalyzooError(f"expected lists of video ids under {', '.join(SPLITS)}, got "
                              f"{declared}", key="data.splits")
    unknown = sorted(set(map(str, declared)) - set(SPLITS))
    if unknown:  # a typo ('val') would otherwise leave that split at its default, silently
        raise AnomalyzooError(f"unknown split name(s) {', '.join(unknown)}; the splits "
                              f"are {', '.join(SPLITS)}", key="data.splits")
    return {name: id_list(declared.get(name), f"data.splits.{name}") for name in SPLITS}


def read_anomalies_if_present(root: Path, name: str) -> list[AnomalySpan]:
    path = root / "anomalies.csv"
    # a FIFO or a directory there is refused, not taken for "no labels"
    if optional_file(path, "anomaly label file") is None:
        log.warning("data=%s: %s not found -> every frame is labelled normal", name, path)
        return []
    return read_anomalies(path)


def list_videos(folder: Path) -> dict[str, Path]:
    """The ``*.mp4`` files of a layout folder by stem; a FIFO or device among them is refused."""
    if not folder.is_dir():
        raise AnomalyzooError("folder of the dataset layout is missing", path=folder)
    return {p.stem: require_regular_file(p, "video file") for p in sorted(folder.glob("*.mp4"))}


def default_splits(declared: dict[str, list[str] | None], ids: Iterable[str],
                   spans: list[AnomalySpan]) -> dict[str, list[str]]:
    """The splits of a source of the user's own videos, where ``declared`` leaves them open:
    test = the videos the anomalies csv names, calib = the last remaining video in sorted
    order (when another is left to train on, or train is given), train = the rest."""
    ids = sorted(ids)
    train, calib, test = declared["train"], declared["calib"], declared["test"]
    if test is None:
        test = sorted({s.video for s in spans})
    if calib is None:
        left = [v for v in ids if v not in test and v not in (train or [])]
        calib = left[-1:] if len(left) >= 2 or train else []
    if train is None:
        train = [v for v in ids if v not in test and v not in calib]
    return {"train": train, "calib": calib, "test": test}


def check_splits(splits: dict[str, list[str]], known: Iterable[str], key: str) -> None:
    """Every id exists, no video is in two splits, and there is something to train on."""
    known = set(known)
    for name, ids in splits.items():
        unknown = sorted(set(ids) - known)
        if unknown:
            raise AnomalyzooError(f"unknown video(s) {', '.join(unknown)}; available: "
                                  f"{', '.join(sorted(known))}", key=f"{key}.{name}")
    for a, b in itertools.combinations(splits, 2):
        both = sorted(set(splits[a]) & set(splits[b]))
        if both:
            raise AnomalyzooError(f"video(s) {', '.join(both)} are in both '{a}' and '{b}'; "
                                  f"splits must not share videos", key=key)
    if not splits["train"]:
        raise AnomalyzooError("the train split has no videos", key=f"{key}.train")


def frame_cache(cfg: DictConfig) -> FrameCache:
    """The cache for this config's ``image_size``, ``stride`` and preprocessing version, all
    checked (a run's config from before versions names none: version 1)."""
    return FrameCache(config_value(cfg, "cache_dir"), int_setting(cfg, "image_size", minimum=1),
                      int_setting(cfg, "stride", 1, minimum=1), recorded_version(cfg))


def empty_frameset(image_size: int) -> FrameSet:
    return FrameSet(np.zeros((0, image_size, image_size, 3), np.uint8),
                    np.zeros(0, np.int64), np.zeros(0, str), np.zeros(0, str),
                    np.zeros(0, np.int64))


def join(parts: list[FrameSet], image_size: int) -> FrameSet:
    """Concatenate; frames stay memory-mapped (a FrameStack over the parts' caches)."""
    if not parts:
        return empty_frameset(image_size)
    return parts[0] if len(parts) == 1 else FrameSet.concat(parts)


def normal_only(fs: FrameSet) -> FrameSet:
    normal = fs.labels == 0
    return fs if normal.all() else fs.subset(normal)


@dataclass
class VideoPlan:
    infos: dict[str, Any]            # every video some split uses, probed: a VideoInfo for a
                                     # file, what the source's frameset() reads for others
    splits: dict[str, list[str]]     # split name -> video ids
    spans: list[AnomalySpan]         # already checked against the videos
    lengths: dict[str, int]          # usable native frames per video (label truncation)


def video_frameset(cache: FrameCache, video: str, info: VideoInfo, length: int,
                   spans: list[AnomalySpan]) -> FrameSet:
    cached = cache.video(info.path)
    kept = int(np.searchsorted(cached.frame_index, length))  # frame_index is increasing
    frame_index = cached.frame_index[:kept]
    labels, types = label_frames(spans, video, frame_index)
    return FrameSet(cached.frames[:kept], labels, types, np.full(kept, video),
                    frame_index, {video: info.fps})


def warn_spans_in_normal_splits(plan: VideoPlan) -> None:
    """Train and calib hold normal frames only (``normal_only``): an annotated span in one of
    their videos is left out of it, said once per span with its frames, file and line."""
    for split in ("train", "calib"):
        videos = set(plan.splits[split])
        for s in plan.spans:
            if s.video in videos:
                log.warning("%s:%d: frames %d-%d of '%s' are annotated %s, and '%s' is in the "
                            "%s split: those frames are left out of it (it trains or calibrates "
                            "on normal frames only)", s.path, s.line, s.start, s.end, s.video,
                            s.type, s.video, split)


class VideoSource(ABC):
    """Base of sources made of videos; subclasses implement ``plan()``."""

    def __init__(self, cfg: DictConfig):
        self.cfg = cfg
        self.cache = frame_cache(cfg)
        self.image_size = self.cache.image_size

    @abstractmethod
    def plan(self) -> VideoPlan:
        """Validate every input and say which video goes where; decode nothing."""

    def frameset(self, video: str, plan: VideoPlan) -> FrameSet:
        """One video's frames, labelled, from the cache (decoded on the first call only)."""
        return video_frameset(self.cache, video, plan.infos[video], plan.lengths[video],
                              plan.spans)

    def load(self) -> dict[str, FrameSet]:
        plan = self.plan()
        warn_spans_in_normal_splits(plan)
        videos = list(dict.fromkeys(v for ids in plan.splits.values() for v in ids))
        # OpenCV decodes and resizes without holding the GIL, so a first run's cache build
        # takes one thread per core (half the time on 2 cores). The first failure cancels
        # the videos not yet started; the decodes under way end before the bar does.
        with self.cache.decoding(len(videos)):  # one progress bar, one line when done
            pool = ThreadPoolExecutor(max(1, min(cores(), len(videos))))
            try:
                per_video = dict(zip(videos, pool.map(lambda v: self.frameset(v, plan), videos)))
            finally:
                pool.shutdown(cancel_futures=True)
        # train and calib hold normal frames only; test keeps every frame with its label
        return {
            "train": join([normal_only(per_video[v]) for v in plan.splits["train"]], self.image_size),
            "calib": join([normal_only(per_video[v]) for v in plan.splits["calib"]], self.image_size),
            "test": join([per_video[v] for v in plan.splits["test"]], self.image_size),
        }

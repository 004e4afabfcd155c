"""``data=folder``: still images, for data that is not video, in one of two layouts.

``layout: normal_anomalous``::

    <root>/normal/**/*.png|jpg|...           normal images
    <root>/anomalous/<type>/**/*.png|jpg|... anomalous images of one type

Normal images are split into train / calib / test by ``split_fractions`` with a
fixed ``seed``; every anomalous image goes to test. The video id is ``normal``
or the type folder's name, the frame index the image's sorted position there.

``layout: mvtec`` (MVTec AD, and anomalib's folder format)::

    <root>/train/good/*.png                  normal training images
    <root>/test/good/*.png                   normal test images
    <root>/test/<defect>/*.png               anomalous test images of type <defect>
    <root>/ground_truth/<defect>/*_mask.png  optional masks: not read

The given train / test split is kept. ``calib_fraction`` of ``train/good`` (a
``seed``-ed choice) becomes the calibration split. Every image is its own video
``<train|test>-<folder>-<NNN>`` (NNN = sorted position in its folder), because
still images are independent: a bootstrap over videos is then one over images.

``layout: auto`` (the default) picks the layout from the folders under the root.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from omegaconf import DictConfig

from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.data.sources.base import SPLITS, config_value, frame_cache, int_setting, join
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import DATASETS
from anomalyzoo.runs.reading import require_regular_file
from anomalyzoo.vocabulary import NORMAL

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
LAYOUTS = ("auto", "normal_anomalous", "mvtec")
MVTEC_NORMAL = "good"  # MVTec's folder name for normal images


def list_images(folder: Path) -> list[Path]:
    images = sorted((p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_EXTENSIONS),
                    key=lambda p: p.relative_to(folder).as_posix())
    for p in images:
        # before cv2 opens it: a FIFO would block it until some writer appears
        require_regular_file(p, "image")
        if not cv2.haveImageReader(str(p)):  # header check only: cheap, decodes nothing
            raise AnomalyzooError("not a readable image (corrupt or unsupported)", path=p)
    return images


def _fraction(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan  # not a number: fails the finiteness check below


def split_positions(n: int, fractions: Mapping, seed: int) -> dict[str, np.ndarray]:
    """Shuffle ``range(n)`` with ``seed`` and cut it by fractions (test takes the rest)."""
    if not isinstance(fractions, Mapping) or set(fractions) - set(SPLITS):
        raise AnomalyzooError(f"expected fractions for {', '.join(SPLITS)} only, got {fractions}",
                              key="data.split_fractions")
    values = {name: _fraction(fractions.get(name, 0.0)) for name in SPLITS}
    if not all(math.isfinite(v) and v >= 0 for v in values.values()) \
            or abs(sum(values.values()) - 1.0) > 1e-6:
        raise AnomalyzooError(f"fractions must be >= 0 and sum to 1, got {values}",
                              key="data.split_fractions")
    order = np.random.default_rng(seed).permutation(n)
    n_train = int(round(values["train"] * n))
    n_calib = int(round(values["calib"] * n))
    if n_train < 1:
        raise AnomalyzooError(f"{n} normal images leave no training image", key="data.split_fractions")
    cuts = {"train": order[:n_train], "calib": order[n_train:n_train + n_calib],
            "test": order[n_train + n_calib:]}
    return {name: np.sort(pos) for name, pos in cuts.items()}


def calib_fraction(value) -> float:
    """``data.calib_fraction``: a number strictly between 0 and 1."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not 0.0 < float(value) < 1.0:  # NaN fails this comparison too
        raise AnomalyzooError(f"must be a number in (0, 1), got {value!r}",
                              key="data.calib_fraction")
    return float(value)


def calib_positions(n: int, fraction: float, seed: int, folder: Path) -> np.ndarray:
    """Sorted positions of the ``round(fraction * n)`` (at least 1) calibration images,
    drawn from ``range(n)`` by a permutation seeded with ``seed``; at least one image
    must be left to train on."""
    n_calib = max(1, int(round(fraction * n)))
    if n_calib >= n:
        raise AnomalyzooError(f"{n} image(s) cannot give both training and calibration "
                              f"images (data.calib_fraction={fraction})", path=folder)
    return np.sort(np.random.default_rng(seed).permutation(n)[:n_calib])


def detect_layout(root: Path, setting) -> str:
    """The layout named by ``data.layout``, or for ``auto`` the one the root's folders show."""
    if setting not in LAYOUTS:
        raise AnomalyzooError(f"unknown layout {setting!r}; choose one of {', '.join(LAYOUTS)}",
                              key="data.layout")
    if setting != "auto":
        return setting
    ours = (root / "normal").is_dir()
    mvtec = (root / "train").is_dir() or (root / "test").is_dir()
    if ours and mvtec:
        raise AnomalyzooError("both normal/ and train/ or test/ folders: the layout is "
                              "ambiguous; set data.layout=normal_anomalous or data.layout=mvtec",
                              path=root)
    if not (ours or mvtec):
        raise AnomalyzooError("no known image-folder layout: expected normal/ (and optionally "
                              "anomalous/<type>/), or the MVTec AD layout train/good/, "
                              "test/good/, test/<defect>/", path=root)
    return "normal_anomalous" if ours else "mvtec"


def class_folders(parent: Path) -> list[Path]:
    return sorted(p for p in parent.iterdir() if p.is_dir())


@dataclass(frozen=True)
class Part:
    """Images that become one cache entry (one folder's share of a split): ``(sorted
    position, path)`` each; the video id is ``kind``, or with ``video_prefix``
    ``<prefix>-<NNN>`` per image."""
    images: list[tuple[int, Path]]
    name: str
    kind: str
    video_prefix: str | None = None


@DATASETS.register("folder")
class Folder:
    def __init__(self, cfg: DictConfig):
        self.cfg = cfg
        self.cache = frame_cache(cfg)

    def load(self) -> dict[str, FrameSet]:
        root = Path(str(config_value(self.cfg, "root"))).expanduser()
        if not root.is_dir():
            raise AnomalyzooError(f"data root does not exist: {root}", path=root, key="data.root")
        layout = detect_layout(root, config_value(self.cfg, "layout", "auto"))
        plan = self._plan_mvtec(root) if layout == "mvtec" else self._plan_normal_anomalous(root)
        # every folder is listed and checked before anything is decoded; then one progress
        # bar and one line for the decode, as a video source's load has
        parts = {split: [p for p in split_parts if p.images] for split, split_parts in plan.items()}
        with self.cache.decoding(sum(map(len, parts.values())), unit="image list"):
            splits = {split: join([self._frames(p) for p in split_parts], self.cache.image_size)
                      for split, split_parts in parts.items()}
        # images, not videos: no clip can be made of them (data/clips.py refuses)
        return {name: replace(fs, time_ordered=False) for name, fs in splits.items()}

    def _listed(self, folder: Path) -> list[tuple[int, Path]]:
        """(sorted position, path) of every stride-th image; positions are taken before the
        stride, so frame_index is the image's sorted position in its folder."""
        return list(enumerate(list_images(folder)))[::self.cache.stride]

    def _plan_normal_anomalous(self, root: Path) -> dict[str, list[Part]]:
        if not (root / "normal").is_dir():
            raise AnomalyzooError("missing normal/ folder of the folder layout", path=root / "normal")
        normal = self._listed(root / "normal")
        if not normal:
            raise AnomalyzooError("no images found", path=root / "normal")
        anomalous = {}
        if (root / "anomalous").is_dir():
            for type_dir in class_folders(root / "anomalous"):
                if type_dir.name == NORMAL:
                    raise AnomalyzooError(f"'{NORMAL}' is reserved for normal images; rename "
                                          f"this anomaly type", path=type_dir)
                anomalous[type_dir.name] = self._listed(type_dir)
        positions = split_positions(len(normal), config_value(self.cfg, "split_fractions"),
                                    int_setting(self.cfg, "seed", 0))
        plan = {name: [Part([normal[i] for i in pos], f"folder-{NORMAL}-{name}", NORMAL)]
                for name, pos in positions.items()}
        plan["test"] += [Part(images, f"folder-{kind}-test", kind)
                         for kind, images in anomalous.items()]
        return plan

    def _plan_mvtec(self, root: Path) -> dict[str, list[Part]]:
        fraction = calib_fraction(config_value(self.cfg, "calib_fraction"))
        seed = int_setting(self.cfg, "seed", 0)
        train_dir, test_dir = root / "train", root / "test"
        if not (train_dir / MVTEC_NORMAL).is_dir():
            raise AnomalyzooError("missing train/good/ folder of the MVTec layout",
                                  path=train_dir / MVTEC_NORMAL)
        others = [p.name for p in class_folders(train_dir) if p.name != MVTEC_NORMAL]
        if others:  # training images must be normal; silently dropping them would hide data
            raise AnomalyzooError(f"train/ holds folder(s) {', '.join(others)} besides good/; "
                                  f"the MVTec layout trains on train/good/ only", path=train_dir)
        if not (test_dir / MVTEC_NORMAL).is_dir():
            raise AnomalyzooError("missing test/good/ folder of the MVTec layout: the test "
                                  "split needs normal images", path=test_dir / MVTEC_NORMAL)
        if (test_dir / NORMAL).is_dir():
            raise AnomalyzooError(f"'{NORMAL}' is reserved for normal images (MVTec calls them "
                                  f"good/); rename this defect type", path=test_dir / NORMAL)
        train = self._listed(train_dir / MVTEC_NORMAL)
        if not train:
            raise AnomalyzooError("no images found", path=train_dir / MVTEC_NORMAL)
        tests = {d.name: self._listed(d) for d in class_folders(test_dir)}
        if not tests[MVTEC_NORMAL]:
            raise AnomalyzooError("no images found", path=test_dir / MVTEC_NORMAL)
        calib = set(calib_positions(len(train), fraction, seed, train_dir / MVTEC_NORMAL).tolist())
        parts = {"train": [im for i, im in enumerate(train) if i not in calib],
                 "calib": [im for i, im in enumerate(train) if i in calib]}
        plan = {split: [Part(images, f"folder-mvtec-train-{split}", NORMAL,
                             video_prefix=f"train-{MVTEC_NORMAL}")]
                for split, images in parts.items()}
        # normal test images first, then each defect type in sorted order
        order = [MVTEC_NORMAL] + [d for d in tests if d != MVTEC_NORMAL]
        plan["test"] = [Part(tests[d], f"folder-mvtec-test-{d}",
                             NORMAL if d == MVTEC_NORMAL else d, video_prefix=f"test-{d}")
                        for d in order]
        return plan

    def _frames(self, part: Part) -> FrameSet:
        """A part's images, read from (or decoded into) its cache entry."""
        cached = self.cache.images([p for _, p in part.images], [i for i, _ in part.images],
                                   part.name)
        n, kind = len(part.images), part.kind
        videos = (np.full(n, kind) if part.video_prefix is None
                  else np.array([f"{part.video_prefix}-{i:03d}" for i, _ in part.images]))
        return FrameSet(cached.frames, np.full(n, int(kind != NORMAL), np.int64),
                        np.full(n, kind), videos, cached.frame_index)

"""``data=folder``: still images, for data that is not video.

    <root>/normal/**/*.png|jpg|...           normal images
    <root>/anomalous/<type>/**/*.png|jpg|... anomalous images of one type

Normal images are split into train / calib / test by ``split_fractions`` with a
fixed ``seed``; every anomalous image goes to test. The video id is ``normal``
or the type folder's name, the frame index the image's sorted position there.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np
from omegaconf import DictConfig

from anomalyzoo.data.frameset import NORMAL, FrameSet
from anomalyzoo.data.sources.base import (SPLITS, config_value, empty_frameset, frame_cache,
                                          int_setting, join)
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import DATASETS

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def list_images(folder: Path) -> list[Path]:
    images = sorted((p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_EXTENSIONS),
                    key=lambda p: p.relative_to(folder).as_posix())
    for p in images:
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


@DATASETS.register("folder")
class Folder:
    def __init__(self, cfg: DictConfig):
        self.cfg = cfg
        self.cache = frame_cache(cfg)

    def load(self) -> dict[str, FrameSet]:
        root = Path(str(config_value(self.cfg, "root"))).expanduser()
        if not root.is_dir():
            raise AnomalyzooError(f"data root does not exist: {root}", path=root, key="data.root")
        if not (root / "normal").is_dir():
            raise AnomalyzooError("missing normal/ folder of the folder layout", path=root / "normal")
        stride = self.cache.stride
        # positions are taken before the stride so frame_index is the sorted position
        normal = list(enumerate(list_images(root / "normal")))[::stride]
        if not normal:
            raise AnomalyzooError("no images found", path=root / "normal")
        anomalous = {}
        if (root / "anomalous").is_dir():
            for type_dir in sorted(p for p in (root / "anomalous").iterdir() if p.is_dir()):
                if type_dir.name == NORMAL:
                    raise AnomalyzooError(f"'{NORMAL}' is reserved for normal images; rename "
                                          f"this anomaly type", path=type_dir)
                anomalous[type_dir.name] = list(enumerate(list_images(type_dir)))[::stride]
        positions = split_positions(len(normal), config_value(self.cfg, "split_fractions"),
                                    int_setting(self.cfg, "seed", 0))
        parts = {name: self._frames([normal[i] for i in pos], NORMAL, name)
                 for name, pos in positions.items()}
        tests = [parts["test"]] + [self._frames(images, kind, "test")
                                   for kind, images in anomalous.items() if images]
        return {"train": parts["train"], "calib": parts["calib"],
                "test": join([t for t in tests if len(t)], self.cache.image_size)}

    def _frames(self, images: list[tuple[int, Path]], kind: str, split: str) -> FrameSet:
        """One cache entry per (folder, split); the video id is the type folder's name."""
        if not images:
            return empty_frameset(self.cache.image_size)
        cached = self.cache.images([p for _, p in images], [i for i, _ in images],
                                   f"folder-{kind}-{split}")
        n = len(images)
        return FrameSet(cached.frames, np.full(n, int(kind != NORMAL), np.int64),
                        np.full(n, kind), np.full(n, kind), cached.frame_index)

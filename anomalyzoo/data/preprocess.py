"""The single frame preprocessing step shared by the cache and live streaming.

Training, calibration, test and streaming frames all pass through this one
function, so a model never sees pixels prepared differently from its training data.

A change to the pixels it makes is a new preprocessing version, never an edit of an
old one: a run records the version it was trained with (``data.preprocess_version``
in its config, ``preprocessing.version`` in export.json; absent means 1), its cache
entries are keyed by it, and its stream keeps preparing frames that way.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from anomalyzoo.errors import AnomalyzooError

PREPROCESS_VERSION = 2      # what new runs use
PREPROCESS_VERSIONS = (1, 2)
LEGACY_VERSION = 1          # a run or export that records no version was prepared this way
VERSION_KEY = "data.preprocess_version"


def preprocess_frame(bgr: np.ndarray, size: int, version: int = PREPROCESS_VERSION) -> np.ndarray:
    """OpenCV BGR frame of any size -> uint8 RGB ``[size, size, 3]``: the whole frame (no
    crop) area-averaged to ``size``², then the colour swap (fewer pixels to touch).

    Version 1 is one INTER_AREA resize. Its non-integer scales take OpenCV's slow generic
    path (about 4 core-ms at 1080p). Version 2 first takes exact 2×2 means (INTER_AREA at
    exactly half size: a vectorised path near memory speed) while both sides are even and
    the halved frame keeps at least ``2·size`` on each side, then the same INTER_AREA to
    ``size``²; it differs from version 1 by rounding and by block edges the final resize
    cuts (docs/deployment.md states the tolerance).
    """
    if checked_version(version) == 2:
        bgr = halved(bgr, 2 * size)
    small = cv2.resize(bgr, (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(small, cv2.COLOR_BGR2RGB)


def checked_version(version, *, key: str = VERSION_KEY, path=None) -> int:
    """``version`` when this anomalyzoo has it; else one line naming ``key`` (and ``path``)."""
    if type(version) is not int or version not in PREPROCESS_VERSIONS:  # not True, 2.0 or "2"
        raise AnomalyzooError(f"preprocessing version {version!r} is not known; this anomalyzoo "
                              f"has {', '.join(map(str, PREPROCESS_VERSIONS))}", path=path, key=key)
    return version


def recorded_version(data_cfg, path=None) -> int:
    """The version a run's data config records; a config from before versions has none: 1."""
    return checked_version(data_cfg.get("preprocess_version", LEGACY_VERSION), path=path)


def halved(bgr: np.ndarray, floor: int) -> np.ndarray:
    """2×2 block means, rounded half up, repeated while both sides are even and stay >= floor.
    The floor keeps the final resize's scale at 2 or more, where rounding twice and the
    block edges it cuts stay within a few grey levels of one area resize."""
    h, w = bgr.shape[:2]
    while h % 2 == 0 and w % 2 == 0 and min(h, w) // 2 >= floor:
        h, w = h // 2, w // 2
        bgr = cv2.resize(bgr, (w, h), interpolation=cv2.INTER_AREA)
    return bgr


def to_input(images: np.ndarray) -> torch.Tensor:
    """uint8 RGB ``[..., S, S, 3]`` -> float ``[..., 3, S, S]`` in [0, 1]: the network's input.

    FrameSet (training, test stage) and the stream both convert with this, so the
    two can never scale or lay out pixels differently."""
    images = np.ascontiguousarray(images)
    if not images.flags.writeable:  # a read-only memmap from the cache: torch wants its own copy
        images = images.copy()
    t = torch.from_numpy(images)
    return t.movedim(-1, -3).float().div_(255.0).contiguous()

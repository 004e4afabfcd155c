"""Real photographs for the out-of-body view, read from the scikit-image wheel.

A drawn room has less fine texture than a real one, so the out-of-body view is composed
of photographs. They are the few that scikit-image ships inside its wheel (most of
``skimage.data`` is downloaded on first use; none of those is used). The files are read
straight from the installed package directory, without importing ``skimage``, so nothing
can start a download, and each file's SHA-256 is checked: another scikit-image release
with other pixels would silently change generated videos under the same cache key.
"""
from __future__ import annotations

import functools
import hashlib
import importlib.util
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from anomalyzoo.errors import AnomalyzooError

SCIKIT_IMAGE = "scikit-image==0.26.0"  # the pin in pyproject.toml


@dataclass(frozen=True)
class Photo:
    file: str        # in skimage/data/
    sha256: str
    what: str        # what it shows, as an out-of-body view would
    licence: str     # as scikit-image's data docstrings state it
    backdrop: bool   # large enough to fill the view; the others only appear as insets


PHOTOS = (
    Photo("astronaut.png", "88431cd9653ccd539741b555fb0a46b61558b301d4110412b5bc28b5e3ea6cb5",
          "a person in a suit before flags", "public domain (NASA)", True),
    Photo("camera.png", "b0793d2adda0fa6ae899c03989482bff9a42d3d5690fc7e3648f2795d730c23a",
          "a person with a camera on a tripod", "CC0 (Lav Varshney)", True),
    Photo("coffee.png", "cc02f8ca188b167c775a7101b5d767d1e71792cf762c33d6fa15a4599b5a8de7",
          "a cup and saucer on a wooden table", "CC0 (Rachel Michetti)", True),
    Photo("brick.png", "7966caf324f6ba843118d98f7a07746d22f6a343430add0233eca5f6eaaa8fcf",
          "a brick wall", "CC0 (CC0Textures)", True),
    Photo("text.png", "bd84aa3a6e3c9887850d45d606c96b2e59433fbef50338570b63c319e668e6d1",
          "printed text on a sign", "public domain (Wikipedia)", False),
)


def data_dir() -> Path:
    """scikit-image's bundled data folder, found without importing the package."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise AnomalyzooError(f"the out_of_body anomaly is made of photographs shipped in the "
                              f"scikit-image wheel; install it: pip install '{SCIKIT_IMAGE}'",
                              key="types")
    return Path(list(spec.submodule_search_locations)[0]) / "data"


@functools.lru_cache(maxsize=None)
def load(photo: Photo) -> np.ndarray:
    """The photograph as uint8 BGR (grey ones as three equal channels)."""
    path = data_dir() / photo.file
    try:
        data = path.read_bytes()
    except OSError as error:
        raise AnomalyzooError(f"cannot read a bundled photograph ({error.strerror}); install "
                              f"{SCIKIT_IMAGE}", path=path) from None
    if hashlib.sha256(data).hexdigest() != photo.sha256:
        raise AnomalyzooError(f"not the photograph {SCIKIT_IMAGE} ships (its pixels would change "
                              f"the generated videos); install {SCIKIT_IMAGE}", path=path)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    image.flags.writeable = False  # shared by every event of the process
    return image


def _crop_to(rng: np.random.Generator, photo: np.ndarray, shape: tuple[int, int],
             framing: tuple[float, float]) -> np.ndarray:
    """A random crop of ``photo`` resized to ``shape`` (h, w), maybe mirrored.

    The crop is a share drawn from ``framing`` of the largest crop of the view's aspect
    ratio, so what the view shows does not depend on the frame size. Shrinking uses area
    averaging and enlarging bicubic interpolation: no blur beyond what resampling itself
    needs, so the view stays as sharp as the photograph.
    """
    h, w = shape
    ph, pw = photo.shape[:2]
    share = rng.uniform(*framing)
    fit = min(ph / h, pw / w)
    ch, cw = max(1, min(ph, round(share * fit * h))), max(1, min(pw, round(share * fit * w)))
    y0, x0 = int(rng.integers(ph - ch + 1)), int(rng.integers(pw - cw + 1))
    crop = photo[y0:y0 + ch, x0:x0 + cw]
    if rng.uniform() < 0.5:
        crop = crop[:, ::-1]
    shrink = ch >= h and cw >= w
    return cv2.resize(np.ascontiguousarray(crop), (w, h),
                      interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC)


def photo_view(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """What a scope held outside the body sees, composed of photographs: uint8 BGR (h, w).

    One photograph fills the view (a backdrop), and one to three more stand in front of it
    as hard-edged insets (a monitor, a sign, a person nearer the lens), some in a dark
    bezel. The room's own light gives the view a mild colour cast.
    """
    h, w = shape
    backdrops = [p for p in PHOTOS if p.backdrop]
    view = _crop_to(rng, load(backdrops[rng.integers(len(backdrops))]), shape, (0.6, 1.0))
    for _ in range(int(rng.integers(1, 4))):
        ih, iw = (int(rng.uniform(0.25, 0.55) * h), int(rng.uniform(0.25, 0.55) * w))
        if min(ih, iw) < 4:
            continue
        inset = _crop_to(rng, load(PHOTOS[rng.integers(len(PHOTOS))]), (ih, iw), (0.5, 1.0))
        y0, x0 = int(rng.integers(h - ih + 1)), int(rng.integers(w - iw + 1))
        if rng.uniform() < 0.5:  # a screen's bezel
            b = max(1, int(0.04 * min(ih, iw)))
            cv2.rectangle(view, (x0 - b, y0 - b), (x0 + iw + b - 1, y0 + ih + b - 1), (28, 26, 25), -1)
        view[y0:y0 + ih, x0:x0 + iw] = inset
    cast = rng.uniform(0.9, 1.1, 3).astype(np.float32)
    return np.clip(view.astype(np.float32) * cast, 0, 255).astype(np.uint8)

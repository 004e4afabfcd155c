"""The single frame preprocessing step shared by the cache and live streaming.

Training, calibration, test and streaming frames all pass through this one
function, so a model never sees pixels prepared differently from its training data.

A change to the pixels it makes is a new preprocessing version, never an edit of an
old one: a run records the version it was trained with (``data.preprocess_version``
in its config, ``preprocessing.version`` in export.json; absent means 1), its cache
entries are keyed by it, and its stream keeps preparing frames that way.
"""
from __future__ import annotations

import av
import cv2
import numpy as np
import torch
from av.video.reformatter import Interpolation

from anomalyzoo.errors import AnomalyzooError

PREPROCESS_VERSION = 3      # what new runs use
PREPROCESS_VERSIONS = (1, 2, 3)
LEGACY_VERSION = 1          # a run or export that records no version was prepared this way
VERSION_KEY = "data.preprocess_version"
# Version 3's one swscale call: area averaging; chroma kept at full resolution into the RGB
# output (by default swscale shares one chroma sample between two RGB pixels, which smears
# red across vessel edges by up to 120 grey levels); bit-exact C arithmetic, so every CPU
# makes the same pixels.
SWSCALE_FLAGS = (Interpolation.AREA | Interpolation.FULL_CHR_H_INT | Interpolation.ACCURATE_RND
                 | Interpolation.BITEXACT)
# swscale's planar output equals its packed rgb24 from frames this many times as tall as the
# output up (a sweep of 5,295 sources found differences at heights up to 1.5x only)
PLANAR_FROM = 2


def uses_pyav(version: int) -> bool:
    """Whether video files are decoded by PyAV for ``version`` (data/video.py), handing
    preprocess_frame the decoder's own frame; versions 1 and 2 decode with OpenCV to BGR."""
    return checked_version(version) >= 3


def preprocess_frame(frame, size: int, version: int = PREPROCESS_VERSION) -> np.ndarray:
    """A decoded frame of any size -> uint8 RGB ``[size, size, 3]``: the whole frame (no
    crop) area-averaged to ``size``².

    ``frame`` is an OpenCV BGR array (every version; cameras and image files are always
    this) or, at version 3, PyAV's ``av.VideoFrame`` of a video file.

    Version 1 is one INTER_AREA resize, then the colour swap (fewer pixels to touch). Its
    non-integer scales take OpenCV's slow generic path (benchmarks/preprocess_profile.py). Version 2
    first takes exact 2×2 means (INTER_AREA at exactly half size: a vectorised path near
    memory speed) while both sides are even and the halved frame keeps at least ``2·size`` on
    each side, then the same INTER_AREA to ``size``²; it differs from version 1 by rounding
    and by block edges the final resize cuts. Version 3 scales a video file's frame from the
    decoder's pixel format (YUV 4:2:0 for H.264) straight to ``size``² RGB in one swscale
    call (SWSCALE_FLAGS, the frame's own colour matrix and range), so the full-size colour
    conversion is never made; a BGR array takes version 2's path. docs/deployment.md states
    each version's tolerance against version 1.
    """
    version = checked_version(version)
    if isinstance(frame, av.VideoFrame):
        if version < 3:
            raise ValueError(f"preprocessing version {version} takes OpenCV's BGR frames, "
                             f"not PyAV's")
        return swscaled(frame, size)
    if version >= 2:
        frame = halved(frame, 2 * size)
    small = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(small, cv2.COLOR_BGR2RGB)


def focus_measure(frame) -> float:
    """A decoded frame's focus at its native size: the variance of the 3×3 Laplacian of its
    luma (grey levels²). Blur and defocus lower it; the resize to the model's input averages
    most of that loss away before any model sees it (benchmarks/native_focus.py measures how
    much). ``frame``: what ``preprocess_frame`` takes. A video frame's luma is its decoder's Y
    plane, read in place; a BGR array's is OpenCV's grey conversion; quarter turns leave the
    measure as it is, so a container's display rotation needs no turn."""
    laplacian = cv2.Laplacian(native_luma(frame), cv2.CV_16S, ksize=1)  # |value| <= 1020
    _, std = cv2.meanStdDev(laplacian)
    return float(std[0, 0]) ** 2


# 8-bit formats whose first plane is the luma, one byte a pixel
_LUMA_PLANE_FORMATS = frozenset({"yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p",
                                 "yuvj444p", "nv12", "nv21", "gray"})


def native_luma(frame) -> np.ndarray:
    """uint8 ``[H, W]`` luma of a decoded frame at its native size (see ``focus_measure``)."""
    if isinstance(frame, av.VideoFrame):
        if frame.format.name not in _LUMA_PLANE_FORMATS:
            return frame.to_ndarray(format="gray")
        plane = frame.planes[0]
        rows = np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)
        return rows[:, :plane.width]  # padded rows: OpenCV reads the view with its stride
    return frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


def swscaled(frame: av.VideoFrame, size: int) -> np.ndarray:
    """Version 3 of a PyAV frame: one swscale call to ``size``² RGB, on this thread only
    (swscale's own threads would add core time beside the model, not save it), then the
    container's display rotation, as OpenCV's decoder applies it to versions 1 and 2 (area
    averaging commutes with quarter turns, so rotating the small image is the same).

    From a frame at least twice as tall as ``size``, swscale writes planar RGB (gbrp; PyAV's
    to_ndarray puts it in RGB order): the same pixels as its packed rgb24 output, which
    defines version 3, for about 25 % less time at 1080p -> 128² (14 % at 64²). Shorter
    frames take rgb24 itself: there the two outputs round 0.1-0.2 % of pixels 1 level apart
    (measured; the packed writer likely has its own paths for vertical filters of one or two
    taps). tests/data/test_preprocess.py pins both sides of the line equal to rgb24."""
    out = "gbrp" if frame.height >= PLANAR_FROM * size else "rgb24"
    try:
        rgb = frame.reformat(size, size, out, interpolation=SWSCALE_FLAGS,
                             src_color_range=frame.color_range, threads=1).to_ndarray()
    except av.FFmpegError as exc:  # e.g. a colour matrix swscale has no coefficients for
        raise AnomalyzooError(f"FFmpeg's swscale cannot convert this video's frames ({exc}; "
                              f"colour matrix {int(frame.colorspace)}, pixel format "
                              f"{frame.format.name})") from None
    turns = round(frame.rotation / 90) % 4  # degrees counter-clockwise
    if turns:
        rgb = np.rot90(rgb, turns)
    return np.ascontiguousarray(rgb)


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

"""Preprocessing versions: version 1 as it always was, versions 2 and 3 within their tolerance
of it, and every reader of a run or export preparing frames with the version it was trained on."""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
import yaml

from anomalyzoo.data.cache import FrameCache
from anomalyzoo.data.preprocess import (PREPROCESS_VERSION, PREPROCESS_VERSIONS, SWSCALE_FLAGS,
                                        preprocess_frame, uses_pyav)
from anomalyzoo.data.sources.base import frame_cache
from anomalyzoo.data.video import iter_frames
from anomalyzoo.deploy.model import load_deployed
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import MAX_PREPROCESS_VERSION
from anomalyzoo.stream.source import End, FrameReader
from conftest import compose_cfg, scene_images, write_with_pyav

# v2 against v1 on the generator's frames (docs/deployment.md states these): a few grey levels
# where a hard edge (the field stop, a vessel) crosses a 2x2-mean block, rounding elsewhere
MAX_DIFF, MEAN_DIFF = 12, 0.6
# v3 (swscale from the decoder's YUV) against v1 (OpenCV's BGR, then INTER_AREA) on the same
# video frames: a rounding offset of about 1 everywhere (the colour conversion's), up to 15
# where the chroma, kept at its own resolution here, crosses a sharp coloured edge
MAX_DIFF_3, MEAN_DIFF_3, P99_DIFF_3 = 16, 1.4, 3


def version_1(bgr: np.ndarray, size: int) -> np.ndarray:
    """preprocess_frame as it was before versions: version 1 must stay exactly this."""
    small = cv2.resize(bgr, (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(small, cv2.COLOR_BGR2RGB)


def version_2(bgr: np.ndarray, size: int) -> np.ndarray:
    """Version 2 as docs/deployment.md tells a non-Python consumer to implement it."""
    x = bgr.astype(np.int32)
    while x.shape[0] % 2 == 0 and x.shape[1] % 2 == 0 and min(x.shape[:2]) // 2 >= 2 * size:
        x = (x[0::2, 0::2] + x[0::2, 1::2] + x[1::2, 0::2] + x[1::2, 1::2] + 2) >> 2
    return version_1(x.astype(np.uint8), size)


@pytest.fixture(scope="module")
def scope_frame() -> np.ndarray:
    """One frame of the synthetic generator (field stop, vessels, highlights), 480x270."""
    return scene_images("cholec80", 1)[0]


@pytest.mark.parametrize("w, h", [(1920, 1080), (1280, 720), (854, 480), (853, 481),
                                  (1919, 1079), (100, 100), (8, 8)])
@pytest.mark.parametrize("size", [32, 64, 128])
def test_version_2_is_within_its_tolerance_of_version_1(scope_frame, w, h, size):
    bgr = cv2.resize(scope_frame, (w, h), interpolation=cv2.INTER_CUBIC)
    old, new = preprocess_frame(bgr, size, 1), preprocess_frame(bgr, size, 2)
    assert np.array_equal(old, version_1(bgr, size))  # bit-identical, forever
    assert new.shape == (size, size, 3) and new.dtype == np.uint8 and new.flags.c_contiguous
    assert np.array_equal(new, version_2(bgr, size))  # what the docs say, exactly
    diff = np.abs(old.astype(int) - new)
    assert diff.max() <= MAX_DIFF and diff.mean() <= MEAN_DIFF
    if h % 2 or w % 2 or min(w, h) < 4 * size:  # nothing to halve: the same resize as version 1
        assert diff.max() == 0


def _video(path: Path, frames: list[np.ndarray], size: tuple[int, int]) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, size)
    for frame in frames:
        writer.write(cv2.resize(frame, size, interpolation=cv2.INTER_CUBIC))
    writer.release()
    return path


def _packed(frame: av.VideoFrame, size: int) -> np.ndarray:
    """Version 3 as deployment.md defines it: swscale's packed rgb24 output."""
    return frame.reformat(size, size, "rgb24", interpolation=SWSCALE_FLAGS,
                          src_color_range=frame.color_range, threads=1).to_ndarray()


@pytest.mark.parametrize("style", ["cholec80", "saras"])
@pytest.mark.parametrize("w, h", [(854, 480), (1280, 720)])
def test_version_3_of_a_video_is_within_its_tolerance_of_version_1(tmp_path, style, w, h):
    path = _video(tmp_path / "v.mp4", scene_images(style, 3), (w, h))
    yuv = [f for _, f in iter_frames(path, pyav=True)]
    bgr = [f for _, f in iter_frames(path)]
    assert len(yuv) == len(bgr) == 3 and type(yuv[0]).__module__.startswith("av")
    again = [f for _, f in iter_frames(path, pyav=True)]  # a second decode of the same file
    for size in (32, 64, 128):
        new = np.stack([preprocess_frame(f, size, 3) for f in yuv])
        old = np.stack([preprocess_frame(f, size, 1) for f in bgr])
        assert new.shape == (3, size, size, 3) and new.dtype == np.uint8
        assert preprocess_frame(yuv[0], size, 3).flags.c_contiguous
        diff = np.abs(old.astype(int) - new)
        assert diff.max() <= MAX_DIFF_3 and diff.mean() <= MEAN_DIFF_3
        assert np.percentile(diff, 99) <= P99_DIFF_3
        assert all(np.array_equal(image, preprocess_frame(f, size, 3))
                   for image, f in zip(new, again))  # the same pixels every time


@pytest.mark.parametrize("pix_fmt, colorspace, color_range", [
    ("yuv420p", "ITU601", "MPEG"), ("yuv420p", "ITU709", "MPEG"), ("yuvj420p", "ITU601", "JPEG"),
    ("yuv422p", "ITU601", "MPEG"), ("yuv444p", "ITU709", "MPEG"), ("yuv420p10le", "ITU709", "MPEG")])
def test_version_3_is_swscale_s_packed_rgb24_conversion(tmp_path, pix_fmt, colorspace, color_range):
    """deployment.md defines version 3 as swscale's rgb24 output; preprocess_frame asks for
    planar RGB where it is cheaper: the pixels must be the same whatever the decoder hands
    over (a source at least 2·S tall, where the planar output is used, at every size here)."""
    codec = "mjpeg" if pix_fmt == "yuvj420p" else "ffv1"  # ffv1 (lossless) takes all the others
    path = write_with_pyav(tmp_path / "v.mkv", scene_images("saras", 2), (642, 362), codec=codec,
                           pix_fmt=pix_fmt, colorspace=colorspace, color_range=color_range)
    frames = [f for _, f in iter_frames(path, pyav=True)]
    assert len(frames) == 2 and frames[0].format.name == pix_fmt
    for size in (32, 100, 128):
        for frame in frames:
            assert np.array_equal(preprocess_frame(frame, size, 3), _packed(frame, size))


@pytest.mark.parametrize("size", [64, 128])
def test_version_3_is_rgb24_on_both_sides_of_the_planar_line(size):
    """Below 2·S tall, swscale's planar and packed outputs round a few pixels apart, so
    preprocess_frame must take the packed one there: heights from S/2 (upscaled) to 3·S."""
    rng = np.random.default_rng(size)
    for h in range(size // 2, 3 * size + 1, size // 8):
        w = 2 * (h * 16 // 18)
        picture = cv2.resize(rng.integers(0, 256, (h // 4, w // 4, 3), np.uint8), (w, h),
                             interpolation=cv2.INTER_CUBIC)
        picture[::7, ::5] = 255  # sharp detail: where the rounding shows
        frame = av.VideoFrame.from_ndarray(picture, format="bgr24").reformat(format="yuv420p")
        assert np.array_equal(preprocess_frame(frame, size, 3), _packed(frame, size)), \
            f"{w}x{h} -> {size}"


def test_version_3_of_a_bgr_frame_is_version_2(scope_frame):
    """Cameras and image files hand over BGR arrays: version 3 prepares them as version 2."""
    for w, h in [(1920, 1080), (854, 480), (853, 481)]:
        bgr = cv2.resize(scope_frame, (w, h), interpolation=cv2.INTER_CUBIC)
        assert np.array_equal(preprocess_frame(bgr, 64, 3), preprocess_frame(bgr, 64, 2))


def test_a_pyav_frame_is_refused_by_the_opencv_versions(tmp_path, scope_frame):
    path = _video(tmp_path / "v.mp4", [scope_frame], (64, 64))
    frame = next(iter_frames(path, pyav=True))[1]
    for version in (1, 2):
        assert not uses_pyav(version)
        with pytest.raises(ValueError, match=f"version {version} takes OpenCV's BGR"):
            preprocess_frame(frame, 32, version)
    assert uses_pyav(3)


def test_version_1_is_the_function_it_always_was_on_noise():
    rng = np.random.default_rng(0)
    for h, w in [(1080, 1920), (481, 853), (7, 9)]:
        bgr = rng.integers(0, 256, (h, w, 3), np.uint8)
        assert np.array_equal(preprocess_frame(bgr, 64, 1), version_1(bgr, 64))
    assert PREPROCESS_VERSION == max(PREPROCESS_VERSIONS) == MAX_PREPROCESS_VERSION


@pytest.mark.parametrize("version", [0, 4, True, "2", 2.0, None])
def test_an_unknown_version_is_refused_naming_the_key(version):
    with pytest.raises(AnomalyzooError, match="key 'data.preprocess_version'.*not known"):
        preprocess_frame(np.zeros((8, 8, 3), np.uint8), 4, version)


def test_the_cache_keeps_each_version_apart(tmp_path):
    key = {"video": ["v.mp4", 1, 2], "stride": 1}
    v1, v2, v3 = (FrameCache(tmp_path, 16, 1, v).entry_path("v", key) for v in (1, 2, 3))
    assert len({v1, v2, v3}) == 3
    # a version-1 entry keeps the name it had before versions: its cache is still read
    old = {**key, "size": 16, "version": 1}
    digest = hashlib.sha1(json.dumps(old, sort_keys=True).encode()).hexdigest()[:16]
    assert v1.name == f"v-16px-s1-{digest}.npy"
    cfg = compose_cfg(["data=videos", "data.paths=x.mp4", f"data.cache_dir={tmp_path}"]).data
    assert cfg.preprocess_version == PREPROCESS_VERSION  # a new run uses the newest
    assert frame_cache(cfg).preprocess_version == PREPROCESS_VERSION
    del cfg.preprocess_version  # a run's config from before versions
    assert frame_cache(cfg).preprocess_version == 1


def _drop_version(run: Path) -> None:
    config = run / "config.yaml"
    cfg = yaml.safe_load(config.read_text())
    del cfg["data"]["preprocess_version"]
    config.write_text(yaml.safe_dump(cfg))


def test_a_run_or_export_from_before_versions_loads_as_version_1(trained_run, exported, tmp_path):
    assert load_deployed(trained_run).preprocess_version == PREPROCESS_VERSION
    meta = json.loads((exported / "export.json").read_text())
    assert meta["preprocessing"]["version"] == PREPROCESS_VERSION
    assert load_deployed(exported).preprocess_version == PREPROCESS_VERSION
    old_run = Path(shutil.copytree(trained_run, tmp_path / "old_run"))
    _drop_version(old_run)
    assert load_deployed(old_run).preprocess_version == 1
    old_export = Path(shutil.copytree(exported, tmp_path / "old_export"))
    assert meta["format_version"] == 4  # the format that records the version
    del meta["preprocessing"]["version"]
    meta["format_version"] = 3  # as a version-3 export was written
    (old_export / "export.json").write_text(json.dumps(meta))
    assert load_deployed(old_export).preprocess_version == 1
    meta["preprocessing"]["version"] = 4
    (old_export / "export.json").write_text(json.dumps(meta))
    with pytest.raises(AnomalyzooError, match="key 'preprocessing.version': got 4"):
        load_deployed(old_export)


def test_the_reader_prepares_frames_with_the_model_s_version(tmp_path, scope_frame):
    """The stream's reader, the cache and the decoder each version names agree pixel for
    pixel: a model streams a file as it was trained on it."""
    path = _video(tmp_path / "v.mp4", [np.roll(scope_frame, 7 * i, axis=1) for i in range(3)],
                  (256, 144))
    images = {}
    for version in PREPROCESS_VERSIONS:
        reader = FrameReader(path, 32, preprocess_version=version)
        reader.start()
        images[version] = [f.image for batch in reader.batches(8) if not isinstance(batch, End)
                           for f in batch]
        reader.stop()
        expected = [preprocess_frame(frame, 32, version)
                    for _, frame in iter_frames(path, pyav=uses_pyav(version))]
        assert len(images[version]) == 3 and all(map(np.array_equal, images[version], expected))
        cached = FrameCache(tmp_path / "cache", 32, 1, version).video(path).frames
        assert all(map(np.array_equal, images[version], cached))
    for a, b in [(1, 2), (2, 3)]:  # the test can tell them apart
        assert not np.array_equal(images[a][0], images[b][0])
    with pytest.raises(AnomalyzooError, match="key 'data.preprocess_version'"):
        FrameReader(path, 32, preprocess_version=4)

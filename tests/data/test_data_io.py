"""Preprocessing, decoding and the frame cache."""
from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from anomalyzoo.data import video as video_io
from anomalyzoo.data.cache import FrameCache
from anomalyzoo.data.preprocess import preprocess_frame
from anomalyzoo.errors import AnomalyzooError
from data_fixtures import frame_ids, write_video


def test_preprocess_resizes_whole_frame_and_swaps_to_rgb():
    bgr = np.zeros((48, 64, 3), np.uint8)
    bgr[..., 0] = 200                      # blue in BGR
    bgr[:, 32:, 2] = 100                   # red on the right half only
    rgb = preprocess_frame(bgr, 16)
    assert rgb.shape == (16, 16, 3) and rgb.dtype == np.uint8
    assert (rgb[..., 2] == 200).all()      # blue moved to the last channel
    assert (rgb[:, :8, 0] == 0).all() and (rgb[:, 8:, 0] == 100).all()  # no crop


def test_probe_and_strided_iteration(tmp_path):
    path = write_video(tmp_path / "v.mp4", 23)
    info = video_io.probe(path)
    assert (info.frame_count, info.fps, info.width, info.height) == (23, 25.0, 48, 32)
    indices, frames = zip(*video_io.iter_frames(path, stride=5))
    assert indices == (0, 5, 10, 15, 20)
    assert frame_ids(np.stack([preprocess_frame(f, 16) for f in frames])) == list(indices)


@pytest.mark.parametrize("make", ["missing", "garbage", "zero_mp4", "zero_avi"])
def test_unreadable_videos_name_the_file(tmp_path, make):
    path = tmp_path / ("v.avi" if make == "zero_avi" else "v.mp4")
    if make == "garbage":
        path.write_bytes(os.urandom(4096))
    elif make.startswith("zero"):
        cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*("MJPG" if make == "zero_avi" else "mp4v")),
                        25, (32, 32)).release()
    with pytest.raises(AnomalyzooError) as err:
        video_io.probe(path)
    assert str(path) in str(err.value)
    with pytest.raises(AnomalyzooError, match="v\\."):
        list(video_io.iter_frames(path))


def truncated_video(path, n_frames: int = 40):
    """An MJPG AVI cut in half: it opens and declares ``n_frames`` (its header says so)
    but only the frames before the cut decode."""
    write_video(path, n_frames, fourcc="MJPG")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def test_a_video_decoding_fewer_frames_than_it_declares_names_both_counts(tmp_path):
    path = truncated_video(tmp_path / "cut.avi")
    with pytest.raises(AnomalyzooError, match=r"decodes only (\d+) of the 40 frames it declares") as err:
        video_io.probe(path)
    assert str(path) in str(err.value) and 0 < int(err.value.message.split()[2]) < 40
    with pytest.raises(AnomalyzooError, match=r"decodes only \d+ of the 40 frames") as err:
        list(video_io.iter_frames(path, stride=3))  # the cache's decoder checks it too
    assert str(path) in str(err.value)


def test_cache_hit_never_decodes_again(tmp_path, monkeypatch):
    path = write_video(tmp_path / "v.mp4", 12)
    cache = FrameCache(tmp_path / "cache", 16, 3)
    first = cache.video(path)
    assert first.frames.shape == (4, 16, 16, 3)
    assert list(first.frame_index) == [0, 3, 6, 9]

    def no_decoding(*args, **kwargs):
        raise AssertionError("decoded despite a cache entry")

    monkeypatch.setattr(video_io, "iter_frames", no_decoding)
    again = FrameCache(tmp_path / "cache", 16, 3).video(path)
    assert isinstance(again.frames, np.memmap) and not again.frames.flags.writeable
    np.testing.assert_array_equal(again.frames, first.frames)
    np.testing.assert_array_equal(again.frame_index, first.frame_index)


def test_cache_key_covers_stride_size_and_mtime(tmp_path):
    path = write_video(tmp_path / "v.mp4", 12)
    cache_dir = tmp_path / "cache"
    FrameCache(cache_dir, 16, 3).video(path)
    assert FrameCache(cache_dir, 16, 4).video(path).frames.shape == (3, 16, 16, 3)
    assert FrameCache(cache_dir, 8, 3).video(path).frames.shape == (4, 8, 8, 3)
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    FrameCache(cache_dir, 16, 3).video(path)
    assert len(list((cache_dir / "frames").glob("*.npy"))) == 4


def test_cache_write_is_atomic(tmp_path, monkeypatch):
    path = write_video(tmp_path / "v.mp4", 12)
    cache = FrameCache(tmp_path / "cache", 16, 1)
    entry = cache.entry_path("v", {"video": [str(path.resolve()), path.stat().st_size,
                                             path.stat().st_mtime_ns], "stride": 1})
    entry.parent.mkdir(parents=True)
    # a crashed writer's leftover temp file must be ignored, not read
    planted = entry.parent / f".{entry.name}.abc.tmp"
    planted.write_bytes(b"\x93NUMPY half-written")

    real_iter = video_io.iter_frames

    def crash_midway(p, stride, **decoder):
        for n, item in enumerate(real_iter(p, stride, **decoder)):
            if n == 5:
                raise KeyboardInterrupt
            yield item

    monkeypatch.setattr(video_io, "iter_frames", crash_midway)
    with pytest.raises(KeyboardInterrupt):
        cache.video(path)
    assert sorted(p.name for p in entry.parent.iterdir()) == [planted.name]  # nothing half-written

    monkeypatch.setattr(video_io, "iter_frames", real_iter)
    cached = cache.video(path)
    assert cached.frames.shape == (12, 16, 16, 3)
    assert frame_ids(cached.frames) == list(range(12))
    assert sorted(p.name for p in entry.parent.iterdir()) == sorted(
        [planted.name, entry.name, entry.with_suffix(".json").name])

"""Preprocessing version 3's decoder (data/video.py PyAVCapture): it declares what OpenCV's
does, reads files OpenCV reads, and a frame it cannot convert is one line naming the video,
never a hung stream or an error blamed on the cache."""
from __future__ import annotations

from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from anomalyzoo.data import video as video_io
from anomalyzoo.data.cache import FrameCache
from anomalyzoo.data.preprocess import preprocess_frame
from anomalyzoo.data.video import PyAVCapture, iter_frames
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.stream import source as source_module
from anomalyzoo.stream.source import End, FrameReader, SyntheticFeed
from conftest import scene_images, write_with_pyav

SIZE = (256, 144)
PROPS = (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT, cv2.CAP_PROP_FRAME_COUNT,
         cv2.CAP_PROP_FPS)


def clip(path: Path, **tags) -> Path:
    """Four frames of a synthetic scene, MPEG-4 at SIZE, written by PyAV with ``tags``."""
    return write_with_pyav(path, scene_images("saras", 4), SIZE, **tags)


def declared(cap) -> list[float]:
    try:
        return [cap.get(p) for p in PROPS]
    finally:
        cap.release()


@pytest.mark.parametrize("rotation", [0, 90])
def test_both_decoders_declare_and_orient_a_file_alike(tmp_path, rotation):
    path = clip(tmp_path / "v.mp4", rotation=rotation)
    assert declared(PyAVCapture(path)) == declared(cv2.VideoCapture(str(path)))
    if rotation:
        assert declared(PyAVCapture(path))[:2] == [SIZE[1], SIZE[0]]  # turned, as OpenCV shows it
    old = np.stack([preprocess_frame(f, 32, 1) for _, f in iter_frames(path)]).astype(int)
    new = np.stack([preprocess_frame(f, 32, 3) for _, f in iter_frames(path, pyav=True)])
    assert len(old) == len(new) == 4
    assert np.abs(old - new).mean() < 2
    # the test can tell a turn: the other way round is far off
    assert np.abs(old - np.rot90(new, 2, axes=(1, 2))).mean() > 10
    reader = FrameReader(path, 32, preprocess_version=3)
    assert reader.frame_size == FrameReader(path, 32, preprocess_version=2).frame_size
    reader.cap.release()


def test_tags_that_are_not_utf8_are_read_not_a_crash(tmp_path):
    path = clip(tmp_path / "v.mkv", title="café", metadata_encoding="latin-1")
    with pytest.raises(UnicodeDecodeError):  # what PyAV does by default: the case is real
        av.open(str(path)).close()
    assert len(list(iter_frames(path, pyav=True))) == 4
    reader = FrameReader(path, 32, preprocess_version=3)
    reader.start()
    frames = [f for batch in reader.batches(8) if not isinstance(batch, End) for f in batch]
    reader.stop()
    assert len(frames) == 4


def _unconvertible(path: Path):
    """The file's frames, tagged with a colour matrix swscale has no coefficients for."""
    for index, frame in iter_frames(path, pyav=True):
        frame.colorspace = 3  # "reserved"
        yield index, frame


def test_a_frame_swscale_cannot_convert_is_one_line_naming_the_video(tmp_path, monkeypatch):
    path = clip(tmp_path / "v.mp4")
    frame = next(_unconvertible(path))[1]
    with pytest.raises(AnomalyzooError, match="swscale cannot convert"):
        preprocess_frame(frame, 32, 3)
    monkeypatch.setattr(video_io, "iter_frames", lambda p, stride, **_: _unconvertible(p))
    with pytest.raises(AnomalyzooError) as err:
        FrameCache(tmp_path / "cache", 32, 1, 3).video(path)
    assert err.value.path == str(path) and err.value.key is None  # the video, not the cache dir
    assert "frame 0: FFmpeg's swscale cannot convert" in str(err.value)


def test_a_reader_that_fails_unexpectedly_still_ends_the_stream(tmp_path, monkeypatch):
    """Any exception in the reader thread becomes its End, so the consumer is never left
    waiting on a queue nobody fills."""
    path = clip(tmp_path / "v.mp4")

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(source_module, "preprocess_frame", broken)
    reader = FrameReader(path, 32, preprocess_version=3)
    reader.start()
    items = list(reader.batches(8))
    reader.join(5)
    assert len(items) == 1 and isinstance(items[0], End)
    assert str(items[0].error) == f"{path}, key 'source': reading stopped: RuntimeError: boom"


def test_the_probe_feed_prepares_frames_as_the_version_s_reader_does(monkeypatch):
    """infer.path=auto times paths beside a SyntheticFeed: at version 3 it must run version 3's
    swscale path from a decoder's YUV frame, as the reader does on a file, not the BGR path."""
    seen = []
    real = source_module.preprocess_frame

    def recording(frame, size, version):
        seen.append((version, type(frame)))
        return real(frame, size, version)

    monkeypatch.setattr(source_module, "preprocess_frame", recording)
    images = {}
    for version in (2, 3):
        feed = SyntheticFeed(32, (320, 180), 0.3, preprocess_version=version)
        feed.start()
        images[version] = [f.image for batch in feed.batches(4) if not isinstance(batch, End)
                           for f in batch]
        feed.join()
        assert images[version] and images[version][0].shape == (32, 32, 3)
    assert {t for v, t in seen if v == 3} == {av.VideoFrame}
    assert {t for v, t in seen if v == 2} == {np.ndarray}
    # the same JPEG either way: the two decoders' pictures agree to JPEG's rounding
    assert np.abs(images[2][0].astype(int) - images[3][0]).mean() < 2


def test_a_probe_feed_that_fails_ends_with_its_error_not_a_hang(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(source_module, "preprocess_frame", broken)
    feed = SyntheticFeed(32, (320, 180), 5.0, preprocess_version=3)
    feed.start()
    item = feed.queue.get(timeout=10)  # a feed that died without its End fails here, no hang
    feed.join(timeout=5)
    assert isinstance(item, End) and not feed.is_alive()
    assert item.error.key == "infer.path" and "RuntimeError: boom" in str(item.error)

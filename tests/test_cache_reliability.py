"""A damaged frame-cache entry is rebuilt with a warning."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from anomalyzoo.data.cache import FrameCache
from data_fixtures import frame_ids, write_video


def cut_in_half(npy: Path) -> None:
    npy.write_bytes(npy.read_bytes()[: npy.stat().st_size // 2])


def header_only(npy: Path) -> None:
    npy.write_bytes(npy.read_bytes()[:128])


def empty(npy: Path) -> None:
    npy.write_bytes(b"")


def not_numpy(npy: Path) -> None:
    npy.write_bytes(b"PK\x03\x04 not an array at all")


def other_array(npy: Path) -> None:
    np.save(npy, np.zeros((12, 16, 16), np.float32))


def cut_index(npy: Path) -> None:
    meta = npy.with_suffix(".json")
    meta.write_text(meta.read_text()[:7])


@pytest.mark.parametrize("damage", [cut_in_half, header_only, empty, not_numpy, other_array,
                                    cut_index])
def test_a_damaged_cache_entry_is_rebuilt_with_a_warning_naming_it(tmp_path, caplog, damage):
    video = write_video(tmp_path / "v.mp4", 12)
    first = FrameCache(tmp_path / "cache", 16, 1).video(video)
    expected = np.array(first.frames)
    (npy,) = (tmp_path / "cache" / "frames").glob("*.npy")
    del first
    damage(npy)
    with caplog.at_level(logging.WARNING, logger="anomalyzoo.data.cache"):
        again = FrameCache(tmp_path / "cache", 16, 1).video(video)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and str(npy) in warnings[0].getMessage()
    assert "damaged" in warnings[0].getMessage() and warnings[0].exc_info is None
    np.testing.assert_array_equal(again.frames, expected)
    assert frame_ids(again.frames) == list(range(12)) and list(again.frame_index) == list(range(12))
    np.testing.assert_array_equal(np.load(npy), expected)  # repaired on disk, not only in memory
    assert sorted(p.name for p in npy.parent.iterdir()) == [npy.with_suffix(".json").name, npy.name]

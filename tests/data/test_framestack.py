"""FrameStack: multi-video splits indexed like one array, frames left in their memmaps."""
import numpy as np
import pytest

from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.data.framestack import FrameStack


def _memmap(tmp_path, name, n, start):
    arr = np.lib.format.open_memmap(tmp_path / f"{name}.npy", "w+", np.uint8, (n, 4, 4, 3))
    arr[:] = (np.arange(start, start + n, dtype=np.uint8))[:, None, None, None]
    arr.flush()
    return np.load(tmp_path / f"{name}.npy", mmap_mode="r")


def _frameset(frames, video):
    n = len(frames)
    return FrameSet(frames, np.zeros(n, np.int64), np.full(n, "normal"), np.full(n, video),
                    np.arange(n), {video: 25.0})


def test_concat_indexes_like_numpy_without_copying(tmp_path):
    a, b = _memmap(tmp_path, "a", 5, 0), _memmap(tmp_path, "b", 3, 100)
    joined = FrameSet.concat([_frameset(a, "a"), _frameset(b, "b")])
    eager = np.concatenate([a, b])
    frames = joined.frames
    assert isinstance(frames, FrameStack) and frames.shape == eager.shape
    assert all(isinstance(p, np.memmap) for p in frames.parts)  # nothing pulled into RAM
    assert [int(frames[i][0, 0, 0]) for i in range(len(frames))] == [0, 1, 2, 3, 4, 100, 101, 102]
    np.testing.assert_array_equal(np.asarray(frames), eager)
    np.testing.assert_array_equal(np.asarray(frames[2:7]), eager[2:7])
    np.testing.assert_array_equal(np.asarray(frames[[7, 0, 5]]), eager[[7, 0, 5]])
    np.testing.assert_array_equal(frames[1:6, :, :2], eager[1:6, :, :2])
    assert frames[5, 0, 0, 0] == 100
    assert joined[6]["image"].shape == (3, 4, 4)
    assert float(joined[6]["image"][0, 0, 0]) == pytest.approx(101 / 255)


def test_subset_of_concat_keeps_rows_and_labels_aligned(tmp_path):
    a, b = _memmap(tmp_path, "a", 4, 10), _memmap(tmp_path, "b", 4, 20)
    joined = FrameSet.concat([_frameset(a, "a"), _frameset(b, "b")])
    mask = np.array([0, 1, 0, 1, 1, 0, 0, 1], bool)
    sub = joined.subset(mask)
    assert [int(sub.frames[i][0, 0, 0]) for i in range(len(sub))] == [11, 13, 20, 23]
    assert sub.videos.tolist() == ["a", "a", "b", "b"]
    assert sub.frames.parts[0] is a  # the subset still reads the same memmap


def test_parts_of_different_size_are_refused(tmp_path):
    with pytest.raises(ValueError, match="differ in frame shape"):
        FrameStack([np.zeros((2, 4, 4, 3), np.uint8), np.zeros((2, 8, 8, 3), np.uint8)])


def test_indexing_edge_cases_follow_numpy(tmp_path):
    a, b = _memmap(tmp_path, "a", 5, 0), _memmap(tmp_path, "b", 3, 100)
    frames = FrameStack([a, b])
    eager = np.concatenate([a, b])
    assert frames[-1][0, 0, 0] == 102 and frames[np.int64(5)][0, 0, 0] == 100
    assert frames[np.array(6)].shape == (4, 4, 3)  # a 0-d index is one frame, as in numpy
    np.testing.assert_array_equal(frames[..., 1], eager[..., 1])
    np.testing.assert_array_equal(frames[[0, 6], [1, 2]], eager[[0, 6], [1, 2]])
    for bad in (True, None):
        with pytest.raises(TypeError, match="FrameStack index"):
            frames[bad]
    with pytest.raises(ValueError, match="1-D index into 8 frames"):
        FrameStack([a, b], np.array([0, 8]))
    with pytest.raises(ValueError, match="without copying"):
        np.asarray(frames, copy=False)


def test_pickles_as_file_references_not_pixels(tmp_path):
    import pickle

    a = _memmap(tmp_path, "a", 200, 0)
    for part in (a, a[50:120]):  # a slice keeps its parent's offset attribute: recomputed
        stack = FrameStack([part], np.array([3, 0, 7]))
        blob = pickle.dumps(stack)
        assert len(blob) < 2000 < part.nbytes
        again = pickle.loads(blob)
        assert isinstance(again.parts[0], np.memmap)
        np.testing.assert_array_equal(np.asarray(again), np.asarray(stack))

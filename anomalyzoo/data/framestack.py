"""FrameStack: several memory-mapped videos indexed as one frame array, without copying.

A split of many videos (full Cholec80 at stride 5 is several GB of uint8 frames)
must not be pulled into RAM just because its videos live in separate cache
files. FrameStack keeps the per-video arrays and a row index into them; indexing
with an int reads one frame, indexing with a slice or an index array returns
another FrameStack, and ``np.asarray`` materialises only when asked.
"""
from __future__ import annotations

import numpy as np


class FrameStack:
    def __init__(self, parts: list[np.ndarray], rows: np.ndarray | None = None):
        if not parts:
            raise ValueError("FrameStack needs at least one part")
        kinds = {(p.shape[1:], p.dtype.str) for p in parts}
        if len(kinds) != 1:
            raise ValueError(f"FrameStack parts differ in frame shape or dtype: {sorted(kinds)}")
        self.parts = list(parts)
        self._starts = np.cumsum([0] + [len(p) for p in parts])
        total = int(self._starts[-1])
        self.rows = np.arange(total, dtype=np.int64) if rows is None else np.asarray(rows, np.int64)
        if self.rows.ndim != 1 or (len(self.rows) and not 0 <= self.rows.min() <= self.rows.max() < total):
            raise ValueError(f"FrameStack rows must be a 1-D index into {total} frames")

    @classmethod
    def of(cls, frames) -> FrameStack:
        """A FrameStack over ``frames`` (an array or a FrameStack), sharing its storage."""
        return frames if isinstance(frames, FrameStack) else cls([frames])

    @staticmethod
    def concat(stacks: list[FrameStack]) -> FrameStack:
        parts, rows, offset = [], [], 0
        for s in stacks:
            parts += s.parts
            rows.append(s.rows + offset)
            offset += int(s._starts[-1])
        return FrameStack(parts, np.concatenate(rows))

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self.rows),) + tuple(self.parts[0].shape[1:])

    @property
    def dtype(self) -> np.dtype:
        return self.parts[0].dtype

    def __len__(self) -> int:
        return len(self.rows)

    def _frame(self, row: int) -> np.ndarray:
        part = int(np.searchsorted(self._starts, row, side="right")) - 1
        return self.parts[part][row - self._starts[part]]

    def __getitem__(self, key):
        if isinstance(key, tuple):  # frames[rows, y, x, c]
            head, rest = key[0], key[1:]
            simple = all(isinstance(k, (slice, int, np.integer)) for k in rest)
            if head is Ellipsis or not simple:
                return np.asarray(self)[key]  # numpy's own rules for the rare complex case
            picked = self[head]
            if isinstance(picked, FrameStack):
                return np.asarray(picked)[(slice(None),) + rest]
            return picked[rest]
        if isinstance(key, (bool, np.bool_)) or key is None:
            raise TypeError(f"FrameStack index must be an int, slice, mask or index array, "
                            f"not {key!r}")
        if isinstance(key, (int, np.integer)) or (isinstance(key, np.ndarray) and key.ndim == 0):
            return self._frame(int(self.rows[int(key)]))
        picked = self.rows[key]  # slice, bool mask or index array
        return FrameStack(self.parts, np.atleast_1d(picked))

    def __array__(self, dtype=None, copy=None):
        if copy is False:
            raise ValueError("a FrameStack cannot be viewed as one array without copying")
        out = np.empty(self.shape, self.dtype)
        for k, row in enumerate(self.rows):
            out[k] = self._frame(int(row))
        return out if dtype is None else out.astype(dtype)

    # Pickled (DataLoader workers under spawn) as memmap file references, not as pixels.
    def __getstate__(self):
        return {"parts": [_file_view(p) or ("array", np.asarray(p)) for p in self.parts],
                "rows": self.rows}

    def __setstate__(self, state):
        parts = []
        for kind, *spec in state["parts"]:
            if kind == "memmap":
                filename, offset, shape, dtype = spec
                parts.append(np.memmap(filename, dtype=dtype, mode="r", offset=offset, shape=shape))
            else:
                parts.append(spec[0])
        self.__init__(parts, state["rows"])


def _file_view(part: np.ndarray):
    """("memmap", file, byte offset, shape, dtype) for a C-contiguous view into a memmapped file,
    else None. A memmap slice keeps its parent's ``offset``, so the offset is recomputed from
    the data pointers of the slice and of the array that owns the mapping."""
    if not isinstance(part, np.memmap) or not part.filename or not part.flags.c_contiguous:
        return None
    root = part
    while isinstance(root.base, np.memmap):
        root = root.base
    start = part.__array_interface__["data"][0] - root.__array_interface__["data"][0]
    return ("memmap", part.filename, int(root.offset) + start, part.shape, part.dtype.str)

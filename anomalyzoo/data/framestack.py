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
        if isinstance(key, tuple):  # frames[rows, y, x, c]: pick the rows, then index pixels
            picked = self[key[0]]
            if isinstance(picked, FrameStack):
                return np.asarray(picked)[(slice(None),) + key[1:]]
            return picked[key[1:]]
        if isinstance(key, (int, np.integer)):
            return self._frame(int(self.rows[key]))
        picked = self.rows[key]  # slice, bool mask or index array
        return FrameStack(self.parts, np.atleast_1d(picked))

    def __array__(self, dtype=None, copy=None):
        out = np.empty(self.shape, self.dtype)
        for k, row in enumerate(self.rows):
            out[k] = self._frame(int(row))
        return out if dtype is None else out.astype(dtype)

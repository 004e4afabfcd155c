"""FrameSet: the one dataset type every source produces and every model consumes.

Frames are stored as uint8 RGB ``[N, H, W, 3]``: a read-only memmap from the
frame cache, or a FrameStack over several of them (multi-video splits, subsets),
so a split is never copied into RAM; labels and provenance live in parallel arrays so that
per-type metrics and error-over-time plots never need to touch pixels.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from torch.utils.data import Dataset

from .cache import focus_of
from .clips import ClipFrames
from .framestack import FrameStack
from .preprocess import to_input


@dataclass
class FrameSet(Dataset):
    frames: np.ndarray | FrameStack     # uint8 [N, H, W, 3], RGB (a clip view: [N, H, W, 3k],
                                        # data/clips.py); never copied into RAM
    labels: np.ndarray                  # int64 [N], 1 = anomalous
    types: np.ndarray                   # str  [N], NORMAL or the anomaly type
    videos: np.ndarray                  # str  [N], video id
    frame_index: np.ndarray             # int64 [N], frame index at native rate
    fps: dict[str, float] = field(default_factory=dict)  # video id -> native fps
    time_ordered: bool = True           # frames of videos in time order (data=folder: not)
    # float32 [N], each frame's focus at its native size (data/cache.py); None: read from the
    # cache entries' indexes when asked (``native_focus``), so sources need not carry it
    focus: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.frames)
        for name in ("labels", "types", "videos", "frame_index", "focus"):
            if getattr(self, name) is not None and len(getattr(self, name)) != n:
                raise ValueError(f"FrameSet.{name} has {len(getattr(self, name))} rows, "
                                 f"frames has {n}")

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> dict:
        item = {
            "image": to_input(self.frames[i]),
            "label": int(self.labels[i]),
            "type": str(self.types[i]),
            "video": str(self.videos[i]),
            "frame": int(self.frame_index[i]),
        }
        if self.focus is not None:  # a model that reads it (models/focus.py) fits on batches
            item["focus"] = float(self.focus[i])
        return item

    def subset(self, mask: np.ndarray) -> "FrameSet":
        idx = np.flatnonzero(mask)
        # clips (data/clips.py) index themselves; frames become a FrameStack over the cache
        frames = (self.frames[idx] if isinstance(self.frames, ClipFrames)
                  else FrameStack.of(self.frames)[idx])
        return FrameSet(frames, self.labels[idx], self.types[idx], self.videos[idx],
                        self.frame_index[idx], dict(self.fps), self.time_ordered,
                        None if self.focus is None else self.focus[idx])

    def native_focus(self) -> np.ndarray:
        """float32 [N]: each frame's focus measured at its native size (preprocess.focus_measure),
        before the resize averaged blur away (a clip's: its last frame's); one line naming the
        cache entry without it."""
        if self.focus is not None:
            return self.focus
        if len(self) == 0:
            return np.zeros(0, np.float32)
        if isinstance(self.frames, ClipFrames):  # a clip's: its last frame's, the one it scores
            return focus_of(self.frames.source)[self.frames.last]
        return focus_of(self.frames)

    @property
    def image_size(self) -> int:
        return int(self.frames.shape[1])

    @staticmethod
    def concat(parts: list["FrameSet"]) -> "FrameSet":
        if not parts:
            raise ValueError("FrameSet.concat needs at least one part")
        fps: dict[str, float] = {}
        for p in parts:
            fps.update(p.fps)
        return FrameSet(
            FrameStack.concat([FrameStack.of(p.frames) for p in parts]),
            np.concatenate([p.labels for p in parts]),
            np.concatenate([p.types for p in parts]),
            np.concatenate([p.videos for p in parts]),
            np.concatenate([p.frame_index for p in parts]),
            fps,
            all(p.time_ordered for p in parts),
            None if any(p.focus is None for p in parts) else np.concatenate([p.focus for p in parts]),
        )

"""The single frame preprocessing step shared by the cache and live streaming.

Training, calibration, test and streaming frames all pass through this one
function, so a model never sees pixels prepared differently from its training data.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch


def preprocess_frame(bgr: np.ndarray, size: int) -> np.ndarray:
    """OpenCV BGR frame of any size -> uint8 RGB ``[size, size, 3]``.

    The full frame is resized (no crop) with INTER_AREA, the right filter for
    downscaling. Resizing before the colour swap touches fewer pixels.
    """
    small = cv2.resize(bgr, (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(small, cv2.COLOR_BGR2RGB)


def to_input(images: np.ndarray) -> torch.Tensor:
    """uint8 RGB ``[..., S, S, 3]`` -> float ``[..., 3, S, S]`` in [0, 1]: the network's input.

    FrameSet (training, test stage) and the stream both convert with this, so the
    two can never scale or lay out pixels differently."""
    images = np.ascontiguousarray(images)
    if not images.flags.writeable:  # a read-only memmap from the cache: torch wants its own copy
        images = images.copy()
    t = torch.from_numpy(images)
    return t.movedim(-1, -3).float().div_(255.0).contiguous()

"""The single frame preprocessing step shared by the cache and live streaming.

Training, calibration, test and streaming frames all pass through this one
function, so a model never sees pixels prepared differently from its training data.
"""
from __future__ import annotations

import cv2
import numpy as np


def preprocess_frame(bgr: np.ndarray, size: int) -> np.ndarray:
    """OpenCV BGR frame of any size -> uint8 RGB ``[size, size, 3]``.

    The full frame is resized (no crop) with INTER_AREA, the right filter for
    downscaling. Resizing before the colour swap touches fewer pixels.
    """
    small = cv2.resize(bgr, (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(small, cv2.COLOR_BGR2RGB)

"""Smooth random fields: multi-octave value noise and easing curves.

Everything procedural in the generator (tissue, smoke, occluders) is built from
these fields; they are cheap because each octave is a small random grid
upsampled with bicubic interpolation.
"""
from __future__ import annotations

import cv2
import numpy as np


def fbm(rng: np.random.Generator, shape: tuple[int, int], cells: float,
        octaves: int = 4, persistence: float = 0.5, stretch: float = 1.0) -> np.ndarray:
    """Fractal value noise, float32, zero mean and unit std.

    ``cells`` is the number of noise cells across the longer side at the
    coarsest octave; ``stretch`` > 1 elongates features horizontally (fibres).
    """
    h, w = shape
    out = np.zeros(shape, np.float32)
    amplitude = 1.0
    for octave in range(octaves):
        n = cells * 2 ** octave
        gw = max(2, int(round(n * w / max(h, w) / stretch)) + 2)
        gh = max(2, int(round(n * h / max(h, w))) + 2)
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        out += amplitude * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        amplitude *= persistence
    out -= out.mean()
    out /= out.std() + 1e-6
    return out


def smoothstep(x, lo: float = 0.0, hi: float = 1.0):
    """Hermite ease from 0 (x <= lo) to 1 (x >= hi); works on scalars and arrays."""
    t = np.clip((np.asarray(x, np.float32) - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def smooth_signal(rng: np.random.Generator, n: int, fps: float, freq_range: tuple[float, float],
                  components: int = 3) -> np.ndarray:
    """A sum of random low-frequency sinusoids over ``n`` frames, in about [-1, 1]."""
    t = np.arange(n) / fps
    freqs = rng.uniform(*freq_range, components)
    phases = rng.uniform(0, 2 * np.pi, components)
    weights = rng.uniform(0.5, 1.0, components)
    signal = (weights[:, None] * np.sin(2 * np.pi * freqs[:, None] * t + phases[:, None])).sum(0)
    return (signal / weights.sum()).astype(np.float32)

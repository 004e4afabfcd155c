"""The endoscope's slow, smooth motion over the tissue map.

The camera is a similarity transform from frame pixels to map pixels: a centre
that drifts, a zoom that breathes with the patient, a small roll, and a faint
hand tremor. All are sums of low-frequency sinusoids, so consecutive frames are
coherent and nothing ever pops.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .noise import smooth_signal


@dataclass
class CameraPath:
    centre: np.ndarray   # float32 [n, 2], map coordinates of the frame centre
    zoom: np.ndarray     # float32 [n], frame pixels per map pixel
    angle: np.ndarray    # float32 [n], roll in radians
    frame_size: tuple[int, int]  # (w, h)

    @classmethod
    def random(cls, rng: np.random.Generator, n: int, fps: float,
               frame_size: tuple[int, int]) -> "CameraPath":
        w, h = frame_size
        t = np.arange(n) / fps
        drift = np.stack([0.13 * w * smooth_signal(rng, n, fps, (0.015, 0.08)),
                          0.10 * h * smooth_signal(rng, n, fps, (0.015, 0.08))], 1)
        tremor = 0.0015 * w * np.stack([smooth_signal(rng, n, fps, (0.8, 2.5)),
                                        smooth_signal(rng, n, fps, (0.8, 2.5))], 1)
        breath_hz = rng.uniform(0.2, 0.3)
        breathing = 0.006 * np.sin(2 * np.pi * breath_hz * t + rng.uniform(0, 2 * np.pi))
        zoom = rng.uniform(0.95, 1.1) * np.exp(0.12 * smooth_signal(rng, n, fps, (0.02, 0.1))
                                               + breathing)
        angle = 0.05 * smooth_signal(rng, n, fps, (0.01, 0.06))
        return cls((drift + tremor).astype(np.float32), zoom.astype(np.float32),
                   angle.astype(np.float32), frame_size)

    def matrix(self, i: int, zoom_factor: float = 1.0) -> np.ndarray:
        """2x3 affine from frame pixels to map pixels (use with WARP_INVERSE_MAP)."""
        w, h = self.frame_size
        z = self.zoom[i] * zoom_factor
        c, s = np.cos(self.angle[i]) / z, np.sin(self.angle[i]) / z
        rot = np.array([[c, -s], [s, c]], np.float32)
        offset = self.centre[i] - rot @ np.array([w / 2, h / 2], np.float32)
        return np.hstack([rot, offset[:, None]]).astype(np.float32)

    def to_map(self, i: int, points: np.ndarray) -> np.ndarray:
        m = self.matrix(i)
        return points @ m[:, :2].T + m[:, 2]

    def to_frame(self, i: int, points: np.ndarray) -> np.ndarray:
        m = self.matrix(i)
        return (points - m[:, 2]) @ np.linalg.inv(m[:, :2]).T

    def fit_map(self, min_zoom_factor: float, margin: float = 8.0) -> tuple[int, int]:
        """Shift the path so every viewed map pixel is >= 0; return the map (h, w)."""
        w, h = self.frame_size
        corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], np.float32)
        seen = np.concatenate([corners @ self.matrix(i, min_zoom_factor)[:, :2].T
                               + self.matrix(i, min_zoom_factor)[:, 2]
                               for i in range(len(self.zoom))])
        lo, hi = seen.min(0), seen.max(0)
        self.centre += margin - lo
        size = np.ceil(hi - lo + 2 * margin).astype(int)
        return int(size[1]), int(size[0])

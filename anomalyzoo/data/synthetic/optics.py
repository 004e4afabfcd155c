"""What the endoscope optics and sensor do to the scene.

The circular field stop (black outside the circle), radial light fall-off,
a per-video white balance, partial auto-exposure and sensor noise. They run on
every frame, so they are uint8 cv2 operations on precomputed masks.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


METER_STEP = 8  # the exposure loop looks at every 8th pixel


@dataclass
class Optics:
    mask: np.ndarray          # uint8 [h, w, 3]: vignette times white balance
    centre: tuple[float, float]
    radius: float
    metering: np.ndarray      # float32 weights of the coarse exposure grid
    noise_bank: list[tuple[np.ndarray, np.ndarray]]  # (positive, negative) uint8
    target_luma: float

    @classmethod
    def random(cls, rng: np.random.Generator, frame_size: tuple[int, int],
               radius_range: tuple[float, float]) -> "Optics":
        w, h = frame_size
        centre = (w / 2 + rng.uniform(-0.01, 0.01) * w, h / 2 + rng.uniform(-0.02, 0.02) * h)
        radius = rng.uniform(*radius_range) * w
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r = np.hypot(xx - centre[0], yy - centre[1]) / radius
        falloff = 1.0 - rng.uniform(0.45, 0.65) * np.clip(r, 0, 1) ** 2.2
        edge = np.clip((1.0 - r) * radius / max(1.5, 0.004 * w), 0.0, 1.0)  # soft field stop
        balance = np.array([rng.uniform(0.82, 0.95), rng.uniform(0.88, 0.97), 1.0], np.float32)  # BGR
        mask = (falloff * edge)[..., None] * balance * 255.0
        metering = (falloff * edge)[METER_STEP // 2::METER_STEP, METER_STEP // 2::METER_STEP]
        return cls(np.clip(mask, 0, 255).astype(np.uint8), centre, radius,
                   metering / metering.sum(), _noise_bank(rng, w, h), rng.uniform(0.42, 0.52))

    def inside(self, points: np.ndarray, shrink: float = 0.97) -> np.ndarray:
        """Which frame points (x, y) are visible through the field stop."""
        w, h = self.mask.shape[1], self.mask.shape[0]
        dx, dy = points[:, 0] - self.centre[0], points[:, 1] - self.centre[1]
        return ((np.hypot(dx, dy) < shrink * self.radius)
                & (points[:, 0] >= 0) & (points[:, 0] < w) & (points[:, 1] >= 0) & (points[:, 1] < h))

    def expose(self, scene: np.ndarray, gain: float, frame_index: int) -> np.ndarray:
        out = cv2.multiply(scene, self.mask, scale=gain / 255.0)
        positive, negative = self.noise_bank[frame_index % len(self.noise_bank)]
        cv2.add(out, positive, dst=out)
        cv2.subtract(out, negative, dst=out)
        return out

    def meter(self, scene: np.ndarray) -> float:
        """Mean luma (0..1) the exposure loop sees, weighted like the light."""
        small = scene[METER_STEP // 2::METER_STEP, METER_STEP // 2::METER_STEP]
        luma = small @ np.array([0.114, 0.587, 0.299], np.float32) / 255.0
        return float((luma * self.metering).sum())


class AutoExposure:
    """Camera control that only half-corrects brightness, with a ~0.5 s lag.

    Real endoscope light control is partial and slow; smoke still brightens the
    view and a withdrawn camera still goes dark, just less than without it.
    """

    def __init__(self, target: float, fps: float):
        self.target = target
        self.gain = 1.0
        self.rate = 1.0 - np.exp(-1.0 / (0.5 * fps))

    def update(self, luma: float) -> None:
        wanted = float(np.clip((self.target / max(luma, 1e-3)) ** 0.5, 0.75, 1.6))
        self.gain += self.rate * (wanted - self.gain)


def _noise_bank(rng: np.random.Generator, w: int, h: int, size: int = 8):
    """Grainy sensor noise at half resolution, split into +/- uint8 parts."""
    bank = []
    for _ in range(size):
        luma = rng.normal(0, 2.2, (h // 2 + 1, w // 2 + 1, 1))
        chroma = rng.normal(0, 1.2, (h // 2 + 1, w // 2 + 1, 3))
        noise = cv2.resize((luma + chroma).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        bank.append((np.clip(noise, 0, 255).astype(np.uint8), np.clip(-noise, 0, 255).astype(np.uint8)))
    return bank

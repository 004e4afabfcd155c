"""``model=motion_gauss``: a Gaussian on how a clip changes, scored by Mahalanobis distance.

A frame model learns what normal surgery *looks like*, and a new patient's anatomy looks
different; this model learns how normal surgery *changes* over a second or two, which
depends much less on the patient. The clip (data/clips.py, oldest frame first) is cut
into a ``grid`` x ``grid`` of cells, and per cell it measures:

- the change of appearance from the first frame to the last: mean R, G, B and mean
  luma-gradient magnitude (detail) -- smoke brightens, desaturates and smooths cells
  over seconds, a bleed reddens them from a point outward, defocus removes detail;
- motion: the mean absolute difference between consecutive frames, its mean and its
  maximum over the clip -- a scope pulled out through the trocar moves everything at once.

A Gaussian (models/gaussian.py, OAS-shrunk) is fitted to these vectors over the normal
training clips; a clip's error is its Mahalanobis distance. The features are plain tensor
operations, so the whole model exports to one ONNX graph that takes the clip: nothing runs
outside it (no optical flow in OpenCV), and the stream's preprocessing stays the frames'.
It sees change, not state: an anomaly that has stopped changing (a bleed that has spread,
smoke that has settled) looks normal to it, which is why it is meant to be fused with a
frame model (model=fused).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from omegaconf import DictConfig

from anomalyzoo.data.clips import CHANNELS, clip_spec
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.feature_gauss import _shrinkage
from anomalyzoo.models.gaussian import GaussianOneClass
from anomalyzoo.registry import MODELS

_LUMA = (0.299, 0.587, 0.114)


def cell_appearance(frames: torch.Tensor, grid: int) -> torch.Tensor:
    """[B, 3, S, S] in [0, 1] -> [B, 4, grid, grid]: mean R, G, B and luma-gradient magnitude
    per cell."""
    luma = (frames * frames.new_tensor(_LUMA).view(1, 3, 1, 1)).sum(1, keepdim=True)
    gx = F.pad((luma[..., :, 1:] - luma[..., :, :-1]).abs(), (0, 1, 0, 0))
    gy = F.pad((luma[..., 1:, :] - luma[..., :-1, :]).abs(), (0, 0, 0, 1))
    return F.adaptive_avg_pool2d(torch.cat([frames, gx + gy], 1), grid)


class MotionGaussian(GaussianOneClass):
    name = "motion_gauss"

    def __init__(self, clip, grid: int, shrinkage: float | str):
        super().__init__(6 * grid * grid, shrinkage)
        self.clip, self.grid = clip, grid

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Clip [B, 3*length, S, S] -> [B, 6 * grid**2]: per cell, the first-to-last change of
        appearance (4) and the mean and max of consecutive-frame motion (2)."""
        b, _, h, w = x.shape
        frames = x.float().reshape(b, self.clip.length, CHANNELS, h, w)
        change = (cell_appearance(frames[:, -1], self.grid)
                  - cell_appearance(frames[:, 0], self.grid))
        steps = (frames[:, 1:] - frames[:, :-1]).abs().mean(2)           # [B, length-1, S, S]
        motion = F.adaptive_avg_pool2d(steps, self.grid)                  # [B, length-1, g, g]
        return torch.cat([change.flatten(1), motion.mean(1).flatten(1),
                          motion.amax(1).flatten(1)], 1)


@MODELS.register("motion_gauss")
def build_motion_gauss(cfg: DictConfig) -> MotionGaussian:
    clip = clip_spec(cfg, default_length=5, min_length=2,
                     why="a model of change needs at least two frames")
    grid = cfg.get("grid", 4)
    if isinstance(grid, bool) or not isinstance(grid, int) or grid < 1 or int(cfg.input_size) % grid:
        raise AnomalyzooError(f"must be an integer >= 1 that divides model.input_size "
                              f"({cfg.input_size}), got {grid!r}", key="model.grid")
    return MotionGaussian(clip, grid, _shrinkage(cfg.shrinkage))

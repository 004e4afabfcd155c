"""``model=colorhist``: colour histograms + a Gaussian one-class model, no deep learning.

In the style of the hand-crafted endoscopy detectors the paper cites (RGB/HSV
colour features for bleeding, saturation analysis for smoke), but
unsupervised: instead of an SVM trained on anomalies, a Gaussian is fitted to
the features of normal training frames and a frame's error is its Mahalanobis
distance to it. Features per frame: a histogram of each colour channel
(square-rooted, the Hellinger embedding, so Euclidean geometry fits them
better) plus two texture statistics of brightness -- mean gradient magnitude
and Laplacian spread -- which smoke and defocus lower.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from omegaconf import DictConfig

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.gaussian import GaussianOneClass
from anomalyzoo.registry import MODELS

SPACES = ("hsv", "rgb")
_LAPLACIAN = torch.tensor([[0.0, 1.0, 0.0], [1.0, -4.0, 1.0], [0.0, 1.0, 0.0]])


def rgb_to_hsv(x: torch.Tensor) -> torch.Tensor:
    """[B, 3, H, W] RGB in [0, 1] -> HSV in [0, 1] (hue as a fraction of the circle)."""
    r, g, b = x.unbind(1)
    value, argmax = x.max(1)
    chroma = value - x.min(1).values
    safe = chroma.clamp_min(1e-8)
    hue = torch.where(argmax == 0, ((g - b) / safe) % 6,
                      torch.where(argmax == 1, (b - r) / safe + 2, (r - g) / safe + 4)) / 6
    hue = torch.where(chroma > 0, hue, torch.zeros_like(hue))
    saturation = torch.where(value > 0, chroma / value.clamp_min(1e-8), torch.zeros_like(value))
    return torch.stack([hue, saturation, value], 1)


def channel_histograms(x: torch.Tensor, bins: list[int]) -> torch.Tensor:
    """[B, 3, H, W] in [0, 1] -> [B, sum(bins)] per-channel histograms, each summing to 1."""
    out = []
    for c, n in enumerate(bins):
        idx = (x[:, c].flatten(1) * n).long().clamp(0, n - 1)
        ones = torch.ones_like(idx, dtype=torch.float)
        hist = torch.zeros(x.shape[0], n, device=x.device).scatter_add_(1, idx, ones)
        out.append(hist / idx.shape[1])
    return torch.cat(out, 1)


def texture_stats(x: torch.Tensor) -> torch.Tensor:
    """[B, 3, H, W] -> [B, 2]: mean gradient magnitude and Laplacian std of brightness."""
    grey = x.mean(1, keepdim=True)
    gx, gy = grey[..., :, 1:] - grey[..., :, :-1], grey[..., 1:, :] - grey[..., :-1, :]
    grad = 0.5 * (gx.abs().flatten(1).mean(1) + gy.abs().flatten(1).mean(1))
    lap = F.conv2d(grey, _LAPLACIAN.to(x)[None, None]).flatten(1).std(1)
    return torch.stack([grad, lap], 1)


class ColourHistogramModel(GaussianOneClass):
    name = "colorhist"

    def __init__(self, space: str, bins: list[int], shrinkage: float):
        # sqrt-histogram and texture features both lie in [0, 1], so no standardising; the
        # shrinkage keeps the covariance invertible with few frames, with histogram bins that
        # sum to one, and with bins no normal frame uses (whose variance would otherwise be 0)
        super().__init__(sum(bins) + 2, shrinkage)
        self.space, self.bins = space, list(bins)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        colour = rgb_to_hsv(x) if self.space == "hsv" else x
        return torch.cat([channel_histograms(colour, self.bins).sqrt(), texture_stats(x)], 1)


@MODELS.register("colorhist")
def build_colorhist(cfg: DictConfig) -> ColourHistogramModel:
    if cfg.space not in SPACES:
        raise AnomalyzooError(f"unknown colour space '{cfg.space}'; available: {', '.join(SPACES)}",
                              key="model.space")
    if len(cfg.bins) != 3:
        raise AnomalyzooError("model.bins needs one bin count per colour channel", key="model.bins")
    return ColourHistogramModel(str(cfg.space), [int(b) for b in cfg.bins], float(cfg.shrinkage))

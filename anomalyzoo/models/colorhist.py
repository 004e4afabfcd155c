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
from torch import nn

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.protocols import FrameScorer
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


class ColourHistogramModel(FrameScorer):
    def __init__(self, space: str, bins: list[int], shrinkage: float):
        super().__init__()
        self.space, self.bins = space, list(bins)
        self.shrinkage = shrinkage
        dim = sum(self.bins) + 2
        # The fitted Gaussian is held as frozen Parameters rather than buffers: they
        # are the model's parameters (counted in metrics.json), round-trip through
        # state_dict, and give the inference code a device to read.
        self.mean = nn.Parameter(torch.zeros(dim), requires_grad=False)
        self.precision = nn.Parameter(torch.eye(dim), requires_grad=False)
        self.register_buffer("fitted", torch.tensor(False))
        self._reset_statistics()

    def _reset_statistics(self) -> None:
        # float64 running sums (count, sum, sum of outer products): the fit needs one pass,
        # in any batch order, and sums add across DDP ranks. Not state_dict entries.
        dim = len(self.mean)
        self._count = torch.zeros((), dtype=torch.float64)
        self._sum = torch.zeros(dim, dtype=torch.float64)
        self._outer = torch.zeros(dim, dim, dtype=torch.float64)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        colour = rgb_to_hsv(x) if self.space == "hsv" else x
        return torch.cat([channel_histograms(colour, self.bins).sqrt(), texture_stats(x)], 1)

    @torch.no_grad()
    def observe(self, x: torch.Tensor) -> None:
        feats = self.features(x.float()).double()
        device = feats.device
        self._count = self._count.to(device) + len(feats)
        self._sum = self._sum.to(device) + feats.sum(0)
        self._outer = self._outer.to(device) + feats.t() @ feats

    @torch.no_grad()
    def fit_observed(self, sync=lambda t: t) -> None:
        """Fit the Gaussian to the features of every frame observed since the last fit."""
        n, total, outer = sync(self._count), sync(self._sum), sync(self._outer)
        if n < 2:
            raise AnomalyzooError(f"colorhist needs at least 2 normal training frames, got {int(n)}",
                                  key="data")
        mean = total / n
        cov = (outer - n * torch.outer(mean, mean)) / (n - 1)
        # Shrinking toward the mean variance (Ledoit & Wolf's target) keeps the
        # covariance invertible with few frames, with histogram bins that sum to one,
        # and with bins no normal frame uses -- whose variance would otherwise be 0.
        # sqrt-histogram and texture features both lie in [0, 1], so no standardising.
        target = torch.eye(len(mean), dtype=cov.dtype, device=cov.device) * cov.diagonal().mean()
        cov = (1 - self.shrinkage) * cov + self.shrinkage * target
        self.mean.copy_(mean)
        self.precision.copy_(torch.linalg.inv(cov))
        self.fitted.fill_(True)
        self._reset_statistics()

    def frame_errors(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, H, W] -> [B] Mahalanobis distance of each frame to the normal Gaussian."""
        if not self.fitted:
            raise AnomalyzooError("colorhist has not been fitted; call fit(frames) first")
        d = self.features(x.float()) - self.mean
        return ((d @ self.precision) * d).sum(1).clamp_min(0).sqrt()


@MODELS.register("colorhist")
def build_colorhist(cfg: DictConfig) -> ColourHistogramModel:
    if cfg.space not in SPACES:
        raise AnomalyzooError(f"unknown colour space '{cfg.space}'; available: {', '.join(SPACES)}",
                              key="model.space")
    if len(cfg.bins) != 3:
        raise AnomalyzooError("model.bins needs one bin count per colour channel", key="model.bins")
    return ColourHistogramModel(str(cfg.space), [int(b) for b in cfg.bins], float(cfg.shrinkage))

"""``model=feature_gauss``: a Gaussian on pooled pretrained features, scored by Mahalanobis distance.

Each frame goes through a frozen ImageNet backbone (models/backbones.py); the feature maps of
the chosen layers are average-pooled over space and concatenated into one vector, and a
Gaussian is fitted to the vectors of the normal training frames. A frame's error is its
Mahalanobis distance to that Gaussian: how far the frame is from what a normal view of
surgery looks like to a network that has seen a million photographs (in the spirit of
Rippel et al., "Modeling the distribution of normal data in pre-trained deep features for
anomaly detection", ICPR 2020).

The covariance is shrunk toward a scaled identity by the Oracle Approximating Shrinkage rule
(Chen et al. 2010), which needs only the sample covariance and the frame count, so the fit
is one pass of sums over the training frames (sums add across DDP ranks), as colorhist's.
"""
from __future__ import annotations

import torch
from omegaconf import DictConfig
from torch import nn

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.registry import BACKBONES, MODELS


def oas_shrinkage(cov: torch.Tensor, n: float) -> float:
    """The Oracle Approximating Shrinkage weight of ``cov``'s target mu * I (sklearn's rule)."""
    p = cov.shape[0]
    mu = torch.trace(cov) / p
    alpha = (cov ** 2).mean()
    den = (n + 1.0) * (alpha - mu ** 2 / p)
    return 1.0 if float(den) <= 0 else min(float((alpha + mu ** 2) / den), 1.0)


class FeatureGaussian(FrameScorer):
    def __init__(self, backbone: nn.Module, shrinkage):
        super().__init__()
        self.backbone = backbone
        self.shrinkage = shrinkage  # "oas" or a fixed weight in [0, 1]
        dim = sum(backbone.channels())
        # frozen Parameters, as colorhist's: counted, saved in the checkpoint, and a device
        self.mean = nn.Parameter(torch.zeros(dim), requires_grad=False)
        self.precision = nn.Parameter(torch.eye(dim), requires_grad=False)
        self.register_buffer("fitted", torch.tensor(False))
        self._reset_statistics()

    def _reset_statistics(self) -> None:
        dim = len(self.mean)
        self._count = torch.zeros((), dtype=torch.float64)
        self._sum = torch.zeros(dim, dtype=torch.float64)
        self._outer = torch.zeros(dim, dim, dtype=torch.float64)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, S, S] in [0, 1] -> [B, D]: each tapped layer average-pooled, concatenated."""
        maps = self.backbone(x.float())
        return torch.cat([maps[name].mean((2, 3)) for name in self.backbone.layers], 1)

    @torch.no_grad()
    def observe(self, x: torch.Tensor) -> None:
        feats = self.features(x).double()
        device = feats.device
        self._count = self._count.to(device) + len(feats)
        self._sum = self._sum.to(device) + feats.sum(0)
        self._outer = self._outer.to(device) + feats.t() @ feats

    @torch.no_grad()
    def fit_observed(self, sync=lambda t: t) -> None:
        n, total, outer = sync(self._count), sync(self._sum), sync(self._outer)
        if n < 2:
            raise AnomalyzooError(f"feature_gauss needs at least 2 normal training frames, got "
                                  f"{int(n)}", key="data")
        mean = total / n
        cov = (outer - n * torch.outer(mean, mean)) / (n - 1)
        weight = oas_shrinkage(cov, float(n)) if self.shrinkage == "oas" else float(self.shrinkage)
        target = torch.eye(len(mean), dtype=cov.dtype, device=cov.device) * cov.diagonal().mean()
        cov = (1 - weight) * cov + weight * target
        self.mean.copy_(mean)
        self.precision.copy_(torch.linalg.inv(cov))
        self.fitted.fill_(True)
        self._reset_statistics()

    def frame_errors(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, S, S] -> [B] Mahalanobis distance of each frame's features to the normal Gaussian."""
        if not self.fitted:
            raise AnomalyzooError("feature_gauss has not been fitted; call fit(frames) first")
        d = self.features(x) - self.mean
        return ((d @ self.precision) * d).sum(1).clamp_min(0).sqrt()


def _shrinkage(value):
    if value == "oas":
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise AnomalyzooError(f"must be oas or a number in [0, 1], got {value!r}",
                              key="model.shrinkage")
    return float(value)


@MODELS.register("feature_gauss")
def build_feature_gauss(cfg: DictConfig) -> FeatureGaussian:
    backbone = BACKBONES.get(str(cfg.backbone))(list(cfg.layers), int(cfg.input_size))
    return FeatureGaussian(backbone, _shrinkage(cfg.shrinkage))

"""``model=feature_gauss``: a Gaussian on pooled pretrained features, scored by Mahalanobis distance.

Each frame goes through a frozen ImageNet backbone (models/backbones.py); the feature maps of
the chosen layers are average-pooled over space and concatenated into one vector, and a
Gaussian is fitted to the vectors of the normal training frames. A frame's error is its
Mahalanobis distance to that Gaussian: how far the frame is from what a normal view of
surgery looks like to a network that has seen a million photographs (in the spirit of
Rippel et al., "Modeling the distribution of normal data in pre-trained deep features for
anomaly detection", ICPR 2020).

The Gaussian, its one-pass fit and its OAS-shrunk covariance are models/gaussian.py's, shared
with colorhist.
"""
from __future__ import annotations

import torch
from omegaconf import DictConfig
from torch import nn

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.gaussian import OAS, GaussianOneClass
from anomalyzoo.registry import BACKBONES, MODELS


class FeatureGaussian(GaussianOneClass):
    name = "feature_gauss"
    # the backbone dominates its cost, and bf16 runs it faster on a CPU with native bf16
    # (benchmarks/feature_precision.py); the Gaussian stays fp64/fp32
    bf16_features = True

    def __init__(self, backbone: nn.Module, shrinkage: float | str):
        super().__init__(sum(backbone.channels()), shrinkage)
        self.backbone = backbone

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, S, S] in [0, 1] -> [B, D]: each tapped layer average-pooled, concatenated."""
        maps = self.backbone(x.float())  # bf16 under a bf16 autocast (bf16_features)
        return torch.cat([maps[name].float().mean((2, 3)) for name in self.backbone.layers], 1)


def _shrinkage(value):
    if value == OAS:
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise AnomalyzooError(f"must be oas or a number in [0, 1], got {value!r}",
                              key="model.shrinkage")
    return float(value)


@MODELS.register("feature_gauss")
def build_feature_gauss(cfg: DictConfig) -> FeatureGaussian:
    backbone = BACKBONES.get(str(cfg.backbone))(list(cfg.layers), int(cfg.input_size))
    return FeatureGaussian(backbone, _shrinkage(cfg.shrinkage))

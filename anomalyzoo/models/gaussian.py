"""A Gaussian one-class model on per-frame feature vectors: the FrameScorer that colorhist and
feature_gauss share, each supplying its own ``features``.

The fit is one pass of float64 sums (count, sum, sum of outer products): any batch order
gives the same fit, and the sums add across DDP ranks. The covariance is shrunk toward its
mean variance times the identity (Ledoit & Wolf's target), with a fixed weight or the
Oracle Approximating Shrinkage weight (Chen et al. 2010), which needs only the sample
covariance and the frame count. A frame's error is its Mahalanobis distance to the Gaussian.
"""
from __future__ import annotations

import torch
from torch import nn

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.fit_log import FitClock
from anomalyzoo.models.protocols import FrameScorer

OAS = "oas"


def oas_shrinkage(cov: torch.Tensor, n: float) -> float:
    """The Oracle Approximating Shrinkage weight of ``cov``'s target mu * I."""
    p = cov.shape[0]
    mu = torch.trace(cov) / p
    alpha = (cov ** 2).mean()
    den = (n + 1.0) * (alpha - mu ** 2 / p)
    return 1.0 if float(den) <= 0 else min(float((alpha + mu ** 2) / den), 1.0)


class GaussianOneClass(FrameScorer):
    """``features(x) -> [B, dim]`` is the subclass's; the fit and the distance are this class's."""

    name = "gaussian"  # the model's registered name, for its errors

    def __init__(self, dim: int, shrinkage: float | str):
        super().__init__()
        self.shrinkage = shrinkage  # a weight in [0, 1], or OAS
        # The fitted Gaussian is held as frozen Parameters rather than buffers: they are the
        # model's parameters (counted in metrics.json), round-trip through state_dict, and
        # give the inference code a device to read.
        self.mean = nn.Parameter(torch.zeros(dim), requires_grad=False)
        self.precision = nn.Parameter(torch.eye(dim), requires_grad=False)
        self.register_buffer("fitted", torch.tensor(False))
        self._clock = FitClock()
        self._reset_statistics()

    def features(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _reset_statistics(self) -> None:
        # not state_dict entries: what a fit in progress has summed so far
        dim = len(self.mean)
        self._count = torch.zeros((), dtype=torch.float64)
        self._sum = torch.zeros(dim, dtype=torch.float64)
        self._outer = torch.zeros(dim, dim, dtype=torch.float64)

    @torch.no_grad()
    def observe(self, x: torch.Tensor) -> None:
        self._clock.observed()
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
            raise AnomalyzooError(f"{self.name} needs at least 2 normal training frames, got "
                                  f"{int(n)}", key="data")
        mean = total / n
        cov = (outer - n * torch.outer(mean, mean)) / (n - 1)
        weight = oas_shrinkage(cov, float(n)) if self.shrinkage == OAS else float(self.shrinkage)
        target = torch.eye(len(mean), dtype=cov.dtype, device=cov.device) * cov.diagonal().mean()
        cov = (1 - weight) * cov + weight * target
        self.mean.copy_(mean)
        self.precision.copy_(torch.linalg.inv(cov))
        self.fitted.fill_(True)
        self._reset_statistics()
        self._clock.done(self.name, f"a Gaussian to {int(n)} frames' {len(mean)}-dim features")

    def frame_errors(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, H, W] -> [B] Mahalanobis distance of each frame to the normal Gaussian."""
        if not self.fitted:
            raise AnomalyzooError(f"{self.name} has not been fitted; call fit(frames) first")
        d = self.features(x.float()) - self.mean
        return ((d @ self.precision) * d).sum(1).clamp_min(0).sqrt()

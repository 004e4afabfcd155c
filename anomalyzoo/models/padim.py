"""``model=padim``: a Gaussian per position of pretrained feature maps, scored by Mahalanobis
distance.

After Defard et al., "PaDiM: a Patch Distribution Modeling Framework for Anomaly Detection and
Localization" (ICPR workshops 2020). Each frame goes through a frozen backbone
(models/backbones.py); the maps of the tapped layers are brought onto the finest one's grid
(a coarse cell repeated over the fine cells it covers, as PaDiM's embedding concatenation
does) and a fixed random subset of ``dims`` of their channels is kept. Every position of the
grid has its own Gaussian, fitted to the normal training frames' vectors at that position;
a position's anomaly is its Mahalanobis distance to its Gaussian.

- The fit is one pass of float64 sums per position (count, sum, sum of outer products), as in
  models/gaussian.py: any batch order gives the same fit and the sums add across DDP ranks.
- The covariance is regularised by ``eps`` times the identity (PaDiM's 0.01), not shrunk:
  one absolute floor for a thousand small Gaussians keeps every precision bounded by
  1 / eps even where a position's features hardly vary (a black endoscope border).
- The map is smoothed by a Gaussian of ``blur_sigma`` grid cells before the frame's error
  is taken as its maximum (PaDiM's image score). Each position's Gaussian is estimated on
  its own, so its distance is noisy; unsmoothed, the frame's error would be the single
  noisiest position of the grid, and smoothing lets an anomaly that spans a few cells
  outscore a lone outlier. ``anomaly_map`` returns the smoothed map, so a frame's error is
  always the maximum of the map the dashboard shows.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from omegaconf import DictConfig
from torch import nn

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.fit_log import FitClock
from anomalyzoo.models.patch_features import grid_size, on_finest_grid
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.registry import BACKBONES, MODELS


def gaussian_blur(maps: torch.Tensor, sigma: float) -> torch.Tensor:
    """[B, h, w] smoothed by a separable Gaussian of ``sigma`` cells (edges replicated, so a
    border cell is not pulled toward zero); ``sigma`` 0 returns the maps unchanged."""
    if sigma == 0:
        return maps
    radius = max(1, math.ceil(3 * sigma))
    t = torch.arange(-radius, radius + 1, dtype=maps.dtype, device=maps.device)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    k = k / k.sum()
    x = F.pad(maps.unsqueeze(1), (radius, radius, radius, radius), mode="replicate")
    x = F.conv2d(x, k.view(1, 1, 1, -1))
    return F.conv2d(x, k.view(1, 1, -1, 1)).squeeze(1)


class PaDiM(FrameScorer):
    name = "padim"

    def __init__(self, backbone: nn.Module, input_size: int, dims: int, eps: float,
                 blur_sigma: float):
        super().__init__()
        self.backbone = backbone
        self.eps, self.blur_sigma = eps, blur_sigma
        self.grid = grid_size(backbone, input_size)
        positions = self.grid[0] * self.grid[1]
        # drawn from torch's generator, which the run's seed has seeded; a buffer, so a
        # re-scored run reads the subset it was fitted with instead of drawing another
        subset = torch.randperm(sum(backbone.channels()))[:dims].sort().values
        self.register_buffer("subset", subset)
        # frozen Parameters, as in gaussian.py: counted, saved in state_dict, and on the device
        self.mean = nn.Parameter(torch.zeros(positions, dims), requires_grad=False)
        self.precision = nn.Parameter(torch.eye(dims).repeat(positions, 1, 1), requires_grad=False)
        self.register_buffer("fitted", torch.tensor(False))
        self._clock = FitClock()
        self._reset_statistics()

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, S, S] in [0, 1] -> [positions, B, dims]: each position's vectors."""
        maps = self.backbone(x.float())
        grid = on_finest_grid(maps, self.backbone.layers, mode="nearest")[:, self.subset]
        return grid.flatten(2).permute(2, 0, 1)

    def _reset_statistics(self) -> None:
        # not state_dict entries: what a fit in progress has summed so far. Allocated by the
        # first observe: the outer products are positions x dims^2 float64 (82 MB at the
        # defaults), which scoring, streaming and a pickled DDP rank never need.
        self._count = torch.zeros((), dtype=torch.float64)
        self._sum = self._outer = None

    def _allocate(self, device: torch.device) -> None:
        positions, dims = self.mean.shape
        self._count = self._count.to(device)
        self._sum = torch.zeros(positions, dims, dtype=torch.float64, device=device)
        self._outer = torch.zeros(positions, dims, dims, dtype=torch.float64, device=device)

    @torch.no_grad()
    def observe(self, x: torch.Tensor) -> None:
        self._clock.observed()
        feats = self.features(x).double()
        if self._sum is None:
            self._allocate(feats.device)
        self._count = self._count + feats.shape[1]
        self._sum += feats.sum(1)
        self._outer += feats.transpose(1, 2) @ feats

    @torch.no_grad()
    def fit_observed(self, sync=lambda t: t) -> None:
        """Fit every position's Gaussian to the frames observed since the last fit."""
        if self._sum is None:  # no batch seen here: zeros, so DDP ranks sum the same shapes
            self._allocate(self.mean.device)
        n, total, outer = sync(self._count), sync(self._sum), sync(self._outer)
        if n < 2:
            raise AnomalyzooError(f"padim needs at least 2 normal training frames, got {int(n)}",
                                  key="data")
        mean = total / n
        cov = (outer - n * mean.unsqueeze(2) * mean.unsqueeze(1)) / (n - 1)
        cov = cov + self.eps * torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
        self.mean.copy_(mean)
        self.precision.copy_(torch.linalg.inv(cov))
        self.fitted.fill_(True)
        self._reset_statistics()
        positions, dims = self.mean.shape
        self._clock.done("padim", f"{positions} per-position Gaussians ({dims} dims) to {int(n)} "
                                  f"frames")

    @torch.no_grad()
    def anomaly_map(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, S, S] -> [B, h, w]: each position's Mahalanobis distance, smoothed."""
        if not self.fitted:
            raise AnomalyzooError("padim has not been fitted; call fit(frames) first")
        d = self.features(x) - self.mean.unsqueeze(1)      # [positions, B, dims]
        dist = ((d @ self.precision) * d).sum(2).clamp_min(0).sqrt()
        return gaussian_blur(dist.t().reshape(-1, *self.grid), self.blur_sigma)

    def frame_errors(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, S, S] -> [B]: the maximum of the frame's anomaly map."""
        return self.anomaly_map(x).flatten(1).amax(1)


def _number(cfg: DictConfig, key: str, kind: type, low: float, low_open: bool = False):
    value = cfg.get(key)
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or (kind is int and not isinstance(value, int))
            or not math.isfinite(value) or value < low or (low_open and value == low)):
        noun = "an integer" if kind is int else "a number"
        raise AnomalyzooError(f"must be {noun} {'>' if low_open else '>='} {low:g}, got {value!r}",
                              key=f"model.{key}")
    return kind(value)


@MODELS.register("padim")
def build_padim(cfg: DictConfig) -> PaDiM:
    # the settings first: a bad one fails before the backbone is built
    dims, eps = _number(cfg, "dims", int, 1), _number(cfg, "eps", float, 0, low_open=True)
    blur_sigma = _number(cfg, "blur_sigma", float, 0)
    backbone = BACKBONES.get(str(cfg.backbone))(list(cfg.layers), int(cfg.input_size))
    channels = sum(backbone.channels())
    if dims > channels:
        raise AnomalyzooError(f"{dims} exceeds the {channels} channels of layers "
                              f"{list(cfg.layers)}", key="model.dims")
    return PaDiM(backbone, int(cfg.input_size), dims, eps, blur_sigma)

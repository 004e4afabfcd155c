"""``model=patchcore``: a memory bank of normal patch features, scored by nearest-neighbour
distance.

After Roth et al., "Towards Total Recall in Industrial Anomaly Detection" (CVPR 2022). Each
frame goes through a frozen backbone (models/backbones.py); every tapped map is averaged over
each position's 3x3 neighbourhood (PatchCore's locally aware patch features: a position also
sees its neighbours, at the map's own resolution), the maps are interpolated onto the finest
one's grid and stacked, and, if ``dims`` is set, projected by a fixed random Gaussian matrix
(distances are kept up to a small distortion, Johnson-Lindenstrauss). A position's anomaly is
its distance to the nearest patch of the bank; a frame's error is the largest of those (the
paper's image score; its reweighting by the neighbour's local density is left out).

The bank is a greedy k-center coreset of normal training patches: each patch chosen is the
one farthest from those chosen before it, so ``coreset_size`` patches cover every normal
patch seen as tightly as that many can (within twice the optimum), and rare normal views
keep a representative that random sampling would drop.

- Memory stays bounded on long videos: ``observe`` keeps ``patches_per_frame`` random
  positions of each frame (draws from torch's generator, seeded by the run's seed), so the
  candidates number frames x patches_per_frame; neighbouring video frames are near copies,
  so a subsample of each loses little.
- The bank is a frozen Parameter of shape [coreset_size, dims], known when the model is built,
  so a run's checkpoint loads into a freshly built model. When fewer patches were kept than
  ``coreset_size``, the bank is every kept patch, repeated to fill its rows: a repeat changes
  no nearest-neighbour distance, so the scores are those of the smaller bank.
- Under DDP the candidates cannot be summed: every rank gathers every rank's candidates
  (torch.distributed.all_gather) and runs the same deterministic selection, so the ranks
  end with the same bank.
"""
from __future__ import annotations

import logging

import torch
import torch.nn.functional as F
from omegaconf import DictConfig
from torch import nn

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.fit_log import FitClock
from anomalyzoo.models.patch_features import grid_size, on_finest_grid
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.registry import BACKBONES, MODELS

log = logging.getLogger(__name__)

# distances held at once by the nearest-neighbour search (query rows x bank rows): 64 MiB in fp32
CHUNK_ELEMENTS = 2 ** 24


def greedy_k_center(points: torch.Tensor, k: int) -> torch.Tensor:
    """[N, D], k <= N -> [k] indices: the first point, then each time the point farthest from
    every point chosen so far. Deterministic, so every DDP rank picks the same indices."""
    points = points.float()
    norms = (points * points).sum(1)
    chosen = torch.zeros(k, dtype=torch.long, device=points.device)
    # squared distance to the nearest chosen point; indices stay tensors, never Python ints,
    # so a GPU runs the loop without a host round trip per point
    nearest = torch.full_like(norms, float("inf"))
    latest = chosen[:1]
    for i in range(1, k):
        centre = points.index_select(0, latest)[0]
        nearest = torch.minimum(nearest, (norms - 2 * points @ centre + norms[latest]).clamp_min(0))
        latest = nearest.argmax().view(1)
        chosen[i] = latest[0]
    return chosen


def _gather(patches: torch.Tensor) -> torch.Tensor:
    """Every DDP rank's candidates, in rank order (this process's alone outside DDP)."""
    dist = torch.distributed
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return patches
    world = dist.get_world_size()
    count = torch.tensor([len(patches)], device=patches.device)
    counts = [torch.zeros_like(count) for _ in range(world)]
    dist.all_gather(counts, count)
    most = int(max(c.item() for c in counts))
    padded = torch.zeros(most, patches.shape[1], dtype=patches.dtype, device=patches.device)
    padded[: len(patches)] = patches
    parts = [torch.zeros_like(padded) for _ in range(world)]
    dist.all_gather(parts, padded)  # all_gather needs one shape on every rank
    return torch.cat([p[: int(c.item())] for p, c in zip(parts, counts)])


class PatchCore(FrameScorer):
    name = "patchcore"

    def __init__(self, backbone: nn.Module, input_size: int, dims: int | None,
                 coreset_size: int, patches_per_frame: int):
        super().__init__()
        self.backbone = backbone
        self.patches_per_frame = patches_per_frame
        self.grid = grid_size(backbone, input_size)
        channels = sum(backbone.channels())
        if dims is None:
            self.projection = None
        else:
            # fixed, drawn from torch's generator (seeded by the run's seed); a buffer, so a
            # re-scored run projects as its bank was projected
            self.register_buffer("projection", torch.randn(channels, dims) / dims ** 0.5)
        self.bank = nn.Parameter(torch.zeros(coreset_size, dims or channels), requires_grad=False)
        self.register_buffer("fitted", torch.tensor(False))
        self._patches: list[torch.Tensor] = []  # not state_dict: the fit's candidates
        self._clock = FitClock()

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, S, S] in [0, 1] -> [B, positions, dims]: each position's patch feature."""
        maps = self.backbone(x.float())
        # count_include_pad=False: a border position averages its real neighbours, not zeros
        local = {name: F.avg_pool2d(maps[name], 3, stride=1, padding=1, count_include_pad=False)
                 for name in self.backbone.layers}
        grid = on_finest_grid(local, self.backbone.layers, mode="bilinear")
        feats = grid.flatten(2).transpose(1, 2)
        return feats if self.projection is None else feats @ self.projection

    @torch.no_grad()
    def observe(self, x: torch.Tensor) -> None:
        self._clock.observed()
        feats = self.features(x)
        b, positions, dims = feats.shape
        keep = min(self.patches_per_frame, positions)
        pick = torch.rand(b, positions, device=feats.device).argsort(1)[:, :keep]
        kept = feats.gather(1, pick.unsqueeze(2).expand(b, keep, dims))
        self._patches.append(kept.reshape(-1, dims))

    @torch.no_grad()
    def fit_observed(self, sync=lambda t: t) -> None:
        """Select the bank from every patch kept since the last fit (``sync`` is unused:
        a bank is gathered, not summed)."""
        local = (torch.cat(self._patches) if self._patches
                 else self.bank.new_zeros(0, self.bank.shape[1]))
        patches = _gather(local.to(self.bank.device))
        self._patches = []
        size = len(self.bank)
        if len(patches) == 0:
            raise AnomalyzooError("patchcore needs at least 1 normal training frame, got 0",
                                  key="data")
        if len(patches) >= size:
            self.bank.copy_(patches[greedy_k_center(patches, size)])
        else:
            log.info("patchcore kept %d patches, fewer than model.coreset_size=%d: the bank holds "
                     "them all", len(patches), size)
            self.bank.copy_(patches.repeat(-(-size // len(patches)), 1)[:size])
        self.fitted.fill_(True)
        self._clock.done("patchcore", f"a bank of {size} patches chosen from {len(patches)} "
                                      f"(up to {self.patches_per_frame} per frame)")

    @torch.no_grad()
    def anomaly_map(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, S, S] -> [B, h, w]: each patch's distance to its nearest neighbour in the bank."""
        if not self.fitted:
            raise AnomalyzooError("patchcore has not been fitted; call fit(frames) first")
        queries = self.features(x).flatten(0, 1)
        bank, bank_sq = self.bank, (self.bank * self.bank).sum(1)
        # an exported graph has one product (its batch is symbolic, so no chunk count: a
        # stream's batch of 16 is 4,096 queries, 33 MB against the default bank)
        chunks = ([queries] if torch.compiler.is_exporting()
                  else queries.split(max(1, CHUNK_ELEMENTS // len(bank))))
        # |q - b|^2 = |q|^2 - 2 q.b + |b|^2: one matrix product per chunk (what cdist does
        # inside), and the square root only of each row's minimum
        nearest = torch.cat([((q * q).sum(1, keepdim=True) - 2 * q @ bank.t() + bank_sq).amin(1)
                             for q in chunks])
        return nearest.clamp_min(0).sqrt().view(-1, *self.grid)

    def frame_errors(self, x: torch.Tensor) -> torch.Tensor:
        """[B, 3, S, S] -> [B]: the largest patch distance of the frame."""
        return self.anomaly_map(x).flatten(1).amax(1)


def _count(cfg: DictConfig, key: str, *, optional: bool = False) -> int | None:
    value = cfg.get(key)
    if optional and value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        also = " or null" if optional else ""
        raise AnomalyzooError(f"must be an integer >= 1{also}, got {value!r}", key=f"model.{key}")
    return value


@MODELS.register("patchcore")
def build_patchcore(cfg: DictConfig) -> PatchCore:
    # the settings first: a bad one fails before the backbone is built
    dims, coreset_size = _count(cfg, "dims", optional=True), _count(cfg, "coreset_size")
    patches_per_frame = _count(cfg, "patches_per_frame")
    backbone = BACKBONES.get(str(cfg.backbone))(list(cfg.layers), int(cfg.input_size))
    channels = sum(backbone.channels())
    if dims is not None and dims > channels:
        raise AnomalyzooError(f"{dims} exceeds the {channels} channels of layers "
                              f"{list(cfg.layers)}; null keeps them all unprojected",
                              key="model.dims")
    return PatchCore(backbone, int(cfg.input_size), dims, coreset_size, patches_per_frame)

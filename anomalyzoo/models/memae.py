"""``model=memae``: a memory-augmented autoencoder after Gong et al. (ICCV 2019).

Every spatial position of the encoder's code is a query that reads a learned
memory of N slots: addressing weights are a softmax over cosine similarity,
hard-shrunk (weights below lambda are zeroed, the rest re-normalised to sum 1)
and the decoder sees only the weighted sum of slots. Anomalies must then be
rebuilt from prototypes of normal frames, which is what makes their error large.
The entropy of the addressing weights, which encourages sparse reads, is
returned beside the reconstruction by ``reconstruct`` and added to the loss.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from omegaconf import DictConfig
from torch import nn

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.autoencoder import build_autoencoder
from anomalyzoo.models.protocols import Reconstructor
from anomalyzoo.registry import MODELS


def hard_shrink_relu(w: torch.Tensor, lam: float, eps: float = 1e-12) -> torch.Tensor:
    """Gong et al. Eq. 7: max(w - lam, 0) * w / (|w - lam| + eps), then L1 re-normalised."""
    shrunk = F.relu(w - lam) * w / ((w - lam).abs() + eps)
    return shrunk / shrunk.sum(dim=-1, keepdim=True).clamp_min(eps)


class Memory(nn.Module):
    def __init__(self, slots: int, channels: int, shrink_threshold: float, temperature: float):
        super().__init__()
        bound = 1.0 / math.sqrt(channels)
        self.slots = nn.Parameter(torch.empty(slots, channels).uniform_(-bound, bound))
        self.shrink_threshold = shrink_threshold
        self.temperature = temperature

    def address(self, queries: torch.Tensor) -> torch.Tensor:
        """[Q, C] queries -> [Q, N] sparse addressing weights, each row summing to 1."""
        cosine = F.normalize(queries, dim=1) @ F.normalize(self.slots, dim=1).t()
        w = torch.softmax(cosine / self.temperature, dim=1)
        return hard_shrink_relu(w, self.shrink_threshold) if self.shrink_threshold > 0 else w

    def forward(self, code: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, c, h, wd = code.shape
        queries = code.permute(0, 2, 3, 1).reshape(-1, c)
        weights = self.address(queries)
        read = (weights @ self.slots).reshape(b, h, wd, c).permute(0, 3, 1, 2)
        return read, weights


class MemAE(Reconstructor):
    def __init__(self, encoder: nn.Module, memory: Memory, decoder: nn.Module,
                 entropy_weight: float):
        super().__init__()
        self.encoder = encoder
        self.memory = memory
        self.decoder = decoder
        self.entropy_weight = entropy_weight

    def reconstruct(self, x: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        feats, code = self.encoder(x)
        read, weights = self.memory(code)
        entropy = -(weights * torch.log(weights + 1e-12)).sum(dim=1).mean()
        return self.decoder(feats, read), {"entropy": self.entropy_weight * entropy}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.reconstruct(x)[0]


@MODELS.register("memae")
def build_memae(cfg: DictConfig) -> MemAE:
    if cfg.skip != "none":
        # A long skip would carry the input around the memory and undo its purpose.
        raise AnomalyzooError(f"MemAE needs model.skip=none, got '{cfg.skip}'", key="model.skip")
    mem = cfg.memory
    ae = build_autoencoder(cfg)
    memory = Memory(int(mem.slots), int(cfg.encoder.latent_channels),
                    float(mem.shrink_threshold), float(mem.temperature))
    return MemAE(ae.encoder, memory, ae.decoder, float(mem.entropy_weight))

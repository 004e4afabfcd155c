"""The two kinds of model a registry builder may return; the system is chosen from the kind.

- ``Reconstructor``: ``forward(x)`` is the reconstruction (what inference paths, export
  and the stream run); ``reconstruct(x)`` returns it with the model's auxiliary losses
  (a VAE's KL, MemAE's addressing entropy) from the same pass, so training never reads
  state left behind by a forward.
- ``FrameScorer``: not a reconstructor (e.g. ``colorhist``). It is fitted in closed form
  from statistics of normal frames -- ``observe`` each batch, then ``fit_observed`` --
  and gives one error per frame with ``frame_errors`` (and, where it has one, a spatial
  ``anomaly_map``). ``fit(frames)`` runs both.

``engine/build.build_system`` makes the one branch between them.
"""
from __future__ import annotations

from typing import Callable

import torch
from torch import nn
from torch.utils.data import DataLoader

AuxLosses = dict[str, torch.Tensor]


class Reconstructor(nn.Module):
    def reconstruct(self, x: torch.Tensor) -> tuple[torch.Tensor, AuxLosses]:
        """-> (reconstruction, {name: weighted auxiliary loss}); no auxiliary loss by default."""
        return self(x), {}


class FrameScorer(nn.Module):
    # the split whose normal frames the fitting epoch observes: "train", or "calib" for a
    # model built from trained members (model=fused), whose training errors are biased low
    fit_split = "train"
    # its features may run under bf16 autocast at a bf16 run precision (a backbone's
    # convolutions), while its statistics and distances stay in fp32/fp64; False: fp32 whatever
    # the precision (a histogram bins exact pixel values)
    bf16_features = False

    def observe(self, x: torch.Tensor) -> None:
        """Accumulate the fit's statistics over a float batch ``[B, 3, S, S]`` of normal frames."""
        raise NotImplementedError

    def fit_observed(self, sync: Callable[[torch.Tensor], torch.Tensor] = lambda t: t) -> None:
        """Fit from everything observed; ``sync`` sums a statistic over processes (DDP)."""
        raise NotImplementedError

    def frame_errors(self, x: torch.Tensor) -> torch.Tensor:
        """float ``[B, 3, S, S]`` -> ``[B]`` per-frame errors (higher = more anomalous)."""
        raise NotImplementedError

    def anomaly_map(self, x: torch.Tensor) -> torch.Tensor | None:
        """float ``[B, 3, S, S]`` -> ``[B, h, w]`` per-position anomaly (higher = more
        anomalous) for the dashboard, or None when the model has no spatial score."""
        return None

    @torch.no_grad()
    def fit(self, frames, batch_size: int = 64) -> None:
        """Fit on a FrameSet of normal frames in one pass (outside Lightning: tests, notebooks)."""
        device = next(self.parameters()).device
        for batch in DataLoader(frames, batch_size=batch_size, shuffle=False):
            self.observe(batch["image"].to(device))
        self.fit_observed()

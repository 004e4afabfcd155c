"""Per-position features of a tapped backbone: the layers' maps brought onto one grid.

padim and patchcore score each position of a frame, so both need every tapped layer at the
resolution of the finest one, stacked along channels. The backbone's layers differ in stride
(backbones.py), so the coarser maps are upsampled; which interpolation is each model's
(PaDiM repeats a coarse cell over the fine cells it covers, PatchCore interpolates).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def on_finest_grid(maps: dict[str, torch.Tensor], layers: list[str], mode: str) -> torch.Tensor:
    """{layer: [B, C_l, h_l, w_l]} -> [B, sum C_l, h, w] on the largest map's grid, stacked in
    ``layers`` order."""
    size = max((maps[name].shape[-2:] for name in layers), key=lambda s: s[0] * s[1])
    extra = {"align_corners": False} if mode == "bilinear" else {}
    return torch.cat([maps[name] if maps[name].shape[-2:] == size
                      else F.interpolate(maps[name], size=tuple(size), mode=mode, **extra)
                      for name in layers], 1)


@torch.no_grad()
def grid_size(backbone: nn.Module, input_size: int) -> tuple[int, int]:
    """(h, w) of the finest tapped layer at ``input_size``: the shape the fitted statistics
    take, known before any frame is seen (strides round up, so a probe is the safe answer)."""
    maps = backbone(torch.zeros(1, 3, input_size, input_size))
    h, w = max((m.shape[-2:] for m in maps.values()), key=lambda s: s[0] * s[1])
    return int(h), int(w)

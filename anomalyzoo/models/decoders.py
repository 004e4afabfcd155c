"""Decoders: the mirror of an encoder, with a skip style at each joined level."""
from __future__ import annotations

import torch
from torch import nn

from anomalyzoo.models.blocks import stage_body
from anomalyzoo.registry import DECODERS, SKIPS


def up_conv(c_in: int, c_out: int) -> nn.Sequential:
    # Nearest upsample + 3x3 conv avoids the checkerboard artefacts of
    # transposed convs, which would themselves look like texture anomalies.
    return nn.Sequential(nn.Upsample(scale_factor=2, mode="nearest"),
                         nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


@DECODERS.register("conv_stages")
class ConvStageDecoder(nn.Module):
    """Mirrors ``ConvStageEncoder``: deepest stage first, upsampling by 2 each stage.

    ``skip_levels`` counts the shallowest encoder stages joined to their
    mirrored decoder stage (0 = none; depth - 1 = every stage above the
    bottleneck stage). The bottleneck stage itself is never skipped, so the
    code is always on the path.
    """

    def __init__(self, widths: list[int], out_channels: int = 3, units: int = 1,
                 unit: str = "residual", latent_channels: int = 64, skip: str = "residual",
                 skip_levels: int | None = None):
        super().__init__()
        depth = len(widths)
        self.skip_levels = depth - 1 if skip_levels is None else skip_levels
        if not 0 <= self.skip_levels <= depth - 1:
            raise ValueError(f"skip_levels must be in [0, {depth - 1}], got {skip_levels}")
        skip_cls = SKIPS.get(skip)
        self.from_code = nn.Sequential(nn.Conv2d(latent_channels, widths[-1], 1, bias=False),
                                       nn.BatchNorm2d(widths[-1]), nn.ReLU(inplace=True))
        self.stages = nn.ModuleList()
        self.skips = nn.ModuleDict()
        for i in reversed(range(depth)):
            c_out = widths[i - 1] if i > 0 else widths[0]
            self.stages.append(nn.Sequential(stage_body(unit, widths[i], units),
                                             up_conv(widths[i], c_out)))
            if i < self.skip_levels:
                self.skips[str(i)] = skip_cls(widths[i])
        self.head = nn.Conv2d(widths[0], out_channels, 3, padding=1)

    def forward(self, feats: list[torch.Tensor], code: torch.Tensor) -> torch.Tensor:
        x = self.from_code(code)
        for stage, i in zip(self.stages, reversed(range(len(feats)))):
            if str(i) in self.skips:
                x = self.skips[str(i)](x, feats[i])
            x = stage(x)
        return torch.sigmoid(self.head(x))

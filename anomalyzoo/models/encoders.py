"""Encoders: images -> a list of feature maps, shallowest first, plus the code."""
from __future__ import annotations

from torch import nn

from anomalyzoo.models.blocks import UNITS, conv_bn_relu, stage_body
from anomalyzoo.registry import ENCODERS


def stage_widths(width: int, depth: int, max_width: int = 512) -> list[int]:
    return [min(width * 2 ** i, max_width) for i in range(depth)]


@ENCODERS.register("conv_stages")
class ConvStageEncoder(nn.Module):
    """``depth`` stages, each a stride-2 conv then ``units`` residual/plain units.

    Stage i runs at input_size / 2**(i+1) with width * 2**i channels. The
    returned features are the stage outputs (the long-skip sources); ``code``
    is the bottleneck after a 1x1 projection to ``latent_channels``.
    """

    def __init__(self, in_channels: int = 3, width: int = 16, depth: int = 4,
                 units: int = 1, unit: str = "residual", latent_channels: int = 64):
        super().__init__()
        if unit not in UNITS:
            raise ValueError(f"unknown unit '{unit}'; available: {', '.join(UNITS)}")
        widths = stage_widths(width, depth)
        self.widths = widths
        self.stages = nn.ModuleList()
        c_prev = in_channels
        for c in widths:
            self.stages.append(nn.Sequential(conv_bn_relu(c_prev, c, stride=2),
                                             stage_body(unit, c, units)))
            c_prev = c
        self.to_code = nn.Sequential(nn.Conv2d(c_prev, latent_channels, 1, bias=False),
                                     nn.BatchNorm2d(latent_channels), nn.ReLU(inplace=True))

    def forward(self, x):
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats, self.to_code(x)

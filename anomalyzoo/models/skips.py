"""Skip styles: how an encoder feature joins the mirrored decoder feature.

- ``residual``: the paper's Eq. 1, Y_L = X_l + f_L(X_L) -- an element-wise add.
- ``concat``: U-Net, concatenate then a 1x1 conv back to the decoder width.
- ``none``: no long skip; the code must carry everything.
"""
from __future__ import annotations

import torch
from torch import nn

from anomalyzoo.registry import SKIPS


@SKIPS.register("residual")
class ResidualSkip(nn.Module):
    def __init__(self, channels: int):
        super().__init__()

    def forward(self, decoder_x, encoder_x):
        return decoder_x + encoder_x


@SKIPS.register("concat")
class ConcatSkip(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.merge = nn.Sequential(nn.Conv2d(2 * channels, channels, 1, bias=False),
                                   nn.BatchNorm2d(channels), nn.ReLU(inplace=True))

    def forward(self, decoder_x, encoder_x):
        return self.merge(torch.cat([decoder_x, encoder_x], dim=1))


@SKIPS.register("none")
class NoSkip(nn.Module):
    def __init__(self, channels: int):
        super().__init__()

    def forward(self, decoder_x, encoder_x):
        return decoder_x

"""Building blocks shared by the convolutional autoencoders."""
from __future__ import annotations

from torch import nn


def conv_bn_relu(c_in: int, c_out: int, stride: int = 1, relu: bool = True) -> nn.Sequential:
    layers = [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
              nn.BatchNorm2d(c_out)]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class ResidualUnit(nn.Module):
    """The paper's residual unit: three conv+BN(+ReLU) layers F and H(x) = F(x) + x.

    The last conv has no ReLU before the addition (He et al. 2016); the sum is
    then passed through ReLU, so the unit can collapse to identity when F = 0.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.f = nn.Sequential(conv_bn_relu(channels, channels),
                               conv_bn_relu(channels, channels),
                               conv_bn_relu(channels, channels, relu=False))
        self.act = nn.ReLU(inplace=True)

    def forward(self, x):
        return self.act(self.f(x) + x)


class PlainUnit(nn.Module):
    """Two conv+BN+ReLU layers with no shortcut: the classic Conv-AE stage body."""

    def __init__(self, channels: int):
        super().__init__()
        self.f = nn.Sequential(conv_bn_relu(channels, channels), conv_bn_relu(channels, channels))

    def forward(self, x):
        return self.f(x)


UNITS = {"residual": ResidualUnit, "plain": PlainUnit}


def stage_body(unit: str, channels: int, n_units: int) -> nn.Sequential:
    return nn.Sequential(*[UNITS[unit](channels) for _ in range(n_units)])

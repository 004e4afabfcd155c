"""Reconstruction losses for training (``loss=<name>``), each -> a scalar.

The per-frame anomaly *score* is a separate choice (anomalyzoo/scores.py), so
a model trained with one loss can be scored several ways.
"""
from __future__ import annotations

import torch

from anomalyzoo.registry import LOSSES
from anomalyzoo.scores import ssim


def per_image_mse(recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return (recon.float() - target.float()).pow(2).flatten(1).mean(1)


@LOSSES.register("rmse")
def rmse_loss(recon, target):
    """The paper's criterion: RMSE per image, averaged over the batch."""
    return per_image_mse(recon, target).clamp_min(1e-12).sqrt().mean()


@LOSSES.register("mse")
def mse_loss(recon, target):
    return per_image_mse(recon, target).mean()


@LOSSES.register("l1")
def l1_loss(recon, target):
    return (recon.float() - target.float()).abs().mean()


@LOSSES.register("ssim")
def ssim_loss(recon, target):
    """1 - SSIM (torchmetrics' definition, scores.ssim), on images in [0, 1]."""
    return 1.0 - ssim(recon, target).mean()


class WeightedLoss:
    """sum_i w_i * loss_i, e.g. ``{mse: 1.0, ssim: 0.5}``."""

    def __init__(self, weights: dict[str, float]):
        if not weights:
            raise ValueError("loss=weighted needs at least one term in loss.terms")
        self.terms = [(LOSSES.get(name), float(w)) for name, w in weights.items()]

    def __call__(self, recon, target):
        return sum(w * fn(recon, target) for fn, w in self.terms)


LOSSES.register("weighted")(WeightedLoss)


def build_loss(cfg) -> callable:
    """``cfg`` is the ``loss`` config node: ``{name, terms?}``."""
    if cfg.name == "weighted":
        return WeightedLoss(dict(cfg.terms))
    return LOSSES.get(cfg.name)

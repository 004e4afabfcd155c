"""Per-frame anomaly errors (``score=<name>``): (recon, target) -> one value per frame.

Errors are reported in grey levels (x255) where that is meaningful, so a
fitted threshold reads like the paper's theta = 48 / 65 rather than an opaque
normalised number.
"""
from __future__ import annotations

import functools
import inspect

import torch
import torch.nn.functional as F
from omegaconf import OmegaConf
from torchmetrics.functional.image import structural_similarity_index_measure as ssim_fn

from anomalyzoo.ranges import check_ranges
from anomalyzoo.registry import SCORES

GREY = 255.0


def _diff(recon, target):
    return recon.float() - target.float()


@SCORES.register("rmse")
def rmse_score(recon, target, **_):
    """The paper's score: per-frame RMSE, in grey levels."""
    return _diff(recon, target).pow(2).flatten(1).mean(1).sqrt() * GREY


@SCORES.register("mse")
def mse_score(recon, target, **_):
    return _diff(recon, target).pow(2).flatten(1).mean(1) * GREY ** 2


@SCORES.register("l1")
def l1_score(recon, target, **_):
    return _diff(recon, target).abs().flatten(1).mean(1) * GREY


@SCORES.register("ssim")
def ssim_score(recon, target, **_):
    """SSIM distance 1 - SSIM per frame (torchmetrics); sees local structure."""
    s = ssim_fn(recon.float(), target.float(), data_range=1.0, reduction="none")
    return 1.0 - s


@SCORES.register("patch_max")
def patch_max_score(recon, target, patch: int = 16, **_):
    """Max over non-overlapping patches of the patch RMSE, in grey levels.

    A small beginning bleed barely moves the global RMSE but dominates the
    one patch it sits in.
    """
    err = _diff(recon, target).pow(2).mean(1, keepdim=True)
    patch = min(patch, err.shape[-1])
    return F.avg_pool2d(err, patch, stride=patch).flatten(1).amax(1).sqrt() * GREY


def _detail(images) -> torch.Tensor:
    """Mean absolute horizontal + vertical luma difference per frame, in grey levels."""
    w = images.new_tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
    luma = (images.float() * w).sum(1)
    dx = (luma[..., :, 1:] - luma[..., :, :-1]).abs().flatten(1).mean(1)
    dy = (luma[..., 1:, :] - luma[..., :-1, :]).abs().flatten(1).mean(1)
    return (dx + dy) * GREY


@SCORES.register("detail_ratio")
def detail_ratio_score(recon, target, eps: float = 0.5, **_):
    """How much of the input's fine detail the reconstruction keeps: detail(recon) / detail(input).

    An autoencoder trained on textured tissue blurs it, so normal frames sit at a
    stable ratio below 1. Anomalies that smooth the image (smoke, defocus, a
    camera pulled into the trocar) are reproduced whole and push the ratio *up*
    although they push RMSE *down*; unfamiliar detail (glints, a new instrument)
    pushes it down. Being a ratio, it does not follow each video's texture level
    the way RMSE does. ``eps`` (grey levels) keeps a flat frame finite.
    """
    return (_detail(recon) + eps) / (_detail(target) + eps)


def error_map(recon, target) -> torch.Tensor:
    """Per-pixel RMSE over channels, [B, 1, H, W] in [0, 1], for visualisation."""
    return _diff(recon, target).pow(2).mean(1, keepdim=True).sqrt()


def build_score(cfg):
    """``cfg`` is the ``score`` config node: ``{name, **kwargs}``.

    A ``functools.partial`` of the module-level function, not a closure, so the
    system that holds it pickles (``trainer.strategy=ddp_spawn`` sends it to each
    rank). The kwargs become plain containers for the same reason.
    """
    fn = SCORES.get(cfg.name)
    node = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)
    # the score settings of a stored run or export come from a file, not through tasks.run
    check_ranges({"score": node})
    kwargs = {k: v for k, v in node.items() if k != "name"}
    return functools.partial(fn, **kwargs)


def _same(default, value) -> bool:
    """``eps=1`` and ``eps=1.0`` are the same setting; bools are not numbers here."""
    numbers = (int, float)
    if (isinstance(default, numbers) and isinstance(value, numbers)
            and not isinstance(default, bool) and not isinstance(value, bool)):
        return float(default) == float(value)
    return default is not inspect.Parameter.empty and default == value


def score_key(score_cfg) -> str:
    """``rmse`` or ``patch_max[patch=8]``: the score name plus the kwargs that differ from the
    function's defaults, so ``score=patch_max`` finds the stored default ``patch_max`` errors."""
    defaults = {name: p.default for name, p in
                inspect.signature(SCORES.get(score_cfg.name)).parameters.items()}
    extra = {k: v for k, v in score_cfg.items() if k != "name" and not _same(defaults.get(k), v)}
    if not extra:
        return str(score_cfg.name)
    settings = ",".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in sorted(extra.items()))
    return f"{score_cfg.name}[{settings}]"

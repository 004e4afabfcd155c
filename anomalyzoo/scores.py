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


@SCORES.register("psnr")
def psnr_score(recon, target, **_):
    """Negative PSNR in dB, -10 log10(1 / MSE) on [0, 1] images: frame prediction's score (Liu
    et al., CVPR 2018), higher = more anomalous. A monotone map of MSE, so it ranks frames as
    MSE does; it reads in the unit video anomaly detection reports."""
    mse = _diff(recon, target).pow(2).flatten(1).mean(1)
    return 10.0 * torch.log10(mse.clamp_min(1e-10))


@functools.lru_cache(maxsize=16)
def _gauss_blur_matrix(n: int, device: torch.device, size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """[n, n] matrix M with M @ v = v reflect-padded by size // 2 and filtered by torchmetrics'
    normalised Gaussian (its SSIM window): an 11-tap blur as one matrix product."""
    if n <= size // 2:  # reflection needs more pixels than the padding, as F.pad's does
        raise ValueError(f"ssim needs images of at least {size // 2 + 1} px a side, got {n}")
    taps = torch.arange((1 - size) / 2, (1 + size) / 2, 1, dtype=torch.float64)
    gauss = torch.exp(-((taps / sigma) ** 2) / 2)
    gauss /= gauss.sum()
    source = torch.arange(n)[:, None] + torch.arange(size)[None, :] - size // 2  # [n, size]
    source = source.abs()                                                       # reflect at 0
    source = torch.where(source > n - 1, 2 * (n - 1) - source, source)          # and at n-1
    m = torch.zeros(n, n, dtype=torch.float64)
    m.scatter_add_(1, source, gauss.expand(n, size).clone())
    return m.to(device, torch.float32)


def ssim(recon, target) -> torch.Tensor:
    """Per-frame SSIM of images in [0, 1], [B, C, H, W] -> [B]: torchmetrics' definition
    (11-tap Gaussian window, sigma 1.5, reflect padding, k1 0.01, k2 0.03, the mean over
    the whole map; tests/models/test_models.py checks it against torchmetrics to 1e-5). The
    window runs as two matrix products instead of a grouped 11x11 convolution, which on CPU
    is the slow op of a test stage that scores every frame with every score."""
    with torch.autocast(recon.device.type, enabled=False):  # the window's sums in fp32
        return _ssim(recon.float(), target.float())


def _ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    rows = _gauss_blur_matrix(x.shape[-2], x.device)
    cols = _gauss_blur_matrix(x.shape[-1], x.device)
    mx, my, xx, yy, xy = rows @ torch.stack((x, y, x * x, y * y, x * y)) @ cols.T
    mxx, myy, mxy = mx * mx, my * my, mx * my
    var_x, var_y = (xx - mxx).clamp(min=0), (yy - myy).clamp(min=0)
    s = ((2 * mxy + c1) * (2 * (xy - mxy) + c2)) / ((mxx + myy + c1) * (var_x + var_y + c2))
    return s.flatten(1).mean(1)


@SCORES.register("ssim")
def ssim_score(recon, target, **_):
    """SSIM distance 1 - SSIM per frame; sees local structure."""
    return 1.0 - ssim(recon, target)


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
    fn = SCORES.get(cfg.name, key="score.name")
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

"""Batch inference: reconstruct a FrameSet and compute every per-frame score at once.

All built-in scores are computed in one pass and stored with the run, so a
model trained once can be re-evaluated with another ``score=`` or
``threshold=`` without touching the network again.
"""
from __future__ import annotations

import contextlib

import numpy as np
import torch
from torch.utils.data import DataLoader

from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.registry import SCORES


def autocast_context(device: torch.device, precision: str):
    if precision.startswith("bf16"):
        return torch.autocast(device.type, dtype=torch.bfloat16)
    if precision.startswith("16"):
        return torch.autocast(device.type, dtype=torch.float16)
    return contextlib.nullcontext()


@torch.no_grad()
def compute_errors(system, frames: FrameSet, *, batch_size: int = 64,
                   precision: str = "32-true", score_fns: dict | None = None) -> dict[str, np.ndarray]:
    """-> {score name: float64 [N]} for every registered score (or ``score_fns``)."""
    score_fns = score_fns or {name: SCORES.get(name) for name in SCORES.list()}
    system.eval()
    device = next(system.parameters()).device
    out = {name: [] for name in score_fns}
    loader = DataLoader(frames, batch_size=batch_size, shuffle=False)
    for batch in loader:
        x = batch["image"].to(device)
        frame_errors = getattr(system.net, "frame_errors", None)
        if frame_errors is not None:
            # A model that is not a reconstructor (e.g. colorhist) defines its own
            # per-frame error; every score key then holds that one error.
            err = frame_errors(x).double().cpu()
            for name in score_fns:
                out[name].append(err)
            continue
        with autocast_context(device, precision):
            recon = system(x)
        recon = recon.float()
        for name, fn in score_fns.items():
            out[name].append(fn(recon, x).double().cpu())
    return {name: (torch.cat(v).numpy() if v else np.zeros(0)) for name, v in out.items()}


@torch.no_grad()
def reconstruct(system, images: torch.Tensor, precision: str = "32-true") -> torch.Tensor:
    system.eval()
    device = next(system.parameters()).device
    with autocast_context(device, precision):
        return system(images.to(device)).float().cpu()

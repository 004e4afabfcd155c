"""The one inference stack: precision -> inference path -> predictor -> per-frame scores.

The test stage, re-scoring, TensorBoard grids, export and the stream all run a
network through an ``infer_paths`` predictor and score frames with
``score_batch``. The precision a run was evaluated at picks its path in one
place (``infer_paths.precision_path``), so the stream's ``infer.path=auto`` runs
the same code as the test stage did (``bf16-mixed`` -> ``bf16``, ``32-true`` -> fp32).

All built-in scores are computed in one pass and stored with the run, so a
model trained once can be re-evaluated with another ``score=`` or
``threshold=`` without touching the network again.
"""
from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import DataLoader

from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.engine.infer_paths import Predictor
from anomalyzoo.registry import SCORES


def score_batch(predict: Predictor, x: torch.Tensor, score_fns: dict) -> dict[str, torch.Tensor]:
    """float ``[B, 3, S, S]`` -> {score name: float64 [B]}; every task scores frames with this."""
    return score_reconstruction(predict(x), x, score_fns)


def score_reconstruction(recon: torch.Tensor, x: torch.Tensor,
                         score_fns: dict) -> dict[str, torch.Tensor]:
    """The per-frame scores of a reconstruction (for callers that also show it, e.g. the stream)."""
    return {name: fn(recon, x).double() for name, fn in score_fns.items()}


@torch.no_grad()
def compute_errors(system, frames: FrameSet, *, batch_size: int = 64,
                   precision: str = "32-true", score_fns: dict | None = None) -> dict[str, np.ndarray]:
    """-> {score name: float64 [N]} for every registered score (or ``score_fns``)."""
    score_fns = score_fns or {name: SCORES.get(name) for name in SCORES.list()}
    system.eval()
    score = system.batch_scorer(precision, score_fns)
    out = {name: [] for name in score_fns}
    for batch in DataLoader(frames, batch_size=batch_size, shuffle=False):
        for name, v in score(batch["image"]).items():
            out[name].append(v)
    return {name: (torch.cat(v).numpy() if v else np.zeros(0)) for name, v in out.items()}

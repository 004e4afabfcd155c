"""TensorBoard extras beyond Lightning's scalars: reconstruction grids and hparams
with final metrics."""
from __future__ import annotations

import numpy as np
import torch
from lightning.pytorch.loggers import TensorBoardLogger

from anomalyzoo.data.clips import last_frame
from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.report.bootstrap import CI_METRICS
from anomalyzoo.scores import error_map
from anomalyzoo.vocabulary import NORMAL


def sample_indices(frames: FrameSet, per_type: int = 4) -> dict[str, np.ndarray]:
    """Evenly spaced test frames for each type (normal included)."""
    out = {}
    for t in sorted(set(frames.types.tolist())):
        idx = np.flatnonzero(frames.types == t)
        out[t] = idx[np.linspace(0, len(idx) - 1, min(per_type, len(idx))).astype(int)]
    return out


def reconstruction_grid(predict, frames: FrameSet, idx: np.ndarray) -> torch.Tensor:
    """Rows of [input | reconstruction | error map], as one CHW image in [0, 1].
    ``predict`` maps a float batch to its reconstruction (the run's inference path); for a
    clip, the input shown is its last frame, which a frame predictor predicted."""
    clips = torch.stack([frames[int(i)]["image"] for i in idx])
    recon, x = predict(clips), last_frame(clips)
    err = error_map(recon, x)
    err = (err / err.amax().clamp_min(1e-6)).expand(-1, 3, -1, -1)  # per-grid contrast
    rows = torch.cat([x, recon, err], dim=3)  # side by side
    return torch.cat(list(rows), dim=1).clamp(0, 1)


def log_grids(writer, predict, frames: FrameSet, step: int = 0) -> None:
    for t, idx in sample_indices(frames).items():
        tag = "normal" if t == NORMAL else t
        writer.add_image(f"reconstruction/{tag}", reconstruction_grid(predict, frames, idx), step)


def log_hparams(logger: TensorBoardLogger, params: dict, metrics: dict) -> None:
    """The run's parameters with its final metrics, in TensorBoard's HPARAMS tab
    (the Lightning logger flattens and stringifies the parameters itself)."""
    finals = {f"hparam/{k}": float(metrics[k]) for k in CI_METRICS if metrics.get(k) is not None}
    logger.log_hyperparams(params, finals)

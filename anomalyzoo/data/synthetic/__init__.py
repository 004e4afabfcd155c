"""A synthetic endoscopic video generator standing in for Cholec80 and SARAS.

``generate("cholec80" | "saras", root, **params)`` writes a dataset in that
dataset's own on-disk layout, with procedurally rendered laparoscopic video
(tissue, vessels, wet highlights, moving instruments, the scope's circular
field stop) and labelled anomaly spans in ``anomalies.csv``.
"""
from __future__ import annotations

from pathlib import Path

from .params import DEFAULTS, SUPPORTED_TYPES, resolve
from .writer import write_dataset

__all__ = ["generate", "DEFAULTS", "SUPPORTED_TYPES"]


def generate(layout: str, root: str | Path, **params) -> Path:
    """Write a synthetic dataset with ``layout`` at ``root`` and return ``root``.

    Parameters (all optional; see ``DEFAULTS[layout]``): seed, width, height,
    fps, intensity (1.0 realistic/subtle, 0.5 subtler, 2.0 obvious),
    normal_videos, test_videos, frames (per normal video), test_frames,
    types (anomaly types to include), workers (processes; default: all cores).
    Raises AnomalyzooError for an unknown layout or parameter, a bad value,
    or a non-empty ``root``. Same parameters give identical files.
    """
    return write_dataset(layout, Path(root), resolve(layout, params))

"""A synthetic endoscopic video generator standing in for Cholec80 and SARAS.

``generate("cholec80" | "saras", root, **params)`` writes a dataset in that
dataset's own on-disk layout, with procedurally rendered laparoscopic video
(tissue, vessels, wet highlights, moving instruments, the scope's circular
field stop) and labelled anomaly spans in ``anomalies.csv``.
"""
from __future__ import annotations

from pathlib import Path

from .params import DEFAULTS, SUPPORTED_TYPES, resolve

__all__ = ["generate", "DEFAULTS", "SUPPORTED_TYPES", "GENERATOR_VERSION"]

# Enters the cache key of a synthetic copy (data/sources/roots.py): bump it with every
# change to what the generator renders, so an old copy is never mistaken for a new one.
# 2: smoke is a veil of the scene's own scattered light (it was white compositing);
#    camera_out shows the operating room between the two trocar transits; each anomaly
#    span draws its randomness from its own stream.
# 3: bleeding's pool size is drawn per event (3-44 % of the view at its peak, was
#    1-7 %) and the pool is opaque past its rim; the other types render as in 2.
# 4: a sixth type, out_of_body (the room or a slide, in focus); the sparse schedule and long
#    calibration videos for the long protocol; the other types render as in 3.
# 5: out_of_body's view is composed of real photographs (photos.py: a backdrop and one to
#    three insets from scikit-image's bundled files), not drawn; the other types render as in 4.
GENERATOR_VERSION = 5


def generate(layout: str, root: str | Path, **params) -> Path:
    """Write a synthetic dataset with ``layout`` at ``root`` and return ``root``.

    Parameters (all optional; see ``DEFAULTS[layout]``): seed, width, height,
    fps, intensity (1.0 realistic/subtle, 0.5 subtler, 2.0 obvious),
    normal_videos, test_videos, frames (per normal video), test_frames,
    calib_videos and calib_frames (the last normal videos, longer), schedule ("dense"
    or "sparse"), gap_s and durations_s (sparse events), types (anomaly types to
    include), workers (processes; default: all cores).
    Raises AnomalyzooError for an unknown layout or parameter, a bad value,
    or a non-empty ``root``. Same parameters give identical files.
    """
    from .writer import write_dataset  # cv2 and the renderer: only when rendering

    return write_dataset(layout, Path(root), resolve(layout, params))

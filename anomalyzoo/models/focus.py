"""``model=focus``: a frame's anomaly is how far its native focus has fallen.

Blur and defocus take away the finest detail, which the resize to the model's input
(64 or 128 px) averages away as well: a 1080p frame seen at 64 px looks as sharp blurred as
not. The frame cache therefore measures each frame's focus before the resize, at its native
size (data/preprocess.focus_measure: the variance of the Laplacian of the luma), and keeps it
beside the frame (data/cache.py); this model scores a frame by that measure alone, ignoring
its pixels: ``error = ln((1 + MAX_FOCUS) / (1 + focus))``, which rises as focus falls, from 0
(the sharpest an 8-bit frame can be) to 13.9 (a flat frame: the +1, one grey level², keeps it
finite). Errors are >= 0, as every threshold policy expects.

There is nothing to learn: the fitting epoch only counts the normal frames, and the run's
threshold policy is fitted on the calibration errors, as for every model (one-sided:
``threshold=single`` in conf/model/focus.yaml, since only a loss of focus is the anomaly). As a member of
``model=fused`` its error becomes a robust z on the calibration normals like any member's.

What reads the measure says so with ``reads_focus``: the fitting epoch's batches carry the
measures of the fit split (engine/train.py, engine/system.py), the test stage hands them to
the predictor (deploy/predictor.compute_errors), and the stream from a run directory measures
each decoded frame in its reader thread (stream/source.FrameReader). An ONNX graph takes the
pixels only, so ``task=export`` and ``infer.path=onnx`` refuse such a model with one line.
"""
from __future__ import annotations

import math

import torch
from omegaconf import DictConfig

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.registry import MODELS

# the 3x3 Laplacian of 8-bit luma lies in [-1020, 1020], so its variance is at most 1020²
MAX_FOCUS = 1020.0 ** 2
NO_FOCUS = ("model=focus scores each frame's native focus measure, and none was given with "
            "these frames")


def reads_focus(net) -> bool:
    """Whether ``net``'s errors need the frames' native focus (``focus=`` beside the pixels)."""
    return bool(getattr(net, "reads_focus", False))


def model_reads_focus(name: str) -> bool:
    """Whether the model registered as ``name`` reads the native focus, known without building
    it: its builder says so (``reads_focus``, as ``build_focus`` below; a plugin's may too)."""
    return name in MODELS and bool(getattr(MODELS.get(name), "reads_focus", False))


def focus_error(focus: torch.Tensor) -> torch.Tensor:
    """Native focus ``[B]`` (grey levels², in [0, MAX_FOCUS]) -> error ``[B]`` >= 0: higher as
    focus falls."""
    focus = focus.double().clamp(0, MAX_FOCUS)
    return (math.log1p(MAX_FOCUS) - torch.log1p(focus)).float()


class NativeFocusScorer(FrameScorer):
    name = "focus"
    reads_focus = True

    def __init__(self):
        super().__init__()
        self.register_buffer("observed", torch.zeros((), dtype=torch.float64))

    def observe(self, x, focus=None):
        self.observed += len(x)

    def fit_observed(self, sync=lambda t: t):
        if float(sync(self.observed.clone())) < 1:
            raise AnomalyzooError("model=focus observed no normal frames", key="data.splits.train")

    def frame_errors(self, x, focus=None):
        if focus is None:
            raise AnomalyzooError(NO_FOCUS, key="model")
        if len(focus) != len(x):
            raise ValueError(f"{len(focus)} focus measures for {len(x)} frames")
        return focus_error(torch.as_tensor(focus, device=x.device))

    @torch.no_grad()
    def fit(self, frames, batch_size: int = 64) -> None:
        self.observed.fill_(len(frames))  # the pixels are never read
        self.fit_observed()


@MODELS.register("focus")
def build_focus(cfg: DictConfig) -> NativeFocusScorer:
    return NativeFocusScorer()


build_focus.reads_focus = True  # model_reads_focus: a fused fit checks its members by name

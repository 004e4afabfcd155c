"""The one entry to inference: ``predictor(model, precision, infer_path, score_fns)``.

The test stage (engine/tasks.py), re-scoring, TensorBoard grids, the stream
(stream/task.py) and its measuring ``auto`` (stream/auto_path.py) all score frames
through a Predictor, so ``infer.path`` means the same in each of them:

- a named path runs as named, in the test stage as in the stream;
- ``auto`` here is the reference path of the run's precision (``precision_path``:
  ``32-true`` -> eager, ``bf16-mixed`` -> bf16, cuda_* on a GPU), what the test stage
  runs and what the stream's measuring auto checks its choice against. A version-1
  export, whose network only ONNX Runtime can run, takes ``onnx``.

A Predictor scores both model kinds (models/protocols.py): a Reconstructor runs on the
path and every score function compares its reconstruction with the input; a
FrameScorer gives its own per-frame error under every score key (it runs in fp32, on
its reference path only, as it was fitted).

All built-in scores are computed in one pass and stored with the run, so a model
trained once can be re-evaluated with another ``score=`` or ``threshold=`` without
touching the network again.
"""
from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from anomalyzoo.data.preprocess import to_input
from anomalyzoo.deploy.paths import (Artifacts, INFER_PATHS, Reconstruct, precision_path,
                                     require_onnxruntime_for_v1)
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.registry import SCORES

AUTO = "auto"
ScoreFns = dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]]


@dataclass(frozen=True)
class Scored:
    """A batch's per-frame errors under each score key, and what the model reconstructed."""

    errors: dict[str, np.ndarray]      # score key -> float64 [B]
    recon: torch.Tensor | None         # float [B, 3, S, S] in [0, 1]; None for a FrameScorer


class Predictor:
    """Frames in, per-frame errors out, on one concrete inference path (``path``)."""

    def __init__(self, path: str, score_fns: ScoreFns, reconstruct: Reconstruct | None = None,
                 frame_errors: Callable[[torch.Tensor], torch.Tensor] | None = None):
        self.path, self.score_fns = path, score_fns
        self._reconstruct, self._frame_errors = reconstruct, frame_errors

    def __call__(self, x: torch.Tensor) -> Scored:
        """float ``[B, 3, S, S]`` in [0, 1] -> Scored."""
        if self._frame_errors is not None:
            err = self._frame_errors(x).double().cpu().numpy()
            return Scored({name: err for name in self.score_fns}, None)
        recon = self._reconstruct(x)
        return Scored({name: fn(recon, x).double().numpy() for name, fn in self.score_fns.items()},
                      recon)

    def images(self, images: np.ndarray) -> Scored:
        """uint8 RGB ``[B, S, S, 3]``, already preprocessed (data/preprocess.py) -> Scored."""
        return self(to_input(images))

    def warm_up(self, image_size: int, batch_sizes) -> None:
        """Run once at each batch size, so compilation and allocation happen before timing."""
        for n in sorted(set(batch_sizes)):
            self.images(np.zeros((n, image_size, image_size, 3), np.uint8))


def machine_device() -> str:
    """Where a loaded run or export runs when nothing says otherwise: a GPU when there is one."""
    return "cuda" if torch.cuda.is_available() else "cpu"


def _device_type(net: nn.Module | None) -> str:
    """Where a path would run the network: its own device when it sits on an accelerator (a
    system after training on a GPU), else ``machine_device``."""
    tensor = None
    if net is not None:
        tensor = next(iter(net.parameters()), None)
        tensor = tensor if tensor is not None else next(iter(net.buffers()), None)
    if tensor is not None and tensor.device.type != "cpu":
        return tensor.device.type
    return machine_device()


def concrete_path(infer_path: str, precision: str, device_type: str = "cpu",
                  onnx_only: bool = False) -> str:
    """The path ``infer_path`` names: ``auto`` -> the precision's reference path (``onnx`` for a
    version-1 export); any other name checked against the registered paths and kept."""
    if infer_path != AUTO:
        if infer_path not in INFER_PATHS:
            raise AnomalyzooError(f"unknown inference path {infer_path!r}; available: auto, "
                                  f"{', '.join(INFER_PATHS.list())}", key="infer.path")
        return infer_path
    if onnx_only:
        require_onnxruntime_for_v1(importlib.util.find_spec("onnxruntime") is not None)
        return "onnx"
    return precision_path(precision, device_type)


def predictor(model: nn.Module | Artifacts, precision: str, infer_path: str = AUTO,
              score_fns: ScoreFns | None = None, device_type: str | None = None) -> Predictor:
    """A Predictor for a network or an export's Artifacts, at the Lightning ``precision`` the
    run was evaluated at; ``score_fns`` defaults to every registered score. ``device_type``
    ("cpu", "cuda") is where ``auto``'s reference path runs; None: see ``_device_type``."""
    art = model if isinstance(model, Artifacts) else Artifacts(model)
    score_fns = score_fns or {name: SCORES.get(name) for name in SCORES.list()}
    device_type = device_type or _device_type(art.net)
    if art.threads:
        torch.set_num_threads(int(art.threads))
    if isinstance(art.net, FrameScorer):
        return _frame_scorer(art.net, infer_path, score_fns, device_type)
    path = concrete_path(infer_path, precision, device_type, art.onnx_only)
    return Predictor(path, score_fns, reconstruct=INFER_PATHS.get(path)(art))


def _frame_scorer(net, infer_path: str, score_fns: ScoreFns, device: str) -> Predictor:
    """A FrameScorer's Predictor: fp32 on its device, whatever the run's precision."""
    reference = precision_path("32-true", device)
    net = net.to(device)
    if infer_path not in (AUTO, reference):
        raise AnomalyzooError(f"a model that scores frames directly runs on its own fp32 path "
                              f"({reference}, or auto), not infer.path={infer_path}",
                              key="infer.path")

    @torch.inference_mode()
    def frame_errors(x: torch.Tensor) -> torch.Tensor:
        # features in fp32 whatever the run's precision: histograms need exact values
        with torch.autocast(device, enabled=False):
            return net.frame_errors(x.to(device).float())

    return Predictor(reference, score_fns, frame_errors=frame_errors)


def compute_errors(predict: Predictor, frames, *, batch_size: int = 64) -> dict[str, np.ndarray]:
    """A FrameSet's frames in order -> {score key: float64 [N]} for every score of ``predict``."""
    out: dict[str, list[np.ndarray]] = {name: [] for name in predict.score_fns}
    for batch in DataLoader(frames, batch_size=batch_size, shuffle=False):
        for name, v in predict(batch["image"]).errors.items():
            out[name].append(v)
    return {name: (np.concatenate(v) if v else np.zeros(0)) for name, v in out.items()}

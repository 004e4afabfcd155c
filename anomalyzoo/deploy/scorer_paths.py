"""A FrameScorer's inference paths: its fp32 torch network, or its ONNX errors graph.

A FrameScorer (models/protocols.py) gives its errors itself, fitted in fp32 on exact
feature values (colour histograms bin pixel values), so it runs in fp32 whatever the
run's precision: on its reference path (``eager``, ``cuda`` on a GPU) or on ONNX Runtime
(``onnx``: the export's graph, else one exported on first use). The reconstruction paths'
layouts and precisions (channels_last, bf16, compile ...) are not offered, and int8 is
refused (``refuse_int8``).
"""
from __future__ import annotations

from typing import Callable

import torch

from anomalyzoo.deploy.onnx import ONNX_ERRORS, ONNX_INPUT, ONNX_MAP, example_input
from anomalyzoo.deploy.paths import INT8_PATHS, Artifacts, fp32_onnx, ort_session, precision_path
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.focus import reads_focus

# float [B, 3, S, S] in [0, 1], whether the map is wanted, the frames' native focus [B] (a model
# that reads_focus, models/focus.py; else None) -> (errors [B], map [B, h, w] or None)
ScoreFrames = Callable[[torch.Tensor, bool, torch.Tensor | None],
                       tuple[torch.Tensor, torch.Tensor | None]]
ONNX = "onnx"


def refuse_int8(model_name: str, key: str = "infer.path") -> AnomalyzooError:
    """int8 is not offered for a FrameScorer: its graph's last activations are distances to
    the normal frames, so ranges calibrated on normal frames would clip exactly the large
    errors of anomalous frames, and a histogram's bin indices are not quantizable values."""
    return AnomalyzooError(f"model '{model_name}' scores frames directly: int8 would clip its "
                           f"errors to the normal frames' range; use infer.path=onnx or eager",
                           key=key)


def refuse_focus_path(infer_path: str, model_name: str, reference: str = "eager") -> None:
    """A model that reads each frame's native focus (models/focus.py) runs on its fp32 torch
    path only: an ONNX graph takes the pixels alone, and no other path is a FrameScorer's.
    One line naming ``infer.path`` for any other path."""
    torch_paths = {precision_path("32-true", device) for device in ("cpu", "cuda")}
    if infer_path != "auto" and infer_path not in torch_paths:
        raise AnomalyzooError(f"model '{model_name}' reads each frame's native focus measure, "
                              f"which only its torch path takes (an ONNX graph takes the pixels "
                              f"alone); use infer.path={reference} or auto", key="infer.path")


def scorer_paths(device: str) -> tuple[str, str]:
    """The paths a FrameScorer runs on: its fp32 reference path on ``device``, and onnx."""
    return precision_path("32-true", device), ONNX


def _torch_scorer(net, device: str, image_size: int | None) -> tuple[ScoreFrames, bool]:
    net = net.to(device)
    focused = reads_focus(net)

    @torch.inference_mode()
    def score(x: torch.Tensor, with_map: bool, focus: torch.Tensor | None = None):
        # features in fp32 whatever the run's precision: histograms need exact values
        with torch.autocast(device, enabled=False):
            x = x.to(device).float()
            errors = (net.frame_errors(x, focus) if focused else net.frame_errors(x)).float().cpu()
            amap = net.anomaly_map(x) if with_map else None
            return errors, None if amap is None else amap.float().cpu()

    has_map = (image_size is not None
               and score(torch.zeros_like(example_input(net, image_size, 1)), True,
                         torch.ones(1) if focused else None)[1] is not None)
    return score, has_map


def _onnx_scorer(art: Artifacts) -> tuple[ScoreFrames, bool]:
    session = ort_session(fp32_onnx(art), art.threads)
    names = [o.name for o in session.get_outputs()]
    if ONNX_ERRORS not in names:
        raise AnomalyzooError(f"the ONNX model has no {ONNX_ERRORS!r} output (it has {names})",
                              key="io.output")
    has_map = ONNX_MAP in names

    def score(x: torch.Tensor, with_map: bool, focus: torch.Tensor | None = None):
        wanted = [ONNX_ERRORS, ONNX_MAP] if with_map and has_map else [ONNX_ERRORS]
        out = session.run(wanted, {ONNX_INPUT: x.float().numpy()})
        return torch.from_numpy(out[0]), torch.from_numpy(out[1]) if len(out) > 1 else None

    return score, has_map


def scorer_path(art: Artifacts, infer_path: str, device: str, model_name: str
                ) -> tuple[str, ScoreFrames, bool]:
    """-> (the concrete path, its ScoreFrames, whether it gives an anomaly map) for
    ``infer_path`` (auto: the fp32 reference)."""
    reference, onnx = scorer_paths(device)
    if infer_path in INT8_PATHS:
        raise refuse_int8(model_name)
    if infer_path == onnx:
        if reads_focus(art.net):
            refuse_focus_path(infer_path, model_name, reference)
        return (onnx, *_onnx_scorer(art))
    if infer_path not in ("auto", reference):
        raise AnomalyzooError(f"a model that scores frames directly runs in fp32 on {reference} "
                              f"(its reference, or auto) or {onnx}, not infer.path={infer_path}",
                              key="infer.path")
    return (reference, *_torch_scorer(art.network(), device, art.image_size))

"""A FrameScorer's inference paths: its torch network, or its ONNX errors graph.

A FrameScorer (models/protocols.py) gives its errors itself, fitted on exact feature values
(colour histograms bin pixel values), so it runs in fp32 whatever the run's precision: on its
reference path (``eager``, ``cuda`` on a GPU), on ONNX Runtime (``onnx``: the export's graph,
else one exported on first use) or on OpenVINO (``openvino``: the same graph). A model whose
features may run in bf16 (``bf16_features``: a backbone's convolutions) is fitted and tested in
bf16 at a bf16 run precision: its reference path is then ``bf16`` (``cuda_bf16`` on a GPU: the
features under bf16 autocast, the distance in fp32), and ``openvino_bf16`` computes its graph in
bf16. The reconstruction paths' layouts (channels_last, compile ...) are not offered, and int8
is refused (``refuse_int8``).
"""
from __future__ import annotations

from typing import Callable

import torch

from anomalyzoo.deploy.onnx import ONNX_ERRORS, ONNX_INPUT, ONNX_MAP, example_input
from anomalyzoo.deploy.paths import (INT8_PATHS, Artifacts, fp32_onnx, openvino_compiled,
                                     ort_session, precision_path, require_native_bf16)
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.focus import reads_focus

# float [B, 3, S, S] in [0, 1], whether the map is wanted, the frames' native focus [B] (a model
# that reads_focus, models/focus.py; else None) -> (errors [B], map [B, h, w] or None)
ScoreFrames = Callable[[torch.Tensor, bool, torch.Tensor | None],
                       tuple[torch.Tensor, torch.Tensor | None]]
ONNX, OPENVINO, OPENVINO_BF16 = "onnx", "openvino", "openvino_bf16"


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


def runs_bf16(net, precision: str) -> bool:
    """Whether ``net`` computes its features in bf16 at the run ``precision``."""
    return bool(getattr(net, "bf16_features", False)) and precision.startswith("bf16")


def scorer_path_names(net, precision: str = "32-true", device: str = "cpu") -> tuple[str, ...]:
    """The paths a FrameScorer runs on at a run ``precision``, its reference (what the test
    stage runs) first: the fp32 reference, onnx and openvino; for a model whose features run
    in bf16 at a bf16 precision, its bf16 reference and openvino_bf16."""
    if runs_bf16(net, precision):
        return precision_path("bf16-mixed", device), OPENVINO_BF16
    return precision_path("32-true", device), ONNX, OPENVINO


def _named_paths(net, device: str) -> tuple[str, ...]:
    """Every path a FrameScorer runs on when named, whatever the run's precision."""
    both = scorer_path_names(net, "32-true", device)
    return both + (scorer_path_names(net, "bf16-mixed", device)
                   if getattr(net, "bf16_features", False) else ())


def _torch_scorer(net, device: str, image_size: int | None, bf16: bool) -> tuple[ScoreFrames, bool]:
    net = net.to(device)
    focused = reads_focus(net)

    @torch.inference_mode()
    def score(x: torch.Tensor, with_map: bool, focus: torch.Tensor | None = None):
        # features in fp32 (histograms need exact values), or under bf16 autocast for a model
        # whose features run in bf16; its distances are fp32 either way (models/gaussian.py)
        with torch.autocast(device, dtype=torch.bfloat16, enabled=bf16):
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


def _openvino_scorer(art: Artifacts, bf16: bool) -> tuple[ScoreFrames, bool]:
    if bf16:
        require_native_bf16(OPENVINO_BF16)
    compiled = openvino_compiled(fp32_onnx(art), art.threads, bf16)
    names = [o.get_any_name() for o in compiled.outputs]
    if ONNX_ERRORS not in names:
        raise AnomalyzooError(f"the ONNX model has no {ONNX_ERRORS!r} output (it has {names})",
                              key="io.output")
    request, has_map = compiled.create_infer_request(), ONNX_MAP in names

    def score(x: torch.Tensor, with_map: bool, focus: torch.Tensor | None = None):
        # share_outputs=False (the default) copies the outputs out of the request's buffers
        out = request.infer({ONNX_INPUT: x.float().numpy()})
        amap = torch.from_numpy(out[compiled.output(ONNX_MAP)]) if with_map and has_map else None
        return torch.from_numpy(out[compiled.output(ONNX_ERRORS)]), amap

    return score, has_map


def scorer_path(art: Artifacts, infer_path: str, device: str, model_name: str,
                precision: str = "32-true") -> tuple[str, ScoreFrames, bool]:
    """-> (the concrete path, its ScoreFrames, whether it gives an anomaly map) for
    ``infer_path`` (auto: the reference path at the run's ``precision``)."""
    if infer_path in INT8_PATHS:
        raise refuse_int8(model_name)
    if infer_path in (ONNX, OPENVINO, OPENVINO_BF16):  # an export's graph: no network loaded
        if reads_focus(art.net):
            refuse_focus_path(infer_path, model_name, precision_path("32-true", device))
        if infer_path == ONNX:
            return (ONNX, *_onnx_scorer(art))
        return (infer_path, *_openvino_scorer(art, bf16=infer_path == OPENVINO_BF16))
    net = art.network()
    if infer_path == "auto":
        infer_path = scorer_path_names(net, precision, device)[0]
    named = _named_paths(net, device)
    if infer_path not in named:
        raise AnomalyzooError(f"a model that scores frames directly runs on "
                              f"{', '.join(named)} (or auto), not infer.path={infer_path}",
                              key="infer.path")
    bf16 = infer_path != precision_path("32-true", device)
    return (infer_path, *_torch_scorer(net, device, art.image_size, bf16))

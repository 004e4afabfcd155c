"""A FrameScorer's inference paths: its torch network, or its ONNX errors graph.

A FrameScorer (models/protocols.py) gives its errors itself, fitted on exact feature values
(colour histograms bin pixel values), so it runs in fp32 whatever the run's precision. It
runs on the paths declared ``frame_scorer`` (deploy/paths.py) of its precision family: its
reference path (``eager``, ``cuda`` on a GPU), ONNX Runtime (``onnx``: the export's graph, else
one exported on first use) or OpenVINO (``openvino``: the same graph), each through this
module's runner for the path's library and precision. A model whose features may run in bf16
(``bf16_features``: a backbone's convolutions) is fitted and tested in bf16 at a bf16 run
precision: its paths are then the bf16 ones (``bf16``, ``cuda_bf16`` on a GPU: the features under
bf16 autocast, the distance in fp32; ``openvino_bf16`` computes its graph in bf16). The
reconstruction paths' layouts (channels_last, compile ...) are not offered, and int8 is refused
(``refuse_int8``).
"""
from __future__ import annotations

from typing import Callable

import torch

from anomalyzoo.deploy.onnx import ONNX_ERRORS, ONNX_INPUT, ONNX_MAP, example_input
from anomalyzoo.deploy.paths import (AUTO, BF16, INFER_PATHS, ONNXRUNTIME, OPENVINO, Artifacts,
                                     fp32_onnx, is_int8, openvino_compiled, ort_session,
                                     precision_path, reference_path, resolve_path,
                                     require_native_bf16, scorer_family, torch_device)
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.focus import reads_focus

# float [B, 3, S, S] in [0, 1], whether the map is wanted, the frames' native focus [B] (a model
# that reads_focus, models/focus.py; else None) -> (errors [B], map [B, h, w] or None)
ScoreFrames = Callable[[torch.Tensor, bool, torch.Tensor | None],
                       tuple[torch.Tensor, torch.Tensor | None]]


def refuse_int8(model_name: str, key: str = "infer.path") -> AnomalyzooError:
    """int8 is not offered for a FrameScorer: its graph's last activations are distances to
    the normal frames, so ranges calibrated on normal frames would clip exactly the large
    errors of anomalous frames, and a histogram's bin indices are not quantizable values."""
    return AnomalyzooError(f"model '{model_name}' scores frames directly: int8 would clip its "
                           f"errors to the normal frames' range; use infer.path=onnx or eager",
                           key=key)


def refuse_focus_path(infer_path: str, model_name: str, reference: str | None = None) -> None:
    """A model that reads each frame's native focus (models/focus.py) runs on its fp32 torch
    path only (``reference``; None: the CPU's): an ONNX graph takes the pixels alone, and no
    other path is a FrameScorer's. One line naming ``infer.path`` for any other path."""
    reference = reference or precision_path("32-true", "cpu")
    torch_paths = {precision_path("32-true", device) for device in ("cpu", "cuda")}
    if infer_path != AUTO and infer_path not in torch_paths:
        raise AnomalyzooError(f"model '{model_name}' reads each frame's native focus measure, "
                              f"which only its torch path takes (an ONNX graph takes the pixels "
                              f"alone); use infer.path={reference} or auto", key="infer.path")


def scorer_paths(family: str, device: str = "cpu") -> tuple[str, ...]:
    """The FrameScorer rule: the paths declared ``frame_scorer`` of a precision ``family``,
    torch's on ``device``, its reference (what the test stage runs) first."""
    on = torch_device(device)
    names = [n for n, p in INFER_PATHS.declared().items() if p.frame_scorer and p.precision == family
             and (p.graph or p.device == on)]
    reference = reference_path(family, device)
    return tuple(sorted(names, key=lambda n: n != reference))


def scorer_path_names(net, precision: str = "32-true", device: str = "cpu") -> tuple[str, ...]:
    """The paths a FrameScorer runs on at a run ``precision``, its reference first: the fp32
    reference, onnx and openvino; for a model whose features run in bf16 at a bf16
    precision, its bf16 reference and openvino_bf16 (``scorer_paths``)."""
    return scorer_paths(scorer_family(precision, getattr(net, "bf16_features", False)), device)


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


def _onnx_scorer(art: Artifacts, path: str) -> tuple[ScoreFrames, bool]:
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


def _openvino_scorer(art: Artifacts, path: str) -> tuple[ScoreFrames, bool]:
    declared = INFER_PATHS.get(path)
    if declared.native_bf16:
        require_native_bf16(path)
    compiled = openvino_compiled(fp32_onnx(art), art.threads, declared.precision == BF16)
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


# a graph library's runner of the errors graph: (Artifacts, path) -> (ScoreFrames, has a map)
GRAPH_SCORERS: dict[str, Callable[[Artifacts, str], tuple[ScoreFrames, bool]]] = {
    ONNXRUNTIME: _onnx_scorer, OPENVINO: _openvino_scorer}


def _graph_scorer(art: Artifacts, path: str) -> tuple[ScoreFrames, bool]:
    """``path``'s graph through the runner of its declared library; a library with none (a
    plugin's) is refused with one line."""
    library = INFER_PATHS.get(path).library
    if library not in GRAPH_SCORERS:
        raise AnomalyzooError(f"inference path '{path}' is declared frame_scorer on library "
                              f"'{library}', which has no FrameScorer runner (deploy/"
                              f"scorer_paths.py runs torch, {', '.join(GRAPH_SCORERS)})",
                              key="infer.path")
    return GRAPH_SCORERS[library](art, path)


def scorer_path(art: Artifacts, infer_path: str, device: str, model_name: str,
                precision: str = "32-true") -> tuple[str, ScoreFrames, bool]:
    """-> (the concrete path, its ScoreFrames, whether it gives an anomaly map) for
    ``infer_path`` (auto: the reference path at the run's ``precision``)."""
    if is_int8(infer_path):
        raise refuse_int8(model_name)
    declared = INFER_PATHS.declaration(infer_path)
    if declared is not None and declared.graph and declared.frame_scorer:
        # an export's graph: no network loaded
        if reads_focus(art.net):
            refuse_focus_path(infer_path, model_name, precision_path("32-true", device))
        return (infer_path, *_graph_scorer(art, infer_path))
    net = art.network()
    if infer_path == AUTO:
        infer_path = resolve_path(AUTO, precision, device, scores_frames=True,
                                  bf16_features=getattr(net, "bf16_features", False))
    named = _named_paths(net, device)
    if infer_path not in named:
        raise AnomalyzooError(f"a model that scores frames directly runs on "
                              f"{', '.join(named)} (or auto), not infer.path={infer_path}",
                              key="infer.path")
    bf16 = INFER_PATHS.get(infer_path).precision == BF16
    return (infer_path, *_torch_scorer(net, device, art.image_size, bf16))

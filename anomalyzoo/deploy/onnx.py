"""ONNX files of a network: the fp32 export and its static int8 quantization.

Every graph takes ``images`` [B, 3, S, S] RGB in [0, 1] (a dynamic batch; a temporal
model's clip, data/clips.py, is [B, 3*length, S, S], its frames oldest first). A
Reconstructor's gives ``recon`` [B, 3, S, S]; a FrameScorer's (models/protocols.py) gives
its per-frame ``errors`` [B] and, when the model has an anomaly map, ``map`` [B, h, w]
beside them. ONNX Runtime (deploy/paths.py, deploy/scorer_paths.py) and any non-Python
consumer run them alike; export.json's ``io`` names the outputs.
"""
from __future__ import annotations

from pathlib import Path

import copy
import re

import numpy as np
import torch
from torch import nn

from anomalyzoo.data.clips import clip_of
from anomalyzoo.data.preprocess import to_input
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.runs.writing import make_dir

ONNX_INPUT, ONNX_OUTPUT = "images", "recon"
ONNX_ERRORS, ONNX_MAP = "errors", "map"  # a FrameScorer's graph


class ScorerGraph(nn.Module):
    """What a FrameScorer's ONNX graph computes: its errors, and its anomaly map beside them."""

    def __init__(self, net: FrameScorer, with_map: bool):
        super().__init__()
        self.net, self.with_map = net, with_map

    def forward(self, x: torch.Tensor):
        errors = self.net.frame_errors(x)
        return (errors, self.net.anomaly_map(x)) if self.with_map else errors


def example_input(net: nn.Module, image_size: int, batch: int, generator=None) -> torch.Tensor:
    """A random float batch of what ``net`` takes: frames, or its clips (data/clips.py)."""
    return torch.rand(batch, clip_of(net).channels, image_size, image_size, generator=generator)


def onnx_outputs(net: nn.Module, image_size: int) -> list[str]:
    """The outputs ``net``'s graph has: ``recon``; or ``errors``, and ``map`` when the
    FrameScorer gives one (asked on one frame, so that an unfitted model fails here)."""
    if not isinstance(net, FrameScorer):
        return [ONNX_OUTPUT]
    with torch.inference_mode():
        has_map = net.anomaly_map(torch.zeros_like(example_input(net, image_size, 1))) is not None
    return [ONNX_ERRORS, ONNX_MAP] if has_map else [ONNX_ERRORS]


def _graph_module(net: nn.Module, outputs: list[str]) -> nn.Module:
    if not isinstance(net, FrameScorer):
        return net.to(memory_format=torch.contiguous_format)
    scorer = copy.deepcopy(net)
    # a 0-dim bool buffer is a fit's state flag (``fitted``): torch.export cannot branch on a
    # tensor, and the flag is known now (onnx_outputs ran the model), so it becomes a constant
    for module in scorer.modules():
        for name, buf in list(module._buffers.items()):
            if buf is not None and buf.dim() == 0 and buf.dtype == torch.bool:
                del module._buffers[name]
                setattr(module, name, bool(buf))
    return ScorerGraph(scorer, ONNX_MAP in outputs).eval()


def export_onnx(net: nn.Module, image_size: int | None, path: Path, name: str | None = None) -> Path:
    """Write ``net`` as ONNX with a dynamic batch axis (input ``images``; outputs as
    ``onnx_outputs``). A network torch.onnx cannot export is one line naming the model
    (``name``, else the network's own)."""
    if image_size is None:
        raise AnomalyzooError("ONNX export needs the model's input size", key="model.input_size")
    try:
        import onnx  # noqa: F401  (torch.onnx needs it; fail with a clear message)
    except ImportError:
        raise AnomalyzooError("ONNX export needs `pip install anomalyzoo[export]`",
                              key="infer.path") from None
    make_dir(path.parent)
    example = example_input(net, image_size, 2)  # batch 2: batch 1 would be specialised
    outputs = onnx_outputs(net, image_size)
    try:
        torch.onnx.export(_graph_module(net, outputs), (example,), str(path),
                          input_names=[ONNX_INPUT], output_names=outputs,
                          dynamic_shapes=({0: torch.export.Dim("batch")},), dynamo=True,
                          # torch.onnx's default opset (20) has ScatterElements with
                          # reduction="add" (16+): colorhist's histogram is a scatter_add
                          external_data=False, verbose=False)  # one self-contained file
    except AnomalyzooError:
        raise
    except Exception as exc:  # noqa: BLE001 - torch.export fails in model-specific ways
        cause = exc.__cause__ or exc  # torch.onnx wraps what torch.export raised
        text = re.sub(r"\x1b\[[0-9;]*m", "", str(cause))  # its messages carry terminal colours
        first = next((line.strip() for line in text.splitlines() if line.strip()), "")
        name = name or getattr(net, "name", type(net).__name__)
        raise AnomalyzooError(f"model '{name}' cannot be exported to ONNX: "
                              f"{type(cause).__name__}: {first}", key="model.name") from None
    if isinstance(net, FrameScorer):
        _check_scorer_graph(net, image_size, path, name or getattr(net, "name", type(net).__name__))
    return path


SCORER_GRAPH_RTOL = 1e-3  # the stream's parity rule (stream/auto_path.PARITY_REL_TOL)


def _check_scorer_graph(net: FrameScorer, image_size: int, path: Path, name: str) -> None:
    """A FrameScorer's graph gives its eager errors at another batch size than the traced
    one: torch.onnx falls back to a tracer that fixes the batch (or a branch) of a model
    torch.export cannot capture, and that graph would fail or mis-score mid-stream."""
    try:
        import onnxruntime as ort
    except ImportError:
        return  # no ONNX path can run here: nothing streams from this graph on this machine
    x = example_input(net, image_size, 3, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        want = net.frame_errors(x).double().numpy()
    try:
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        got = session.run([ONNX_ERRORS], {ONNX_INPUT: x.numpy()})[0].astype(np.float64)
    except Exception as exc:  # noqa: BLE001 - ONNX Runtime has its own classes for a bad graph
        lines = str(exc).strip().splitlines()
        raise AnomalyzooError(f"model '{name}' cannot be exported to ONNX: its graph does not "
                              f"score a batch of 3 ({lines[0] if lines else type(exc).__name__})",
                              key="model.name") from None
    if got.shape != want.shape or not np.allclose(got, want, rtol=SCORER_GRAPH_RTOL, atol=0):
        raise AnomalyzooError(f"model '{name}' cannot be exported to ONNX: its graph's errors "
                              f"differ from the model's by more than {SCORER_GRAPH_RTOL:g} "
                              f"(relative)", key="model.name")


def quantize_int8(onnx_file: Path, calib_images: np.ndarray, path: Path) -> Path:
    """Static QDQ int8 quantization calibrated on normal frames (activations uint8, weights
    int8). Reconstructors only: deploy/scorer_paths.refuse_int8 says why."""
    from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType,
                                          quantize_static)

    if calib_images is None or len(calib_images) == 0:
        raise AnomalyzooError("int8 quantization needs calibration frames", key="infer.path")

    class Frames(CalibrationDataReader):
        def __init__(self):
            self.batches = iter(to_input(calib_images[i:i + 16]).numpy()
                                for i in range(0, len(calib_images), 16))

        def get_next(self):
            batch = next(self.batches, None)
            return None if batch is None else {ONNX_INPUT: batch}

    # per-channel weights keep the thin first/last convs accurate; reduce_range avoids the
    # u8*s8 saturation of AVX2 kernels without VNNI
    quantize_static(str(onnx_file), str(path), Frames(), quant_format=QuantFormat.QDQ,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    per_channel=True, reduce_range=True)
    return path

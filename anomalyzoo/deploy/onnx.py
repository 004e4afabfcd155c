"""ONNX files of a network: the fp32 export and its static int8 quantization.

Both take ``images`` [B, 3, S, S] RGB in [0, 1] (a dynamic batch) and give ``recon``,
so ONNX Runtime (deploy/paths.py) and any non-Python consumer run them alike.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from anomalyzoo.data.preprocess import to_input
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.writing import make_dir

ONNX_INPUT, ONNX_OUTPUT = "images", "recon"


def export_onnx(net: nn.Module, image_size: int | None, path: Path) -> Path:
    """Write ``net`` as ONNX with a dynamic batch axis (input ``images``, output ``recon``)."""
    if image_size is None:
        raise AnomalyzooError("ONNX export needs the model's input size", key="model.input_size")
    try:
        import onnx  # noqa: F401  (torch.onnx needs it; fail with a clear message)
    except ImportError:
        raise AnomalyzooError("ONNX export needs `pip install anomalyzoo[export]`",
                              key="infer.path") from None
    make_dir(path.parent)
    example = torch.rand(2, 3, image_size, image_size)  # batch 2: batch 1 would be specialised
    net = net.to(memory_format=torch.contiguous_format)
    torch.onnx.export(net, (example,), str(path), input_names=[ONNX_INPUT], output_names=[ONNX_OUTPUT],
                      dynamic_shapes=({0: torch.export.Dim("batch")},), dynamo=True,
                      external_data=False, verbose=False)  # one self-contained file
    return path


def quantize_int8(onnx_file: Path, calib_images: np.ndarray, path: Path) -> Path:
    """Static QDQ int8 quantization calibrated on normal frames (activations uint8, weights int8)."""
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

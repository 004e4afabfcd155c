"""``task=export from_run=DIR``: the trained network as ONNX and torch.export, with its threshold.

Writes, in the hydra run dir:
- ``model.onnx``: fp32, dynamic batch, input ``images`` [B, 3, S, S] RGB in [0, 1],
  output ``recon`` (same shape);
- ``model.pt2``: the same network as a ``torch.export`` program;
- ``model_int8.onnx`` with ``export.int8=true``: static int8, calibrated on the run's
  calibration normals;
- ``export.json``: preprocessing, score, fitted threshold policy, model and training run.

``task=stream from_run=<this directory>`` runs from these files alone.
"""
from __future__ import annotations

import logging
from pathlib import Path

import torch
from omegaconf import DictConfig

from anomalyzoo.engine.infer_paths import ONNX_INPUT, ONNX_OUTPUT, export_onnx, quantize_int8
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import TASKS
from anomalyzoo.report.files import write_json
from anomalyzoo.stream.model import EXPORT_META, calibration_frames, load_run

log = logging.getLogger(__name__)
FORMAT_VERSION = 1


def preprocessing(image_size: int, stride: int) -> dict:
    """What anomalyzoo.data.preprocess.preprocess_frame does, for a non-Python consumer."""
    return {"image_size": image_size, "resize": "cv2.INTER_AREA, whole frame to SxS, no crop",
            "colour_order": "RGB (decode BGR, resize, then convert)", "layout": "NCHW",
            "scale": "uint8 / 255 -> float32 in [0, 1]", "stride": stride,
            "stride_meaning": "the run scored every stride-th native frame"}


@TASKS.register("export")
def export(cfg: DictConfig) -> dict:
    if cfg.from_run is None:
        raise AnomalyzooError("task=export needs from_run=<training run directory>", key="from_run")
    model = load_run(Path(cfg.from_run))
    out = Path(cfg.run_dir)
    out.mkdir(parents=True, exist_ok=True)
    net, size = model.artifacts.net, model.image_size
    files = {"onnx": "model.onnx", "torch_export": "model.pt2"}
    export_onnx(net, size, out / files["onnx"])
    example = torch.rand(2, 3, size, size)
    program = torch.export.export(net, (example,), dynamic_shapes=({0: torch.export.Dim("batch")},))
    torch.export.save(program, str(out / files["torch_export"]))
    if cfg.export.int8:
        files["onnx_int8"] = "model_int8.onnx"
        quantize_int8(out / files["onnx"], calibration_frames(model.calib_source), out / files["onnx_int8"])
    meta = {
        "format_version": FORMAT_VERSION, "model": model.model_name,
        "training_run": str(Path(cfg.from_run).resolve()),
        "preprocessing": preprocessing(size, model.stride),
        "io": {"input": ONNX_INPUT, "output": ONNX_OUTPUT},
        "score": model.score_cfg,
        "threshold": model.threshold,
        "label_rule": "anomalous when the threshold policy's score(error) > 0",
        "files": files,
    }
    write_json(out / EXPORT_META, meta)
    log.info("exported %s to %s (%s)", model.model_name, out, ", ".join(files.values()))
    return {"export_dir": str(out), **meta}

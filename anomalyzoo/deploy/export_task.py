"""``task=export from_run=DIR``: a training run's network, preprocessing, score and fitted
threshold as files that stream without the run (deploy/model.py loads them back).

Written into the hydra run dir: ``model.onnx`` (fp32, dynamic batch, input ``images``
[B, 3, S, S] RGB in [0, 1]; output ``recon`` for a Reconstructor, per-frame ``errors`` [B]
(and ``map`` [B, h, w] where it has one) for a FrameScorer), ``weights.pt`` (the
network's state dict, loaded ``weights_only``), ``model_int8.onnx`` with
``export.int8=true`` (reconstructors only), and ``export.json`` (format_version 4,
deploy/export_meta.py; its ``io`` names the graph's outputs).
"""
from __future__ import annotations

import contextlib
import io
import logging
from pathlib import Path

import torch
from omegaconf import DictConfig

from anomalyzoo.deploy.export_meta import FORMAT_VERSION, preprocessing
from anomalyzoo.deploy.model import DeployedModel, calibration_frames, load_run, refuse_degenerate
from anomalyzoo.deploy.onnx import ONNX_INPUT, ONNX_MAP, export_onnx, onnx_outputs, quantize_int8
from anomalyzoo.deploy.scorer_paths import refuse_int8
from anomalyzoo.registry import TASKS
from anomalyzoo.runs.layout import EXPORT_META, ONNX_INT8, ONNX_MODEL, WEIGHTS
from anomalyzoo.runs.owner import claim_run_dir, owns_run_dir
from anomalyzoo.runs.rundir import require_from_run
from anomalyzoo.runs.writing import atomic_write_bytes, write_json

log = logging.getLogger(__name__)
EXPORT_FILES = (ONNX_MODEL, WEIGHTS, ONNX_INT8, EXPORT_META)  # every file an export writes


@TASKS.register("export")
@owns_run_dir
def export(cfg: DictConfig) -> dict:
    model = load_run(require_from_run(cfg, "export"))
    # an export holds no calibration errors, so its stream can judge the threshold only by its
    # bounds: one that flags every calibration normal is refused here, where that is known
    refuse_degenerate(model, cfg.stream.get("allow_degenerate_threshold", False))
    if model.scores_frames and cfg.export.int8:
        raise refuse_int8(model.model_name, key="export.int8")
    out = claim_run_dir(cfg.run_dir, "export")  # never into another run's or export's directory
    try:
        return _write_export(cfg, model, out)
    except BaseException:
        # the claim found no run here, so every export file there now is this call's partial
        # output (a full disk mid-way, Ctrl-C): removed, so that the same command retried
        # once there is space may use run_dir instead of finding "another run" in it
        for name in EXPORT_FILES:
            with contextlib.suppress(OSError):
                (out / name).unlink(missing_ok=True)
        raise


def _write_export(cfg: DictConfig, model: DeployedModel, out: Path) -> dict:
    net, size = model.artifacts.net, model.image_size
    files = {"onnx": ONNX_MODEL, "weights": WEIGHTS}
    outputs = onnx_outputs(net, size)
    # ONNX first: without the onnx package it refuses before writing, so a retry once it is
    # installed finds run_dir holding no export; a model torch.onnx cannot export is one line
    export_onnx(net, size, out / files["onnx"], name=model.model_name)
    # checkpoint-shaped, so that one loader (models/weights.load_checkpoint, weights_only) reads
    # both; into memory first, as engine/checkpointing.AtomicCheckpointIO: to a file, torch.save
    # hides a full disk
    buf = io.BytesIO()
    torch.save({"state_dict": net.state_dict()}, buf)
    atomic_write_bytes(out / files["weights"], buf.getvalue())
    if cfg.export.int8:
        files["onnx_int8"] = ONNX_INT8
        model.cache_calibration_in(cfg.data.cache_dir)
        quantize_int8(out / files["onnx"], calibration_frames(model.calib_source, model.clip),
                      out / files["onnx_int8"])
    meta = {
        "format_version": FORMAT_VERSION,
        "model": model.model_config,  # what rebuilds the network that weights.pt fits
        "training_run": str(model.weights_from.resolve()),
        "threshold_run": str(model.origin.resolve()),  # differs after task=test re-evaluation
        "preprocessing": preprocessing(size, model.stride, model.clip,
                                       version=model.preprocess_version),
        # what the graph gives: "recon", or a FrameScorer's "errors" (and its "map")
        "io": {"input": ONNX_INPUT, "output": outputs[0],
               **({"map": ONNX_MAP} if ONNX_MAP in outputs else {})},
        "precision": model.precision,  # what the threshold was fitted at; infer.path=auto keeps it
        "infer_path": model.reference_path,  # the CPU path auto's candidates must agree with
        "score": model.score_cfg,
        "threshold": model.threshold,
        "label_rule": "anomalous when the threshold policy's score(error) > 0",
        "files": files,
    }
    write_json(out / EXPORT_META, meta)
    log.info("exported %s to %s (%s)", model.model_name, out, ", ".join(files.values()))
    return {"export_dir": str(out), **meta}

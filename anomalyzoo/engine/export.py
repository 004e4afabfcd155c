"""Deployable models: load one from a training run, export it, load the export back.

A DeployedModel is the network plus everything needed to label frames like the
run's test stage: preprocessing size, the run's score and its fitted threshold.
``task=export from_run=DIR`` writes, in the hydra run dir:

- ``model.onnx``: fp32, dynamic batch, input ``images`` [B, 3, S, S] RGB in [0, 1],
  output ``recon`` (same shape);
- ``model.pt2``: the same network as a ``torch.export`` program;
- ``model_int8.onnx`` with ``export.int8=true``: static int8, calibrated on the run's
  calibration normals;
- ``export.json``: preprocessing, score, fitted threshold policy, model and training run.

``task=stream from_run=<export dir>`` then runs from these files alone, with the same
labels as from the checkpoint: the threshold travels with the model.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.data import build_splits
from anomalyzoo.data.preprocess import to_input
from anomalyzoo.engine.hardware import resolve_precision
from anomalyzoo.engine.inference import score_reconstruction
from anomalyzoo.engine.infer_paths import (ONNX_INPUT, ONNX_OUTPUT, Artifacts, Predictor,
                                           export_onnx, quantize_int8)
from anomalyzoo.engine.rundir import RunDir, require_from_run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import TASKS, load_all
from anomalyzoo.report.files import read_json_object, write_json
from anomalyzoo.scores import build_score
from anomalyzoo.thresholds import ThresholdPolicy, policy_from_state

log = logging.getLogger(__name__)
EXPORT_META = "export.json"
FORMAT_VERSION = 1
CALIB_FRAMES_FOR_INT8 = 256  # enough for stable activation ranges, quick to calibrate


@dataclass
class DeployedModel:
    model_name: str
    image_size: int
    stride: int                 # the training run's data.stride
    score_cfg: dict             # {name, **kwargs}, the run's ``score``
    threshold: dict             # the fitted policy state
    artifacts: Artifacts
    origin: Path                # the run or export directory it came from
    weights_from: Path          # where the network came from (the training run, or the export)
    precision: str              # Lightning precision the run was evaluated at: infer.path=auto keeps it
    calib_source: DictConfig | None = None  # data config whose calib split feeds int8 quantization

    def __post_init__(self):
        self.score_fn = build_score(OmegaConf.create(self.score_cfg))
        self.policy: ThresholdPolicy = policy_from_state(self.threshold)

    def errors(self, predict: Predictor, images: np.ndarray) -> np.ndarray:
        """uint8 RGB ``[B, S, S, 3]`` (already preprocessed) -> float64 errors ``[B]``."""
        return self.reconstruct_and_score(predict, images)[0]

    def reconstruct_and_score(self, predict: Predictor,
                              images: np.ndarray) -> tuple[np.ndarray, torch.Tensor]:
        """-> (float64 errors ``[B]``, float reconstructions ``[B, 3, S, S]`` in [0, 1])."""
        x = to_input(images)
        recon = predict(x)
        return score_reconstruction(recon, x, {"e": self.score_fn})["e"].numpy(), recon

    def artifacts_for(self, path: str) -> Artifacts:
        """The artifacts, with calibration frames loaded when int8 has to be quantized here."""
        art = self.artifacts
        if path == "int8" and art.int8_file is None and art.calib_images is None:
            if self.calib_source is None:
                raise AnomalyzooError("this export has no int8 model; re-export with "
                                      "export.int8=true", path=self.origin, key="infer.path")
            art = replace(art, calib_images=calibration_frames(self.calib_source))
        return art


def calibration_frames(data_cfg) -> np.ndarray:
    """Evenly spaced normal frames of the run's calibration split (from the frame cache)."""
    frames = build_splits(data_cfg)["calib"].frames
    take = np.linspace(0, len(frames) - 1, min(len(frames), CALIB_FRAMES_FOR_INT8)).astype(int)
    return np.asarray(frames[take])


def _check_reconstructor(system, name: str) -> None:
    if not system.reconstructs:
        raise AnomalyzooError(f"model '{name}' scores frames directly; streaming and export "
                              f"support reconstruction models only", key="model.name")


def load_run(run: Path) -> DeployedModel:
    """A training run, or a ``task=test`` re-evaluation of one: the score and fitted threshold
    come from ``run``, the network and preprocessing from the run that trained it."""
    load_all()  # plugin models (e.g. tiny_ae) must be registered before the build
    run_dir = RunDir.open(run)
    cfg = run_dir.config()
    metrics = run_dir.metrics()
    threshold = check_threshold(metrics.get("threshold"), run_dir.metrics_path)
    # runs from before precision was recorded were evaluated at this machine's auto choice
    precision = (metrics.get("params") or {}).get("precision") or resolve_precision("auto", "cpu")
    trained = run_dir.trained_from()
    train_cfg = trained.config()
    system = trained.load_system(train_cfg)
    _check_reconstructor(system, train_cfg.model.name)
    net = system.net.float().eval().to(memory_format=torch.contiguous_format)
    size = int(train_cfg.model.input_size)
    return DeployedModel(
        model_name=str(train_cfg.model.name), image_size=size, stride=int(train_cfg.data.stride),
        score_cfg=OmegaConf.to_container(cfg.score, resolve=True),
        threshold=threshold, artifacts=Artifacts(net, size),
        origin=run_dir.path, weights_from=trained.path, precision=str(precision),
        calib_source=train_cfg.data)


def check_threshold(state, path: Path) -> dict:
    """A stored threshold policy: a mapping with a name, finite bounds, low <= high."""
    if not isinstance(state, dict) or not isinstance(state.get("name"), str):
        raise AnomalyzooError("no fitted threshold policy (a mapping with a 'name')", path=path,
                              key="threshold")
    bounds = {k: state.get(k) for k in ("low", "high") if state.get(k) is not None}
    for k, v in bounds.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise AnomalyzooError(f"threshold {k} must be a finite number, got {v!r}", path=path,
                                  key=f"threshold.{k}")
    if bounds.get("high", 0.0) < 0:
        # per-frame errors (RMSE, SSIM distance, detail ratio, ...) are >= 0: every frame would alarm
        raise AnomalyzooError(f"threshold high {bounds['high']} is negative: per-frame errors are "
                              f">= 0, so every frame would be flagged", path=path, key="threshold.high")
    if len(bounds) == 2 and bounds["low"] > bounds["high"]:
        raise AnomalyzooError(f"threshold low {bounds['low']} is above high {bounds['high']}",
                              path=path, key="threshold")
    return state


def _export_file(export_dir: Path, meta_path: Path, files: dict, key: str, required: bool = True):
    """A file named in export.json: a plain name inside the export directory, never a path
    that leads out of it (absolute, ``..``, or a link pointing elsewhere)."""
    name = files.get(key)
    if name is None and not required:
        return None
    if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
        raise AnomalyzooError(f"files.{key} must be a file name inside the export directory, "
                              f"got {name!r}", path=meta_path, key=f"files.{key}")
    path = export_dir / name
    if not path.resolve().is_relative_to(export_dir.resolve()):
        raise AnomalyzooError(f"files.{key} leads outside the export directory", path=meta_path,
                              key=f"files.{key}")
    if not path.is_file():
        raise AnomalyzooError(f"files.{key} names a file that does not exist", path=path)
    return path


def _meta_field(meta: dict, meta_path: Path, key: str, kind: type):
    value = meta
    for part in key.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    if kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool) and value >= 1
    else:
        ok = isinstance(value, kind)
    if not ok:
        what = "a positive integer" if kind is int else kind.__name__
        raise AnomalyzooError(f"{key} must be {what}, got {value!r}", path=meta_path, key=key)
    return value


def read_export_meta(export_dir: Path) -> dict:
    """export.json, validated: version, fields, file names confined to the directory."""
    meta_path = export_dir / EXPORT_META
    meta = read_json_object(meta_path)
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise AnomalyzooError(f"format_version {version!r} is not supported (this anomalyzoo "
                              f"reads version {FORMAT_VERSION}); re-export with task=export",
                              path=meta_path, key="format_version")
    _meta_field(meta, meta_path, "model", str)
    _meta_field(meta, meta_path, "preprocessing.image_size", int)
    _meta_field(meta, meta_path, "preprocessing.stride", int)
    score = _meta_field(meta, meta_path, "score", dict)
    if not isinstance(score.get("name"), str):
        raise AnomalyzooError("score must name a registered score", path=meta_path, key="score.name")
    check_threshold(meta.get("threshold"), meta_path)
    _meta_field(meta, meta_path, "files", dict)
    return meta


def _load_program(path: Path):
    # torch.export.load unpickles parts of the archive: it runs only when a torch path
    # (eager, bf16, ...) is asked for, never for infer.path=onnx/int8 (docs/security.md)
    try:
        return torch.export.load(str(path)).module()
    except Exception as exc:  # noqa: BLE001 - a corrupt archive fails in many ways
        raise AnomalyzooError(f"cannot load the torch.export program: {exc}", path=path) from None


def load_export(export_dir: Path) -> DeployedModel:
    export_dir = Path(export_dir)
    meta = read_export_meta(export_dir)
    meta_path = export_dir / EXPORT_META
    files = meta["files"]
    program = _export_file(export_dir, meta_path, files, "torch_export")
    onnx_file = _export_file(export_dir, meta_path, files, "onnx")
    int8 = _export_file(export_dir, meta_path, files, "onnx_int8", required=False)
    pre = meta["preprocessing"]
    precision = meta.get("precision")
    return DeployedModel(
        model_name=meta["model"], image_size=int(pre["image_size"]), stride=int(pre["stride"]),
        score_cfg=meta["score"], threshold=meta["threshold"],
        artifacts=Artifacts(None, int(pre["image_size"]), load_net=lambda: _load_program(program),
                            onnx_file=onnx_file, int8_file=int8),
        origin=export_dir, weights_from=export_dir,
        precision=str(precision) if isinstance(precision, str) else resolve_precision("auto", "cpu"))


def load_deployed(directory) -> DeployedModel:
    """A run directory or an export directory (one holding export.json)."""
    path = Path(directory)
    if not path.is_dir():
        raise AnomalyzooError("run or export directory does not exist", path=path, key="from_run")
    return load_export(path) if (path / EXPORT_META).is_file() else load_run(path)


def preprocessing(image_size: int, stride: int) -> dict:
    """What anomalyzoo.data.preprocess.preprocess_frame does, for a non-Python consumer."""
    return {"image_size": image_size, "resize": "cv2.INTER_AREA, whole frame to SxS, no crop",
            "colour_order": "RGB (decode BGR, resize, then convert)", "layout": "NCHW",
            "scale": "uint8 / 255 -> float32 in [0, 1]", "stride": stride,
            "stride_meaning": "the run scored every stride-th native frame"}


@TASKS.register("export")
def export(cfg: DictConfig) -> dict:
    model = load_run(require_from_run(cfg, "export"))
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
        "training_run": str(model.weights_from.resolve()),
        "threshold_run": str(model.origin.resolve()),  # differs after task=test re-evaluation
        "preprocessing": preprocessing(size, model.stride),
        "io": {"input": ONNX_INPUT, "output": ONNX_OUTPUT},
        "precision": model.precision,  # what the threshold was fitted at; infer.path=auto keeps it
        "score": model.score_cfg,
        "threshold": model.threshold,
        "label_rule": "anomalous when the threshold policy's score(error) > 0",
        "files": files,
    }
    write_json(out / EXPORT_META, meta)
    log.info("exported %s to %s (%s)", model.model_name, out, ", ".join(files.values()))
    return {"export_dir": str(out), **meta}

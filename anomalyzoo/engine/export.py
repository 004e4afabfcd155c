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

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.data import build_splits
from anomalyzoo.engine.build import build_system
from anomalyzoo.data.preprocess import to_input
from anomalyzoo.engine.hardware import resolve_precision
from anomalyzoo.engine.inference import score_batch
from anomalyzoo.engine.infer_paths import (ONNX_INPUT, ONNX_OUTPUT, Artifacts, Predictor,
                                           export_onnx, quantize_int8)
from anomalyzoo.engine.tasks import load_run_config
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import TASKS, load_all
from anomalyzoo.report.files import write_json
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
        return score_batch(predict, to_input(images), {"e": self.score_fn})["e"].numpy()

    def artifacts_for(self, path: str) -> Artifacts:
        """The artifacts, with calibration frames loaded when int8 has to be quantized here."""
        art = self.artifacts
        if path == "int8" and art.int8_file is None and art.calib_images is None:
            if self.calib_source is None:
                raise AnomalyzooError("this export has no int8 model; re-export with "
                                      "export.int8=true", path=self.origin, key="infer.path")
            art.calib_images = calibration_frames(self.calib_source)
        return art


def calibration_frames(data_cfg) -> np.ndarray:
    """Evenly spaced normal frames of the run's calibration split (from the frame cache)."""
    frames = build_splits(data_cfg)["calib"].frames
    take = np.linspace(0, len(frames) - 1, min(len(frames), CALIB_FRAMES_FOR_INT8)).astype(int)
    return np.asarray(frames[take])


def _checkpoint(run: Path) -> Path:
    for name in ("best.ckpt", "last.ckpt"):
        path = run / "checkpoints" / name
        if path.is_file():
            return path
    raise AnomalyzooError("run has no checkpoints/best.ckpt or last.ckpt", path=run)


def _check_reconstructor(net, name: str) -> None:
    if hasattr(net, "frame_errors"):
        raise AnomalyzooError(f"model '{name}' scores frames directly; streaming and export "
                              f"support reconstruction models only", key="model.name")


def trained_run(run: Path, cfg: DictConfig) -> Path:
    """The directory holding the network: a ``task=test`` directory re-evaluated another run.
    (One hop: task=test reads errors.npz, which only training runs have.)"""
    if cfg.get("task") == "test" and cfg.get("from_run") and not (run / "checkpoints").is_dir():
        return Path(cfg.from_run)
    return run


def load_run(run: Path) -> DeployedModel:
    """A training run, or a ``task=test`` re-evaluation of one: the score and fitted threshold
    come from ``run``, the network and preprocessing from the run that trained it."""
    load_all()  # plugin models (e.g. tiny_ae) must be registered before the build
    run = Path(run)
    cfg = load_run_config(run)
    metrics_path = run / "metrics.json"
    if not metrics_path.is_file():
        raise AnomalyzooError("run has no metrics.json with a fitted threshold (did its test "
                              "stage finish?)", path=metrics_path)
    metrics = json.loads(metrics_path.read_text())
    # runs from before precision was recorded were evaluated at this machine's auto choice
    precision = metrics.get("params", {}).get("precision") or resolve_precision("auto", "cpu")
    trained = trained_run(run, cfg)
    train_cfg = cfg if trained == run else load_run_config(trained)
    system = build_system(train_cfg)
    _check_reconstructor(system.net, train_cfg.model.name)
    state = torch.load(_checkpoint(trained), map_location="cpu", weights_only=False)["state_dict"]
    system.load_state_dict(state)
    net = system.net.float().eval().to(memory_format=torch.contiguous_format)
    size = int(train_cfg.model.input_size)
    return DeployedModel(
        model_name=str(train_cfg.model.name), image_size=size, stride=int(train_cfg.data.stride),
        score_cfg=OmegaConf.to_container(cfg.score, resolve=True),
        threshold=metrics["threshold"], artifacts=Artifacts(net, size),
        origin=run, weights_from=trained, precision=str(precision), calib_source=train_cfg.data)


def load_export(export_dir: Path) -> DeployedModel:
    export_dir = Path(export_dir)
    meta_path = export_dir / EXPORT_META
    meta = json.loads(meta_path.read_text())
    files = meta["files"]
    try:
        net = torch.export.load(str(export_dir / files["torch_export"])).module()
    except (OSError, RuntimeError) as exc:
        raise AnomalyzooError(f"cannot load the torch.export program: {exc}",
                              path=export_dir / files["torch_export"]) from None
    pre = meta["preprocessing"]
    int8 = files.get("onnx_int8")
    return DeployedModel(
        model_name=meta["model"], image_size=int(pre["image_size"]), stride=int(pre["stride"]),
        score_cfg=meta["score"], threshold=meta["threshold"],
        artifacts=Artifacts(net, int(pre["image_size"]), onnx_file=export_dir / files["onnx"],
                            int8_file=None if int8 is None else export_dir / int8),
        origin=export_dir, weights_from=export_dir,
        precision=str(meta.get("precision") or resolve_precision("auto", "cpu")))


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
    if cfg.from_run is None:
        raise AnomalyzooError("task=export needs from_run=<run directory>", key="from_run")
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

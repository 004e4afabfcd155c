"""Deployable models: load one from a training run, export it, load the export back.

A DeployedModel is the network plus everything needed to label frames like the
run's test stage: preprocessing size, the run's score and its fitted threshold.
``task=export from_run=DIR`` writes, in the hydra run dir:

- ``model.onnx``: fp32, dynamic batch, input ``images`` [B, 3, S, S] RGB in [0, 1],
  output ``recon`` (same shape);
- ``weights.pt``: the network's state dict, which torch paths load with
  ``weights_only=True`` into a network rebuilt from ``export.json``'s model config;
- ``model_int8.onnx`` with ``export.int8=true``: static int8, calibrated on the run's
  calibration normals;
- ``export.json`` (format_version 2): preprocessing, score, fitted threshold policy, the
  training run's model config, and the runs the export came from.

``task=stream from_run=<export dir>`` then runs from these files alone, with the same
labels as from the checkpoint: the threshold travels with the model. An export is data:
nothing in it is unpickled or otherwise run (docs/security.md). A version-1 export (its
torch network was a ``torch.export`` archive, ``model.pt2``, which unpickles) still
streams on the ONNX paths; its ``model.pt2`` is never opened.
"""
from __future__ import annotations

import functools
import importlib.util
import io
import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from anomalyzoo.atomic import atomic_write_bytes
from anomalyzoo.data import build_splits
from anomalyzoo.data.preprocess import to_input
from anomalyzoo.engine.build import build_network
from anomalyzoo.engine.hardware import resolve_precision
from anomalyzoo.engine.inference import score_reconstruction
from anomalyzoo.engine.infer_paths import (ONNX_INPUT, ONNX_OUTPUT, Artifacts, Predictor,
                                           export_onnx, quantize_int8)
from anomalyzoo.engine.rundir import RunDir, interpolations, load_checkpoint, require_from_run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.fileio import optional_file
from anomalyzoo.models.protocols import Reconstructor
from anomalyzoo.ranges import MAX_IMAGE_SIZE, MAX_STRIDE, Range, check_ranges
from anomalyzoo.registry import MODELS, TASKS, load_all
from anomalyzoo.report.files import read_json_object, write_json
from anomalyzoo.runs.owner import claim_run_dir, owns_run_dir
from anomalyzoo.scores import build_score
from anomalyzoo.thresholds import ThresholdPolicy, policy_from_state

log = logging.getLogger(__name__)
EXPORT_META = "export.json"
WEIGHTS = "weights.pt"
FORMAT_VERSION = 2
ONNX_ONLY_VERSION = 1  # before weights.pt: streams on the ONNX paths only
CALIB_FRAMES_FOR_INT8 = 256  # enough for stable activation ranges, quick to calibrate

# The ranges of export.json's own numbers, beside the config's (anomalyzoo/ranges.py, which
# read_export_meta also applies to the stored model and score configs). A crafted size must
# stop here: preprocessing sizes every frame buffer, and one probe asked for 2.6 EiB.
EXPORT_RANGES: tuple[Range, ...] = (
    Range("preprocessing.image_size", int, 1, MAX_IMAGE_SIZE,
          why="the model's input size: must equal the ONNX model's input and model.input_size"),
    Range("preprocessing.stride", int, 1, MAX_STRIDE, why="the training run's data.stride"),
)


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
    model_config: dict | None = None  # the training run's resolved model group (runs only): export keeps it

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
        calib_source=train_cfg.data, model_config=OmegaConf.to_container(train_cfg.model, resolve=True))


def check_threshold(state, path: Path) -> dict:
    """A stored threshold policy: a mapping with a name, finite bounds, low <= high, that its
    policy restores (each policy's ``from_state`` checks its own numbers: scale, window ...)."""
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
    for k, v in state.items():  # a policy's other numbers (median, scale, z_high, ...)
        if isinstance(v, float) and not math.isfinite(v):
            raise AnomalyzooError(f"threshold {k} must be a finite number, got {v!r}", path=path,
                                  key=f"threshold.{k}")
    try:  # at load, not at the first frame: scale 0 divided by zero mid-stream
        policy_from_state(state)
    except AnomalyzooError as exc:
        raise AnomalyzooError(exc.message, path=path, key=exc.key) from None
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
    if optional_file(path, name, key=f"files.{key}") is None:  # a FIFO is refused, not "missing"
        raise AnomalyzooError(f"files.{key} names a file that does not exist", path=path)
    return path


def _meta_field(meta: dict, meta_path: Path, key: str, kind: type):
    value = meta.get(key)
    if not isinstance(value, kind):
        raise AnomalyzooError(f"{key} must be a {kind.__name__}, got {value!r}", path=meta_path,
                              key=key)
    return value


def _in_ranges(tree: dict, meta_path: Path, ranges: tuple[Range, ...] | None = None) -> None:
    """``ranges`` (else the config's own, anomalyzoo/ranges.py) over keys of export.json: one
    line naming export.json and the key."""
    try:
        if ranges is None:
            check_ranges(tree)
            return
        for r in ranges:
            value = tree
            for part in r.key.split("."):
                value = value.get(part) if isinstance(value, dict) else None
            if not r.ok(value):
                raise AnomalyzooError(f"got {value!r}; allowed: {r.describe()}", key=r.key)
    except AnomalyzooError as exc:
        raise AnomalyzooError(exc.message, path=meta_path, key=exc.key) from None


def _refuse_interpolations(tree: dict, key: str, meta_path: Path) -> None:
    """An export's configs were resolved when exported: an interpolation is crafted, and
    resolving it would read the environment (oc.env) into the values and their errors."""
    interpolated = next(interpolations(tree, key), None)
    if interpolated is not None:
        raise AnomalyzooError("holds an interpolation ('${'); an export's config is resolved",
                              path=meta_path, key=interpolated)


def _check_model_config(meta: dict, meta_path: Path) -> None:
    """Version 2's ``model``: the training run's resolved model group, naming a registered model
    whose input size is the preprocessing size, every number in its config range."""
    model = _meta_field(meta, meta_path, "model", dict)
    name = model.get("name")
    if not isinstance(name, str) or name not in MODELS:
        raise AnomalyzooError(f"unknown model {name!r}; available: {', '.join(MODELS.list())}",
                              path=meta_path, key="model.name")
    _refuse_interpolations(model, "model", meta_path)
    size = meta["preprocessing"]["image_size"]
    if model.get("input_size") != size:
        raise AnomalyzooError(f"model.input_size {model.get('input_size')!r} is not "
                              f"preprocessing.image_size {size}", path=meta_path,
                              key="model.input_size")


def read_export_meta(export_dir: Path) -> dict:
    """export.json, validated: version, fields and their ranges, file names confined to the
    directory. Version 2 also holds the model config and ``files.weights``."""
    meta_path = export_dir / EXPORT_META
    meta = read_json_object(meta_path)
    version = meta.get("format_version")
    if version not in (ONNX_ONLY_VERSION, FORMAT_VERSION) or isinstance(version, bool):
        raise AnomalyzooError(f"format_version {version!r} is not supported (this anomalyzoo "
                              f"reads versions {ONNX_ONLY_VERSION} and {FORMAT_VERSION}); "
                              f"re-export with task=export", path=meta_path, key="format_version")
    _meta_field(meta, meta_path, "preprocessing", dict)
    _in_ranges(meta, meta_path, EXPORT_RANGES)
    score = _meta_field(meta, meta_path, "score", dict)
    if not isinstance(score.get("name"), str):
        raise AnomalyzooError("score must name a registered score", path=meta_path, key="score.name")
    _refuse_interpolations(score, "score", meta_path)  # build_score resolves its config
    if isinstance(meta.get("threshold"), dict):
        _refuse_interpolations(meta["threshold"], "threshold", meta_path)
    if version == ONNX_ONLY_VERSION:
        _meta_field(meta, meta_path, "model", str)
        _in_ranges({"score": score}, meta_path)
    else:
        _check_model_config(meta, meta_path)
        _in_ranges({"model": meta["model"], "score": score}, meta_path)
    check_threshold(meta.get("threshold"), meta_path)
    _meta_field(meta, meta_path, "files", dict)
    return meta


def check_onnx_input(onnx_file: Path, image_size: int, meta_path: Path) -> None:
    """The ONNX model takes ``images`` [batch, 3, S, S] with S = preprocessing.image_size, as
    ONNX Runtime reads it (unoptimised: this only parses the graph). Without onnxruntime no
    ONNX path can run, and the torch paths build at model.input_size, checked to equal S."""
    if importlib.util.find_spec("onnxruntime") is None:
        return
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    try:
        inputs = ort.InferenceSession(str(onnx_file), opts,
                                      providers=["CPUExecutionProvider"]).get_inputs()
    except Exception as exc:  # noqa: BLE001 - ONNX Runtime has its own classes for a bad graph
        first = str(exc).strip().splitlines()
        raise AnomalyzooError(f"cannot read the ONNX model: {first[0] if first else type(exc).__name__}",
                              path=onnx_file) from None
    shape = list(inputs[0].shape) if len(inputs) == 1 else None
    if not shape or inputs[0].name != ONNX_INPUT or shape[1:] != [3, image_size, image_size]:
        got = [(i.name, i.shape) for i in inputs]
        raise AnomalyzooError(f"preprocessing.image_size {image_size} does not fit the input of "
                              f"{onnx_file.name}: {got} (expected {ONNX_INPUT} [batch, 3, "
                              f"{image_size}, {image_size}])", path=meta_path,
                              key="preprocessing.image_size")


def _build(model_cfg: DictConfig, meta_path: Path) -> nn.Module:
    try:
        net = build_network(model_cfg)
    except AnomalyzooError as exc:
        raise AnomalyzooError(exc.message, path=meta_path, key=exc.key or "model") from None
    except Exception as exc:  # noqa: BLE001 - a builder given a crafted config fails in its own ways
        raise AnomalyzooError(f"the model config does not build a network: "
                              f"{type(exc).__name__}: {exc}", path=meta_path, key="model") from None
    if not isinstance(net, Reconstructor):
        raise AnomalyzooError(f"model '{model_cfg.name}' scores frames directly; exports hold "
                              f"reconstruction models only", path=meta_path, key="model.name")
    return net


def load_network(model: dict, weights: Path, meta_path: Path) -> nn.Module:
    """A version-2 export's network: built from export.json's model config, its weights from
    ``weights.pt`` loaded ``weights_only`` (a pickle that would call code is refused). The
    network is first built on the meta device, so a config that does not fit the weights is
    one line before any memory is allocated for it."""
    state = load_checkpoint(weights)["state_dict"]
    cfg = OmegaConf.create(model)
    with torch.device("meta"):
        expected = {k: tuple(v.shape) for k, v in _build(cfg, meta_path).state_dict().items()}
    got = {k: tuple(v.shape) if torch.is_tensor(v) else type(v).__name__ for k, v in state.items()}
    if got != expected:
        missing, extra = sorted(expected.keys() - got.keys()), sorted(got.keys() - expected.keys())
        wrong = sorted(k for k in expected.keys() & got.keys() if expected[k] != got[k])
        what = (f"missing {missing[0]!r}" if missing else f"unexpected {extra[0]!r}" if extra
                else f"{wrong[0]!r} is {got[wrong[0]]}, the model config builds {expected[wrong[0]]}")
        raise AnomalyzooError(f"the state dict does not fit the model config of {EXPORT_META} "
                              f"({what}; {len(missing)} missing, {len(extra)} unexpected, "
                              f"{len(wrong)} of another shape)", path=weights)
    net = _build(cfg, meta_path)
    net.load_state_dict(state)
    return net.float().eval()


def _refuse_torch_paths(meta: dict, meta_path: Path) -> nn.Module:
    run = meta.get("training_run")
    run = run if isinstance(run, str) and run.isprintable() else "<training run>"
    raise AnomalyzooError(f"a version-{ONNX_ONLY_VERSION} export has no weights a torch "
                          f"inference path can load safely (its model.pt2 is never opened): "
                          f"use infer.path=onnx, or re-export it: task=export from_run={run}",
                          path=meta_path, key="format_version")


def load_export(export_dir: Path) -> DeployedModel:
    export_dir = Path(export_dir)
    load_all()  # plugin models (e.g. tiny_ae) must be registered before the model name is checked
    meta = read_export_meta(export_dir)
    meta_path = export_dir / EXPORT_META
    files = meta["files"]
    onnx_file = _export_file(export_dir, meta_path, files, "onnx")
    int8 = _export_file(export_dir, meta_path, files, "onnx_int8", required=False)
    size = meta["preprocessing"]["image_size"]
    for model_file in filter(None, (onnx_file, int8)):
        check_onnx_input(model_file, size, meta_path)
    # Which loader runs is never decided by export.json alone: every loader here is safe (ONNX
    # Runtime parses a graph; weights.pt loads weights_only into a network the registry builds),
    # so format_version and precision only choose among safe loaders. model.pt2, which
    # torch.export.load would unpickle, is never opened, whatever the file says.
    if meta["format_version"] == ONNX_ONLY_VERSION:
        name, onnx_only = meta["model"], True
        load_net = functools.partial(_refuse_torch_paths, meta, meta_path)
    else:
        name, onnx_only = meta["model"]["name"], False
        load_net = functools.partial(load_network, meta["model"],
                                     _export_file(export_dir, meta_path, files, "weights"), meta_path)
    precision = meta.get("precision")
    try:
        return DeployedModel(
            model_name=name, image_size=size, stride=meta["preprocessing"]["stride"],
            score_cfg=meta["score"], threshold=meta["threshold"],
            artifacts=Artifacts(None, size, load_net=load_net, onnx_only=onnx_only,
                                onnx_file=onnx_file, int8_file=int8),
            origin=export_dir, weights_from=export_dir,
            precision=str(precision) if isinstance(precision, str) else resolve_precision("auto", "cpu"))
    except AnomalyzooError as exc:  # the score or threshold policy refused its stored settings
        if exc.path is not None:
            raise
        raise AnomalyzooError(exc.message, path=meta_path, key=exc.key) from None


def load_deployed(directory) -> DeployedModel:
    """A run directory or an export directory (one holding export.json: a FIFO or a device
    there is refused, never taken for a run directory without one)."""
    path = Path(directory)
    if not path.is_dir():
        raise AnomalyzooError("run or export directory does not exist", path=path, key="from_run")
    if optional_file(path / EXPORT_META, EXPORT_META) is not None:
        return load_export(path)
    return load_run(path)


def preprocessing(image_size: int, stride: int) -> dict:
    """What anomalyzoo.data.preprocess.preprocess_frame does, for a non-Python consumer."""
    return {"image_size": image_size, "resize": "cv2.INTER_AREA, whole frame to SxS, no crop",
            "colour_order": "RGB (decode BGR, resize, then convert)", "layout": "NCHW",
            "scale": "uint8 / 255 -> float32 in [0, 1]", "stride": stride,
            "stride_meaning": "the run scored every stride-th native frame"}


@TASKS.register("export")
@owns_run_dir
def export(cfg: DictConfig) -> dict:
    model = load_run(require_from_run(cfg, "export"))
    out = claim_run_dir(cfg.run_dir, "export")  # never into another run's or export's directory
    net, size = model.artifacts.net, model.image_size
    files = {"onnx": "model.onnx", "weights": WEIGHTS}
    # ONNX first: without the onnx package it refuses before writing, so a retry once it is
    # installed finds run_dir holding no export
    export_onnx(net, size, out / files["onnx"])
    # checkpoint-shaped, so that one loader (rundir.load_checkpoint, weights_only) reads both;
    # into memory first, as engine/checkpointing.AtomicCheckpointIO: to a file, torch.save
    # hides a full disk
    buf = io.BytesIO()
    torch.save({"state_dict": net.state_dict()}, buf)
    atomic_write_bytes(out / files["weights"], buf.getvalue())
    if cfg.export.int8:
        files["onnx_int8"] = "model_int8.onnx"
        # frames are cached where this command caches them, never where the run's file says
        calib_source = model.calib_source.copy()
        calib_source.cache_dir = cfg.data.cache_dir
        quantize_int8(out / files["onnx"], calibration_frames(calib_source), out / files["onnx_int8"])
    meta = {
        "format_version": FORMAT_VERSION,
        "model": model.model_config,  # what rebuilds the network that weights.pt fits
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

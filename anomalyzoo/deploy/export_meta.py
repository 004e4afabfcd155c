"""export.json: what an export holds, validated before anything in the export is used.

An export is data that people share, so every field is checked as untrusted: the
format version, each number in its range, the configs free of interpolations, the
stored threshold policy restorable, and every file it names a plain name inside the
export directory. One line names export.json and the key.
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

from anomalyzoo.deploy.onnx import ONNX_INPUT
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import MAX_IMAGE_SIZE, MAX_STRIDE, Range, check_ranges
from anomalyzoo.registry import MODELS
from anomalyzoo.runs.layout import EXPORT_META
from anomalyzoo.runs.reading import optional_file, read_json_object
from anomalyzoo.runs.rundir import interpolations
from anomalyzoo.thresholds import policy_from_state

FORMAT_VERSION = 2
ONNX_ONLY_VERSION = 1  # before weights.pt: streams on the ONNX paths only

# The ranges of export.json's own numbers, beside the config's (anomalyzoo/ranges.py, which
# read_export_meta also applies to the stored model and score configs). A crafted size must
# stop here: preprocessing sizes every frame buffer, and one probe asked for 2.6 EiB.
EXPORT_RANGES: tuple[Range, ...] = (
    Range("preprocessing.image_size", int, 1, MAX_IMAGE_SIZE,
          why="the model's input size: must equal the ONNX model's input and model.input_size"),
    Range("preprocessing.stride", int, 1, MAX_STRIDE, why="the training run's data.stride"),
)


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


def export_file(export_dir: Path, meta_path: Path, files: dict, key: str, required: bool = True):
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


def preprocessing(image_size: int, stride: int) -> dict:
    """What anomalyzoo.data.preprocess.preprocess_frame does, for a non-Python consumer."""
    return {"image_size": image_size, "resize": "cv2.INTER_AREA, whole frame to SxS, no crop",
            "colour_order": "RGB (decode BGR, resize, then convert)", "layout": "NCHW",
            "scale": "uint8 / 255 -> float32 in [0, 1]", "stride": stride,
            "stride_meaning": "the run scored every stride-th native frame"}

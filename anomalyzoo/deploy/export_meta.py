"""export.json: what an export holds, validated before anything in the export is used.

An export is data that people share, so every field is checked as untrusted: the
format version, each number in its range, the configs free of interpolations, the
stored threshold policy restorable, and every file it names a plain name inside the
export directory. One line names export.json and the key.

``preprocessing.version`` says how frames are resized (data/preprocess.py; RESIZE below
for a non-Python consumer); an export from before it has none and was trained on version 1.

Versions: 1 held a ``torch.export`` archive (streams on the ONNX paths only); 2 added the
model config and ``weights.pt``; 3 makes ``io`` binding: ``io.output`` says what the ONNX
graph gives, a reconstruction (``recon``) or a FrameScorer's per-frame ``errors`` (with
``io.map`` when it also gives an anomaly map). Versions 1 and 2 hold reconstruction
models only; their ``io`` is read as ``recon``, whatever it says.
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

from anomalyzoo.data.clips import SINGLE_FRAME, ClipSpec, checked_span
from anomalyzoo.data.preprocess import LEGACY_VERSION, PREPROCESS_VERSIONS
from anomalyzoo.deploy.onnx import ONNX_ERRORS, ONNX_INPUT, ONNX_MAP, ONNX_OUTPUT
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import MAX_IMAGE_SIZE, MAX_STRIDE, Range, check_ranges
from anomalyzoo.registry import MODELS
from anomalyzoo.runs.layout import EXPORT_META
from anomalyzoo.runs.reading import optional_file, read_json_object
from anomalyzoo.runs.rundir import interpolations
from anomalyzoo.decision.thresholds import policy_from_state

# 4 records preprocessing.version: an anomalyzoo that reads only up to 3 refuses such an
# export rather than resizing its frames the version-1 way
FORMAT_VERSION = 4
ONNX_ONLY_VERSION = 1  # before weights.pt: streams on the ONNX paths only
IO_VERSION = 3         # from here on io is binding (before: a reconstruction's)
VERSIONS = (ONNX_ONLY_VERSION, 2, IO_VERSION, FORMAT_VERSION)
RECONSTRUCTION_IO = {"input": ONNX_INPUT, "output": ONNX_OUTPUT}

# The ranges of export.json's own numbers, beside the config's (anomalyzoo/ranges.py, which
# read_export_meta also applies to the stored model and score configs). A crafted size must
# stop here: preprocessing sizes every frame buffer, and one probe asked for 2.6 EiB.
EXPORT_RANGES: tuple[Range, ...] = (
    Range("preprocessing.image_size", int, 1, MAX_IMAGE_SIZE,
          why="the model's input size: must equal the ONNX model's input and model.input_size"),
    Range("preprocessing.stride", int, 1, MAX_STRIDE, why="the training run's data.stride"),
    Range("preprocessing.version", int, 1, max(PREPROCESS_VERSIONS), also=(None,),
          why="how frames are resized (data/preprocess.py); absent: 1, an export from before it"),
    Range("preprocessing.clip.length", int, 1, 64, also=(None,),
          why="a temporal model's frames per clip (no clip: one frame)"),
    Range("preprocessing.clip.stride", int, 1, 10 ** 4, also=(None,),
          why="cached frames (preprocessing.stride native frames) between a clip's frames"),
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
    if (not isinstance(name, str) or not name or Path(name).name != name or name in (".", "..")
            or "\0" in name):  # no file has a NUL in its name: the OS refuses the path
        raise AnomalyzooError(f"files.{key} must be a file name inside the export directory, "
                              f"got {name!r}", path=meta_path, key=f"files.{key}")
    path = export_dir / name
    # stat first: a symlink loop or a FIFO is one line here, where resolve() would raise
    found = optional_file(path, name, key=f"files.{key}")
    if not path.resolve().is_relative_to(export_dir.resolve()):
        raise AnomalyzooError(f"files.{key} leads outside the export directory", path=meta_path,
                              key=f"files.{key}")
    if found is None:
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


def _check_io(meta: dict, meta_path: Path) -> dict:
    """Version 3's (and later) ``io``: input ``images``; output ``recon`` or ``errors``; ``map``
    only beside errors. -> the io the loader uses (versions 1 and 2: a reconstruction's)."""
    if meta["format_version"] < IO_VERSION:
        return dict(RECONSTRUCTION_IO)
    io = _meta_field(meta, meta_path, "io", dict)
    if io.get("input") != ONNX_INPUT:
        raise AnomalyzooError(f"io.input must be {ONNX_INPUT!r}, got {io.get('input')!r}",
                              path=meta_path, key="io.input")
    if io.get("output") not in (ONNX_OUTPUT, ONNX_ERRORS):
        raise AnomalyzooError(f"io.output must be {ONNX_OUTPUT!r} (a reconstruction) or "
                              f"{ONNX_ERRORS!r} (per-frame errors), got {io.get('output')!r}",
                              path=meta_path, key="io.output")
    if io.get("map") not in (None, ONNX_MAP) or (io.get("map") and io["output"] != ONNX_ERRORS):
        raise AnomalyzooError(f"io.map must be absent or {ONNX_MAP!r} beside io.output "
                              f"{ONNX_ERRORS!r}, got {io.get('map')!r}", path=meta_path, key="io.map")
    unknown = sorted(set(io) - {"input", "output", "map"})
    if unknown:
        raise AnomalyzooError(f"unknown key {unknown[0]!r}; known: input, output, map",
                              path=meta_path, key=f"io.{unknown[0]}")
    if io["output"] == ONNX_ERRORS and "onnx_int8" in meta.get("files", {}):
        raise AnomalyzooError("an export of per-frame errors has no int8 model", path=meta_path,
                              key="files.onnx_int8")
    return {k: io[k] for k in ("input", "output", "map") if io.get(k) is not None}


def _embedded_members(model: dict, meta_path: Path) -> None:
    """A fused model's members must be embedded (each with its ``model``): a member given as a
    run directory would have the export read a directory outside itself."""
    members = model.get("members")
    for i, entry in enumerate(members if isinstance(members, list) else [members]):
        if not isinstance(entry, dict) or not isinstance(entry.get("model"), dict):
            raise AnomalyzooError("an exported member must hold its model config, not name a "
                                  "run directory", path=meta_path, key=f"model.members[{i}]")


def _check_model_config(meta: dict, meta_path: Path) -> None:
    """Version 2's ``model``: the training run's resolved model group, naming a registered model
    whose input size is the preprocessing size, every number in its config range."""
    model = _meta_field(meta, meta_path, "model", dict)
    name = model.get("name")
    if not isinstance(name, str) or name not in MODELS:
        raise AnomalyzooError(f"unknown model {name!r}; available: {', '.join(MODELS.list())}",
                              path=meta_path, key="model.name")
    _refuse_interpolations(model, "model", meta_path)
    if name == "fused":
        _embedded_members(model, meta_path)
    size = meta["preprocessing"]["image_size"]
    if model.get("input_size") != size:
        raise AnomalyzooError(f"model.input_size {model.get('input_size')!r} is not "
                              f"preprocessing.image_size {size}", path=meta_path,
                              key="model.input_size")


def read_export_meta(export_dir: Path) -> dict:
    """export.json, validated: version, fields and their ranges, file names confined to the
    directory. Versions 2 and 3 also hold the model config and ``files.weights``; ``io`` is
    returned as the loader reads it (``_check_io``)."""
    meta_path = export_dir / EXPORT_META
    meta = read_json_object(meta_path)
    version = meta.get("format_version")
    if version not in VERSIONS or isinstance(version, bool):
        raise AnomalyzooError(f"format_version {version!r} is not supported (this anomalyzoo "
                              f"reads versions {', '.join(map(str, VERSIONS))}); "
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
    return {**meta, "io": _check_io(meta, meta_path)}


def export_clip(meta: dict, meta_path: Path) -> ClipSpec:
    """``preprocessing.clip``: the clip a temporal model's graph takes (data/clips.py); absent,
    one frame. Its numbers were range-checked with the rest of export.json."""
    clip = meta["preprocessing"].get("clip")
    if clip is None:
        return SINGLE_FRAME
    if not isinstance(clip, dict) or set(clip) - {"length", "stride", "warmup_frames", "layout"}:
        raise AnomalyzooError("must be a mapping of length and stride", path=meta_path,
                              key="preprocessing.clip")
    for name in ("length", "stride"):  # their ranges were checked with export.json's numbers
        if not isinstance(clip.get(name), int) or isinstance(clip.get(name), bool):
            raise AnomalyzooError("must be an integer", path=meta_path,
                                  key=f"preprocessing.clip.{name}")
    spec = ClipSpec(clip["length"], clip["stride"])
    try:
        return checked_span(spec, "preprocessing.clip.stride")
    except AnomalyzooError as exc:
        raise AnomalyzooError(exc.message, path=meta_path, key=exc.key) from None


def check_onnx_input(onnx_file: Path, image_size: int, meta_path: Path,
                     io: dict | None = None, clip: ClipSpec = SINGLE_FRAME) -> None:
    """The ONNX model takes ``images`` [batch, 3, S, S] (a clip: [batch, 3*length, S, S]) with
    S = preprocessing.image_size, and
    gives the outputs ``io`` names, as ONNX Runtime reads it (unoptimised: this only parses the
    graph). Without onnxruntime no ONNX path can run, and the torch paths build at
    model.input_size, checked to equal S."""
    if importlib.util.find_spec("onnxruntime") is None:
        return
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    try:
        session = ort.InferenceSession(str(onnx_file), opts, providers=["CPUExecutionProvider"])
        inputs, outputs = session.get_inputs(), [o.name for o in session.get_outputs()]
    except Exception as exc:  # noqa: BLE001 - ONNX Runtime has its own classes for a bad graph
        first = str(exc).strip().splitlines()
        raise AnomalyzooError(f"cannot read the ONNX model: {first[0] if first else type(exc).__name__}",
                              path=onnx_file) from None
    shape = list(inputs[0].shape) if len(inputs) == 1 else None
    channels = clip.channels
    if not shape or inputs[0].name != ONNX_INPUT or shape[1:] != [channels, image_size, image_size]:
        got = [(i.name, i.shape) for i in inputs]
        key = ("preprocessing.clip" if clip.temporal and shape and shape[1:2] != [channels]
               else "preprocessing.image_size")
        what = (f"preprocessing.image_size {image_size}" if not clip.temporal else
                f"preprocessing.image_size {image_size} with a clip of {clip.length} frames")
        raise AnomalyzooError(f"{what} does not fit the input of {onnx_file.name}: {got} "
                              f"(expected {ONNX_INPUT} [batch, {channels}, {image_size}, "
                              f"{image_size}])", path=meta_path, key=key)
    for key in ("output", "map"):
        name = (io or RECONSTRUCTION_IO).get(key)
        if name is not None and name not in outputs:
            raise AnomalyzooError(f"io.{key} {name!r} is not an output of {onnx_file.name} "
                                  f"(its outputs: {outputs})", path=meta_path, key=f"io.{key}")


RESIZE = {
    1: "cv2.INTER_AREA, whole frame to SxS, no crop",
    2: "while both sides are even and half of each is >= 2S: 2x2 block means rounded half up "
       "((a+b+c+d+2)>>2, cv2.INTER_AREA to exactly half size); then cv2.INTER_AREA, whole frame "
       "to SxS, no crop",
    3: "video files: FFmpeg's swscale (libswscale 9.5, PyAV 18.1.1) from the decoder's pixel "
       "format straight to SxS rgb24, flags SWS_AREA|SWS_FULL_CHR_H_INT|SWS_ACCURATE_RND|"
       "SWS_BITEXACT, the frame's own colour matrix and range (untagged: BT.601, limited "
       "range), no crop, then the container's display rotation; BGR frames (cameras, image "
       "files): as version 2",
}
COLOUR_ORDER = {1: "RGB (decode BGR, resize, then convert)",
                2: "RGB (decode BGR, resize, then convert)",
                3: "RGB (video files: scaled and converted from the decoder's pixel format in "
                   "one step; BGR frames as version 2)"}


def export_preprocess_version(meta: dict) -> int:
    """``preprocessing.version`` (range-checked with export.json's numbers); absent: 1."""
    version = meta["preprocessing"].get("version")
    return LEGACY_VERSION if version is None else version


def preprocessing(image_size: int, stride: int, clip: ClipSpec = SINGLE_FRAME, *,
                  version: int) -> dict:
    """What anomalyzoo.data.preprocess.preprocess_frame does at ``version``, for a non-Python
    consumer; a temporal model's clip (data/clips.py) beside it: its frames are preprocessed
    one by one, and the clip is the only other step, so nothing runs outside the graph but
    these."""
    meta = {"image_size": image_size, "version": version, "resize": RESIZE[version],
            "colour_order": COLOUR_ORDER[version], "layout": "NCHW",
            "scale": "uint8 / 255 -> float32 in [0, 1]", "stride": stride,
            "stride_meaning": "the run scored every stride-th native frame"}
    if clip.temporal:
        meta["clip"] = {**clip.as_dict(),
                        "layout": f"the scored frames t-{clip.span}, t-{clip.span - clip.stride}, "
                                  f"..., t ({clip.stride} apart) stacked on the channel axis, "
                                  f"oldest first: [batch, {clip.channels}, S, S]; the first "
                                  f"{clip.span} frames of a video have no clip (warming up)"}
    return meta

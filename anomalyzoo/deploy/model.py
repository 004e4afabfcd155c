"""Deployable models: load one from a training run or from an export directory.

A DeployedModel is the network plus everything needed to label frames like the run's
test stage: preprocessing size, the run's score, its fitted threshold and the precision
it was evaluated at; ``DeployedModel.predictor(path)`` scores frames on an inference
path (deploy/predictor.py). From a run directory the network is the trained one (either
model kind, models/protocols.py); from an export (deploy/export_task.py writes it) the
stream runs on its files alone, with the same labels as from the checkpoint: the
threshold travels with the model. export.json's ``io.output`` says which kind an export
holds (its ONNX graph gives ``recon`` or per-frame ``errors``); the network rebuilt from
its model config must be of that kind. An export is data: nothing in it is unpickled or
otherwise run (docs/security.md). A version-1 export (its torch network was a
``torch.export`` archive, ``model.pt2``, which unpickles) still streams on the ONNX
paths; its ``model.pt2`` is never opened.
"""
from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from anomalyzoo.data import build_splits
from anomalyzoo.data.clips import SINGLE_FRAME, ClipSpec, clip_of, clip_view
from anomalyzoo.data.preprocess import LEGACY_VERSION, recorded_version
from anomalyzoo.deploy.export_meta import (ONNX_ONLY_VERSION, check_onnx_input, check_threshold,
                                           export_clip, export_file, export_preprocess_version,
                                           read_export_meta)
from anomalyzoo.deploy.onnx import ONNX_ERRORS
from anomalyzoo.deploy.paths import (AUTO, BF16, Artifacts, INFER_PATHS, is_int8, resolve_path,
                                     scorer_family)
from anomalyzoo.deploy.predictor import Predictor, predictor
from anomalyzoo.deploy.member_paths import LABEL as MEMBERS_LABEL
from anomalyzoo.deploy.scorer_paths import refuse_int8
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import resolve_precision
from anomalyzoo.models.focus import reads_focus
from anomalyzoo.models.protocols import FrameScorer, Reconstructor
from anomalyzoo.models.weights import load_checkpoint, network_state
from anomalyzoo.models.zoo import build_network
from anomalyzoo.registry import MODELS, SCORES, load_all
from anomalyzoo.runs.layout import CONFIG, EXPORT_META
from anomalyzoo.runs.reading import optional_file
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.scores import build_score, score_key
from anomalyzoo.decision.thresholds import FORCE_DEGENERATE, ThresholdPolicy, degenerate, policy_from_state

log = logging.getLogger(__name__)
ERROR = "error"  # the key of the run's own score in a deployed model's Predictor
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
    model_config: dict | None = None  # the training run's resolved model group (runs only): export keeps it
    # the CPU path the test stage ran (its threshold was fitted on that path's errors): what the
    # stream's measuring auto checks each candidate against; None: the precision's reference
    test_path: str | None = None
    # how the training run's frames were resized (data/preprocess.py): a stream prepares its
    # frames the same way, whatever the newest version is
    preprocess_version: int = LEGACY_VERSION
    threshold_from: Path | None = None  # the file the fitted threshold was read from
    # why the threshold flags every frame or none (thresholds.degenerate: a run's judged on its
    # calibration errors too, an export's by its band alone), None when it does neither
    degenerate: str | None = None

    def __post_init__(self):
        self.score_fn = build_score(OmegaConf.create(self.score_cfg))
        self.policy: ThresholdPolicy = policy_from_state(self.threshold)

    @property
    def reference_path(self) -> str:
        """What ``auto``'s candidates must agree with on a CPU (stream/auto_path.py); a
        FrameScorer's is fp32, or bf16 for one whose features run in bf16 at a bf16 precision
        (deploy/scorer_paths.py): ``auto``'s torch path on a CPU (deploy/paths.resolve_path)."""
        if self.test_path:
            return self.test_path
        return resolve_path(AUTO, self.precision, "cpu", scores_frames=self.scores_frames,
                            bf16_features=self.bf16_features)

    @property
    def clip(self) -> ClipSpec:
        """The clip the model scores (data/clips.py): one frame, or a temporal model's clip."""
        return self.artifacts.input_clip

    @property
    def reads_focus(self) -> bool:
        """Its errors need each frame's native focus beside the pixels (models/focus.py)."""
        return reads_focus(self.artifacts.net)

    @property
    def bf16_features(self) -> bool:
        """A FrameScorer whose features run in bf16 at a bf16 precision (deploy/scorer_paths.py)."""
        # the network is asked at a bf16 precision only: an fp32 export's ONNX paths never load
        # its weights.pt
        return (self.scores_frames and not self.artifacts.onnx_only
                and scorer_family(self.precision, lambda: getattr(self.artifacts.network(),
                                                                  "bf16_features", False)) == BF16)

    @property
    def scores_frames(self) -> bool:
        """A FrameScorer (from a run or an export): its scorer paths (deploy/scorer_paths.py)."""
        return self.artifacts.frame_scorer

    def predictor(self, infer_path: str = AUTO, threads: int | None = None) -> Predictor:
        """A Predictor on ``infer_path`` (deploy/predictor.py) whose one score, ERROR, is the
        run's; ``threads`` intra-op threads (None: the library's default)."""
        art = replace(self.artifacts_for(infer_path), threads=threads)
        return predictor(art, self.precision, infer_path, {ERROR: self.score_fn})

    def cache_calibration_in(self, cache_dir) -> None:
        """Calibrate int8 on frames cached in ``cache_dir`` (the command's data.cache_dir),
        never where the run's stored config says: that names another machine's, or another
        user's, directory."""
        if self.calib_source is not None:
            source = self.calib_source.copy()
            source.cache_dir = cache_dir
            self.calib_source = source

    def artifacts_for(self, path: str) -> Artifacts:
        """The artifacts, with calibration frames loaded when int8 has to be quantized here."""
        art = self.artifacts
        if is_int8(path) and self.scores_frames:
            raise refuse_int8(self.model_name)
        if is_int8(path) and art.int8_file is None and art.calib_images is None:
            if self.calib_source is None:
                raise AnomalyzooError("this export has no int8 model; re-export with "
                                      "export.int8=true", path=self.origin, key="infer.path")
            art = replace(art, calib_images=calibration_frames(self.calib_source, self.clip))
        return art


def cpu_test_path(recorded, path: Path) -> str | None:
    """The inference path a run's test stage recorded, when it is one a CPU runs (a GPU run's
    cuda path is not: its CPU stream checks against the precision's reference); refused when
    it names no path (one line naming the file). A fused run's ``members:a,b`` (its members on
    different paths, deploy/member_paths.py) gives None: each member has its own reference."""
    if recorded is None:
        return None
    if isinstance(recorded, str) and recorded.startswith(MEMBERS_LABEL):
        if all(m in INFER_PATHS for m in recorded[len(MEMBERS_LABEL):].split(",")):
            return None
    if not isinstance(recorded, str) or recorded not in INFER_PATHS:
        raise AnomalyzooError(f"infer_path {recorded!r} names no inference path; available: "
                              f"{', '.join(INFER_PATHS.list())}", path=path, key="infer_path")
    return recorded if INFER_PATHS.get(recorded).device == "cpu" else None


def calibration_frames(data_cfg, clip: ClipSpec = SINGLE_FRAME) -> np.ndarray:
    """Evenly spaced normal frames (a temporal model's clips) of the run's calibration split,
    from the frame cache."""
    return calibration_sample(clip_view(build_splits(data_cfg)["calib"], clip, "calib").frames)


def calibration_sample(frames) -> np.ndarray:
    """At most CALIB_FRAMES_FOR_INT8 evenly spaced of ``frames`` (uint8 ``[N, S, S, 3]``)."""
    take = np.linspace(0, len(frames) - 1, min(len(frames), CALIB_FRAMES_FOR_INT8)).astype(int)
    return np.asarray(frames[take])


def load_run(run: Path, focus_frames: bool = False) -> DeployedModel:
    """A training run, or a ``task=test`` re-evaluation of one: the score and fitted threshold
    come from ``run``, the network and preprocessing from the run that trained it.
    ``focus_frames``: the caller hands the predictor each frame's native focus (the stream
    does); else (an export, whose ONNX graph takes the pixels only) a model that reads it is
    refused with one line naming ``model``."""
    load_all()  # plugin models (e.g. tiny_ae) must be registered before the build
    run_dir = RunDir.open(run)
    cfg = run_dir.config()
    metrics = run_dir.metrics()
    threshold = check_threshold(metrics.get("threshold"), run_dir.metrics_path)
    params = metrics.get("params") or {}
    if not isinstance(params, dict):
        raise AnomalyzooError(f"params must be a mapping, got {params!r:.80}",
                              path=run_dir.metrics_path, key="params")
    # runs from before precision was recorded were evaluated at this machine's auto choice
    precision = params.get("precision") or resolve_precision("auto", "cpu")
    trained = run_dir.trained_from()
    train_cfg = trained.config()
    net = fitted_network(train_cfg.model, network_state(trained), trained.path / CONFIG,
                         trained.checkpoint_dir)
    if reads_focus(net) and not focus_frames:
        raise AnomalyzooError(f"model '{train_cfg.model.name}' scores each frame's native focus "
                              f"measure, which an ONNX graph does not take (it takes the pixels "
                              f"only): stream the run directory itself (task=stream "
                              f"from_run=<run> infer.path=auto or eager)",
                              path=trained.path / CONFIG, key="model")
    net = net.float().eval().to(memory_format=torch.contiguous_format)
    size = int(train_cfg.model.input_size)
    # a known score, or one line naming the run's config.yaml, before the model is built on it
    SCORES.get(cfg.score.get("name"), key="score.name", path=run_dir.path / CONFIG)
    try:
        model = DeployedModel(
            model_name=str(train_cfg.model.name), image_size=size, stride=int(train_cfg.data.stride),
            score_cfg=OmegaConf.to_container(cfg.score, resolve=True),
            threshold=threshold, artifacts=Artifacts(net, size),
            origin=run_dir.path, weights_from=trained.path, precision=str(precision),
            test_path=cpu_test_path(params.get("infer_path"), run_dir.metrics_path),
            calib_source=train_cfg.data, model_config=OmegaConf.to_container(train_cfg.model, resolve=True),
            preprocess_version=recorded_version(train_cfg.data, trained.path / CONFIG),
            threshold_from=run_dir.metrics_path)
    except AnomalyzooError as exc:  # the score refused the settings of the run's config.yaml
        if exc.path is not None:
            raise
        raise AnomalyzooError(exc.message, path=run_dir.path / CONFIG, key=exc.key or "score") from None
    model.degenerate = degenerate(model.policy, *_calibration(run_dir, cfg.score))
    return model


def _calibration(run_dir: RunDir, score_cfg) -> tuple:
    """(errors, videos, frames) of the run's calibration split under its score, what its
    threshold was fitted on; (None, None, None) when the run stores none (its threshold is
    then judged by its band alone, as an export's is)."""
    try:
        store = run_dir.errors()
    except AnomalyzooError:  # a stream never needed errors.npz: its absence refuses nothing
        return None, None, None
    key = score_key(score_cfg)
    if not store.has("calib", key):
        return None, None, None
    meta = store.meta("calib")
    return store.errors("calib", key), meta["videos"], meta["frames"]


def _build(model_cfg: DictConfig, config_path: Path, scores_frames: bool | None = None) -> nn.Module:
    """The network ``model_cfg`` (read from ``config_path``) builds, or one line naming that
    file and the key; ``scores_frames`` (exports): it must be of the kind io.output says."""
    MODELS.get(model_cfg.get("name"), key="model.name", path=config_path)
    try:
        net = build_network(model_cfg)
    except AnomalyzooError as exc:
        raise AnomalyzooError(exc.message, path=config_path, key=exc.key or "model") from None
    except Exception as exc:  # noqa: BLE001 - a builder given a crafted config fails in its own ways
        first = (str(exc).strip().splitlines() or [""])[0]
        raise AnomalyzooError(f"the model config does not build a network: "
                              f"{type(exc).__name__}: {first}", path=config_path, key="model") from None
    if scores_frames is None:
        return net
    kind = FrameScorer if scores_frames else Reconstructor
    if not isinstance(net, kind):
        raise AnomalyzooError(f"model '{model_cfg.name}' is not a {kind.__name__}, which io.output "
                              f"{ONNX_ERRORS if scores_frames else 'recon'!r} says the export "
                              f"holds", path=config_path, key="io.output")
    return net


def fitted_network(model_cfg: DictConfig, state: dict, config_path: Path, weights_path: Path,
                   scores_frames: bool | None = None) -> nn.Module:
    """The network ``model_cfg`` (read from ``config_path``) builds, holding ``state``. It is first
    built on PyTorch's meta device (no memory), so a config that does not fit the weights (a
    crafted size that would allocate more than the machine has, a key renamed) is one line
    naming ``weights_path`` before any memory is given to it."""
    with torch.device("meta"):
        expected = {k: tuple(v.shape)
                    for k, v in _build(model_cfg, config_path, scores_frames).state_dict().items()}
    got = {k: tuple(v.shape) if torch.is_tensor(v) else type(v).__name__ for k, v in state.items()}
    if got != expected:
        missing, extra = sorted(expected.keys() - got.keys()), sorted(got.keys() - expected.keys())
        wrong = sorted(k for k in expected.keys() & got.keys() if expected[k] != got[k])
        what = (f"missing {missing[0]!r}" if missing else f"unexpected {extra[0]!r}" if extra
                else f"{wrong[0]!r} is {got[wrong[0]]}, the model config builds {expected[wrong[0]]}")
        raise AnomalyzooError(f"the state dict does not fit the model config of {config_path.name} "
                              f"({what}; {len(missing)} missing, {len(extra)} unexpected, "
                              f"{len(wrong)} of another shape)", path=weights_path)
    net = _build(model_cfg, config_path, scores_frames)
    net.load_state_dict(state)
    return net


def load_network(model: dict, weights: Path, meta_path: Path, scores_frames: bool = False) -> nn.Module:
    """A version-2 export's network: built from export.json's model config, its weights from
    ``weights.pt`` loaded ``weights_only`` (a pickle that would call code is refused)."""
    return fitted_network(OmegaConf.create(model), load_checkpoint(weights)["state_dict"],
                          meta_path, weights, scores_frames).float().eval()


def _check_clip(model: dict, clip: ClipSpec, meta_path: Path, scores_frames: bool) -> None:
    """preprocessing.clip is the clip the model config builds (on the meta device: no
    weights), so that no path, ONNX included, is fed clips spaced otherwise than in training."""
    with torch.device("meta"):
        built = clip_of(_build(OmegaConf.create(model), meta_path, scores_frames))
    if built != clip:
        raise AnomalyzooError(f"the model config takes clips of {built.length} frame(s), "
                              f"{built.stride} apart; preprocessing.clip says {clip.length}, "
                              f"{clip.stride} apart", path=meta_path, key="preprocessing.clip")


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
    onnx_file = export_file(export_dir, meta_path, files, "onnx")
    int8 = export_file(export_dir, meta_path, files, "onnx_int8", required=False)
    size = meta["preprocessing"]["image_size"]
    clip = export_clip(meta, meta_path)
    for model_file in filter(None, (onnx_file, int8)):
        check_onnx_input(model_file, size, meta_path, meta["io"], clip)
    # Which loader runs is never decided by export.json alone: every loader here is safe (ONNX
    # Runtime parses a graph; weights.pt loads weights_only into a network the registry builds),
    # so format_version and precision only choose among safe loaders. model.pt2, which
    # torch.export.load would unpickle, is never opened, whatever the file says.
    scores_frames = meta["io"]["output"] == ONNX_ERRORS
    if meta["format_version"] == ONNX_ONLY_VERSION:
        name, onnx_only = meta["model"], True
        load_net = functools.partial(_refuse_torch_paths, meta, meta_path)
    else:
        name, onnx_only = meta["model"]["name"], False
        load_net = functools.partial(load_network, meta["model"],
                                     export_file(export_dir, meta_path, files, "weights"), meta_path,
                                     scores_frames)
        if clip.temporal or "clip" in meta["model"]:  # a frame model's ONNX paths build nothing
            _check_clip(meta["model"], clip, meta_path, scores_frames)
    precision = meta.get("precision")
    try:
        model = DeployedModel(
            model_name=name, image_size=size, stride=meta["preprocessing"]["stride"],
            score_cfg=meta["score"], threshold=meta["threshold"],
            artifacts=Artifacts(None, size, load_net=load_net, onnx_only=onnx_only,
                                scores_frames=scores_frames, onnx_file=onnx_file, int8_file=int8,
                                clip=clip),
            origin=export_dir, weights_from=export_dir,
            precision=str(precision) if isinstance(precision, str) else resolve_precision("auto", "cpu"),
            test_path=cpu_test_path(meta.get("infer_path"), meta_path),
            preprocess_version=export_preprocess_version(meta), threshold_from=meta_path)
    except AnomalyzooError as exc:  # the score or threshold policy refused its stored settings
        if exc.path is not None:
            raise
        raise AnomalyzooError(exc.message, path=meta_path, key=exc.key) from None
    # an export holds no calibration errors: its threshold is judged by its band alone
    model.degenerate = degenerate(model.policy)
    return model


def load_deployed(directory, focus_frames: bool = False) -> DeployedModel:
    """A run directory or an export directory (one holding export.json: a FIFO or a device
    there is refused, never taken for a run directory without one); ``focus_frames``: as
    ``load_run``'s (an export never holds a model that reads the native focus)."""
    path = Path(directory)
    if not path.is_dir():
        raise AnomalyzooError("run or export directory does not exist", path=path, key="from_run")
    if optional_file(path / EXPORT_META, EXPORT_META) is not None:
        return load_export(path)
    return load_run(path, focus_frames)


def refuse_degenerate(model: DeployedModel, forced) -> None:
    """A threshold that flags every frame or none (``model.degenerate``) is not deployed, by
    the stream or into an export, unless ``forced`` (``stream.allow_degenerate_threshold``)."""
    if not isinstance(forced, bool):
        raise AnomalyzooError(f"must be true or false, got {forced!r}", key=FORCE_DEGENERATE)
    if model.degenerate and not forced:
        raise AnomalyzooError(f"threshold={model.threshold.get('name')} {model.degenerate}; "
                              f"refused: fit another (task=test from_run=<run> threshold=..., "
                              f"then re-export), or deploy it anyway with "
                              f"{FORCE_DEGENERATE}=true", path=model.threshold_from,
                              key="threshold")

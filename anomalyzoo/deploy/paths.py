"""Inference paths (``infer.path=<name>``): one trained network, several ways to run it.

Every path turns a float batch ``[B, 3, S, S]`` in [0, 1] into a float32
reconstruction on the CPU, so scores and thresholds downstream never know which
path ran. Each path is registered (``INFER_PATHS``, in the table at the end of this
module) as an ``InferPath``: how it is built, and what it is: its precision family, its
library, where it runs, whether it is a precision's reference, compiled, a FrameScorer's
path too, in need of native bf16. Everything that picks paths reads these declarations:
``resolve_path`` (what ``infer.path`` names, ``auto`` included: the reference path of the
precision), the FrameScorer rule (deploy/scorer_paths.py), a fused detector's member paths
(deploy/member_paths.py), the int8 refusal (deploy/model.py) and the stream's measuring
``auto`` (stream/auto_path.py), so a path a plugin registers takes part wherever its
declaration fits. The ONNX Runtime and OpenVINO paths (``graph``) run an ONNX file: an
export's own spares loading its torch network. deploy/predictor.py is the one entry that
builds a path and scores frames with it.
"""
from __future__ import annotations

import contextlib
import copy
import functools
import importlib.util
import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from anomalyzoo.data.clips import SINGLE_FRAME, ClipSpec, clip_of
from anomalyzoo.deploy.onnx import ONNX_INPUT, ONNX_OUTPUT, export_onnx, quantize_int8
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cpu_has_bf16, stream_threads
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.registry import Registry
from anomalyzoo.runs.layout import ONNX_INT8, ONNX_MODEL

log = logging.getLogger(__name__)

# a path: float [B, 3, S, S] in [0, 1] (a clip model's [B, 3*length, S, S]) -> float32
# reconstruction (a frame predictor's prediction of the last frame) [B, 3, S, S] on the CPU
Reconstruct = Callable[[torch.Tensor], torch.Tensor]
AUTO = "auto"  # infer.path=auto: not a path; resolve_path (and the stream's measuring auto) choose
FP32, BF16, FP16, INT8 = "fp32", "bf16", "fp16", "int8"    # precision families
TORCH, ONNXRUNTIME, OPENVINO = "torch", "onnxruntime", "openvino"  # libraries
LIBRARY_PACKAGES = {ONNXRUNTIME: "onnxruntime", OPENVINO: "openvino"}  # what auto checks is installed


@dataclass(frozen=True)
class InferPath:
    """A registered inference path: ``build`` (Artifacts -> Reconstruct) and what it is.

    Calling it builds it, so ``INFER_PATHS.get(name)(art)`` is the path's Reconstruct. A
    FrameScorer never calls ``build``: on a path declared ``frame_scorer`` it runs through
    deploy/scorer_paths.py's runner for the path's library and precision."""

    build: Callable[["Artifacts"], Reconstruct]
    precision: str               # its precision family: fp32 | bf16 | fp16 | int8
    library: str                 # torch | onnxruntime | openvino
    device: str = "cpu"          # where torch runs it (cpu | cuda); a graph's runtime picks its own
    # the path the test stage runs at its precision on its device (``infer.path=auto`` there),
    # and what every other path of that precision is checked against
    reference: bool = False
    compiled: bool = False       # torch.compile: compiling outlasts auto's probe; run by name only
    frame_scorer: bool = False   # a FrameScorer (a fused detector's FrameScorer member too) runs on it
    # refused on a CPU without native bf16 (AMX / AVX512-BF16), where the library would quietly
    # run f32 or emulate bf16; the torch bf16 paths run there, emulated and slow, and warn
    native_bf16: bool = False

    def __call__(self, art: "Artifacts") -> Reconstruct:
        return self.build(art)

    @property
    def int8(self) -> bool:
        """Statically quantized, calibrated on normal frames: never another path's precision,
        never a FrameScorer's (deploy/scorer_paths.refuse_int8)."""
        return self.precision == INT8

    @property
    def graph(self) -> bool:
        """Runs an ONNX file: an export's never loads its torch network for it."""
        return self.library != TORCH

    @property
    def member(self) -> bool:
        """A fused detector's Reconstructor member runs on it: every path but int8, which has no
        calibration frames of the member's (deploy/member_paths.py)."""
        return not self.int8


class PathRegistry(Registry):
    """The inference paths: a Registry whose entries are InferPaths (what each path is), kept
    in registration order, the order the stream's ``auto`` measures a precision's paths in."""

    def register(self, name: str) -> Callable[[InferPath], InferPath]:
        """Decorator; a path publishes no config (``infer.path`` names it). A second reference
        of one precision family on one device is refused: the test stage runs the one."""
        add = super().register(name)

        def declared(path: InferPath) -> InferPath:
            if not isinstance(path, InferPath):
                raise AnomalyzooError(f"inference path '{name}' must be registered as an "
                                      f"InferPath (deploy/paths.py: how it is built and what it "
                                      f"is), got {path!r:.80}")
            if path.reference:
                existing = self.reference(path.precision, path.device)
                if existing not in (None, name):
                    raise AnomalyzooError(f"inference path '{name}' is declared the reference of "
                                          f"{path.precision} on {path.device}, which '{existing}' "
                                          f"already is: a precision has one reference path (what "
                                          f"the test stage runs); register it with reference=False")
            return add(path)

        return declared

    def declared(self) -> dict[str, InferPath]:
        """Every path's declaration, in registration order."""
        return dict(self._items)

    def reference(self, family: str, device: str) -> str | None:
        """The path declared the reference of a precision ``family`` on ``device``; None: none."""
        return next((n for n, p in self._items.items()
                     if p.reference and p.precision == family and p.device == device), None)

    def declaration(self, name) -> InferPath | None:
        """``name``'s declaration; None for a name that is no path (``auto``, a fused label)."""
        return self._items.get(name) if isinstance(name, str) else None


INFER_PATHS = PathRegistry("inference path")


def is_int8(name: str) -> bool:
    """Whether ``name`` is a statically quantized path (InferPath.int8)."""
    path = INFER_PATHS.declaration(name)
    return path is not None and path.int8


def is_graph(name: str) -> bool:
    """Whether ``name`` runs an ONNX file (InferPath.graph)."""
    path = INFER_PATHS.declaration(name)
    return path is not None and path.graph


def precision_family(precision: str) -> str:
    """A Lightning ``precision`` -> the precision family of the paths that run it."""
    return BF16 if precision.startswith("bf16") else FP16 if precision.startswith("16") else FP32


def scorer_family(precision: str, bf16_features: bool | Callable[[], bool]) -> str:
    """The precision family a FrameScorer runs at (deploy/scorer_paths.py), decided here only:
    bf16 for one whose features may run in bf16 (``bf16_features``: a model's flag, or a
    callable that reads it, asked only at a bf16 precision so that an fp32 export never loads
    its network to answer) at a bf16 run ``precision``; else fp32 (exact feature values)."""
    if precision_family(precision) != BF16:
        return FP32
    return BF16 if (bf16_features() if callable(bf16_features) else bf16_features) else FP32


@dataclass(frozen=True)
class Artifacts:
    """What a path may build from: the network, and files an export already wrote.

    Immutable: a caller that needs other settings makes a copy with
    ``dataclasses.replace``. The network of an export is loaded on first use and
    on-demand ONNX files go to one scratch directory per Artifacts; both are cached,
    never assigned.
    """

    net: nn.Module | None              # fp32, eval mode; None: an export's, loaded by load_net
    image_size: int | None = None      # needed only by the ONNX paths
    # an export's network, rebuilt from its config and weights_only state dict; called by torch
    # paths only, so infer.path=onnx/int8 never read weights.pt
    load_net: Callable[[], nn.Module] | None = None
    onnx_only: bool = False            # a version-1 export: load_net refuses, auto runs ONNX
    # an export whose ONNX graph gives per-frame errors (export.json's io.output) and whose
    # load_net builds a FrameScorer; None: the kind of ``net``
    scores_frames: bool | None = None
    onnx_file: Path | None = None      # fp32 ONNX (exported into scratch on demand when missing)
    int8_file: Path | None = None      # statically quantized ONNX (likewise)
    calib_images: np.ndarray | None = None  # uint8 [N, S, S, 3] normal frames, for int8
    threads: int | None = None         # intra-op threads; None = the library default
    workdir: Path | None = None        # where on-demand ONNX files go; None = a fresh temp dir
    clip: ClipSpec | None = None       # the clip the network takes (an export's); None: the net's

    @property
    def input_clip(self) -> ClipSpec:
        """The clip (data/clips.py) every path's input is: ``[B, 3*length, S, S]``."""
        if self.clip is not None:
            return self.clip
        return clip_of(self.net) if self.net is not None else SINGLE_FRAME

    def network(self) -> nn.Module:
        return self.net if self.net is not None else self._loaded_net

    @property
    def frame_scorer(self) -> bool:
        """A FrameScorer's: its paths give errors (deploy/scorer_paths.py), not reconstructions."""
        return self.scores_frames if self.scores_frames is not None else isinstance(self.net, FrameScorer)

    @functools.cached_property
    def _loaded_net(self) -> nn.Module:
        if self.load_net is None:
            raise AnomalyzooError("no network to run on this inference path", key="infer.path")
        return self.load_net()

    @functools.cached_property
    def _scratch_dir(self) -> Path:
        return self.workdir or Path(tempfile.mkdtemp(prefix="anomalyzoo-infer-"))

    def scratch(self, name: str) -> Path:
        return self._scratch_dir / name


def _torch_predictor(net: nn.Module, channels_last: bool, autocast) -> Reconstruct:
    if channels_last:
        net = net.to(memory_format=torch.channels_last)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    device = next(net.parameters()).device

    @torch.inference_mode()
    def reconstruct(x: torch.Tensor) -> torch.Tensor:
        x = x.to(device, non_blocking=True).contiguous(memory_format=fmt)
        with autocast():
            return net(x).float().cpu()

    return reconstruct


def eager(art: Artifacts) -> Reconstruct:
    """fp32 PyTorch, NCHW: the reference every other path is checked against."""
    return _torch_predictor(art.network(), False, contextlib.nullcontext)


def channels_last(art: Artifacts) -> Reconstruct:
    """fp32 PyTorch, NHWC: oneDNN's blocked conv kernels instead of the slow NCHW ones at batch 1."""
    return _torch_predictor(art.network(), True, contextlib.nullcontext)


def fold_batchnorm(net: nn.Module) -> nn.Module:
    """A copy of ``net`` with every eval-mode BatchNorm2d folded into the conv before it
    (torch.fx); ``net`` itself is returned when it cannot be traced or has no BN module."""
    from torch.fx.experimental.optimization import fuse

    if not any(isinstance(m, nn.BatchNorm2d) for m in net.modules()):
        log.warning("infer.path=fused: the network has no BatchNorm2d module to fold; "
                    "running it as channels_last")
        return net
    try:
        return fuse(net)
    except Exception as exc:  # noqa: BLE001 - fx tracing fails in model-specific ways
        log.warning("infer.path=fused: cannot trace the network (%s); running it unfused", exc)
        return net


def fused(art: Artifacts) -> Reconstruct:
    """channels_last with BatchNorm folded into the convolutions: one op fewer per conv."""
    return _torch_predictor(fold_batchnorm(art.network()), True, contextlib.nullcontext)


def bf16(art: Artifacts) -> Reconstruct:
    """NHWC + bf16 autocast: a win only with AMX / AVX512-BF16."""
    _warn_emulated_bf16("bf16")
    return _torch_predictor(art.network(), True, lambda: torch.autocast("cpu", dtype=torch.bfloat16))


def _warn_emulated_bf16(path: str) -> None:
    if not cpu_has_bf16():
        log.warning("infer.path=%s on a CPU without native bf16: it is emulated and much "
                    "slower than fp32 here (infer.path=auto avoids it)", path)


def _bf16_network(art: Artifacts) -> nn.Module:
    """A copy of the network with bf16 weights in NHWC (the shared fp32 one stays as it is)."""
    return copy.deepcopy(art.network()).to(dtype=torch.bfloat16, memory_format=torch.channels_last)


def _bf16_predictor(net: nn.Module) -> Reconstruct:
    device = next(net.parameters()).device

    @torch.inference_mode()
    def reconstruct(x: torch.Tensor) -> torch.Tensor:
        x = x.to(device, torch.bfloat16).contiguous(memory_format=torch.channels_last)
        return net(x).float().cpu()

    return reconstruct


def bf16_weights(art: Artifacts) -> Reconstruct:
    """bf16 weights and activations throughout, NHWC (no autocast casts per op): AMX only."""
    _warn_emulated_bf16("bf16_weights")
    return _bf16_predictor(_bf16_network(art))


def compile_bf16(art: Artifacts) -> Reconstruct:
    """torch.compile (Inductor) of bf16_weights: fused bf16 kernels around oneDNN's AMX convs."""
    _warn_emulated_bf16("compile_bf16")
    return _bf16_predictor(torch.compile(_bf16_network(art)))


def compiled(art: Artifacts) -> Reconstruct:
    """torch.compile (Inductor) of the NHWC fp32 network: fuses BN+ReLU+add around the convs."""
    # default dynamic=None: a second batch size recompiles once with a symbolic batch, not per size
    net = torch.compile(art.network().to(memory_format=torch.channels_last))
    return _torch_predictor(net, True, contextlib.nullcontext)


def _cuda_path(dtype: torch.dtype | None) -> Callable[[Artifacts], Reconstruct]:
    def build(art: Artifacts) -> Reconstruct:
        if not torch.cuda.is_available():
            raise AnomalyzooError("no CUDA device is available on this machine", key="infer.path")
        if dtype is torch.bfloat16 and not torch.cuda.is_bf16_supported():
            raise AnomalyzooError("this GPU has no bf16 support; use cuda_fp16", key="infer.path")
        torch.backends.cudnn.benchmark = True  # fixed input size: let cuDNN pick its fastest kernels
        autocast = (contextlib.nullcontext if dtype is None
                    else lambda: torch.autocast("cuda", dtype=dtype))
        return _torch_predictor(art.network().cuda(), True, autocast)
    return build


def ort_session(model_file: Path, threads: int | None):
    """An ONNX Runtime session on ``model_file``: all graph optimisations, idle threads asleep."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # idle ORT threads spin by default: on 2 cores that starves the decode thread of the stream
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if threads:
        opts.intra_op_num_threads = int(threads)
    providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider")
                 if p in ort.get_available_providers()]
    return ort.InferenceSession(str(model_file), opts, providers=providers)


def _ort_predictor(model_file: Path, threads: int | None) -> Reconstruct:
    session = ort_session(model_file, threads)

    def reconstruct(x: torch.Tensor) -> torch.Tensor:
        out = session.run([ONNX_OUTPUT], {ONNX_INPUT: x.numpy()})[0]
        return torch.from_numpy(out)

    return reconstruct


def _made_once(given: Path | None, scratch: Path, make: Callable[[Path], Path]) -> Path:
    """The export's file when it has one, else ``scratch``, made on first use and then reused."""
    if given is not None:
        return given
    return scratch if scratch.is_file() else make(scratch)


def fp32_onnx(art: Artifacts) -> Path:
    """The fp32 ONNX file: the export's, or one exported from the network on first use."""
    return _made_once(art.onnx_file, art.scratch(ONNX_MODEL),
                      lambda path: export_onnx(art.network(), art.image_size, path))


def int8_model(art: Artifacts) -> Path:
    """The static int8 ONNX file: the export's, or one quantized on the calibration frames."""
    return _made_once(art.int8_file, art.scratch(ONNX_INT8),
                      lambda path: quantize_int8(fp32_onnx(art), art.calib_images, path))


def onnx_runtime(art: Artifacts) -> Reconstruct:
    """ONNX Runtime on the fp32 export (CUDA provider when installed, else CPU)."""
    return _ort_predictor(fp32_onnx(art), art.threads)


def int8(art: Artifacts) -> Reconstruct:
    """ONNX Runtime on a static int8 model: check AUROC against eager before deploying it."""
    return _ort_predictor(int8_model(art), art.threads)


def _openvino():
    try:
        import openvino
    except ImportError:
        raise AnomalyzooError("the openvino paths need OpenVINO: `pip install anomalyzoo[openvino]`",
                              key="infer.path") from None
    return openvino


def openvino_compiled(model, threads: int | None, bf16: bool):
    """``model`` (an ONNX file, or an ``openvino.Model``) compiled once by OpenVINO's CPU
    plugin for latency, its batch left dynamic (every batch size runs on the one compiled
    model), computing in bf16 or f32."""
    # always explicit: on a CPU with native bf16 the plugin's own default is bf16, not f32
    config = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_PRECISION_HINT": "bf16" if bf16 else "f32"}
    if threads:
        config["INFERENCE_NUM_THREADS"] = int(threads)
    model = str(model) if isinstance(model, Path) else model
    return _openvino().Core().compile_model(model, "CPU", config)


def openvino_reconstruct(compiled) -> Reconstruct:
    """A compiled reconstruction graph (``ONNX_INPUT`` -> ``ONNX_OUTPUT``) as a path."""
    request, output = compiled.create_infer_request(), compiled.output(ONNX_OUTPUT)

    def reconstruct(x: torch.Tensor) -> torch.Tensor:
        # the input is copied in; share_outputs=False (the default) copies the output out of
        # the request's buffer, which the next call overwrites
        return torch.from_numpy(request.infer({ONNX_INPUT: x.numpy()})[output])

    return reconstruct


def _openvino_predictor(art: Artifacts, bf16: bool) -> Reconstruct:
    if bf16:
        require_native_bf16("openvino_bf16")
    _openvino()  # missing: one line, before the ONNX file is exported
    return openvino_reconstruct(openvino_compiled(fp32_onnx(art), art.threads, bf16))


def require_native_bf16(path: str) -> None:
    """OpenVINO's plugin would quietly run f32 or emulate bf16 on a CPU without native bf16:
    neither is the path that was asked for, so ``path`` is refused there with one line."""
    if not cpu_has_bf16():
        raise AnomalyzooError(f"infer.path={path} needs native bf16 (AMX / AVX512-BF16), which "
                              f"this CPU lacks; use infer.path=openvino", key="infer.path")


def openvino_fp32(art: Artifacts) -> Reconstruct:
    """OpenVINO's CPU plugin on the fp32 export, in f32."""
    return _openvino_predictor(art, bf16=False)


def openvino_bf16(art: Artifacts) -> Reconstruct:
    """OpenVINO's CPU plugin on the fp32 export, computing in bf16: native bf16 CPUs only."""
    return _openvino_predictor(art, bf16=True)


def openvino_int8(art: Artifacts) -> Reconstruct:
    """OpenVINO's CPU plugin on the static int8 model (the ``int8`` path's QDQ file, the same
    calibration), with OpenVINO's int8 kernels: a fast path on a CPU without native bf16 (its
    speed against ONNX Runtime's int8: benchmarks/openvino_int8.py, docs/benchmarks.md,
    "OpenVINO's own int8 (NNCF)");
    like int8, check AUROC against eager first."""
    _openvino()
    return openvino_reconstruct(openvino_compiled(int8_model(art), art.threads, bf16=False))


def path_threads(setting, path: str) -> int | None:
    """The stream's intra-op threads for ``path``: the ``threads`` setting when given; else
    cores - 1 for torch paths (the decoder keeps a core: hardware.stream_threads) and
    ONNX Runtime's default (all cores) for its paths, whose idle threads sleep.
    OpenVINO's paths count as torch paths here: its latency hint pins one worker per core
    (ENABLE_CPU_PINNING), so all cores would leave the decoder none. The latency each choice
    gives beside the decoder: ``benchmarks/inference_paths.py --latency`` (docs/benchmarks.md,
    "Threads and OpenMP waiting: realtime latency"). A name that is no path (a fused label)
    counts as torch's."""
    declared = INFER_PATHS.declaration(path)
    if setting or declared is None or declared.library != ONNXRUNTIME:
        return stream_threads(setting)
    return None


def require_onnxruntime_for_v1(have_onnxruntime: bool) -> None:
    """A version-1 export's network runs on ONNX Runtime only: one line when it is missing."""
    if not have_onnxruntime:
        raise AnomalyzooError("a version-1 export streams on ONNX Runtime only: `pip install "
                              "anomalyzoo[export]`, or re-export it", key="infer.path")


# What each path is, in registration order: the order auto measures a precision's paths in
# (stream/auto_path.py). Every reader of a path's kind reads these declarations.
for _name, _declared in (
    ("onnx", InferPath(onnx_runtime, FP32, ONNXRUNTIME, frame_scorer=True)),
    ("openvino", InferPath(openvino_fp32, FP32, OPENVINO, frame_scorer=True)),
    ("channels_last", InferPath(channels_last, FP32, TORCH)),
    ("fused", InferPath(fused, FP32, TORCH)),
    ("eager", InferPath(eager, FP32, TORCH, reference=True, frame_scorer=True)),
    ("bf16", InferPath(bf16, BF16, TORCH, reference=True, frame_scorer=True)),
    ("bf16_weights", InferPath(bf16_weights, BF16, TORCH)),
    ("openvino_bf16", InferPath(openvino_bf16, BF16, OPENVINO, frame_scorer=True, native_bf16=True)),
    ("int8", InferPath(int8, INT8, ONNXRUNTIME)),
    ("openvino_int8", InferPath(openvino_int8, INT8, OPENVINO)),
    ("compile", InferPath(compiled, FP32, TORCH, compiled=True)),
    ("compile_bf16", InferPath(compile_bf16, BF16, TORCH, compiled=True)),
    ("cuda", InferPath(_cuda_path(None), FP32, TORCH, "cuda", reference=True, frame_scorer=True)),
    ("cuda_fp16", InferPath(_cuda_path(torch.float16), FP16, TORCH, "cuda", reference=True)),
    ("cuda_bf16", InferPath(_cuda_path(torch.bfloat16), BF16, TORCH, "cuda", reference=True,
                            frame_scorer=True)),
):
    INFER_PATHS.register(_name)(_declared)
del _name, _declared

# a version-1 export's network: its fp32 ONNX graph (model.onnx), on ONNX Runtime only
V1_PATH = "onnx"


def torch_device(device_type: str) -> str:
    """Where a torch path runs for a tensor's ``device_type``: cuda, else the CPU's paths."""
    return "cuda" if device_type == "cuda" else "cpu"


def reference_path(family: str, device_type: str = "cpu") -> str | None:
    """The declared reference path of a precision ``family`` on ``device_type``; None: none."""
    return INFER_PATHS.reference(family, torch_device(device_type))


def precision_path(precision: str, device_type: str) -> str:
    """The inference path that runs a network at a Lightning ``precision`` on ``device_type``:
    what the test stage runs, and whose precision ``auto`` keeps (the declared reference)."""
    return _reference_of(precision_family(precision), device_type, precision)


def _reference_of(family: str, device_type: str, precision: str) -> str:
    """``reference_path``, refused with one line naming the run's ``precision`` where none is
    declared (fp16 has a GPU's only)."""
    path = reference_path(family, device_type)
    if path is None:
        raise AnomalyzooError(f"precision '{precision}' needs a GPU; on a CPU use bf16-mixed or "
                              f"32-true", key="trainer.precision")
    return path


def resolve_path(infer_path: str, precision: str, device_type: str = "cpu", onnx_only: bool = False,
                 *, scores_frames: bool = False, bf16_features: bool = False) -> str:
    """The concrete path ``infer.path`` names, the same for fit's test stage, ``task=test`` and
    ``task=stream``: a named path is checked against the registered ones and kept (what it
    cannot run is refused where it is built); ``auto`` is the reference path (declared
    ``reference``) of the precision the model runs at on ``device_type``: a Reconstructor's
    at the run's ``precision``; a FrameScorer's (``scores_frames``) at ``scorer_family``'s, fp32
    or, for one whose features may run in bf16 (``bf16_features``), bf16 at a bf16 precision;
    a version-1 export's (``onnx_only``), whose network only ONNX Runtime runs: V1_PATH. On a
    CPU the stream's ``auto`` measures instead (stream/auto_path.py), among the paths whose
    errors agree with the one the test stage ran."""
    if infer_path != AUTO:
        if infer_path not in INFER_PATHS:
            raise AnomalyzooError(f"unknown inference path {infer_path!r}; available: auto, "
                                  f"{', '.join(INFER_PATHS.list())}", key="infer.path")
        return infer_path
    if onnx_only:
        require_onnxruntime_for_v1(importlib.util.find_spec("onnxruntime") is not None)
        return V1_PATH
    if scores_frames:
        return _reference_of(scorer_family(precision, bf16_features), device_type, precision)
    return precision_path(precision, device_type)

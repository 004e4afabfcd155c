"""Inference paths (``infer.path=<name>``): one trained network, several ways to run it.

Every path turns a float batch ``[B, 3, S, S]`` in [0, 1] into a float32
reconstruction on the CPU, so scores and thresholds downstream never know which
path ran. The ONNX Runtime and OpenVINO paths (``GRAPH_PATHS``) run an ONNX file: an
export's own spares loading its torch network. A FrameScorer, which gives errors
instead, has its own two paths (deploy/scorer_paths.py), built from the same
Artifacts. ``precision_path`` names the reference path of a precision: what the test
stage runs for ``infer.path=auto``, and what the stream's measuring ``auto``
(stream/auto_path.py) checks every other path against. deploy/predictor.py is the
one entry that builds a path and scores frames with it.
"""
from __future__ import annotations

import contextlib
import copy
import functools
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

INFER_PATHS = Registry("inference path")
# a path: float [B, 3, S, S] in [0, 1] (a clip model's [B, 3*length, S, S]) -> float32
# reconstruction (a frame predictor's prediction of the last frame) [B, 3, S, S] on the CPU
Reconstruct = Callable[[torch.Tensor], torch.Tensor]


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


@INFER_PATHS.register("eager")
def eager(art: Artifacts) -> Reconstruct:
    """fp32 PyTorch, NCHW: the reference every other path is checked against."""
    return _torch_predictor(art.network(), False, contextlib.nullcontext)


@INFER_PATHS.register("channels_last")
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


@INFER_PATHS.register("fused")
def fused(art: Artifacts) -> Reconstruct:
    """channels_last with BatchNorm folded into the convolutions: one op fewer per conv."""
    return _torch_predictor(fold_batchnorm(art.network()), True, contextlib.nullcontext)


@INFER_PATHS.register("bf16")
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


@INFER_PATHS.register("bf16_weights")
def bf16_weights(art: Artifacts) -> Reconstruct:
    """bf16 weights and activations throughout, NHWC (no autocast casts per op): AMX only."""
    _warn_emulated_bf16("bf16_weights")
    return _bf16_predictor(_bf16_network(art))


@INFER_PATHS.register("compile_bf16")
def compile_bf16(art: Artifacts) -> Reconstruct:
    """torch.compile (Inductor) of bf16_weights: fused bf16 kernels around oneDNN's AMX convs."""
    _warn_emulated_bf16("compile_bf16")
    return _bf16_predictor(torch.compile(_bf16_network(art)))


@INFER_PATHS.register("compile")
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


INFER_PATHS.register("cuda")(_cuda_path(None))
INFER_PATHS.register("cuda_fp16")(_cuda_path(torch.float16))
INFER_PATHS.register("cuda_bf16")(_cuda_path(torch.bfloat16))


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


@INFER_PATHS.register("onnx")
def onnx_runtime(art: Artifacts) -> Reconstruct:
    """ONNX Runtime on the fp32 export (CUDA provider when installed, else CPU)."""
    return _ort_predictor(fp32_onnx(art), art.threads)


@INFER_PATHS.register("int8")
def int8(art: Artifacts) -> Reconstruct:
    """ONNX Runtime on a static int8 model: check AUROC against eager before deploying it."""
    return _ort_predictor(int8_model(art), art.threads)


ONNX_PATHS = ("onnx", "int8")
OPENVINO_PATHS = ("openvino", "openvino_bf16", "openvino_int8")
# the statically quantized paths: calibrated on normal frames, never another path's precision
INT8_PATHS = ("int8", "openvino_int8")
# the paths that run an ONNX file: an export's never loads its torch network for them
GRAPH_PATHS = ONNX_PATHS + OPENVINO_PATHS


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


@INFER_PATHS.register("openvino")
def openvino_fp32(art: Artifacts) -> Reconstruct:
    """OpenVINO's CPU plugin on the fp32 export, in f32."""
    return _openvino_predictor(art, bf16=False)


@INFER_PATHS.register("openvino_bf16")
def openvino_bf16(art: Artifacts) -> Reconstruct:
    """OpenVINO's CPU plugin on the fp32 export, computing in bf16: native bf16 CPUs only."""
    return _openvino_predictor(art, bf16=True)


@INFER_PATHS.register("openvino_int8")
def openvino_int8(art: Artifacts) -> Reconstruct:
    """OpenVINO's CPU plugin on the static int8 model (the ``int8`` path's QDQ file, the same
    calibration): its int8 kernels, 1.4-1.9x ONNX Runtime's at batch 16 here, and the only
    fast path on a CPU without native bf16; like int8, check AUROC against eager first."""
    _openvino()
    return openvino_reconstruct(openvino_compiled(int8_model(art), art.threads, bf16=False))


def path_threads(setting, path: str) -> int | None:
    """The stream's intra-op threads for ``path``: the ``threads`` setting when given; else
    cores - 1 for torch paths (the decoder keeps a core: hardware.stream_threads) and
    ONNX Runtime's default (all cores) for its paths, whose idle threads sleep: measured
    lower latency with 2 threads than 1 beside the decoder on 2 cores (docs/benchmarks.md).
    OpenVINO's paths count as torch paths here: its latency hint pins one worker per core
    (ENABLE_CPU_PINNING), so all cores leave the decoder none: beside a busy process p99
    49 ms on 2 threads against 3.2 ms on 1 (docs/benchmarks.md, OpenVINO paths)."""
    if setting or path not in ONNX_PATHS:
        return stream_threads(setting)
    return None


def precision_path(precision: str, device_type: str) -> str:
    """The inference path that runs a network at a Lightning ``precision`` on ``device_type``:
    what the test stage runs, and whose precision ``auto`` keeps."""
    bf16, fp16 = precision.startswith("bf16"), precision.startswith("16")
    if device_type == "cuda":
        return "cuda_bf16" if bf16 else "cuda_fp16" if fp16 else "cuda"
    if fp16:
        raise AnomalyzooError(f"precision '{precision}' needs a GPU; on a CPU use bf16-mixed or "
                              f"32-true", key="trainer.precision")
    return "bf16" if bf16 else "eager"


def require_onnxruntime_for_v1(have_onnxruntime: bool) -> None:
    """A version-1 export's network runs on ONNX Runtime only: one line when it is missing."""
    if not have_onnxruntime:
        raise AnomalyzooError("a version-1 export streams on ONNX Runtime only: `pip install "
                              "anomalyzoo[export]`, or re-export it", key="infer.path")

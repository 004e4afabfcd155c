"""Which fast paths this machine supports: bf16 autocast and channels-last.

bf16 is only a win where the CPU has native bf16 (AVX512-BF16 / AMX); on
other CPUs it is emulated and can be >100x slower than fp32, so ``auto``
must check rather than assume.
"""
from __future__ import annotations

import functools
import os
from pathlib import Path

import torch


@functools.cache
def cpu_flags() -> frozenset[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


NATIVE_BF16_ENV = "ANOMALYZOO_NATIVE_BF16"


def cpu_has_bf16() -> bool:
    """Native bf16 (AMX / AVX512-BF16). ``ANOMALYZOO_NATIVE_BF16=0`` (or ``1``) overrides the
    CPU flags, e.g. to run the suite as a machine of the other kind would decide."""
    forced = os.environ.get(NATIVE_BF16_ENV)
    if forced in ("0", "1"):
        return forced == "1"
    return bool({"amx_bf16", "avx512_bf16"} & cpu_flags())


def resolve_precision(precision: str, accelerator: str) -> str:
    """Map ``auto`` to a Lightning precision string for this machine."""
    if precision != "auto":
        return precision
    if accelerator in ("gpu", "cuda", "auto") and torch.cuda.is_available():
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"
    return "bf16-mixed" if cpu_has_bf16() else "32-true"


def resolve_channels_last(setting, precision: str) -> bool:
    """channels-last pays off with oneDNN bf16 kernels or on CUDA; off otherwise."""
    if setting == "auto":
        return precision.startswith("bf16") or torch.cuda.is_available()
    return bool(setting)


def cores() -> int:
    """CPU cores this process may run on (its affinity mask, e.g. a container's cpuset)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def stream_threads(setting) -> int:
    """Intra-op threads of the stream's torch paths: the ``threads`` setting when given,
    else every core but the one the decode thread keeps (at least 1). More threads than
    that make OpenMP workers and the decoder take turns on a core: the latency tail.
    (ONNX Runtime's own pool, which does not spin, keeps all cores: infer_paths.path_threads.)"""
    if setting:
        return int(setting)
    return max(1, cores() - 1)

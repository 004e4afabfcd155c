"""Which fast paths this machine supports: bf16 autocast and channels-last.

bf16 is only a win where the CPU has native bf16 (AVX512-BF16 / AMX); on
other CPUs it is emulated and far slower than fp32 (benchmarks/inference_paths.py prints
both matmul rates), so ``auto`` must check rather than assume.
"""
from __future__ import annotations

import functools
import logging
import os
from pathlib import Path

import torch

from anomalyzoo.errors import AnomalyzooError

log = logging.getLogger(__name__)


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


# The precisions the inference paths run (deploy/paths.precision_path): Lightning's others
# (64-true, transformer-engine) would train at one precision and be scored at another.
PRECISIONS = ("auto", "32-true", "bf16-mixed", "bf16-true", "16-mixed", "16-true")
PRECISION_ALIASES = {"32": "32-true", "bf16": "bf16-mixed", "16": "16-mixed"}  # Lightning's
ACCELERATORS = ("auto", "cpu", "gpu", "cuda")  # the devices the inference paths know


def check_accelerator(accelerator: str) -> str:
    """``trainer.accelerator``, refused here when this machine cannot run it, before
    Lightning would raise its own multi-line error."""
    if accelerator not in ACCELERATORS:
        raise AnomalyzooError(f"unknown accelerator {accelerator!r}; available: "
                              f"{', '.join(ACCELERATORS)}", key="trainer.accelerator")
    if accelerator in ("gpu", "cuda") and not torch.cuda.is_available():
        raise AnomalyzooError(f"accelerator={accelerator} but torch sees no CUDA GPU on this "
                              f"machine; use trainer.accelerator=cpu (or auto)",
                              key="trainer.accelerator")
    return accelerator


def resolve_precision(precision: str, accelerator: str) -> str:
    """Map ``auto`` to a Lightning precision string for this machine; refuse one it cannot run."""
    check_accelerator(accelerator)
    precision = PRECISION_ALIASES.get(precision, precision)
    if precision not in PRECISIONS:
        raise AnomalyzooError(f"unknown precision {precision!r}; available: "
                              f"{', '.join(PRECISIONS)}", key="trainer.precision")
    gpu = accelerator != "cpu" and torch.cuda.is_available()
    if precision.startswith("16") and not gpu:
        # fp16 on a CPU: Lightning trains, then the test stage has no fp16 path to score with
        raise AnomalyzooError(f"precision '{precision}' needs a CUDA GPU; on a CPU use "
                              f"bf16-mixed or 32-true", key="trainer.precision")
    if precision != "auto":
        return precision
    if gpu:
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"
    return "bf16-mixed" if cpu_has_bf16() else "32-true"


def runtime_precision(cfg) -> str:
    """The precision a run's config (``trainer.precision`` on ``trainer.accelerator``) trains
    and scores at on this machine."""
    return resolve_precision(str(cfg.trainer.precision), str(cfg.trainer.accelerator))


def resolve_channels_last(setting) -> bool:
    """``auto``: on. oneDNN's channels-last convolutions train faster at every precision
    measured, quiet and beside a busy process (benchmarks/train_throughput.py), the
    channels_last inference path runs faster than eager (benchmarks/inference_paths.py), and
    CUDA's tensor cores want it."""
    if setting == "auto":
        return True
    return bool(setting)


def cores() -> int:
    """CPU cores this process may run on (its affinity mask, e.g. a container's cpuset)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def at_most_cores(key: str, count: int) -> int:
    """``count`` (the setting ``key``: threads, worker processes), capped to ``cores()`` with a
    warning: more than the cores only take turns on them."""
    have = cores()
    if count > have:
        log.warning("%s=%d is more than this machine's %d cores: using %d", key, count, have, have)
        return have
    return count


def stream_threads(setting) -> int:
    """Intra-op threads of the stream's torch paths: the ``threads`` setting when given,
    else every core but the one the decode thread keeps (at least 1). More threads than
    that make OpenMP workers and the decoder take turns on a core: the latency tail.
    (ONNX Runtime's own pool, which does not spin, keeps all cores: deploy/paths.path_threads.)"""
    if setting:
        return int(setting)
    return max(1, cores() - 1)


_CGROUP_LIMITS = ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes")
FLOAT32 = 4  # bytes: weights, model inputs and reconstructions


def machine_memory() -> int:
    """Bytes this process may use: the physical memory, or a container's limit when lower."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for path in _CGROUP_LIMITS:
        try:
            text = Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit():  # "max" (cgroup v2) or a huge number (v1) means no limit
            total = min(total, int(text))
    return total


def gib(n: float) -> str:
    g = n / 2 ** 30
    return f"{g:.3g} GiB" if g < 1000 else f"{g:,.0f} GiB"


def frame_bytes(size: int, length: int) -> int:
    """float32 bytes of one model input and its output: a frame, or a clip's frames."""
    return size * size * 3 * FLOAT32 * (length + 1)


def stream_batch_bytes(batch: int, size: int, length: int) -> int:
    """One stream batch of ``size`` px frames (clips of ``length``) and the reader's queue,
    which holds two batches of decoded frames (uint8) beside it."""
    return batch * (frame_bytes(size, length) + 2 * size * size * 3)


def check_stream_batch(batch: int, size: int, length: int) -> None:
    """A stream batch that would need more memory than this machine has is one line naming
    ``stream.batch_size`` (the stream calls it once the run's own frame size is known)."""
    need, have = stream_batch_bytes(batch, size, length), machine_memory()
    if need > have:
        raise AnomalyzooError(f"stream.batch_size={batch} would need ~{gib(need)} for one batch "
                              f"and its queue of {size} px frames; this machine has {gib(have)}",
                              key="stream.batch_size")

"""The machine line every timing table carries, the clock the timings share, and a fresh
probe cache for the measuring autos."""
from __future__ import annotations

import contextlib
import os
import statistics
import tempfile
import time

from anomalyzoo.runs.probe_cache import cpu_model


def cpu_name() -> str:
    """The CPU's model name, as the probe cache records it."""
    return cpu_model()


def loadavg() -> str:
    return ", ".join(f"{v:.1f}" for v in os.getloadavg())


def timed(fn, budget_s: float, min_calls: int = 3, warmup: int = 2) -> tuple[float, float]:
    """-> (median wall s per call, mean process CPU s per call) over as many calls as fit."""
    for _ in range(warmup):
        fn()
    times, start, cpu = [], time.perf_counter(), time.process_time()
    while len(times) < min_calls or time.perf_counter() - start < budget_s:
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
        if len(times) >= 200:
            break
    return statistics.median(times), (time.process_time() - cpu) / len(times)


def median_time(fn, budget_s: float, min_calls: int = 3, warmup: int = 2) -> float:
    return timed(fn, budget_s, min_calls, warmup)[0]


def matmul_gflops(n: int, dtype: str, budget_s: float) -> float:
    """``dtype``: "float32" or "bfloat16"."""
    import torch  # here only: a torch-free script's machine line (cpu_name, loadavg) needs none

    a, b = (torch.rand(n, n).to(getattr(torch, dtype)) for _ in range(2))
    return 2 * n ** 3 / median_time(lambda: a @ b, budget_s, min_calls=1, warmup=1) / 1e9


def matmul_rates(budget_s: float, native_bf16: bool) -> dict:
    """fp32 2048^3 and bf16 matmul GFLOP/s (bf16 at 512^3 when emulated, with fp32 at 512^3:
    an emulated 2048^3 takes minutes)."""
    fp32 = matmul_gflops(2048, "float32", budget_s)
    n = 2048 if native_bf16 else 512
    return {"fp32": fp32, "bf16": matmul_gflops(n, "bfloat16", budget_s), "bf16_n": n,
            "fp32_same_n": fp32 if n == 2048 else matmul_gflops(n, "float32", budget_s)}


@contextlib.contextmanager
def probe_cache(shared: bool):
    """Where auto's probe cache lives meanwhile (runs/probe_cache.py reads $ANOMALYZOO_CACHE):
    the user's, as the stream uses it (``shared``), else a fresh temporary directory, so that
    auto measures now and the benchmark's timings never land in the user's cache."""
    if shared:
        yield
        return
    before = os.environ.get("ANOMALYZOO_CACHE")
    with tempfile.TemporaryDirectory(prefix="anomalyzoo-probe-") as fresh:
        os.environ["ANOMALYZOO_CACHE"] = fresh
        try:
            yield
        finally:
            if before is None:
                del os.environ["ANOMALYZOO_CACHE"]
            else:
                os.environ["ANOMALYZOO_CACHE"] = before

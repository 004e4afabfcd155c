"""The tiny multirun sweep, through the real entry point in a subprocess, that the sweep and
notebook tests read."""
import os
import subprocess
import sys
from pathlib import Path

from conftest import deadline
from data_fixtures import write_saras

# Tiny tensors: one thread each, so a busy 2-core machine does not stall on spin-waits.
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}


def anomalyzoo(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "anomalyzoo", *args], cwd=cwd, env=ENV,
                          capture_output=True, text=True, timeout=deadline(300))


def tiny_data_overrides(base: Path) -> list[str]:
    root = base / "saras"
    if not root.is_dir():
        write_saras(root, {f"clip_0{i}": 10 for i in range(1, 5)}, {"test_01": 10, "test_02": 10},
                    anomalies=[("test_01", 0, 3, "bleeding"), ("test_02", 4, 9, "smoke")])
    return ["model=tiny_ae", f"data.root={root}", f"data.cache_dir={base / 'cache'}",
            "data.stride=1", "data.calib_videos=1", "trainer.max_epochs=1",
            "trainer.enable_progress_bar=false"]


def run_tiny_sweep(base: Path) -> Path:
    """8 runs of tiny_ae: 2 ok, 2 diverging (lr=1e30), 4 bad combinations (skip=bogus).

    lr=1e30 turns the loss NaN at the second step at either precision and layout; 1e10
    did not under fp32 channels-last, where BatchNorm kept the exploded activations finite.

    Idempotent, so test_notebooks reuses the same sweep within one session (conftest's
    SAME_WORKER_AS runs it on test_sweep's worker).
    """
    sweep = base / "tiny_sweep"
    if not (sweep / "summary.csv").is_file():
        proc = anomalyzoo("-m", *tiny_data_overrides(base), "model.skip=residual,bogus",
                          "model.optim.lr=1e-3,1e30", "seed=0,1", f"hydra.sweep.dir={sweep}", cwd=base)
        assert proc.returncode == 0, proc.stderr[-3000:]
    return sweep

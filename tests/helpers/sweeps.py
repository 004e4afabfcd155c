"""The tiny multirun sweep, through the real entry point, that the sweep and notebook tests
read."""
from pathlib import Path

import pytest
import torch
from data_fixtures import write_saras
from helpers.cli import anomalyzoo_in_process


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

    ``python -m anomalyzoo -m ...`` in this process (Hydra's basic launcher runs the jobs one
    after another here too). Idempotent, so test_notebooks reuses the same sweep within one
    session (conftest's SAME_WORKER_AS runs it on test_sweep's worker).
    """
    sweep = base / "tiny_sweep"
    if not (sweep / "summary.csv").is_file():
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # tiny tensors: a busy 2-core machine stalls on spin-waits
        try:
            with pytest.MonkeyPatch.context() as mp:
                mp.setenv("HYDRA_FULL_ERROR", "1")
                anomalyzoo_in_process(mp, base, "-m", *tiny_data_overrides(base),
                                      "model.skip=residual,bogus", "model.optim.lr=1e-3,1e30",
                                      "seed=0,1", f"hydra.sweep.dir={sweep}")
        finally:
            torch.set_num_threads(threads)
    return sweep

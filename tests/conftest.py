"""Shared fixtures: one tiny on-disk SARAS-layout dataset per session, composed configs."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from anomalyzoo.config import CONF_DIR, compose  # noqa: F401  (CONF_DIR: tests that read conf/)
from anomalyzoo.registry import load_all

load_all()


@pytest.fixture(scope="session", autouse=True)
def isolated_cache(tmp_path_factory):
    """infer.path=auto caches its probe under $ANOMALYZOO_CACHE: never the user's real cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("ANOMALYZOO_CACHE", str(tmp_path_factory.mktemp("anomalyzoo_cache")))
    yield
    mp.undo()


@pytest.fixture(scope="session")
def tiny_saras(tmp_path_factory) -> Path:
    """4 normal train clips + 2 test clips with smoke / bleeding spans, 48x32 px."""
    from data_fixtures import write_saras

    root = tmp_path_factory.mktemp("tiny_saras") / "saras"
    return write_saras(root, {f"clip_{i}": 40 for i in range(4)}, {"test_1": 60, "test_2": 60},
                       [("test_1", 20, 39, "smoke"), ("test_2", 10, 30, "bleeding")])


def compose_cfg(overrides: list[str]):
    return compose(overrides)


@pytest.fixture
def tiny_overrides(tiny_saras, tmp_path) -> list[str]:
    return ["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2", "data.calib_videos=1",
            f"data.cache_dir={tmp_path / 'cache'}", f"run_dir={tmp_path / 'run'}",
            "trainer.max_epochs=1", "trainer.enable_progress_bar=false"]


def train_tiny(tiny_saras: Path, tmp: Path, *overrides: str) -> Path:
    """A tiny trained run (tiny_ae, 1 epoch, stride 2) in ``tmp / 'run'``."""
    from anomalyzoo.engine.tasks import run

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a 1-epoch 32x32 model trains faster without OpenMP contention
    run(compose_cfg(["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2",
                     "data.calib_videos=1", f"data.cache_dir={tmp / 'cache'}",
                     f"run_dir={tmp / 'run'}", "trainer.max_epochs=1",
                     "trainer.enable_progress_bar=false", *overrides]))
    torch.set_num_threads(threads)
    return tmp / "run"


@pytest.fixture(scope="session")
def trained_run(tiny_saras, tmp_path_factory) -> Path:
    """One tiny run at precision=auto (bf16 with AMX, fp32 without), shared by the
    stream/export tests."""
    return train_tiny(tiny_saras, tmp_path_factory.mktemp("stream_run"))


@pytest.fixture(scope="session", params=["32-true", "bf16-mixed"])
def run_at_precision(request, tiny_saras, tmp_path_factory) -> Path:
    """The tiny run trained and evaluated at each forced precision, on any CPU: bf16 is
    emulated (slow, but tiny) where the CPU has no native bf16."""
    return train_tiny(tiny_saras, tmp_path_factory.mktemp("run_" + request.param),
                      f"trainer.precision={request.param}")


@pytest.fixture(scope="session")
def exported(trained_run, tmp_path_factory) -> Path:
    from anomalyzoo.engine.tasks import run

    out = tmp_path_factory.mktemp("stream_export")
    run(compose_cfg(["task=export", f"from_run={trained_run}", f"run_dir={out}", "export.int8=true"]))
    return out


@pytest.fixture(autouse=True)
def restore_torch_threads():
    """threads sets torch's process-wide thread count; give other tests theirs back."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)

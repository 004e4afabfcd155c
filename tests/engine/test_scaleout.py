"""Scale-out run for real: DDP over two CPU ranks (gloo) and the submitit launcher.

Both go through the real entry point in a subprocess, on the session's tiny data.
"""
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import compose_cfg, deadline, train_tiny
from omegaconf import OmegaConf

from anomalyzoo.config import CONF_DIR
from anomalyzoo.engine.build import build_system
from anomalyzoo.engine.ddp import SpawnDDPStrategy, resolve_strategy
from anomalyzoo.losses import build_loss
from anomalyzoo.sweep import summary
from anomalyzoo.scores import build_score

ROOT = Path(__file__).resolve().parents[2]
# Tiny tensors on a 2-core machine: one OpenMP thread per process, or the ranks spin-wait.
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
EPOCHS = 2
# Same effective batch as the single-process run (2 ranks x 8 = 16), so both take the
# same number of optimizer steps per epoch from the same seeded initial weights.
DDP = ["trainer.strategy=ddp_spawn", "trainer.devices=2", "trainer.accelerator=cpu",
       "model.batch_size=8"]


def data_overrides(tiny_saras: Path, cache: Path) -> list[str]:
    return ["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2", "data.calib_videos=1",
            f"data.cache_dir={cache}", "trainer.enable_progress_bar=false"]


def anomalyzoo(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "anomalyzoo", *args], cwd=cwd, env=ENV,
                          capture_output=True, text=True, timeout=deadline(240))


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("scaleout")


@pytest.fixture(scope="module")
def ddp_run(tiny_saras, base) -> Path:
    cwd = base / "ddp_cwd"
    cwd.mkdir()
    res = anomalyzoo(*data_overrides(tiny_saras, base / "cache"), *DDP,
                     f"trainer.max_epochs={EPOCHS}", "trainer.precision=32-true",
                     f"hydra.run.dir={cwd / 'run'}", cwd=cwd)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Initializing distributed: GLOBAL_RANK: 1, MEMBER: 2/2" in res.stderr + res.stdout
    return cwd / "run"


@pytest.fixture(scope="module")
def single_run(tiny_saras, base) -> Path:
    """The same config on one process (in this process: the reference needs no fresh import)."""
    tmp = base / "single"
    train_tiny(tiny_saras, tmp, f"trainer.max_epochs={EPOCHS}", "trainer.precision=32-true")
    return tmp / "run"


def test_every_system_pickles_for_spawned_ranks():
    """ddp_spawn pickles the system to each rank: every model, loss and score must survive."""
    conf = Path(CONF_DIR)
    for path in sorted((conf / "model").glob("*.yaml")):
        if path.stem.startswith("fused"):  # one process only, and built from member runs
            continue
        pickle.loads(pickle.dumps(build_system(compose_cfg([f"model={path.stem}"]))))
    for path in sorted((conf / "loss").glob("*.yaml")):
        pickle.loads(pickle.dumps(build_loss(OmegaConf.load(path))))
    for path in sorted((conf / "score").glob("*.yaml")):
        pickle.loads(pickle.dumps(build_score(OmegaConf.load(path))))
    cfg = compose_cfg(["model=tiny_ae", "score=patch_max", "score.patch=4"])
    assert build_score(cfg.score).keywords == {"patch": 4}  # plain values, no OmegaConf nodes
    assert type(build_score(cfg.score).keywords["patch"]) is int
    assert isinstance(resolve_strategy("ddp_spawn"), SpawnDDPStrategy)
    assert resolve_strategy("ddp") == "ddp" and resolve_strategy("auto") == "auto"


def test_ddp_spawn_inside_a_one_task_slurm_job_uses_its_own_ranks(monkeypatch):
    """The SLURM launcher's job is one task; ddp_spawn makes the ranks inside it.

    Lightning on its own takes SLURM's layout: world size 1 with 2 spawned processes,
    i.e. two independent trainings both calling themselves rank 0."""
    import lightning as L

    from anomalyzoo.engine.build import trainer_kwargs

    for key, value in {"SLURM_NTASKS": "1", "SLURM_NTASKS_PER_NODE": "1", "SLURM_NNODES": "1",
                       "SLURM_JOB_NAME": "anomalyzoo", "SLURM_PROCID": "0", "SLURM_LOCALID": "0",
                       "SLURM_NODEID": "0", "SLURM_JOB_ID": "1"}.items():
        monkeypatch.setenv(key, value)
    cfg = compose_cfg(["model=tiny_ae", *DDP])
    trainer = L.Trainer(**trainer_kwargs(cfg), logger=False)
    assert trainer.world_size == 2 and isinstance(trainer.strategy, SpawnDDPStrategy)
    plain = L.Trainer(**{**trainer_kwargs(cfg), "strategy": "ddp_spawn"}, logger=False)
    assert plain.world_size == 1 and plain.strategy.num_processes == 2


@pytest.mark.slow
def test_ddp_writes_one_run_directory_from_rank_zero(ddp_run):
    cwd = ddp_run.parent
    assert sorted(p.name for p in cwd.iterdir()) == ["run"]  # no lightning_logs/, outputs/, rank dirs
    assert [p.relative_to(cwd) for p in cwd.rglob("metrics.json")] == [Path("run/metrics.json")]
    assert sorted(p.name for p in ddp_run.iterdir() if p.is_dir()) == [
        ".hydra", "checkpoints", "figures", "tb"]
    assert sorted(p.name for p in (ddp_run / "checkpoints").iterdir()) == ["best.ckpt", "last.ckpt"]
    tb = ddp_run / "tb"
    assert not [p for p in tb.iterdir() if p.is_dir()]  # one TensorBoard run, no version_1/
    # Event files are named ...tfevents.<time>.<host>.<pid>.<n>: the training curves come
    # from the rank-0 worker, grids and hparams from the launching process; rank 1 writes none.
    writers = {p.name.split(".")[-2] for p in tb.glob("events.out.tfevents.*")}
    assert len(writers) == 2, writers
    m = json.loads((ddp_run / "metrics.json").read_text())
    # The launching process gets rank 0's progress and checkpoint state back, not only weights.
    assert m["params"]["epochs"] == EPOCHS and m["params"]["best_checkpoint"] == "best.ckpt"
    assert m["best_epoch_error"] is not None


@pytest.mark.slow
def test_ddp_metrics_agree_with_a_single_process_run(ddp_run, single_run):
    """Tolerance: the two runs differ only in which frames share a batch (DistributedSampler
    vs RandomSampler); weights, steps and effective batch are the same. Over seeds 0-2 the
    measured gaps were at most 0.4 % in the checkpointed training error (train/rmse; the same
    value as train/error_mean for an RMSE-scored run) and in the
    calibration error mean, and 0.005 in AUROC, against a 12-20 % drop of train/error_mean
    from training and 8 % from changing the seed. 2 % relative is 5x the gap seen and
    still fails a run that took half the steps (batch 16 per rank: ~7 % higher error) or
    did not train. AUROC after 2 tiny epochs is near chance, so it gets 0.02."""
    ddp = json.loads((ddp_run / "metrics.json").read_text())
    ref = json.loads((single_run / "metrics.json").read_text())
    assert ref["params"]["epochs"] == ddp["params"]["epochs"] == EPOCHS
    assert ddp["best_epoch_error"] == pytest.approx(ref["best_epoch_error"], rel=0.02)
    assert ddp["calibration"]["error_mean"] == pytest.approx(ref["calibration"]["error_mean"], rel=0.02)
    assert ddp["auroc"] == pytest.approx(ref["auroc"], abs=0.02)
    assert ddp["calibration"]["frames"] == ref["calibration"]["frames"] == 20  # eval on one process
    assert ddp["frames"] == ref["frames"] == 60


@pytest.mark.slow
def test_submitit_local_sweep_writes_the_summary(tiny_saras, base, ddp_run):
    """Two cells through hydra/launcher=submitit_local, the local executor of the plugin
    that hydra/launcher=slurm uses: each run is a pickled job in its own process."""
    sweep = base / "sweep"
    # The cache is warm from the DDP run: concurrent first use is not what this tests.
    res = anomalyzoo("-m", "hydra/launcher=submitit_local", *data_overrides(tiny_saras, base / "cache"),
                     "trainer.max_epochs=1", "threads=1", "seed=0,1", f"hydra.sweep.dir={sweep}",
                     cwd=base)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "Submitit 'local' sweep output dir" in res.stdout + res.stderr
    rows = summary.read_summary_csv(sweep / "summary.csv")
    assert [(r["run"], r["seed"], r["status"]) for r in rows] == [(0, 0, "ok"), (1, 1, "ok")]
    assert all(0.0 <= r["auroc"] <= 1.0 for r in rows)
    assert "2 runs: 2 ok, 0 failed" in (sweep / "summary.md").read_text()
    jobs = [p for p in (sweep / ".submitit").iterdir() if list(p.glob("*_result.pkl"))]
    assert len(jobs) == 2  # one submitit job per cell, each with its pickled result

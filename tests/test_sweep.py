"""Multirun sweeps through the real entry point, their results table, and launcher configs."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from anomalyzoo.registry import SKIPS, load_all
from anomalyzoo.report import summary
from data_fixtures import write_saras

load_all()
REPO = Path(__file__).resolve().parent.parent
CONF = REPO / "conf"
# Tiny tensors: one thread each, so a busy 2-core machine does not stall on spin-waits.
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}


def anomalyzoo(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "anomalyzoo", *args], cwd=cwd, env=ENV,
                          capture_output=True, text=True, timeout=300)


def anomalyzoo_in_process(monkeypatch, cwd: Path, *args: str) -> None:
    """The same entry point, in this process: saves the ~5 s import of a subprocess."""
    from anomalyzoo.__main__ import cli

    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", ["anomalyzoo", *args])
    cli()


def tiny_data_overrides(base: Path) -> list[str]:
    root = base / "saras"
    if not root.is_dir():
        write_saras(root, {f"clip_0{i}": 10 for i in range(1, 5)}, {"test_01": 10, "test_02": 10},
                    anomalies=[("test_01", 0, 3, "bleeding"), ("test_02", 4, 9, "smoke")])
    return ["model=tiny_ae", f"data.root={root}", f"data.cache_dir={base / 'cache'}",
            "data.stride=1", "data.calib_videos=1", "trainer.max_epochs=1",
            "trainer.enable_progress_bar=false"]


def run_tiny_sweep(base: Path) -> Path:
    """8 runs of tiny_ae: 2 ok, 2 diverging (lr=1e10), 4 bad combinations (skip=bogus).

    Idempotent, so test_notebooks reuses the same sweep within one session.
    """
    sweep = base / "tiny_sweep"
    if not (sweep / "summary.csv").is_file():
        proc = anomalyzoo("-m", *tiny_data_overrides(base), "model.skip=residual,bogus",
                          "model.optim.lr=1e-3,1e10", "seed=0,1", f"hydra.sweep.dir={sweep}", cwd=base)
        assert proc.returncode == 0, proc.stderr[-3000:]
    return sweep


@pytest.fixture(scope="session")
def sweep(tmp_path_factory) -> Path:
    return run_tiny_sweep(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="session")
def rows(sweep) -> list[dict]:
    return summary.read_summary_csv(sweep / "summary.csv")


def test_summary_has_one_row_per_run_with_values(sweep, rows):
    assert len(rows) == 8 == len([p for p in sweep.iterdir() if p.name.isdigit()])
    assert {r["model.skip"] for r in rows} == {"residual", "bogus"}
    ok = [r for r in rows if r["status"] == "ok"]
    assert [(r["model.optim.lr"], r["seed"]) for r in ok] == [(1e-3, 0.0), (1e-3, 1.0)]
    for r in ok:
        assert 0.0 <= r["auroc"] <= 1.0 and 0.0 <= r["f1"] <= 1.0
        assert 0.0 <= r["f1/bleeding"] <= 1.0 and 0.0 <= r["f1/smoke"] <= 1.0
        assert r["parameters"] > 0 and r["train_time_s"] > 0 and r["infer_fps"] > 0
        assert r["error"] is None


def test_failed_runs_are_in_the_table_with_their_error(sweep, rows):
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(failed) == 6
    for r in failed:
        if r["model.skip"] == "bogus":
            assert "unknown skip style 'bogus'" in r["error"]
        else:  # lr=1e10 diverges in the first steps
            assert r["error"].startswith("FloatingPointError: training loss is nan")
        assert r["auroc"] is None
        record = json.loads((sweep / str(int(r["run"])) / summary.FAILED).read_text())
        assert record["error"] == r["error"] and "Traceback" in record["traceback"]
    md = (sweep / "summary.md").read_text()
    assert "8 runs: 2 ok, 6 failed" in md and "unknown skip style" in md


def test_cells_average_over_seeds(sweep, rows):
    cols = ["auroc", "f1"]
    cells = summary.group_rows(rows, ["model.skip", "model.optim.lr"], cols)
    assert len(cells) == 4
    (good,) = [c for c in cells if c["n_ok"]]
    assert (good["model.skip"], good["model.optim.lr"], good["n"]) == ("residual", 1e-3, 2)
    ok = [r for r in rows if r["status"] == "ok"]
    assert good["auroc_mean"] == pytest.approx(sum(r["auroc"] for r in ok) / 2)
    assert good["auroc_std"] is not None
    md = (sweep / "summary.md").read_text()
    assert "## Cells: mean ± std over `seed`" in md
    assert "| residual | 0.001 | 2/2 |" in md and "| bogus | 10000000000.0 | 0/2 |" in md
    assert (sweep / "summary.png").stat().st_size > 0


def test_summary_command_rebuilds_the_same_table(sweep, tmp_path, capsys):
    copy = tmp_path / "sweep"
    subprocess.run(["cp", "-r", str(sweep), str(copy)], check=True)
    for name in ("summary.csv", "summary.md", "summary.png"):
        (copy / name).unlink()
    assert summary.main([str(copy)]) == 0
    assert "8 runs: 2 ok, 6 failed" in capsys.readouterr().out
    assert (copy / "summary.csv").read_text() == (sweep / "summary.csv").read_text()


def test_threshold_policies_compared_from_stored_errors(sweep, tmp_path, monkeypatch):
    source = sweep / "0"
    out = tmp_path / "thresholds"
    anomalyzoo_in_process(monkeypatch, tmp_path, "-m", "task=test", f"from_run={source}",
                          "threshold=single,dual,percentile", f"hydra.sweep.dir={out}")
    rows = summary.read_summary_csv(out / "summary.csv")
    assert [r["threshold"] for r in rows] == ["single", "dual", "percentile"]
    assert all(r["status"] == "ok" for r in rows)
    trained = json.loads((source / "metrics.json").read_text())
    # No retraining: the re-evaluations carry the source run's cost and cell.
    assert all(r["train_time_s"] == pytest.approx(trained["train_time_s"]) for r in rows)
    assert not any((out / str(i) / "checkpoints").exists() for i in range(3))
    assert "model.skip=residual" in rows[0]["overrides"] and "seed=0" in rows[0]["overrides"]


def test_a_single_failing_run_exits_nonzero_with_one_clear_line(tmp_path, monkeypatch, capsys):
    with pytest.raises(SystemExit) as exit_:
        anomalyzoo_in_process(monkeypatch, tmp_path, "model=tiny_ae", "model.skip=bogus")
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "error: unknown skip style 'bogus'; available: concat, none, residual" in err
    assert "Traceback" not in err
    assert not list(tmp_path.glob(f"outputs/*/*/{summary.FAILED}"))  # only sweeps record failures


def compose_hydra(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


def test_experiments_sweep_the_documented_grids():
    params = {e: dict(compose_hydra(f"experiment={e}").hydra.sweeper.params)
              for e in ("ablation_skip", "ablation_loss", "zoo")}
    assert params["ablation_skip"]["model.skip"].split(",") == ["none", "residual", "concat"]
    assert set(params["ablation_skip"]["model.skip"].split(",")) == set(SKIPS.list())
    assert params["ablation_loss"]["loss"].split(",") == ["rmse", "mse", "l1", "ssim"]
    zoo = params["zoo"]["model"].split(",")
    assert zoo == ["resae", "resae_noskip", "unet_ae", "conv_ae", "vae", "memae", "colorhist"]
    assert all((CONF / "model" / f"{m}.yaml").is_file() for m in zoo)
    assert all(p["seed"] == "0,1,2" for p in params.values())
    assert compose_hydra("experiment=ablation_skip").model.name == "resae"


def test_local_launcher_is_joblib_with_two_jobs():
    launcher = compose_hydra("hydra/launcher=local").hydra.launcher
    assert launcher._target_.endswith("joblib_launcher.JoblibLauncher")
    assert launcher.n_jobs == 2 and launcher.prefer == "processes"


def test_slurm_launcher_config_gives_a_valid_sbatch_script(tmp_path, monkeypatch):
    import submitit
    import submitit.slurm.slurm as slurm
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf

    cfg = compose_hydra("hydra/launcher=slurm", "hydra.launcher.partition=gpu",
                        f"hydra.sweep.dir={tmp_path}")
    params = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    assert params["_target_"].endswith("submitit_launcher.SlurmLauncher")
    assert params["submitit_folder"] == f"{tmp_path}/.submitit/%j"
    # Build the executor the way the plugin's SlurmLauncher.launch does; submitit checks
    # the parameter names, and only the missing `srun` needs faking off-cluster.
    monkeypatch.setattr(slurm.shutil, "which", lambda name: f"/usr/bin/{name}")
    executor = submitit.AutoExecutor(cluster="slurm", folder=tmp_path,
                                     slurm_max_num_timeout=params.pop("max_num_timeout"))
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in params.items()
                                  if k not in ("_target_", "submitit_folder")})
    script = executor._executor._make_submission_file_text("python -m anomalyzoo", "uid")
    for line in ("--gpus-per-node=1", "--cpus-per-task=8", "--mem=32GB", "--time=120",
                 "--partition=gpu", "--job-name=anomalyzoo"):
        assert f"#SBATCH {line}" in script

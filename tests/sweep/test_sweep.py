"""Multirun sweeps through the real entry point, their results table, and launcher configs."""
import json
import subprocess
from pathlib import Path

import pytest
from helpers.cli import anomalyzoo_in_process
from helpers.sweeps import run_tiny_sweep
from omegaconf import OmegaConf

from anomalyzoo.config import CONF_DIR, compose
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.sweep import results as sweep_results
from anomalyzoo.registry import SKIPS, load_all
from anomalyzoo.sweep import summary
from anomalyzoo.runs.layout import FAILED

load_all()
CONF = Path(CONF_DIR)


@pytest.fixture(scope="session")
def sweep(tmp_path_factory) -> Path:
    return run_tiny_sweep(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="session")
def rows(sweep) -> list[dict]:
    return summary.read_summary_csv(sweep / "summary.csv")


@pytest.mark.slow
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


@pytest.mark.slow
def test_failed_runs_are_in_the_table_with_their_error(sweep, rows):
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(failed) == 6
    for r in failed:
        if r["model.skip"] == "bogus":
            assert "unknown skip style 'bogus'" in r["error"]
        else:  # lr=1e30 diverges at the second step
            assert r["error"].startswith("TrainingDiverged: key 'model.optim.lr': training loss is nan")
        assert r["auroc"] is None
        record = json.loads((sweep / str(int(r["run"])) / FAILED).read_text())
        assert record["error"] == r["error"] and "Traceback" in record["traceback"]
    md = (sweep / "summary.md").read_text()
    assert "8 runs: 2 ok, 6 failed" in md and "unknown skip style" in md


@pytest.mark.slow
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
    assert "| residual | 0.001 | 2/2 |" in md and "| bogus | 1e+30 | 0/2 |" in md
    assert (sweep / "summary.png").stat().st_size > 0


@pytest.mark.slow
def test_summary_command_rebuilds_the_same_table(sweep, tmp_path, capsys):
    copy = tmp_path / "sweep"
    subprocess.run(["cp", "-r", str(sweep), str(copy)], check=True)
    for name in ("summary.csv", "summary.md", "summary.png"):
        (copy / name).unlink()
    assert sweep_results.main([str(copy)]) == 0
    assert "8 runs: 2 ok, 6 failed" in capsys.readouterr().out
    assert (copy / "summary.csv").read_text() == (sweep / "summary.csv").read_text()


@pytest.mark.slow
def test_reevaluation_keeps_the_runs_score_and_threshold_unless_the_command_names_them(
        sweep, tmp_path, monkeypatch):
    # the default detector preset (model=best: detail_ratio, single) must not re-score a run
    source = sweep / "0"
    trained = json.loads((source / "metrics.json").read_text())
    assert (trained["params"]["score"], trained["threshold"]["name"]) == ("rmse", "dual")
    anomalyzoo_in_process(monkeypatch, tmp_path, "task=test", f"from_run={source}",
                          "stream.open_frames=2", f"hydra.run.dir={tmp_path / 'kept'}")
    kept = json.loads((tmp_path / "kept" / "metrics.json").read_text())
    assert (kept["params"]["score"], kept["params"]["threshold"], kept["threshold"]["name"]) == \
        ("rmse", "dual", "dual")
    assert kept["auroc"] == pytest.approx(trained["auroc"])
    saved = OmegaConf.load(tmp_path / "kept" / "config.yaml")  # what stream and export read
    assert (saved.score.name, saved.threshold.name) == ("rmse", "dual")
    anomalyzoo_in_process(monkeypatch, tmp_path, "task=test", f"from_run={source}", "score=ssim",
                          f"hydra.run.dir={tmp_path / 'named'}")
    named = json.loads((tmp_path / "named" / "metrics.json").read_text())
    assert (named["params"]["score"], named["threshold"]["name"]) == ("ssim", "dual")


@pytest.mark.slow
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
    assert not list(tmp_path.glob(f"outputs/*/*/{FAILED}"))  # only sweeps record failures


def test_overrides_are_parsed_by_hydras_grammar(tmp_path):
    lines = ["+data.root='/data/a=b'", "model.layers=[1,2]", "name=\"x, y\"", "~seed",
             "model@encoder=resnet", "model.optim.lr=1e-3"]
    assert sweep_results.parse_overrides(lines) == {
        "data.root": "/data/a=b", "model.layers": "[1,2]", "name": "x, y",
        "model@encoder": "resnet", "model.optim.lr": "0.001"}
    with pytest.raises(AnomalyzooError, match="overrides.yaml.*cannot parse"):
        sweep_results.parse_overrides(["a=b=c"], tmp_path / "overrides.yaml")


def write_job(sweep: Path, name: str, overrides: list[str], metrics: dict | None = None,
              failed: str | None = None) -> Path:
    job = sweep / name
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(OmegaConf.to_yaml(overrides))
    if metrics is not None:
        (job / "metrics.json").write_text(json.dumps(metrics))
    if failed is not None:
        (job / FAILED).write_text(json.dumps({"error": failed, "traceback": ""}))
    return job


def test_loader_reads_every_job_through_its_run_dir(tmp_path):
    sweep = tmp_path / "sweep"
    trained = write_job(tmp_path, "trained", ["model.skip=residual", "seed=1"], {"auroc": 0.9})
    write_job(sweep, "10", ["task=test", f"from_run={trained}", "threshold=dual"], {"auroc": 0.8})
    write_job(sweep, "2", ["seed=2"], failed="ValueError: boom")
    write_job(sweep, "3", ["seed=3"])
    (write_job(sweep, "4", ["seed=4"]) / "metrics.json").write_text("{not json")
    runs = sweep_results.find_runs(sweep)
    assert [r.name for r in runs] == ["2", "3", "4", "10"]  # job-number order, not text order
    assert [r.status for r in runs] == ["failed", "incomplete", "incomplete", "ok"]
    assert runs[0].error == "ValueError: boom"
    assert "no metrics.json or failed.json" in runs[1].error and "corrupt metrics.json" in runs[2].error
    # a re-evaluation joins the cell of the run it re-evaluates
    assert runs[3].overrides == {"model.skip": "residual", "seed": "1", "threshold": "dual"}
    assert runs[3].metrics == {"auroc": 0.8}


def test_mean_and_sample_std_over_seeds():
    rows = [{"status": "ok", "m": "a", "auroc": 0.6}, {"status": "ok", "m": "a", "auroc": 0.8},
            {"status": "failed", "m": "a", "auroc": None}, {"status": "ok", "m": "b", "auroc": 0.7}]
    a, b = summary.group_rows(rows, ["m"], ["auroc"])
    assert (a["n"], a["n_ok"]) == (3, 2)
    assert a["auroc_mean"] == pytest.approx(0.7) and a["auroc_std"] == pytest.approx(0.02 ** 0.5)
    assert b["auroc_mean"] == pytest.approx(0.7) and b["auroc_std"] is None  # one value: no std


def cell_run(name: str, cell: str, seed: int, auroc: float, ci: list[float] | None) -> summary.Run:
    metrics = {"auroc": auroc, "f1": 0.5, "per_type": {"smoke": {"f1": 0.4}}}
    if ci is not None:
        metrics |= {"auroc_ci": ci, "tpr_at_fpr": {"0.05": 0.3, "0.01": 0.1},
                    "tpr_at_fpr_ci": {"0.01": [0.0, 0.2]}}
        metrics["per_type"]["smoke"]["f1_ci"] = [0.3, 0.5]
    return summary.Run(name, {"model": cell, "seed": str(seed), "data.synthetic.seed": str(seed)},
                       "ok", "", metrics)


def cells_of(runs: list[summary.Run]) -> list[dict]:
    return summary.group_rows(summary.run_rows(runs), ["model"], summary.value_columns(runs))


def test_overlapping_auroc_intervals_are_not_separable():
    runs = [cell_run("0", "a", 0, 0.65, [0.6, 0.7]), cell_run("1", "b", 0, 0.7, [0.65, 0.8]),
            cell_run("2", "c", 0, 0.8, [0.75, 0.9])]
    cells = cells_of(runs)
    assert [c["auroc_ci"] for c in cells] == [(0.6, 0.7), (0.65, 0.8), (0.75, 0.9)]
    # a overlaps b, b overlaps c; a and c are apart
    assert summary.not_separable(cells) == [[1], [0, 2], [1]]


def test_several_seeds_average_the_interval_bounds(tmp_path):
    runs = [cell_run("0", "a", 0, 0.6, [0.5, 0.7]), cell_run("1", "a", 1, 0.8, [0.7, 0.9]),
            cell_run("2", "b", 0, 0.95, [0.92, 0.98])]
    a, b = cells_of(runs)
    assert a["n_ok"] == 2 and a["auroc_ci"] == pytest.approx((0.6, 0.8))
    assert a["f1/smoke_ci"] == pytest.approx((0.3, 0.5))
    assert summary.not_separable([a, b]) == [[], []]
    md = summary.write_summary(tmp_path, runs)["md"].read_text()
    # both seed axes are averaged over, so two cells, not three
    assert "## Cells: mean ± std over `seed`, `data.synthetic.seed`" in md
    assert "| 1 | a | 2/2 | 0.700 ± 0.141 (0.600–0.800) |" in md
    assert md.count("| — |") == 2  # both cells separable from every other
    rows = summary.read_summary_csv(tmp_path / "summary.csv")
    assert [r["auroc_ci_lo"] for r in rows] == [0.5, 0.7, 0.92]
    assert rows[0]["tpr@fpr=0.01"] == 0.1 and rows[0]["tpr_ci_hi@fpr=0.01"] == 0.2
    assert rows[0]["tpr_ci_lo@fpr=0.05"] is None  # no interval recorded for that level
    assert rows[0]["f1_ci_lo/smoke"] == 0.3
    assert list(rows[0]).index("tpr@fpr=0.01") < list(rows[0]).index("tpr@fpr=0.05")


def test_runs_without_intervals_show_n_a(tmp_path):
    runs = [cell_run("0", "a", 0, 0.6, None), cell_run("1", "b", 0, 0.9, [0.85, 0.95])]
    a, b = cells_of(runs)
    assert a["auroc_ci"] is None and summary.not_separable([a, b]) == [None, []]
    md = summary.write_summary(tmp_path, runs)["md"].read_text()
    assert "| 1 | a | 1/1 | 0.600 (n/a) |" in md and md.rstrip().count(" | n/a |") == 1
    rows = summary.read_summary_csv(tmp_path / "summary.csv")
    assert rows[0]["auroc_ci_lo"] is None and rows[1]["auroc_ci_lo"] == 0.85


def test_hparams_go_through_lightnings_logger(tmp_path):
    from lightning.pytorch.loggers import TensorBoardLogger
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from anomalyzoo.report.tensorboard import log_hparams

    logger = TensorBoardLogger(save_dir=str(tmp_path), name="tb", version="", default_hp_metric=False)
    log_hparams(logger, {"model": "tiny_ae", "best_checkpoint": None}, {"auroc": 0.75, "f1": None})
    logger.experiment.flush()
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    assert events.Tags()["scalars"] == ["hparam/auroc"]
    assert "_hparams_/experiment" in events.PluginTagToContent("hparams")
    assert logger.hparams == {"model": "tiny_ae", "best_checkpoint": None}


def compose_hydra(*overrides: str):
    return compose(list(overrides), hydra_config=True)


def test_experiments_sweep_the_documented_grids():
    params = {e: dict(compose_hydra(f"experiment={e}").hydra.sweeper.params)
              for e in ("ablation_skip", "ablation_loss", "zoo")}
    assert params["ablation_skip"]["model.skip"].split(",") == ["none", "residual", "concat"]
    assert set(params["ablation_skip"]["model.skip"].split(",")) == set(SKIPS.list())
    assert params["ablation_loss"]["loss"].split(",") == ["rmse", "mse", "l1", "ssim"]
    zoo = params["zoo"]["model"].split(",")
    assert zoo == ["resae", "resae_noskip", "unet_ae", "conv_ae", "vae", "memae", "colorhist",
                   "feature_gauss", "padim", "patchcore"]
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


def test_a_sweep_counts_its_cells_and_prints_its_expected_total(sweep):
    """8 cells run one at a time (the basic launcher): the first to finish logs the estimate."""
    from anomalyzoo.sweep.callback import ETA_DONE, PLAN

    plan = json.loads((sweep / PLAN).read_text())
    assert (plan["cells"], plan["at_once"]) == (8, 1) and (sweep / ETA_DONE).is_file()
    logs = [p.read_text() for p in sweep.glob("*/*.log")]
    assert sum("expected total about" in text and "8 cells, 1 at a time" in text for text in logs) == 1


def test_cells_multiply_over_the_command_line_and_the_experiment_sweep():
    from anomalyzoo.sweep.callback import count_cells, estimate, parallel_cells

    cfg = OmegaConf.create({"hydra": {
        "sweeper": {"params": {"model": "a,b,c", "seed": "0,1"}},
        "overrides": {"task": ["seed=0,1,2", "data=x", "lr=range(0,4)"]},
        "launcher": {"n_jobs": 2}}})
    assert count_cells(cfg) == 3 * 3 * 4  # the command line's seed list wins over the experiment's
    assert parallel_cells(cfg) == 2 and estimate(60.0, 36, 2) == 60.0 * 18
    assert estimate(60.0, 5, 2) == 180.0  # a last round of one cell is still a round

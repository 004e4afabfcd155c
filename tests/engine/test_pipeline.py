"""End to end: fit -> calibrate -> test on tiny data, re-evaluation, and the real CLI."""
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import compose_cfg, deadline

from anomalyzoo.tasks import run
from anomalyzoo.runs.errors_store import ErrorStore

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def fitted(tiny_saras, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fit")
    overrides = ["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2", "data.calib_videos=1",
                 f"data.cache_dir={tmp / 'cache'}", f"run_dir={tmp / 'run'}",
                 "trainer.max_epochs=2", "trainer.enable_progress_bar=false", "threshold=dual"]
    return run(compose_cfg(overrides)), tmp / "run", overrides


def test_fit_writes_the_run_directory(fitted):
    metrics, run_dir, _ = fitted
    for name in ("scores.csv", "metrics.json", "report.md", "errors.npz", "checkpoints/best.ckpt",
                 "figures/error_test_1.png", "figures/error_test_2.png"):
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))
    on_disk = json.loads((run_dir / "metrics.json").read_text())
    for key in ("auroc", "aupr", "precision", "recall", "f1", "confusion", "per_type", "threshold", "params"):
        assert key in on_disk
    assert set(on_disk["per_type"]) == {"smoke", "bleeding"}
    assert set(on_disk["error_budget"]["per_type"]) == {"smoke", "bleeding"}
    assert on_disk["error_budget"]["calibration"]["frames"] == 20
    assert "## Error budget" in (run_dir / "report.md").read_text()
    assert on_disk["params"]["seed"] == 0 and on_disk["params"]["parameters"] > 0


def test_scores_csv_has_one_row_per_test_frame(fitted):
    metrics, run_dir, _ = fitted
    rows = list(csv.DictReader((run_dir / "scores.csv").open()))
    assert len(rows) == 60  # 2 test clips x 60 frames / stride 2
    assert set(rows[0]) == {"video", "frame", "error", "score", "label", "type", "prediction"}
    smoke = [r for r in rows if r["type"] == "smoke"]
    assert len(smoke) == 10 and all(r["label"] == "1" and r["video"] == "test_1" for r in smoke)
    c = metrics["confusion"]
    assert c["tp"] + c["fn"] == sum(r["label"] == "1" for r in rows)
    assert c["tp"] + c["fp"] == sum(r["prediction"] == "1" for r in rows)


def test_thresholds_are_fitted_on_calibration_errors_only(fitted):
    metrics, run_dir, _ = fitted
    store = ErrorStore.load(run_dir)
    calib = store.errors("calib", "rmse")
    assert len(calib) == 20  # clip_3 is the calibration clip: 40 frames / stride 2
    assert metrics["threshold"]["low"] == pytest.approx(np.percentile(calib, 1.0))
    assert metrics["threshold"]["high"] == pytest.approx(np.percentile(calib, 99.0))


def test_reevaluation_needs_no_retraining(fitted, tmp_path):
    metrics, run_dir, _ = fitted
    ckpt_mtime = (run_dir / "checkpoints" / "best.ckpt").stat().st_mtime_ns
    cfg = compose_cfg(["task=test", f"from_run={run_dir}", "score=rmse", "threshold=single",
                       f"run_dir={tmp_path}"])
    single = run(cfg)
    assert single["threshold"]["name"] == "single"
    assert single["threshold"]["high"] == pytest.approx(metrics["threshold"]["high"])
    # same errors, one side fewer: never more detections than dual
    assert single["confusion"]["tp"] <= metrics["confusion"]["tp"]
    assert (run_dir / "checkpoints" / "best.ckpt").stat().st_mtime_ns == ckpt_mtime
    assert (tmp_path / "metrics.json").is_file() and (tmp_path / "report.md").is_file()


def test_reevaluation_takes_this_commands_event_and_bootstrap_settings(fitted, tmp_path):
    metrics, run_dir, _ = fitted
    cfg = compose_cfg(["task=test", f"from_run={run_dir}", "score=rmse", "threshold=dual",
                       "stream.open_frames=1000",
                       "bootstrap.resamples=50", "bootstrap.seed=3", f"run_dir={tmp_path}"])
    again = run(cfg)
    assert again["events"]["open_frames"] == 1000 != metrics["events"]["open_frames"]
    assert again["events"]["alarms"] == 0  # no test video has 1000 consecutive anomalous frames
    assert again["bootstrap"]["resamples"] == 50 and again["bootstrap"]["seed"] == 3
    assert again["auroc"] == pytest.approx(metrics["auroc"])  # same errors, same threshold


def test_reevaluation_with_a_new_score_setting_recomputes_from_checkpoint(fitted, tmp_path):
    _, run_dir, _ = fitted
    cfg = compose_cfg(["task=test", f"from_run={run_dir}", "score=patch_max", "score.patch=4",
                       f"run_dir={tmp_path}"])
    source_errors = (run_dir / "errors.npz").read_bytes()
    m = run(cfg)
    assert m["score"] == "patch_max[patch=4]"
    # the recomputed errors live in the new directory; the source run is never written to
    assert ErrorStore.load(tmp_path).has("test", "patch_max[patch=4]")
    assert (run_dir / "errors.npz").read_bytes() == source_errors


def test_report_has_the_papers_two_tables(fitted):
    _, run_dir, _ = fitted
    text = (run_dir / "report.md").read_text()
    assert "Table 1" in text and "Table 2" in text and "| smoke |" in text and "(TP)" in text


def _cli(args, cwd, timeout=240):
    timeout = deadline(timeout)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "anomalyzoo", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_cli_smoke_run_with_the_plugin_model(tiny_saras, tmp_path):
    """The real entry point, selecting a component that lives only in plugins/."""
    res = _cli(["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2", "data.calib_videos=1",
                f"data.cache_dir={tmp_path / 'cache'}", "trainer.max_epochs=1",
                "trainer.enable_progress_bar=false"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    tail = res.stdout.strip().splitlines()[-2:]
    assert "run dir:" in tail[0] and "auroc=" in tail[1]
    run_dir = Path(tail[0].split("run dir:")[1].strip())
    assert json.loads((run_dir / "metrics.json").read_text())["params"]["model"] == "tiny_ae"


def test_cli_missing_root_names_the_key_and_exits_2(tmp_path):
    res = _cli(["model=tiny_ae", f"data.root={tmp_path / 'absent'}", f"data.cache_dir={tmp_path}"],
               cwd=tmp_path)
    assert res.returncode == 2
    assert "data.root" in res.stderr and "absent" in res.stderr
    assert "Traceback" not in res.stderr



def test_figures_are_capped_and_take_turns_over_the_anomaly_types():
    from anomalyzoo.report.evaluate import figure_videos

    # 30 videos of 3 frames: 20 smoke, 8 bleeding, 2 normal-only, plus one single-image video
    kinds = ["smoke"] * 20 + ["bleeding"] * 8 + ["normal"] * 2
    videos = np.repeat([f"v{i:02d}" for i in range(30)], 3).tolist() + ["img"]
    types = [t if j == 1 else "normal" for t in kinds for j in range(3)] + ["smoke"]
    chosen = figure_videos(np.array(videos), np.array(types), limit=7)
    assert chosen == ["v00", "v01", "v02", "v20", "v21", "v28", "v29"]  # in the videos' order
    assert len(figure_videos(np.array(videos), np.array(types), limit=100)) == 30  # "img" skipped


def test_named_settings_and_the_evaluation_group_they_select():
    from omegaconf import OmegaConf

    from anomalyzoo.overrides import WHOLE, evaluation_group, named_settings

    named = named_settings(["task=test", "from_run=/r", "threshold.high_percentile=99.5",
                            "score=ssim", "+bootstrap.seed=1", "~stream", "score@other=rmse",
                            "hydra.run.dir=x"])
    assert named == {"task": WHOLE, "from_run": WHOLE, "threshold": {"high_percentile"},
                     "score": WHOLE, "bootstrap": {"seed"}, "hydra": {"run.dir"}}
    run_cfg = OmegaConf.create({"score": {"name": "rmse"}, "threshold": {
        "name": "dual", "low": None, "high": None, "low_percentile": 1.0, "high_percentile": 99.0}})
    cmd = OmegaConf.create({"score": {"name": "ssim"}, "threshold": {
        "name": "dual", "low": None, "high": None, "low_percentile": 1.0, "high_percentile": 99.5}})
    assert evaluation_group("score", cmd, run_cfg, named).name == "ssim"  # chosen: the command's
    kept = evaluation_group("threshold", cmd, run_cfg, named)  # keys only: the run's, changed
    assert (kept.name, kept.high_percentile, kept.low_percentile) == ("dual", 99.5, 1.0)
    assert evaluation_group("threshold", cmd, run_cfg, {}).high_percentile == 99.0  # unnamed: the run's
    assert evaluation_group("threshold", cmd, run_cfg, None) == cmd.threshold  # composed in code

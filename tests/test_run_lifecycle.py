"""A run's life: config checked before work, no rerun mixing checkpoints, resume after a kill."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import compose_cfg, train_tiny

from anomalyzoo.engine.rundir import load_checkpoint
from anomalyzoo.engine.tasks import check_added_keys, run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.thresholds import DualThreshold, SingleThreshold

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("override,key", [
    ("model.epochs=0", "model.epochs"),
    ("model.batch_size=0", "model.batch_size"),
    ("threshold.high_percentile=150", "threshold.high_percentile"),
    ("threshold.low_percentile=99.5", "threshold.low_percentile"),
])
def test_config_is_checked_before_any_data_is_read(tmp_path, override, key):
    # data.root does not exist: reaching the data layer would fail with another message
    cfg = compose_cfg(["model=tiny_ae", f"data.root={tmp_path / 'missing'}",
                       f"run_dir={tmp_path / 'run'}", override])
    with pytest.raises(AnomalyzooError, match=f"key '{key}'"):
        run(cfg)
    assert not (tmp_path / "run").exists()


def test_a_one_frame_calibration_split_is_refused_with_the_minimum():
    for policy in (DualThreshold(), SingleThreshold()):
        with pytest.raises(AnomalyzooError, match="has 1 frames.*at least 2"):
            policy.fit(np.array([3.0]))
    with pytest.raises(AnomalyzooError, match="zero-width band"):
        DualThreshold().fit(np.full(20, 3.0))


def test_added_keys_are_errors_where_nothing_reads_them():
    for bad in ("+ckpt_path=last.ckpt", "+model.widht=3", "++data.strid=2", "+score.eps=1"):
        with pytest.raises(AnomalyzooError, match="adds a key that no part of anomalyzoo reads"):
            check_added_keys([bad])
    check_added_keys(["+trainer.strategy=ddp_spawn", "model.width=3", "hydra/launcher=joblib"])
    # the generator's sizes are not in data/*.yaml; its own resolve() names a misspelt one
    check_added_keys(["+data.synthetic.normal_videos=4", "+data.synthetic.width=320"])


def test_a_misspelt_generator_size_names_itself():
    from anomalyzoo.data.synthetic.params import resolve

    with pytest.raises(AnomalyzooError, match="unknown synthetic parameter 'normal_video'"):
        resolve("saras", {"normal_video": 4})


def test_a_rerun_into_a_run_directory_is_refused(trained_run):
    cfg = compose_cfg(["model=tiny_ae", f"run_dir={trained_run}"])
    with pytest.raises(AnomalyzooError, match="already holds checkpoints; pass resume=true"):
        run(cfg)


def test_resume_needs_a_last_checkpoint(tmp_path):
    cfg = compose_cfg(["model=tiny_ae", f"run_dir={tmp_path}", "resume=true"])
    with pytest.raises(AnomalyzooError, match="no last.ckpt to continue from"):
        run(cfg)


def _cli(args, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "anomalyzoo", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def _tiny_args(tiny_saras, tmp: Path, epochs: int) -> list[str]:
    return ["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2", "data.calib_videos=1",
            f"data.cache_dir={tmp / 'cache'}", f"hydra.run.dir={tmp / 'run'}", f"model.epochs={epochs}",
            "trainer.enable_progress_bar=false", "threads=1"]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_an_interrupted_fit_resumes_to_the_same_epochs(tiny_saras, tmp_path, sig):
    epochs = 40  # long enough that the signal lands mid-training on any machine
    args = _tiny_args(tiny_saras, tmp_path, epochs)
    proc = _cli(args)
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    deadline = time.monotonic() + 120
    while not last.is_file() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    time.sleep(0.3)  # let the first checkpoint's rename settle
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode != 0
    if sig == signal.SIGINT:  # Lightning >= 2.4 exits itself; older ones return to fit()
        assert "KeyboardInterrupt" in out or "training was interrupted" in out
    assert not (tmp_path / "run" / "metrics.json").exists()  # nothing scored half-trained
    interrupted_at = load_checkpoint(last)["epoch"]
    assert interrupted_at < epochs - 1

    resumed = _cli([*args, "resume=true"])
    out, _ = resumed.communicate(timeout=240)
    assert resumed.returncode == 0, out
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["params"]["epochs"] == epochs
    assert load_checkpoint(last)["epoch"] > interrupted_at  # training went on from there
    assert sorted(p.name for p in last.parent.iterdir()) == ["best.ckpt", "last.ckpt"]


def test_resume_of_a_finished_stage_matches_an_uninterrupted_run(tiny_saras, tmp_path):
    """1 epoch, then resume to 2, against 2 epochs straight. Lightning restores weights,
    optimizer and loop state but not the global RNG, so the second epoch's shuffle differs:
    the step count and epoch must agree exactly, the weights only to training noise."""
    straight = train_tiny(tiny_saras, tmp_path / "a", "trainer.max_epochs=2")
    split = train_tiny(tiny_saras, tmp_path / "b", "trainer.max_epochs=1")
    train_tiny(tiny_saras, tmp_path / "b", "trainer.max_epochs=2", "resume=true")
    a = load_checkpoint(straight / "checkpoints" / "last.ckpt")
    b = load_checkpoint(split / "checkpoints" / "last.ckpt")
    assert (a["epoch"], a["global_step"]) == (b["epoch"], b["global_step"])
    for name, wa in a["state_dict"].items():
        wb = b["state_dict"][name]
        if wa.is_floating_point():
            assert torch.allclose(wa, wb, rtol=0.2, atol=0.05), name


def test_an_unknown_trainer_setting_is_one_line(tiny_overrides):
    # Lightning's Trainer has no ckpt_path argument: a TypeError traceback before
    with pytest.raises(AnomalyzooError, match="key 'trainer': not a Trainer setting.*ckpt_path"):
        run(compose_cfg([*tiny_overrides, "++trainer.ckpt_path=last.ckpt"]))

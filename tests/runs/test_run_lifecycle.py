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
from conftest import compose_cfg, deadline, train_tiny

from anomalyzoo.tasks import run
from anomalyzoo.overrides import check_added_keys
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.weights import load_checkpoint
from anomalyzoo.runs.layout import LOCK
from anomalyzoo.decision.thresholds import DualThreshold, SingleThreshold

ROOT = Path(__file__).resolve().parents[2]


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
    for policy, need in ((DualThreshold(), 7), (SingleThreshold(), 3)):
        with pytest.raises(AnomalyzooError, match=f"has 1 frames.*needs at least {need},"):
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
    with pytest.raises(AnomalyzooError, match="holds another run .*; pass resume=true"):
        run(cfg)


def test_resume_needs_a_last_checkpoint(tmp_path):
    cfg = compose_cfg(["model=tiny_ae", f"run_dir={tmp_path}", "resume=true"])
    with pytest.raises(AnomalyzooError, match="resume=true but run_dir holds no run to continue"):
        run(cfg)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # not even a lock file


def _cli(args, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "anomalyzoo", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _tiny_args(tiny_saras, tmp: Path, epochs: int) -> list[str]:
    return ["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2", "data.calib_videos=1",
            f"data.cache_dir={tmp / 'cache'}", f"hydra.run.dir={tmp / 'run'}", f"model.epochs={epochs}",
            "trainer.enable_progress_bar=false", "threads=1"]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_an_interrupted_fit_resumes_to_the_same_epochs(tiny_saras, tmp_path, sig):
    epochs = 40  # long enough that the signal lands mid-training on any machine
    args = _tiny_args(tiny_saras, tmp_path, epochs)
    proc = _cli(args)
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    give_up = time.monotonic() + deadline(120)
    while not last.is_file() and proc.poll() is None and time.monotonic() < give_up:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be interrupted"
    time.sleep(0.3)  # let the first checkpoint's rename settle
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=deadline(60))
    if sig == signal.SIGINT:
        # one line that says how to go on, exit code 130, no traceback (Lightning's own
        # "Detected KeyboardInterrupt" info line and its banners go to stderr too)
        assert proc.returncode == 130, err
        assert "Traceback" not in out + err
        said = [line for line in err.splitlines() if line.startswith(("interrupted:", "error:"))]
        assert len(said) == 1 and said[0].startswith("interrupted: fit stopped in epoch "), err
        how = said[0].split("continue it with ", 1)[1].split()
        assert how == ["resume=true", f"run_dir={(tmp_path / 'run').resolve()}"]
    else:
        assert proc.returncode == -signal.SIGKILL
        assert (tmp_path / "run" / LOCK).is_file()  # left behind, held by nobody: no lock
        how = ["resume=true"]
    assert not (tmp_path / "run" / "metrics.json").exists()  # nothing scored half-trained
    interrupted_at = load_checkpoint(last)["epoch"]
    assert interrupted_at < epochs - 1

    # the command the interrupted run printed; to a nearer end than 40 epochs, which only had
    # to outlast the signal (a resume may change max_epochs, never below what last.ckpt did)
    end = interrupted_at + 3
    resumed = _cli([*args, *how, f"model.epochs={end}"])
    out, err = resumed.communicate(timeout=deadline(240))
    assert resumed.returncode == 0, err
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["params"]["epochs"] == end
    assert load_checkpoint(last)["epoch"] == end - 1  # training went on to the end
    assert sorted(p.name for p in last.parent.iterdir()) == ["best.ckpt", "last.ckpt"]


def test_resume_of_a_finished_stage_matches_an_uninterrupted_run(tiny_saras, tmp_path):
    """1 epoch, then resume to 2, against 2 epochs straight, at the default settings: the
    shuffle is a function of the epoch and the RNG states travel in last.ckpt, so the weights
    agree, not only the epoch and step counts (tests/runs/test_run_ownership.py compares more)."""
    straight = train_tiny(tiny_saras, tmp_path / "a", "trainer.max_epochs=2")
    split = train_tiny(tiny_saras, tmp_path / "b", "trainer.max_epochs=1")
    train_tiny(tiny_saras, tmp_path / "b", "trainer.max_epochs=2", "resume=true")
    a = load_checkpoint(straight / "checkpoints" / "last.ckpt")
    b = load_checkpoint(split / "checkpoints" / "last.ckpt")
    assert (a["epoch"], a["global_step"]) == (b["epoch"], b["global_step"]) == (1, 8)
    for name, wa in a["state_dict"].items():
        torch.testing.assert_close(b["state_dict"][name], wa, rtol=0, atol=1e-6, msg=name)
    assert torch.equal(a["callbacks"]["RngState"]["torch"], b["callbacks"]["RngState"]["torch"])


def test_an_unknown_trainer_setting_is_one_line(tiny_overrides):
    # Lightning's Trainer has no ckpt_path argument: a TypeError traceback before
    with pytest.raises(AnomalyzooError, match="key 'trainer': not a Trainer setting.*ckpt_path"):
        run(compose_cfg([*tiny_overrides, "++trainer.ckpt_path=last.ckpt"]))


def test_ctrl_c_before_config_yaml_says_to_rerun_not_to_resume(tmp_path):
    """A fit stopped in its data checks (decoding, caching) wrote no config.yaml, so
    resume=true would find no run: the line says to run the same command again."""
    from anomalyzoo.engine.train import interrupted

    assert "rerun the same command" in str(interrupted(tmp_path))
    (tmp_path / "config.yaml").write_text("task: fit\n")
    assert f"resume=true run_dir={tmp_path.resolve()}" in str(interrupted(tmp_path))

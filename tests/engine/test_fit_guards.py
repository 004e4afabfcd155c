"""The fit and test tasks' own guards: the Trainer's arguments checked before any data, runs
that would not train, a diverging loss, a re-scored run's ranges, Hydra's output directory.
Each refusal is one line naming its key; most cost nothing, as they stop before any frame."""
from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import compose_cfg, train_tiny

from anomalyzoo.engine.train import TrainingDiverged
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.layout import CONFIG, METRICS
from anomalyzoo.runs.owner import run_entries
from anomalyzoo.tasks import run

ROOT = Path(__file__).resolve().parents[2]


def _cli(args, cwd, timeout=240):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "anomalyzoo", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and "Traceback" not in text, text
    return text


@pytest.mark.parametrize("override, key, says", [
    ("+trainer.accumulate_grad_batches=0", "trainer.accumulate_grad_batches", "integer >= 1"),
    ("+trainer.check_val_every_n_epoch=0", "trainer.check_val_every_n_epoch", "integer >= 1"),
    ("+trainer.val_check_interval=0", "trainer.val_check_interval", "> 0"),
    ("trainer.strategy=banana", "trainer.strategy", "invalid strategy name"),
    ("+trainer.fast_dev_run=-1", "trainer.fast_dev_run", "not a valid configuration"),
    ("+trainer.max_epoch=3", "trainer", "'trainer.max_epoch'; did you mean 'trainer.max_epochs'?"),
    ("+trainer.logger=false", "trainer.logger", "set by the fit itself"),
])
def test_trainer_settings_are_checked_before_any_data(override, key, says, tiny_overrides,
                                                       tmp_path):
    """Lightning checks its own arguments (a Trainer built before the data), and ours cover
    those it trips over only mid-fit (ZeroDivisionError); nothing is decoded or written."""
    with pytest.raises(AnomalyzooError) as info:
        run(compose_cfg([*tiny_overrides, override]))
    assert info.value.key == key and says in _one_line(info.value)
    assert not (tmp_path / "cache").exists() and not (tmp_path / "run").exists()


def test_more_cpu_devices_than_cores_are_refused_before_any_data(tiny_overrides, tmp_path):
    """One process per CPU device: more than the cores only oversubscribe them, and a huge
    count would fork that many processes."""
    cores = os.cpu_count() or 1
    with pytest.raises(AnomalyzooError) as info:
        run(compose_cfg([*tiny_overrides, "trainer.accelerator=cpu", f"trainer.devices={cores + 1}"]))
    assert info.value.key == "trainer.devices" and f"at most {cores}" in _one_line(info.value)
    assert not (tmp_path / "cache").exists() and not (tmp_path / "run").exists()


def test_cli_refuses_a_zero_validation_interval_in_one_line(tiny_saras, tmp_path):
    res = _cli(["model=tiny_ae", f"data.root={tiny_saras}", f"data.cache_dir={tmp_path / 'cache'}",
                "+trainer.check_val_every_n_epoch=0"], cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    assert res.stderr.strip().splitlines() == [
        "error: key 'trainer.check_val_every_n_epoch': got 0; allowed: an integer >= 1, or null"]
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize("override, why, kept", [
    ("+trainer.fast_dev_run=true", "trainer.fast_dev_run=True is a debugging run", []),
    ("+trainer.limit_train_batches=0", "trainer.limit_train_batches=0 trains on no batch", []),
    ("+trainer.max_steps=0", "trainer.max_steps=0 makes no training step", []),
    # known only once the fit has run: its run stays, as a run stopped before its metrics
    ("+trainer.max_time=00:00:00:00", "the fit ended before its first training step",
     [CONFIG, "tb", "training_choice.json"]),
])
def test_a_run_that_would_not_train_runs_but_writes_no_metrics(override, why, kept, tiny_overrides,
                                                               tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="anomalyzoo"):
        result = run(compose_cfg([*tiny_overrides, override]))
    assert result["trained"] is False and result["why"].startswith(why)
    assert "no metrics.json" in result["why"]
    assert [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING
            and r.name == "anomalyzoo.engine.fit"] == [result["why"]]
    out = tmp_path / "run"
    assert not (out / METRICS).exists() and not (out / "errors.npz").exists()
    assert run_entries(out) == kept


def test_a_real_fit_may_follow_a_debugging_run_in_its_run_dir(tiny_saras, tmp_path):
    train_tiny(tiny_saras, tmp_path, "+trainer.fast_dev_run=true")
    assert run_entries(tmp_path / "run") == []
    train_tiny(tiny_saras, tmp_path)
    assert (tmp_path / "run" / METRICS).is_file()


@pytest.mark.parametrize("overrides, key, advice", [
    (["model.optim.lr=1e30"], "model.optim.lr", "lower model.optim.lr (now 1e+30)"),
    (["model=vae", "model.input_size=32", "model.encoder.depth=2", "model.kl_weight=1e308"],
     "model.kl_weight", "(its kl term not finite): the fit diverged; lower model.kl_weight"),
])
def test_a_diverging_loss_is_one_line_with_its_epoch_and_what_to_try(overrides, key, advice,
                                                                     tiny_overrides, tmp_path):
    base = [o for o in tiny_overrides if not o.startswith("model=")] if overrides[0].startswith(
        "model=") else tiny_overrides
    with pytest.raises(TrainingDiverged) as info:
        run(compose_cfg([*base, "trainer.precision=32-true", *overrides]))
    text = _one_line(info.value)
    assert info.value.key == key and " in epoch 0, step " in text and advice in text
    assert isinstance(info.value, FloatingPointError)  # for code that catches the old error
    assert not (tmp_path / "run" / METRICS).exists()


def test_rescoring_checks_ranges_against_the_runs_own_model(trained_run, tmp_path):
    """The command's default model is 64 px, where a 33 px patch fits; the run's is 32 px."""
    out = tmp_path / "rescored"
    with pytest.raises(AnomalyzooError) as info:
        run(compose_cfg(["task=test", f"from_run={trained_run}", f"run_dir={out}",
                         "score=patch_max", "score.patch=33"]))
    assert info.value.key == "score.patch"
    assert "score.patch=33, model.input_size=32" in _one_line(info.value)
    assert not out.exists()


@pytest.mark.parametrize("task", ["test", "stream", "export"])
def test_a_run_s_model_is_not_held_to_the_command_s_default_model(tmp_path, task):
    """score.patch=100 is above the default model's 64 px but fits a 128 px run: a task that
    loads a run's model goes on to open that run (here missing), instead of refusing the patch
    against a model it does not use."""
    with pytest.raises(AnomalyzooError) as info:
        run(compose_cfg([f"task={task}", f"from_run={tmp_path / 'no_run'}",
                         f"run_dir={tmp_path / 'out'}", "score=patch_max", "score.patch=100"]))
    assert info.value.key != "score.patch" and "no_run" in str(info.value)
    with pytest.raises(AnomalyzooError) as info:  # a fit's model is the command's
        run(compose_cfg(["task=fit", f"run_dir={tmp_path / 'fit'}", "score=patch_max",
                         "score.patch=100"]))
    assert info.value.key == "score.patch"


@pytest.fixture
def full_dir(tmp_path):
    """A directory that takes no file: a full tmpfs where this process may mount one (root),
    else a read-only directory (which root could still write into)."""
    where = tmp_path / "full"
    where.mkdir()
    if os.geteuid() == 0:
        if shutil.which("mount") is None or subprocess.run(
                ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(where)],
                capture_output=True).returncode != 0:
            pytest.skip("root without a tmpfs mount: no directory here refuses a file")
        try:
            with open(where / "fill", "wb") as f:
                while True:
                    f.write(bytes(4096))
                    f.flush()
        except OSError:
            pass
        yield where, "No space left on device"
        subprocess.run(["umount", str(where)], check=True)
    else:
        where.chmod(0o555)
        yield where, "Permission denied"
        where.chmod(0o755)


def test_cli_refuses_an_unwritable_hydra_run_dir_in_one_line(full_dir, tiny_saras, tmp_path):
    where, reason = full_dir
    res = _cli(["model=tiny_ae", f"data.root={tiny_saras}", f"data.cache_dir={tmp_path / 'cache'}",
                f"hydra.run.dir={where / 'run'}"], cwd=tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    assert res.stderr.strip().splitlines() == [
        f"error: {where}, key 'hydra.run.dir': Hydra cannot write its output directory there: "
        f"{reason}"]
    assert not (tmp_path / "cache").exists()


def test_a_batch_limit_lightning_judges_only_beside_the_data_is_one_line(tiny_overrides, tmp_path):
    """limit_train_batches=0.01 of 4 batches: Lightning refuses it inside the fit, once it has
    counted the batches; the line names the key, and no metrics are written."""
    with pytest.raises(AnomalyzooError) as info:
        run(compose_cfg([*tiny_overrides, "+trainer.limit_train_batches=0.01"]))
    assert info.value.key == "trainer.limit_train_batches"
    assert "Try at least `limit_train_batches=0.25`" in _one_line(info.value)
    assert not (tmp_path / "run" / METRICS).exists()

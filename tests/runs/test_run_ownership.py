"""A run directory has one owner, and its checkpoints mean what they say.

Every task refuses another run's directory and leaves it byte for byte as it was; a second
process is turned away by the first one's flock; last.ckpt is the last epoch; a resumed run,
in place or in a copied directory, ends where an uninterrupted run ends.
"""
import fcntl
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import compose_cfg, tiny_train_overrides, train_tiny
from helpers.run_dirs import snapshot

from anomalyzoo.engine.checkpointing import RngState
from anomalyzoo.engine.datamodule import EpochShuffle
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.weights import load_checkpoint
from anomalyzoo.runs.layout import LOCK, RUN_ENTRIES
from anomalyzoo.runs.owner import RunDirRefused, claim_run_dir, owns_run_dir

ROOT = Path(__file__).resolve().parents[2]
HYDRA_OWN = {".hydra", "__main__.log"}  # what Hydra writes into its output dir before a task runs


# -- what "holds a run" means -------------------------------------------------------------

@owns_run_dir
def _claim(cfg):
    return claim_run_dir(cfg["path"], cfg["task"], resuming=cfg.get("resuming"))


def test_only_a_run_s_own_files_make_a_directory_taken(tmp_path):
    fresh = tmp_path / "new" / "run"
    assert _claim({"path": fresh, "task": "fit"}) == fresh and (fresh / LOCK).is_file()
    hydra = tmp_path / "hydra"
    (hydra / ".hydra").mkdir(parents=True)
    (hydra / "__main__.log").write_text("Hydra's log\n")
    (hydra / "notes.txt").write_text("not ours\n")
    _claim({"path": hydra, "task": "export"})  # Hydra's files and a stranger's are no run
    for entry in sorted(RUN_ENTRIES):
        taken = tmp_path / f"taken_{entry}"
        taken.mkdir()
        (taken / entry).write_text("")
        before = snapshot(taken)
        with pytest.raises(AnomalyzooError, match=rf"key 'run_dir': holds another run \({entry}\)"):
            _claim({"path": taken, "task": "stream"})
        assert snapshot(taken) == before, entry  # not even a lock file


def test_a_lock_file_that_is_a_link_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("the user's file\n")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / LOCK).symlink_to(target)
    with pytest.raises(AnomalyzooError, match="cannot open the run directory's lock file"):
        _claim({"path": run_dir, "task": "fit"})
    assert target.read_text() == "the user's file\n"


# -- every task refuses another run's directory --------------------------------------------

@pytest.fixture(scope="module")
def written(trained_run, exported, tiny_saras, tmp_path_factory) -> dict[str, Path]:
    """One directory of each kind a task writes: fit, test, export, stream."""
    tmp = tmp_path_factory.mktemp("written")
    run(compose_cfg(["task=test", f"from_run={trained_run}", f"run_dir={tmp / 'test'}"]))
    run(compose_cfg(["task=stream", f"from_run={trained_run}", f"run_dir={tmp / 'stream'}",
                     f"source={tiny_saras / 'test' / 'test_1.mp4'}", "infer.path=eager",
                     "stream.console=false", "threads=1"]))
    return {"fit": trained_run, "test": tmp / "test", "export": exported, "stream": tmp / "stream"}


def test_every_file_a_task_writes_marks_its_directory_as_a_run(written):
    for task, path in written.items():
        unnamed = {p.name for p in path.iterdir()} - RUN_ENTRIES - HYDRA_OWN - {LOCK}
        assert not unnamed, f"task={task} writes {unnamed}, which runs/layout.py does not name"


@pytest.mark.parametrize("victim", ["fit", "test", "export", "stream"])
@pytest.mark.parametrize("task", ["fit", "test", "export", "stream"])
def test_a_task_refuses_another_run_s_directory_and_leaves_it_byte_identical(
        task, victim, written, trained_run, tiny_saras, tmp_path):
    target = Path(shutil.copytree(written[victim], tmp_path / victim))
    before = snapshot(target)
    overrides = {"fit": tiny_train_overrides(tiny_saras, tmp_path),
                 "test": [f"from_run={trained_run}", "score=patch_max"],  # would recompute errors
                 "export": [f"from_run={trained_run}"],
                 "stream": [f"from_run={trained_run}", "infer.path=eager", "stream.console=false",
                            f"source={tiny_saras / 'test' / 'test_1.mp4'}"]}[task]
    with pytest.raises(AnomalyzooError, match=f"{target}, key 'run_dir': holds another run"):
        run(compose_cfg([f"task={task}", *overrides, f"run_dir={target}"]))
    assert snapshot(target) == before


@pytest.mark.parametrize("override,key", [
    ("model=conv_ae", "model.name"),
    ("seed=1", "seed"),
    ("data.stride=1", "data.stride"),
    ("threshold=single", "threshold.name"),
])
def test_resume_with_another_config_is_refused_before_anything_is_written(
        override, key, trained_run, tiny_saras, tmp_path):
    """The match names the key: had the test's own overrides differed elsewhere from
    trained_run's, the message would name that key instead."""
    target = Path(shutil.copytree(trained_run, tmp_path / "run"))
    before = snapshot(target)
    cfg = compose_cfg([*tiny_train_overrides(tiny_saras, trained_run.parent), f"run_dir={target}",
                       "resume=true", "trainer.max_epochs=2", override])
    with pytest.raises(AnomalyzooError, match=f"key '{key}': resume=true with a config that "
                                              f"differs from the run's"):
        run(cfg)
    assert snapshot(target) == before


def test_resume_of_a_run_stopped_before_its_first_epoch_ended_starts_it_over(
        trained_run, tiny_saras, tmp_path):
    """Ctrl-C while the frames decode leaves config.yaml and no last.ckpt: the printed
    ``resume=true run_dir=...`` trains that run from epoch 0, to what it would have been."""
    target = tmp_path / "run"
    target.mkdir()
    shutil.copy(trained_run / "config.yaml", target / "config.yaml")
    metrics = run(compose_cfg([*tiny_train_overrides(tiny_saras, trained_run.parent),
                               f"run_dir={target}", "resume=true",
                               "threads=1"]))  # train_tiny's thread count
    assert load_checkpoint(target / "checkpoints" / "last.ckpt")["epoch"] == 0
    expected = json.loads((trained_run / "metrics.json").read_text())
    assert metrics["auroc"] == pytest.approx(expected["auroc"], abs=1e-6)
    assert metrics["threshold"] == pytest.approx(expected["threshold"], abs=1e-6)


@pytest.mark.slow  # builds the resumed fixture: 5 tiny trainings per precision
def test_resume_with_fewer_epochs_than_last_ckpt_has_done_is_refused(resumed, tiny_saras):
    """With the run's own precision: a resume whose config differs is refused for that first."""
    import yaml

    target = resumed["straight"]
    precision = yaml.safe_load((target / "config.yaml").read_text())["trainer"]["precision"]
    before = snapshot(target)
    with pytest.raises(AnomalyzooError, match="key 'model.epochs'.*last.ckpt has finished 3"):
        run(compose_cfg([*tiny_train_overrides(tiny_saras, target.parent), *DETERMINISTIC,
                         f"run_dir={target}", f"trainer.precision={precision}", "resume=true",
                         "trainer.max_epochs=2"]))
    assert snapshot(target) == before


# -- a second process -----------------------------------------------------------------------

def _cli(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "anomalyzoo", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
def test_a_second_fit_into_a_running_fit_s_directory_fails_at_once(tiny_saras, tmp_path):
    run_dir = tmp_path / "run"
    args = ["model=tiny_ae", f"data.root={tiny_saras}", "data.stride=2", "data.calib_videos=1",
            f"data.cache_dir={tmp_path / 'cache'}", f"run_dir={run_dir}", "model.epochs=40",
            "trainer.enable_progress_bar=false", "threads=1"]
    first = _cli([*args, f"hydra.run.dir={tmp_path / 'hydra_first'}"])
    try:
        deadline = time.monotonic() + 120
        last = run_dir / "checkpoints" / "last.ckpt"
        while not last.is_file() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert first.poll() is None, "the first run ended before the second could start"
        first.send_signal(signal.SIGSTOP)  # holds its lock, writes nothing while we look
        time.sleep(0.3)
        before = snapshot(run_dir)
        # a plain second fit, and a resume=true of that same run, started together
        second = [_cli([*args, *extra, f"hydra.run.dir={tmp_path / f'hydra_{i}'}"])
                  for i, extra in enumerate([[], ["resume=true"]])]
        for proc in second:
            _, err = proc.communicate(timeout=120)
            assert proc.returncode == 2, err
            errors = [line for line in err.splitlines() if line.startswith("error:")]
            assert errors == [f"error: {run_dir}, key 'run_dir': run_dir is in use by another "
                              f"anomalyzoo process (pid {first.pid} task=fit); wait for it to end "
                              f"or choose another run_dir"], err
            assert "Traceback" not in err
        assert snapshot(run_dir) == before
    finally:
        first.kill()  # SIGKILL, even while stopped: its lock file stays, with nobody holding it
        first.communicate(timeout=60)
    with open(run_dir / LOCK, "rb") as stale:
        fcntl.flock(stale, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a file left behind is no lock


# -- a failed sweep job ---------------------------------------------------------------------

def test_a_failed_sweep_job_records_failed_json_only_in_its_own_directory(trained_run, tiny_saras,
                                                                         tmp_path, caplog):
    """A sweep rerun into the same sweep dir: each job's directory holds the earlier sweep's
    run, which a failed.json would mark as failed in the summary table."""
    from anomalyzoo.__main__ import sweep_job_failed

    job = Path(shutil.copytree(trained_run, tmp_path / "0"))
    before = snapshot(job)
    with pytest.raises(RunDirRefused) as refused:
        run(compose_cfg([*tiny_train_overrides(tiny_saras, tmp_path), f"run_dir={job}"]))
    assert sweep_job_failed(refused.value, job) == {"status": "failed", "error": str(refused.value)}
    sweep_job_failed(AnomalyzooError("a mistake found before the claim"), job)  # not a refusal
    assert snapshot(job) == before
    assert caplog.text.count(f"not recorded: {job} is not this job's directory") == 2
    busy = tmp_path / "busy"  # another process writes here, and has not written a run file yet
    busy.mkdir()
    with open(busy / LOCK, "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        sweep_job_failed(AnomalyzooError("a mistake"), busy)
    assert not (busy / "failed.json").exists()
    # the job's own directory: new, or claimed by the job before it failed
    fresh = tmp_path / "1"
    sweep_job_failed(AnomalyzooError("a mistake"), fresh)
    assert json.loads((fresh / "failed.json").read_text())["error"] == "AnomalyzooError: a mistake"
    claimed = tmp_path / "2"
    _claim({"path": claimed, "task": "fit"})
    (claimed / "config.yaml").write_text("task: fit\n")
    sweep_job_failed(RuntimeError("a crash in training"), claimed)
    assert "a crash in training" in json.loads((claimed / "failed.json").read_text())["error"]


# -- checkpoints that mean what they say -----------------------------------------------------

DETERMINISTIC = ["trainer.deterministic=true", "bootstrap.resamples=50"]


@pytest.fixture(scope="module", params=["32-true", "bf16-mixed"])
def resumed(request, tiny_saras, tmp_path_factory) -> dict[str, Path]:
    """3 epochs straight; 2 epochs then resume=true to 3 in place; the same 2-epoch run
    copied to another directory and resumed there. At each forced precision, so each CPU
    kind checks the one precision=auto would pick on the other (bf16 is emulated, tiny)."""
    tmp = tmp_path_factory.mktemp("resumed_" + request.param)
    at = [*DETERMINISTIC, f"trainer.precision={request.param}"]
    straight = train_tiny(tiny_saras, tmp / "straight", *at, "trainer.max_epochs=3")
    split = train_tiny(tiny_saras, tmp / "split", *at, "trainer.max_epochs=2")
    copy = Path(shutil.copytree(split, tmp / "copy" / "run"))
    shutil.copytree(tmp / "split" / "cache", tmp / "copy" / "cache")
    for resume in (tmp / "split", tmp / "copy"):
        train_tiny(tiny_saras, resume, *at, "trainer.max_epochs=3", "resume=true")
    return {"straight": straight, "split": split, "copy": copy}


def _checkpoint_state(ckpt: dict, key: str) -> dict:
    return next(v for k, v in ckpt["callbacks"].items() if k.startswith(key))


@pytest.mark.slow
@pytest.mark.parametrize("which", ["split", "copy"])
def test_a_resumed_run_ends_where_an_uninterrupted_run_ends(resumed, which):
    """Weights, optimizer moments, RNG states, the best checkpoint and every metric agree."""
    straight, other = resumed["straight"], resumed[which]
    for name in ("last.ckpt", "best.ckpt"):
        a, b = (load_checkpoint(r / "checkpoints" / name) for r in (straight, other))
        assert (a["epoch"], a["global_step"]) == (b["epoch"], b["global_step"]), name
        for param, wa in a["state_dict"].items():
            torch.testing.assert_close(b["state_dict"][param], wa, rtol=0, atol=1e-6, msg=param)
        moments_a, moments_b = (c["optimizer_states"][0]["state"] for c in (a, b))
        for i, state in moments_a.items():
            for k in ("exp_avg", "exp_avg_sq", "step"):
                torch.testing.assert_close(moments_b[i][k], state[k], rtol=0, atol=1e-6)
    last_a, last_b = (load_checkpoint(r / "checkpoints" / "last.ckpt") for r in (straight, other))
    assert last_a["epoch"] == 2  # max_epochs - 1: last.ckpt is the last epoch
    rng_a, rng_b = last_a["callbacks"]["RngState"], last_b["callbacks"]["RngState"]
    assert torch.equal(rng_a["torch"], rng_b["torch"])
    assert rng_a["numpy"] == rng_b["numpy"] and rng_a["python"] == rng_b["python"]
    best_a, best_b = (_checkpoint_state(c, "ModelCheckpoint{'monitor': 'train/rmse'")
                      for c in (last_a, last_b))
    assert float(best_b["best_model_score"]) == pytest.approx(float(best_a["best_model_score"]),
                                                              abs=1e-6)
    assert Path(best_b["best_model_path"]).parent == other / "checkpoints"  # re-rooted in a copy

    ma, mb = (json.loads((r / "metrics.json").read_text()) for r in (straight, other))
    assert ma["params"]["epochs"] == mb["params"]["epochs"] == 3
    for key in ("auroc", "aupr", "precision", "recall", "f1", "auroc_video_mean", "best_epoch_error"):
        assert isinstance(ma[key], float) and mb[key] == pytest.approx(ma[key], abs=1e-6), key
    assert mb["tpr_at_fpr"] == pytest.approx(ma["tpr_at_fpr"], abs=1e-6)
    assert mb["confusion"] == ma["confusion"]
    errors_a, errors_b = (np.load(r / "errors.npz", allow_pickle=False) for r in (straight, other))
    assert sorted(errors_a.files) == sorted(errors_b.files)
    for name in errors_a.files:
        a, b = errors_a[name], errors_b[name]
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-6, err_msg=name)
        else:  # video names, frame indices, labels
            np.testing.assert_array_equal(b, a, err_msg=name)
    for key, value in ma["threshold"].items():
        assert mb["threshold"][key] == pytest.approx(value, abs=1e-6) if isinstance(
            value, float) else mb["threshold"][key] == value, key


def test_last_ckpt_is_the_last_epoch_and_a_moved_run_keeps_its_best(tiny_saras, tmp_path):
    """checkpoint.monitor=epoch (mode min) is never bettered after epoch 0, so best.ckpt
    stays at epoch 0 while last.ckpt must follow every epoch, also once the run has moved.
    (With train/rmse, which falls every epoch on this tiny run, last and best coincide.)"""
    monitor = "checkpoint.monitor=epoch"
    run_dir = train_tiny(tiny_saras, tmp_path / "a", monitor, "trainer.max_epochs=2")
    epochs = {name: load_checkpoint(run_dir / "checkpoints" / name)["epoch"]
              for name in ("best.ckpt", "last.ckpt")}
    assert epochs == {"best.ckpt": 0, "last.ckpt": 1}
    moved = Path(shutil.move(tmp_path / "a", tmp_path / "b")) / "run"
    train_tiny(tiny_saras, tmp_path / "b", monitor, "trainer.max_epochs=3", "resume=true")
    last = load_checkpoint(moved / "checkpoints" / "last.ckpt")
    assert last["epoch"] == 2  # max_epochs - 1
    assert load_checkpoint(moved / "checkpoints" / "best.ckpt")["epoch"] == 0  # not the worse epoch 2
    state = _checkpoint_state(last, "ModelCheckpoint{'monitor': 'epoch'")
    assert (state["dirpath"], state["best_model_path"]) == (
        str(moved.resolve() / "checkpoints"), str(moved.resolve() / "checkpoints" / "best.ckpt"))
    assert float(state["best_model_score"]) == 0.0
    metrics = json.loads((moved / "metrics.json").read_text())
    assert metrics["params"]["best_checkpoint"] == "best.ckpt" and metrics["best_epoch_error"] == 0.0


def test_rng_states_survive_a_weights_only_checkpoint(tmp_path):
    torch.manual_seed(3), np.random.seed(3), random.seed(3)
    torch.save({"rng": RngState().state_dict()}, tmp_path / "c.ckpt")
    expected = (torch.rand(4), np.random.rand(4), [random.random() for _ in range(4)])
    torch.manual_seed(9), np.random.seed(9), random.seed(9)
    RngState().load_state_dict(torch.load(tmp_path / "c.ckpt", weights_only=True)["rng"])
    got = (torch.rand(4), np.random.rand(4), [random.random() for _ in range(4)])
    assert torch.equal(got[0], expected[0]) and np.array_equal(got[1], expected[1])
    assert got[2] == expected[2]


def test_the_shuffle_is_a_function_of_the_seed_and_the_epoch():
    data = list(range(50))

    def order(seed, epoch):
        sampler = EpochShuffle(data, seed)
        torch.manual_seed(random.randrange(1000))  # the global RNG plays no part
        sampler.set_epoch(epoch)
        return list(sampler)

    assert order(0, 3) == order(0, 3) and sorted(order(0, 3)) == data
    assert order(0, 3) != order(0, 4)
    assert order(0, 1) != order(1, 0)


# -- review of the ownership change ---------------------------------------------------------

@pytest.mark.parametrize("variable", ["RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID"])
def test_a_rank_other_than_0_leaves_the_claim_to_rank_0(tmp_path, monkeypatch, variable):
    """`ddp` without spawn and SLURM tasks run the whole command per rank: rank 0 holds the
    lock and has written config.yaml, and must not turn its own ranks away."""
    for name in ("RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID"):
        monkeypatch.delenv(name, raising=False)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.yaml").write_text("task: fit\n")
    held = os.open(run_dir / LOCK, os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # rank 0's claim
        monkeypatch.setenv(variable, "0")
        with pytest.raises(RunDirRefused):
            _claim({"path": run_dir, "task": "fit"})
        monkeypatch.setenv(variable, "1")
        before = snapshot(run_dir)
        assert _claim({"path": run_dir, "task": "fit"}) == run_dir
        assert snapshot(run_dir) == before
    finally:
        os.close(held)


def test_a_full_disk_under_the_lock_note_is_one_line(tmp_path, monkeypatch):
    def full(fd, length):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "ftruncate", full)
    with pytest.raises(AnomalyzooError, match=r"key 'run_dir': cannot write \(No space left"):
        _claim({"path": tmp_path / "run", "task": "fit"})


def test_a_checkpoint_saved_under_model_checkpoint_s_key_keeps_its_best_score(tmp_path):
    """Runs from before RunCheckpoint saved its state under ModelCheckpoint's key; Lightning
    matches a callback's state by key, so another key dropped the best score on resume."""
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.trainer import call

    from anomalyzoo.engine.checkpointing import RunCheckpoint

    args = dict(dirpath=str(tmp_path), filename="best", monitor="train/rmse", mode="min",
                save_top_k=1)
    legacy = ModelCheckpoint(**args)
    legacy.best_model_score = torch.tensor(0.25)
    legacy.best_model_path = str(tmp_path / "best.ckpt")
    restored = RunCheckpoint(**args, enable_version_counter=False)
    call._call_callbacks_load_state_dict(
        type("Trainer", (), {"callbacks": [restored]})(),
        {"callbacks": {legacy.state_key: legacy.state_dict()}})
    assert restored.best_model_score is not None and float(restored.best_model_score) == 0.25
    assert restored.best_model_path == str(tmp_path / "best.ckpt")


def test_an_export_without_the_onnx_package_writes_nothing(trained_run, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnx", None)  # `import onnx` raises ImportError
    out = tmp_path / "export"
    with pytest.raises(AnomalyzooError, match=r"anomalyzoo\[export\]"):
        run(compose_cfg(["task=export", f"from_run={trained_run}", f"run_dir={out}"]))
    assert sorted(p.name for p in out.iterdir()) == [LOCK]

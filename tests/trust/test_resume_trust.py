"""A resumed last.ckpt is a stranger's data when the run directory was shared.

Its paths are rebuilt from the run or refused, nothing outside the run is ever removed (the
crafted forms a probe found, against a victim that must survive byte for byte), and
every other field Lightning restores is checked first: one line naming the field.
"""
import io
import json
import os
import random
import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import fsspec.implementations.local
import numpy as np
import pytest
import torch
from conftest import compose_cfg, tiny_train_overrides
from helpers.run_dirs import snapshot

from anomalyzoo.engine.build import build_system
from anomalyzoo.engine.checkpointing import (
    RngState,
    RunCheckpoint,
    check_cuda_rng_states,
    cuda_rng_sizes,
)
from anomalyzoo.engine.resume_check import checked_last_checkpoint
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.weights import RefusedCheckpoint, load_weights_only

BEST_STATE = "ModelCheckpoint{'monitor': 'train/rmse'"
LAST_STATE = "ModelCheckpoint{'monitor': None"
CRAFTED = "refused (the checkpoint may be crafted)"


@pytest.fixture
def shared(trained_run, tmp_path) -> Path:
    """A copy of trained_run, as a stranger might hand it over, beside a victim directory."""
    victim = tmp_path / "victim"
    (victim / "inner").mkdir(parents=True)
    (victim / "file.txt").write_text("the victim's own file")
    (victim / "inner" / "data.bin").write_bytes(bytes(range(256)))
    (victim / "best.ckpt").write_bytes(b"not a checkpoint: the victim's file of that name")
    return Path(shutil.copytree(trained_run, tmp_path / "shared"))


def resume(shared: Path, trained_run: Path, tiny_saras: Path, *extra: str) -> dict:
    return run(compose_cfg([*tiny_train_overrides(tiny_saras, trained_run.parent),
                            f"run_dir={shared}", "resume=true", "trainer.max_epochs=2", *extra]))


def refused_untouched(shared: Path, trained_run: Path, tiny_saras: Path, victim: Path) -> str:
    """The one line of a resume of ``shared`` that must be refused before it touches anything:
    ``victim`` and the run are asserted byte-identical first, so a resume that went ahead
    fails on what it changed."""
    before_victim, before_run = snapshot(victim), snapshot(shared)
    try:
        resume(shared, trained_run, tiny_saras)
        message = "(resumed)"
    except AnomalyzooError as exc:
        message = str(exc)
    assert snapshot(victim) == before_victim
    assert snapshot(shared) == before_run  # refused before the run is touched
    assert "\n" not in message, message
    return message


def edit_last(shared: Path, edit) -> Path:
    """last.ckpt of ``shared`` rewritten with ``edit(ckpt)`` applied (plain data, as a
    crafted file would hold it: it still loads with weights_only=True)."""
    last = shared / "checkpoints" / "last.ckpt"
    ckpt = torch.load(last, weights_only=True)
    edit(ckpt)
    torch.save(ckpt, last)
    return last


def state(ckpt: dict, prefix: str) -> dict:
    return next(v for k, v in ckpt["callbacks"].items() if k.startswith(prefix))


def state_key(ckpt: dict, prefix: str) -> str:
    return next(k for k in ckpt["callbacks"] if k.startswith(prefix))


def point_best_at(path: str, dirpath: str | None = None):
    """Every path of the best callback's state set to ``path`` (as the probe crafted it)."""
    def edit(ckpt):
        s = state(ckpt, BEST_STATE)
        score = s["best_model_score"]
        s.update(best_model_path=path, kth_best_model_path=path, best_k_models={path: score})
        if dirpath is not None:
            s["dirpath"] = dirpath
    return edit


# -- the crafted deletion forms ----------------------------------------------------------------

@pytest.mark.parametrize("form", ["absolute", "dotdot_of_old_dir", "dotdot_in_place", "local_url",
                                  "last_callback"])
def test_a_crafted_path_in_last_ckpt_is_refused_and_nothing_outside_the_run_changes(
        form, shared, trained_run, tiny_saras, tmp_path):
    victim = tmp_path / "victim"
    # in place: the shared run's own directory, <tmp>/shared/checkpoints
    dirpath = os.path.realpath(shared / "checkpoints")
    edit, field = {
        "absolute": (point_best_at(str(victim), dirpath), "best_model_path"),
        # re-rooted as it stood, this named <run>/checkpoints/.., the run directory itself
        "dotdot_of_old_dir": (point_best_at("/old/checkpoints/..", "/old/checkpoints"),
                              "best_model_path"),
        "dotdot_in_place": (point_best_at(f"{dirpath}/../../victim/file.txt", dirpath),
                            "best_model_path"),
        "local_url": (point_best_at(f"local://{victim}", dirpath), "best_model_path"),
        "last_callback": (lambda c: state(c, LAST_STATE).update(best_model_path=str(victim)),
                          "best_model_path"),
    }[form]
    last = edit_last(shared, edit)
    ckpt = torch.load(last, weights_only=True)
    which = LAST_STATE if form == "last_callback" else BEST_STATE
    message = refused_untouched(shared, trained_run, tiny_saras, victim)
    assert message.endswith(CRAFTED), message
    assert message.startswith(f"{last}, key 'callbacks.{state_key(ckpt, which)}.{field}': ")


def _outside_removals(monkeypatch, *roots: Path) -> list[str]:
    """Every removal (Lightning's fs.rm, shutil.rmtree, os.remove and os.unlink) of a path
    outside ``roots``, recorded and not done; those inside go ahead. (A removal relative to a
    dir_fd is rmtree's own, inside a tree the rmtree call was already checked for.)"""
    roots = tuple(Path(os.path.realpath(r)) for r in roots)
    outside: list[str] = []
    local = fsspec.implementations.local.LocalFileSystem

    def guarded(real, at: int, strip=os.fspath):
        def remove(*args, **kwargs):
            path = Path(os.path.realpath(strip(args[at])))
            if kwargs.get("dir_fd") is None and not any(r == path or r in path.parents
                                                        for r in roots):
                outside.append(str(args[at]))
                return None
            return real(*args, **kwargs)
        return remove

    monkeypatch.setattr(local, "rm", guarded(local.rm, 1, local._strip_protocol))
    for module, name in ((shutil, "rmtree"), (os, "remove"), (os, "unlink")):
        monkeypatch.setattr(module, name, guarded(getattr(module, name), 0))
    return outside


def test_a_path_from_another_directory_is_rebuilt_from_the_run_and_the_resume_runs(
        shared, trained_run, tiny_saras, tmp_path, monkeypatch):
    """A dirpath naming another directory that holds a best.ckpt of its own, as a moved run's
    would: the paths are rebuilt inside the run, the victim's best.ckpt is left alone."""
    victim = tmp_path / "victim"
    edit_last(shared, point_best_at(str(victim / "best.ckpt"), str(victim)))
    before = snapshot(victim)
    outside = _outside_removals(monkeypatch, shared, trained_run.parent / "cache")
    metrics = resume(shared, trained_run, tiny_saras)
    assert outside == [] and snapshot(victim) == before
    assert metrics["params"]["epochs"] == 2
    own = str(os.path.realpath(shared / "checkpoints"))
    for prefix in (BEST_STATE, LAST_STATE):
        s = state(torch.load(shared / "checkpoints" / "last.ckpt", weights_only=True), prefix)
        assert s["dirpath"] == own
        paths = [s["best_model_path"], s["kth_best_model_path"], s["last_model_path"],
                 *s["best_k_models"]]
        assert all(p == "" or Path(p).parent == Path(own) for p in paths), paths


@pytest.mark.parametrize("form", ["local_url", "dotdot_in_place"])
def test_the_removal_guard_holds_when_a_crafted_path_gets_past_the_checks(
        form, shared, trained_run, tiny_saras, tmp_path, monkeypatch):
    """The paths' checks turned off, as if a form slipped past them: Lightning then asks to
    remove the crafted path (it does for these two forms), and RunCheckpoint's own removal
    refuses it, so the fit stops with one line and no removal reaches outside the run."""
    victim = tmp_path / "victim"
    dirpath = os.path.realpath(shared / "checkpoints")  # in place: Lightning keeps the paths
    path = {"local_url": f"local://{victim / 'inner'}",
            "dotdot_in_place": f"{dirpath}/../../victim/file.txt"}[form]

    def craft(ckpt):
        point_best_at(path, dirpath)(ckpt)
        s = state(ckpt, BEST_STATE)
        s["kth_value"] = torch.tensor(1e30)  # any next epoch is better: its file replaces it
        s["best_k_models"] = {path: torch.tensor(1e30)}

    edit_last(shared, craft)
    monkeypatch.setattr(RunCheckpoint, "checked_state", lambda self, s, key: dict(s))
    before = snapshot(victim)
    outside = _outside_removals(monkeypatch, shared, trained_run.parent / "cache")
    try:
        resume(shared, trained_run, tiny_saras)
        error = ""
    except AnomalyzooError as exc:
        error = str(exc)
    # first: without the guard, Lightning's removal of the crafted path is recorded here
    assert outside == [] and snapshot(victim) == before
    assert re.search("refused to remove .*: not a checkpoint file directly inside", error), error
    assert "\n" not in error


def test_remove_checkpoint_removes_only_a_file_directly_inside_its_directory(tmp_path):
    """Lightning's own removal (TorchCheckpointIO: ``fs.rm(path, recursive=True)``) behind
    the guard, called with every form of path outside the directory."""
    from lightning.fabric.plugins import TorchCheckpointIO

    ckpts, victim = tmp_path / "run" / "checkpoints", tmp_path / "victim"
    ckpts.mkdir(parents=True)
    (victim / "inner").mkdir(parents=True)
    (victim / "file.txt").write_text("victim")
    (victim / "inner" / "x").write_text("victim")
    (ckpts / "best.ckpt").write_bytes(b"old best")
    (ckpts / "link.ckpt").symlink_to(victim / "file.txt")
    (ckpts / "sub").mkdir()
    callback = RunCheckpoint(dirpath=ckpts, filename="best", enable_version_counter=False)
    trainer = SimpleNamespace(strategy=TorchCheckpointIO())  # its remove_checkpoint: fs.rm
    before, run_before = snapshot(victim), snapshot(tmp_path / "run")
    for path in (victim, victim / "file.txt", f"local://{victim}", f"file://{victim}/file.txt",
                 f"{ckpts}/..", f"{ckpts}/../../victim/file.txt", ckpts / "link.ckpt",
                 ckpts / "sub", ckpts, f"{ckpts}/best.ckpt\0"):
        with pytest.raises(AnomalyzooError, match="refused to remove"):
            callback._remove_checkpoint(trainer, str(path))
    assert snapshot(victim) == before and snapshot(tmp_path / "run") == run_before
    callback._remove_checkpoint(trainer, str(ckpts / "best.ckpt"))
    assert not (ckpts / "best.ckpt").exists()


def test_remove_checkpoint_refuses_a_directory_swapped_for_a_link_after_it_was_built(tmp_path):
    """Its directory is Lightning's realpath, taken when the callback was built: a link put in
    its place later (the file's resolved parent is then the link's target) is no match."""
    from lightning.fabric.plugins import TorchCheckpointIO

    ckpts, victim = tmp_path / "run" / "checkpoints", tmp_path / "victim"
    ckpts.mkdir(parents=True)
    victim.mkdir()
    (victim / "best.ckpt").write_bytes(b"the victim's file of that name")
    callback = RunCheckpoint(dirpath=ckpts, filename="best", enable_version_counter=False)
    ckpts.rmdir()
    ckpts.symlink_to(victim)
    before = snapshot(victim)
    with pytest.raises(AnomalyzooError, match="refused to remove"):
        callback._remove_checkpoint(SimpleNamespace(strategy=TorchCheckpointIO()),
                                    str(ckpts / "best.ckpt"))
    assert snapshot(victim) == before


@pytest.mark.parametrize("link", ["checkpoints", "last.ckpt"])
def test_a_symlinked_checkpoint_dir_or_last_ckpt_is_refused(link, shared, trained_run, tiny_saras,
                                                            tmp_path):
    """Lightning resolves its directory: a checkpoints link would have it write and remove
    in the link's target."""
    elsewhere = tmp_path / "elsewhere"
    target = shared / "checkpoints" if link == "checkpoints" else shared / "checkpoints" / link
    shutil.move(target, elsewhere)
    target.symlink_to(elsewhere)
    before = snapshot(elsewhere)
    with pytest.raises(AnomalyzooError, match=re.escape(f"{target}, key 'resume': is a symlink")):
        resume(shared, trained_run, tiny_saras)
    assert snapshot(elsewhere) == before


@pytest.mark.parametrize("link", ["figures", "tb", "tb/hparams.yaml"])
def test_a_symlinked_figures_or_tb_dir_is_refused_and_its_target_kept(
        link, shared, trained_run, tiny_saras, tmp_path):
    """figures/ (the PNGs renamed over same-named files at the target) or tb/ (event files
    written there), linked to a victim directory that holds a file of a name the resume
    writes; or tb/hparams.yaml linked to a file the victim lacks (TensorBoard writes it where
    no file is, so through the link): refused before anything is written."""
    victim = tmp_path / "victim"
    (victim / "error_test_1.png").write_bytes(b"the victim's own picture")
    (victim / "hparams.yaml").write_text("the victim's own: yaml\n")
    assert (shared / "figures" / "error_test_1.png").is_file()  # the names a resume writes
    assert (shared / "tb" / "hparams.yaml").is_file()
    target = shared / link
    shutil.rmtree(target) if target.is_dir() else target.unlink()
    target.symlink_to(victim if target.name in ("figures", "tb") else victim / "planted.yaml")
    message = refused_untouched(shared, trained_run, tiny_saras, victim)
    assert message.startswith(f"{target}, key 'resume': is a symlink"), message


# -- every other field, one line naming it ---------------------------------------------------

def _set(path: str, value):
    """An edit that sets ``ckpt[a][b]...`` for ``path`` 'a|b|...' (a callback by prefix)."""
    def key(node, part: str):
        # list positions and the optimizer state's parameter numbers are ints
        number = part.isdigit() and (isinstance(node, list) or int(part) in node)
        return int(part) if number else part

    def edit(ckpt):
        *head, last = path.split("|")
        node = ckpt
        for part in head:
            node = (state(node, part) if part.startswith("ModelCheckpoint")
                    else node["callbacks"][part] if part == "RngState" else node[key(node, part)])
        node[key(node, last)] = value
    return edit


def _first_weight(ckpt):
    return next(iter(ckpt["state_dict"]))


def _group(name: str, value):
    """A case: the optimizer's first group's hyper-parameter ``name`` set to ``value``."""
    return (_set(f"optimizer_states|0|param_groups|0|{name}", value),
            f"optimizer_states.0.param_groups.0.{name}")


def _entry(name: str, value):
    """A case: the first parameter's Adam state ``name`` set to ``value``, or to
    ``value(exp_avg)`` where it is a function (a value of the parameter's shape)."""
    def edit(ckpt):
        entry = ckpt["optimizer_states"][0]["state"][0]
        entry[name] = value(entry["exp_avg"]) if callable(value) else value
    return edit, f"optimizer_states.0.state.0.{name}"


NAN, INF = float("nan"), float("inf")


FIELD_CASES = {
    "python_rng_size": (_set("RngState|python", (3, tuple(range(10)), None)),
                        "callbacks.RngState.python"),
    "python_rng_position": (_set("RngState|python", (3, (0,) * 624 + (999,), None)),
                            "callbacks.RngState.python"),
    "numpy_rng_keys": (_set("RngState|numpy", {"keys": [1, 2, 3], "pos": 0, "has_gauss": 0,
                                               "gauss": 0.0}), "callbacks.RngState.numpy"),
    "numpy_rng_pos": (_set("RngState|numpy", {"keys": [0] * 624, "pos": 5000, "has_gauss": 0,
                                              "gauss": 0.0}), "callbacks.RngState.numpy"),
    "torch_rng": (_set("RngState|torch", torch.zeros(7, dtype=torch.uint8)),
                  "callbacks.RngState.torch"),
    "rng_not_a_dict": (lambda c: c["callbacks"].update(RngState=[1, 2]), "callbacks.RngState"),
    "cuda_rng_dtype": (_set("RngState|cuda", [torch.zeros(16, dtype=torch.int64)]),
                       "callbacks.RngState.cuda"),
    "cuda_rng_shape": (_set("RngState|cuda", [torch.zeros(4, 4, dtype=torch.uint8)]),
                       "callbacks.RngState.cuda"),
    "epoch_string": (_set("epoch", "1"), "epoch"),
    "epoch_negative": (_set("epoch", -4), "epoch"),
    "global_step_float": (_set("global_step", 4.5), "global_step"),
    "version": (_set("pytorch-lightning_version", "banana"), "pytorch-lightning_version"),
    "weight_shape": (lambda c: c["state_dict"].update({_first_weight(c): torch.zeros(2, 2)}),
                     "state_dict.{first}"),
    "weight_missing": (lambda c: c["state_dict"].pop(_first_weight(c)), "state_dict.{first}"),
    "weight_extra": (lambda c: c["state_dict"].update(stranger=torch.zeros(1)),
                     "state_dict.stranger"),
    "weight_not_a_tensor": (lambda c: c["state_dict"].update({_first_weight(c): "w"}),
                            "state_dict.{first}"),
    "optimizer_garbage": (_set("optimizer_states|0", {"state": "garbage", "param_groups": 3}),
                          "optimizer_states.0"),
    "optimizer_not_a_list": (_set("optimizer_states", "garbage"), "optimizer_states"),
    "optimizer_count": (_set("optimizer_states", []), "optimizer_states"),
    "optimizer_moment_shape": (_set("optimizer_states|0|state|0|exp_avg", torch.zeros(3)),
                               "optimizer_states.0.state.0.exp_avg"),
    "optimizer_lr": (_set("optimizer_states|0|param_groups|0|lr", "fast"),
                     "optimizer_states.0.param_groups.0.lr"),
    # settings: each was loaded as saved, then failed at the first step (or silently changed it)
    "optimizer_capturable": _group("capturable", True),
    "optimizer_amsgrad": _group("amsgrad", True),
    "optimizer_maximize": _group("maximize", True),
    "optimizer_fused": _group("fused", True),
    "optimizer_foreach": _group("foreach", False),
    "optimizer_lr_nan": _group("lr", NAN),
    "optimizer_lr_negative": _group("lr", -1.0),
    "optimizer_betas_length": _group("betas", (0.9,)),
    "optimizer_beta_one": _group("betas", (1.5, 0.999)),
    "optimizer_eps_inf": _group("eps", INF),
    # a parameter's state: the names Adam makes, a count, then moments of the parameter's shape
    "optimizer_moment_0dim": _entry("exp_avg", torch.tensor(0.0)),
    "optimizer_moment_int": _entry("exp_avg", lambda m: m.to(torch.int64)),
    "optimizer_moment_number": _entry("exp_avg_sq", 0.0),
    "optimizer_step_shape": _entry("step", torch.zeros_like),
    "optimizer_step_negative": _entry("step", torch.tensor(-1.0)),
    "optimizer_step_nan": _entry("step", NAN),
    "optimizer_state_extra": _entry("max_exp_avg_sq", torch.zeros_like),
    "optimizer_state_missing": (lambda c: c["optimizer_states"][0]["state"][0].pop("exp_avg_sq"),
                                "optimizer_states.0.state.0.exp_avg_sq"),
    "optimizer_group_size": (_set("optimizer_states|0|param_groups|0|params", [0, 1]),
                             "optimizer_states.0.param_groups.0.params"),
    "optimizer_unknown_param": (lambda c: c["optimizer_states"][0]["state"].update(
        {10 ** 6: {}}), "optimizer_states.0.state.1000000"),
    "schedulers": (_set("lr_schedulers", "x"), "lr_schedulers"),
    "scaler": (_set("MixedPrecision", {"scale": "big"}), "MixedPrecision"),
    "loop_count": (_set("loops|fit_loop|epoch_progress|total|ready", "x"),
                   "loops.fit_loop.epoch_progress.total.ready"),
    "loop_missing": (lambda c: c["loops"]["fit_loop"]["epoch_progress"].pop("current"),
                     "loops.fit_loop.epoch_progress.current"),
    "loop_not_a_dict": (_set("loops|fit_loop", 3), "loops.fit_loop"),
    "callbacks_not_a_dict": (_set("callbacks", [1]), "callbacks"),
    "other_callback": (lambda c: c["callbacks"].update(Stranger=5), "callbacks.Stranger"),
    "best_score": (_set(f"{BEST_STATE}|best_model_score", "low"),
                   "callbacks.{best}.best_model_score"),
    "best_score_nan": (_set(f"{BEST_STATE}|best_model_score", torch.tensor(NAN)),
                       "callbacks.{best}.best_model_score"),
    "best_score_minus_inf": (_set(f"{BEST_STATE}|best_model_score", torch.tensor(-INF)),
                             "callbacks.{best}.best_model_score"),
    "kth_value_minus_inf": (_set(f"{BEST_STATE}|kth_value", torch.tensor(-INF)),
                            "callbacks.{best}.kth_value"),
    "kth_value_nan": (_set(f"{LAST_STATE}|kth_value", torch.tensor(NAN)),
                      "callbacks.{last}.kth_value"),
    "best_dirpath": (_set(f"{BEST_STATE}|dirpath", "relative/dir"), "callbacks.{best}.dirpath"),
    "best_k_score": (lambda c: state(c, BEST_STATE).update(best_k_models={
        state(c, BEST_STATE)["best_model_path"]: "x"}), "callbacks.{best}.best_k_models"),
    "best_k_score_nan": (lambda c: state(c, BEST_STATE).update(best_k_models={
        state(c, BEST_STATE)["best_model_path"]: torch.tensor(NAN)}),
        "callbacks.{best}.best_k_models"),
    "last_model_path": (_set(f"{LAST_STATE}|last_model_path", "/etc"),
                        "callbacks.{last}.last_model_path"),
    "best_path_not_a_string": (_set(f"{BEST_STATE}|best_model_path", torch.zeros(2)),
                               "callbacks.{best}.best_model_path"),
    "best_path_nul": (_set(f"{BEST_STATE}|kth_best_model_path", "/tmp/best.ckpt\0"),
                      "callbacks.{best}.kth_best_model_path"),
}


@pytest.fixture(scope="module")
def system_and_last(trained_run, tiny_saras):
    """The system a resume of trained_run builds, and trained_run's own last.ckpt."""
    cfg = compose_cfg([*tiny_train_overrides(tiny_saras, trained_run.parent),
                       f"run_dir={trained_run}"])
    return build_system(cfg), str(cfg.checkpoint.monitor), trained_run / "checkpoints" / "last.ckpt"


def test_the_run_s_own_last_ckpt_passes_the_checks(system_and_last):
    system, monitor, last = system_and_last
    assert checked_last_checkpoint(last, system, monitor)["epoch"] == 0


@pytest.mark.parametrize("case", FIELD_CASES)
def test_a_crafted_field_of_last_ckpt_is_one_line_naming_it(case, system_and_last, tmp_path):
    system, monitor, original = system_and_last
    ckpts = tmp_path / "checkpoints"
    ckpts.mkdir()
    ckpt = torch.load(original, weights_only=True)  # its paths: a run that moved here
    edit, key = FIELD_CASES[case]
    key = key.format(first=_first_weight(ckpt), best=state_key(ckpt, BEST_STATE),
                     last=state_key(ckpt, LAST_STATE))
    edit(ckpt)
    last = ckpts / "last.ckpt"
    torch.save(ckpt, last)
    with pytest.raises(AnomalyzooError) as err:
        checked_last_checkpoint(last, system, monitor)
    message = str(err.value)
    assert message.startswith(f"{last}, key '{key}': ") and message.endswith(CRAFTED), message
    assert "\n" not in message


def test_a_crafted_epoch_stops_the_fit_before_the_run_is_touched(shared, trained_run,
                                                                  tiny_saras):
    """The checks run from fit, before Lightning opens the file (it took the string as it
    came, a traceback later)."""
    last = edit_last(shared, _set("epoch", "1"))
    before = snapshot(shared)
    line = f"{last}, key 'epoch': '1' is not a count"
    with pytest.raises(AnomalyzooError, match="^" + re.escape(line)):
        resume(shared, trained_run, tiny_saras)
    assert snapshot(shared) == before


def test_rng_state_load_checks_before_it_sets_anything():
    """RngState.load_state_dict is what Lightning calls: a bad state there sets no generator."""
    good = RngState().state_dict()
    expected = (torch.get_rng_state(), np.random.get_state()[1].copy(), random.getstate())
    for field, bad in (("python", (3, (1, 2), None)), ("numpy", {**good["numpy"], "pos": -1}),
                       ("torch", torch.zeros(3, dtype=torch.uint8))):
        with pytest.raises(AnomalyzooError, match=f"key 'callbacks.RngState.{field}': not "):
            RngState().load_state_dict({**good, field: bad})
    assert torch.equal(torch.get_rng_state(), expected[0])
    assert np.array_equal(np.random.get_state()[1], expected[1])
    assert random.getstate() == expected[2]


def test_cuda_rng_states_are_checked_against_this_machine_s_byte_count():
    """Where the states would be set (as many devices as saved), each must have the byte count
    of that device's own state (torch refused another size mid-restore); without CUDA only
    their kind is checked. The sizes are passed here, as ``cuda_rng_sizes`` would learn them."""
    states = [torch.zeros(16, dtype=torch.uint8), torch.zeros(16, dtype=torch.uint8)]
    check_cuda_rng_states(states, "callbacks.RngState.cuda", [16, 16])
    check_cuda_rng_states(states, "callbacks.RngState.cuda", None)
    check_cuda_rng_states([], "callbacks.RngState.cuda", None)
    with pytest.raises(AnomalyzooError, match=re.escape(
            "key 'callbacks.RngState.cuda.1': 16 bytes where this machine's CUDA RNG state "
            "has 24")):
        check_cuda_rng_states(states, "callbacks.RngState.cuda", [16, 24])
    for bad in ([torch.zeros(16, dtype=torch.int64)], [torch.zeros(2, 8, dtype=torch.uint8)],
                [b"\0" * 16], torch.zeros(16, dtype=torch.uint8)):
        with pytest.raises(AnomalyzooError, match="key 'callbacks.RngState.cuda': not a list"):
            check_cuda_rng_states(bad, "callbacks.RngState.cuda", None)
    if not torch.cuda.is_available():
        assert cuda_rng_sizes(1) is None


# -- refusing a pickle never advises allow-listing it -----------------------------------------

class _CallsEval:
    def __reduce__(self):
        return (eval, ("1 + 1",))


def test_a_pickle_that_calls_eval_is_refused_naming_only_eval(tmp_path):
    buf = io.BytesIO()
    torch.save({"state_dict": {}, "x": _CallsEval()}, buf)
    (tmp_path / "evil.ckpt").write_bytes(buf.getvalue())
    with pytest.raises(RefusedCheckpoint) as err:
        load_weights_only(tmp_path / "evil.ckpt")
    assert str(err.value) == (f"{tmp_path / 'evil.ckpt'}: refused to load, it may be crafted: "
                              f"it would call eval")


def test_a_run_at_either_precision_passes_the_checks_and_resumes(run_at_precision, tiny_saras,
                                                                  tmp_path):
    """precision=auto trains at bf16-mixed on a CPU with native bf16 and at 32-true on one
    without: a run of each kind (forced, so both are tried on any machine) has a last.ckpt the
    checks accept, and resumes in a copy to one more epoch."""
    precision = json.loads((run_at_precision / "metrics.json").read_text())["params"]["precision"]
    forced = f"trainer.precision={precision}"
    cfg = compose_cfg([*tiny_train_overrides(tiny_saras, run_at_precision.parent, forced),
                       f"run_dir={run_at_precision}"])
    last = run_at_precision / "checkpoints" / "last.ckpt"
    assert checked_last_checkpoint(last, build_system(cfg), str(cfg.checkpoint.monitor))["epoch"] == 0
    copy = Path(shutil.copytree(run_at_precision, tmp_path / "copy"))
    metrics = run(compose_cfg([*tiny_train_overrides(tiny_saras, run_at_precision.parent, forced),
                               f"run_dir={copy}", "resume=true", "trainer.max_epochs=2"]))
    assert metrics["params"]["precision"] == precision and metrics["params"]["epochs"] == 2

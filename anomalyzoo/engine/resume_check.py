"""``resume=true``: every field of last.ckpt that Lightning will use, checked before it opens
the file, so a crafted or foreign checkpoint is one line naming the field, not a traceback
in the middle of a restore.

A run directory may be shared, and its last.ckpt is then a stranger's data: it loads with
``weights_only=True`` (models/weights.py), so it runs no code, but its strings and numbers
still steer what Lightning restores, and what ModelCheckpoint later removes. The paths are
rebuilt from the run by ``RunCheckpoint.checked_state``, the RNG states checked by
``check_rng_state``; here the same two run first, beside everything else Lightning reads.
Fit calls ``refuse_linked_entries`` before any of it: a run's entries may link out of it.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
from packaging.version import InvalidVersion, Version

from anomalyzoo.engine.checkpointing import (
    RngState,
    RunCheckpoint,
    check_rng_state,
    checkpoint_callbacks,
    refused,
)
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.weights import load_checkpoint
from anomalyzoo.runs.owner import run_entries


def refuse_linked_entries(run_dir: Path) -> None:
    """``resume=true``: refused where an entry of the run (``layout.RUN_ENTRIES``: figures/,
    tb/, checkpoints/, ...), or a file directly inside one, is a symlink. A resume writes
    through it into the link's target: PNGs renamed over same-named files there, TensorBoard's
    event files, its hparams.yaml where the link names no file yet, checkpoints saved and
    removed.

    Only a resume needs this: a fit without it claims a directory that holds no run entry at
    all (runs/owner.claim_run_dir), and a link named like one is such an entry."""
    for name in run_entries(run_dir):
        entry = run_dir / name
        try:
            inner = sorted(entry.iterdir()) if entry.is_dir() and not entry.is_symlink() else []
        except OSError as exc:
            raise AnomalyzooError(f"cannot list it: {exc.strerror}", path=entry,
                                  key="resume") from None
        for link in (entry, *inner):
            if link.is_symlink():
                raise AnomalyzooError("is a symlink; a resumed run's entries must be its own "
                                      "files and directories", path=link, key="resume")


def checked_last_checkpoint(path: Path, system, monitor: str) -> dict:
    """last.ckpt at ``path`` loaded, and checked against ``system`` (the system being resumed,
    as built from the run's config) and the fit's checkpoint callbacks for ``monitor``."""
    for link in (path.parent, path):
        if link.is_symlink():  # its target is outside the run, where a resume writes and removes
            raise AnomalyzooError("is a symlink; a resumed run's checkpoints must be its own "
                                  "files", path=link, key="resume")
    ckpt = load_checkpoint(path)
    try:
        _check(ckpt, system, path.parent, monitor)
    except AnomalyzooError as exc:
        raise AnomalyzooError(exc.message, path=path, key=exc.key) from None
    return ckpt


def _check(ckpt: dict, system, checkpoint_dir: Path, monitor: str) -> None:
    version = ckpt.get("pytorch-lightning_version")
    try:  # Lightning compares it with its own version to migrate the file
        Version(version)
    except (InvalidVersion, TypeError):
        raise refused("pytorch-lightning_version", f"{version!r} is not a version") from None
    for field in ("epoch", "global_step"):
        value = ckpt.get(field)
        if type(value) is not int or value < 0:
            raise refused(field, f"{value!r} is not a count (an int >= 0)")
    _check_weights(ckpt["state_dict"], system.state_dict())
    _check_optimizers(ckpt, system)
    _check_scaler(ckpt)
    _check_loops(ckpt.get("loops"))
    _check_callbacks(ckpt.get("callbacks"), checkpoint_dir, monitor)


def _check_weights(saved: dict, expected: dict) -> None:
    """Lightning loads the state dict strictly: the same names, each of the same shape."""
    missing = [name for name in expected if name not in saved]
    if missing:
        raise refused(f"state_dict.{missing[0]}", f"missing ({len(missing)} of the model's "
                                                  f"{len(expected)} tensors are)")
    extra = [name for name in saved if name not in expected]
    if extra:
        raise refused(f"state_dict.{extra[0]!s}", "not a tensor of the model being resumed")
    for name, tensor in expected.items():
        value = saved[name]
        if not isinstance(value, torch.Tensor) or value.shape != tensor.shape:
            got = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
            raise refused(f"state_dict.{name}", f"{got} where the model has shape "
                                                f"{tuple(tensor.shape)}")


def _check_optimizers(ckpt: dict, system) -> None:
    """Each optimizer's state against a fresh copy of the one the system configures (it holds
    the system's parameters, and loading into it changes nothing the fit uses)."""
    from lightning.pytorch.core.optimizer import _configure_optimizers

    states, schedulers = ckpt.get("optimizer_states"), ckpt.get("lr_schedulers")
    for field, value in (("optimizer_states", states), ("lr_schedulers", schedulers)):
        if not isinstance(value, list):  # Lightning reads both without a default
            raise refused(field, "not a list")
    conf = system.configure_optimizers()
    if conf is None:  # a closed-form fit: Lightning zips the states with a no-op optimizer
        return
    optimizers, scheduler_configs, _ = _configure_optimizers(conf)
    for field, saved, built in (("optimizer_states", states, optimizers),
                                ("lr_schedulers", schedulers, scheduler_configs)):
        if len(saved) != len(built):
            raise refused(field, f"{len(saved)} entries where the model configures {len(built)}")
    for i, state in enumerate(schedulers):
        if not isinstance(state, dict):
            raise refused(f"lr_schedulers.{i}", "not a scheduler state")
    for i, (optimizer, state) in enumerate(zip(optimizers, states)):
        _check_optimizer(optimizer, state, f"optimizer_states.{i}")


def _check_optimizer(optimizer: torch.optim.Optimizer, saved: Any, key: str) -> None:
    if not (isinstance(saved, dict) and isinstance(saved.get("state"), dict)
            and isinstance(saved.get("param_groups"), list)):
        raise refused(key, "not an optimizer state (state, param_groups)")
    built = optimizer.param_groups
    if len(saved["param_groups"]) != len(built):
        raise refused(f"{key}.param_groups", f"{len(saved['param_groups'])} groups where the "
                                             f"model's optimizer has {len(built)}")
    params, group_of = {}, {}
    for g, (group, template) in enumerate(zip(saved["param_groups"], built)):
        gkey = f"{key}.param_groups.{g}"
        if not (isinstance(group, dict) and isinstance(group.get("params"), list)
                and all(type(i) is int for i in group["params"])):
            raise refused(gkey, "not a parameter group (its params as ints)")
        if len(group["params"]) != len(template["params"]):
            raise refused(f"{gkey}.params", f"{len(group['params'])} parameters where the "
                                            f"model's optimizer has {len(template['params'])}")
        _check_hyper_parameters(optimizer, group, template, gkey)
        params.update(zip(group["params"], template["params"]))
        group_of.update(dict.fromkeys(group["params"], g))
    if len(params) != sum(len(g["params"]) for g in built):
        raise refused(f"{key}.param_groups", "names a parameter twice")
    made = _state_made(optimizer)
    for i, entry in saved["state"].items():
        skey = f"{key}.state.{i}"
        if i not in params or not isinstance(entry, dict):
            raise refused(skey, "not the state of one of the model's parameters")
        if made is not None:
            names = made[group_of[i]]
        else:  # an optimizer no stand-in could step: its entries at least alike
            names = next(({n: None for n in e} for e in saved["state"].values()
                          if isinstance(e, dict) and e), {})
        _check_state_entry(entry, names, params[i], skey)
    try:  # what the structure above does not say: torch's own reading of the state
        optimizer.load_state_dict(saved)
    except (ValueError, TypeError, KeyError, IndexError, RuntimeError) as exc:
        raise refused(key, f"does not load ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else ''})") from None


def _numeric(template: Any) -> bool:
    """A hyper-parameter a number stands for (lr, betas, eps, weight_decay), as against a
    setting (amsgrad, capturable, foreach, fused, ...: a bool, None or a name)."""
    if isinstance(template, (tuple, list)):
        return bool(template) and all(_numeric(t) for t in template)
    return (isinstance(template, (int, float, torch.Tensor))
            and not isinstance(template, bool))


def _check_hyper_parameters(optimizer: torch.optim.Optimizer, group: dict, template: dict,
                            gkey: str) -> None:
    """A saved group's hyper-parameters against the group the model's optimizer builds.

    A setting must be the optimizer's own: amsgrad=True wants state the run never made
    (a KeyError at the first step), capturable=True an accelerator (an AssertionError).
    A number must be finite, of the optimizer's own shape, and within torch's own range
    (its constructor's check, which loading a state skips)."""
    defaults = {name: template[name] for name in optimizer.defaults if name in template}
    checkable = _torch_range_error(optimizer, defaults) is None
    for name, value in template.items():
        if name == "params":
            continue
        got = group.get(name, "(missing)")
        if not _numeric(value):
            if not (type(got) is type(value) and got == value):
                raise refused(f"{gkey}.{name}", f"{got!r} where the model's optimizer has "
                                                f"{value!r}")
            continue
        if not _same_kind(got, value):
            raise refused(f"{gkey}.{name}", f"{got!r} where the optimizer takes a value like "
                                            f"{value!r}")
        why = _torch_range_error(optimizer, {**defaults, name: got}) if (
            checkable and name in defaults) else None
        if why is not None:
            raise refused(f"{gkey}.{name}", f"{got!r} is out of range ({why})")


def _torch_range_error(optimizer: torch.optim.Optimizer, hyper: dict) -> str | None:
    """What the optimizer's own constructor says of ``hyper`` (its ValueError), or None."""
    try:
        type(optimizer)([torch.zeros(1, requires_grad=True)], **hyper)
    except ValueError as exc:
        return str(exc).splitlines()[0] if str(exc) else "ValueError"
    except Exception:  # an optimizer whose defaults are not its arguments: no check to borrow
        return None
    return None


# a state value that is one number, not one per element of its parameter, where no stand-in
# step could say which are (Adam's and AdamW's step)
SCALAR_STATE = ("step",)


def _state_made(optimizer: torch.optim.Optimizer) -> list[dict[str, bool]] | None:
    """For each group, the state names the optimizer makes for one of its parameters, each
    with whether it is one number (``step``) rather than one per element: learnt from one
    zero-gradient step of a copy that holds a 2-element stand-in per group. None where that
    copy cannot be built or stepped (its arguments or its step are its own)."""
    groups = []
    for group in optimizer.param_groups:
        like = group["params"][0] if group["params"] else torch.zeros(())
        stand_in = torch.zeros(2, dtype=like.dtype, device=like.device, requires_grad=True)
        stand_in.grad = torch.zeros_like(stand_in)
        groups.append({**{k: v for k, v in group.items() if k != "params"},
                       "params": [stand_in]})
    try:
        probe = type(optimizer)(groups)
        probe.step()
    except Exception:  # any failure of a stranger's optimizer only means: no stand-in
        return None
    made = []
    for group in groups:
        state = probe.state[group["params"][0]]
        made.append({name: not (isinstance(v, torch.Tensor) and v.shape == (2,))
                     for name, v in state.items()})
    return made


def _check_state_entry(entry: dict, names: dict[str, bool | None], param: torch.Tensor,
                       skey: str) -> None:
    """One parameter's state: the names the optimizer makes (an empty entry is one torch
    fills at the next step), each a finite count >= 0 where it is one number, else a floating
    tensor of the parameter's shape (a 0-dim or integer moment fails only at the step)."""
    if entry and names:
        for name in entry:
            if name not in names:
                raise refused(f"{skey}.{name}", "not a state the model's optimizer makes")
        for name in names:
            if name not in entry:
                raise refused(f"{skey}.{name}", "missing from the parameter's state")
    for name, value in entry.items():
        scalar = names.get(name)
        if scalar is None:
            scalar = name in SCALAR_STATE
        if scalar:
            number = (value.item() if isinstance(value, torch.Tensor) and value.dim() == 0
                      and (value.is_floating_point() or not (value.dtype == torch.bool
                                                             or value.is_complex()))
                      else value)
            if not (type(number) in (int, float) and math.isfinite(number) and number >= 0):
                raise refused(f"{skey}.{name}", f"{_shown(value)} is not a count (a finite "
                                                f"number >= 0)")
        elif not (isinstance(value, torch.Tensor) and value.is_floating_point()
                  and value.shape == param.shape):
            raise refused(f"{skey}.{name}", f"{_shown(value)} where the parameter is a "
                                            f"floating tensor of shape {tuple(param.shape)}")


def _shown(value: Any) -> str:
    if isinstance(value, torch.Tensor):
        dtype = str(value.dtype).removeprefix("torch.")
        if value.dim() == 0:
            return f"{value.item()!r} (a 0-dim {dtype} tensor)"
        return f"a tensor of {dtype} and shape {tuple(value.shape)}"
    return repr(value)


# what torch's GradScaler.state_dict holds, every one a number
SCALER_FIELDS = ("scale", "growth_factor", "backoff_factor", "growth_interval", "_growth_tracker")


def _check_scaler(ckpt: dict) -> None:
    """The gradient scaler's state (16-mixed), under the precision plugin's key or its older
    one: Lightning hands it to the scaler, which reads each field without a check."""
    for field in ("MixedPrecision", "native_amp_scaling_state"):
        state = ckpt.get(field, {})
        if not isinstance(state, dict) or (state and not all(
                type(state.get(name)) in (int, float) for name in SCALER_FIELDS)):
            raise refused(field, f"not a gradient scaler's state ({', '.join(SCALER_FIELDS)})")


def _same_kind(value: Any, template: Any) -> bool:
    """``value`` can stand where the optimizer holds the number ``template`` (``_numeric``)."""
    if isinstance(template, (tuple, list)):
        return (isinstance(value, (tuple, list)) and len(value) == len(template)
                and all(_same_kind(v, t) for v, t in zip(value, template)))
    if isinstance(template, torch.Tensor):
        return (isinstance(value, torch.Tensor) and value.shape == template.shape
                and value.is_floating_point() and bool(torch.isfinite(value).all()))
    return type(value) in (int, float) and math.isfinite(value)


def _check_loops(loops: Any) -> None:
    """The fit loop's progress against the structure a fresh fit loop saves: the same keys
    (a key missing at the top is skipped, as Lightning skips it), a count where it has one."""
    if loops is None:  # Lightning warns and restarts the loops
        return
    from lightning.pytorch.loops import _FitLoop

    if not isinstance(loops, dict) or not isinstance(loops.get("fit_loop"), dict):
        raise refused("loops.fit_loop", "not a loop state")
    saved = loops["fit_loop"]
    for name, template in _FitLoop(None).state_dict().items():
        if name in saved:
            _like(saved[name], template, f"loops.fit_loop.{name}")


def _like(value: Any, template: Any, key: str) -> None:
    if isinstance(template, dict):
        if not isinstance(value, dict):
            raise refused(key, "not a mapping")
        for name, inner in template.items():
            if name not in value:
                raise refused(f"{key}.{name}", "missing")
            _like(value[name], inner, f"{key}.{name}")
    elif isinstance(template, bool):
        if type(value) is not bool:
            raise refused(key, f"{value!r} is not true or false")
    elif isinstance(template, int) and (type(value) is not int or value < 0):
        raise refused(key, f"{value!r} is not a count (an int >= 0)")


def _check_callbacks(states: Any, checkpoint_dir: Path, monitor: str) -> None:
    """Lightning hands each callback its state by key; the fit's own callbacks check theirs
    (their paths rebuilt from ``checkpoint_dir``), any other entry is ignored by Lightning."""
    if states is None:
        return
    if not isinstance(states, dict):
        raise refused("callbacks", "not a mapping of callback states")
    _, callbacks = checkpoint_callbacks(checkpoint_dir, monitor)
    ours = {c.state_key: c for c in callbacks}
    for key, state in states.items():
        callback = ours.get(key)
        if isinstance(callback, RunCheckpoint):
            callback.checked_state(state, f"callbacks.{key}")
        elif isinstance(callback, RngState):
            check_rng_state(state, f"callbacks.{key}")
        elif not isinstance(state, dict):
            raise refused(f"callbacks.{key}", "not a callback state")

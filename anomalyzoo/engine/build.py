"""Build the pieces of a run from its config: system, trainer settings; and a trained system back."""
from __future__ import annotations

import difflib
import inspect
import logging
import re
import warnings
from contextlib import contextmanager

from omegaconf import DictConfig, OmegaConf

from anomalyzoo.engine.ddp import resolve_strategy
from anomalyzoo.engine.system import FrameScorerSystem, ReconstructionSystem
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cores, resolve_channels_last, runtime_precision
from anomalyzoo.losses import build_loss
from anomalyzoo.models.protocols import FrameScorer, Reconstructor
from anomalyzoo.models.weights import run_state_dict
from anomalyzoo.models.zoo import build_network
from anomalyzoo.ranges import Range
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.scores import build_score


def build_system(cfg: DictConfig) -> ReconstructionSystem | FrameScorerSystem:
    """The one place where the model's kind picks how it is trained and scored."""
    runtime_precision(cfg)  # every kind: a machine that cannot run it stops here
    net = build_network(cfg.model)
    hparams = {"model": cfg.model.name, "loss": cfg.loss.name}
    if isinstance(net, FrameScorer):
        return FrameScorerSystem(net, hparams=hparams)
    if not isinstance(net, Reconstructor):
        raise AnomalyzooError(f"model '{cfg.model.name}' built a {type(net).__name__}; a model "
                              f"builder must return a Reconstructor or a FrameScorer "
                              f"(anomalyzoo.models.protocols)", key="model.name")
    optim = cfg.model.optim
    return ReconstructionSystem(
        net, build_loss(cfg.loss), build_score(cfg.score),
        lr=float(optim.lr), weight_decay=float(optim.get("weight_decay", 0.0)),
        channels_last=resolve_channels_last(cfg.fast.channels_last), hparams=hparams)


def trainer_kwargs(cfg: DictConfig, precision: str | None = None) -> dict:
    """Lightning Trainer arguments; ``precision``: the run's chosen one (engine/train_auto.py),
    else the configured precision resolved by rule."""
    kw = OmegaConf.to_container(cfg.trainer, resolve=True)
    kw["precision"] = precision or runtime_precision(cfg)
    kw["strategy"] = resolve_strategy(kw.get("strategy", "auto"), int(kw.get("num_nodes", 1)))
    return kw


# Set by the fit itself (its TensorBoard logger, best/last checkpoints, atomic writes, the run
# directory): a user's value would be a second keyword argument, or silently replaced.
TRAINER_RESERVED = ("logger", "callbacks", "enable_checkpointing", "plugins", "default_root_dir")

# Trainer arguments that Lightning 2.x accepts when the Trainer is built and trips over only
# inside the fit (a ZeroDivisionError in its loops, or a negative count read as "never").
TRAINER_RANGES = (
    Range("trainer.accumulate_grad_batches", int, 1),
    Range("trainer.check_val_every_n_epoch", int, 1, also=(None,)),
    Range("trainer.val_check_interval", float, 0.0, low_open=True, also=(None,)),
    Range("trainer.gradient_clip_val", float, 0.0, also=(None,)),
)


def check_trainer(cfg: DictConfig) -> str | None:
    """Lightning's own checks of ``cfg.trainer`` (a Trainer built and dropped), and ours of what
    it checks only mid-fit, as one line naming the key; -> why a fit with these settings would
    train no weights (``fast_dev_run``, no training batch, no step), or None.

    Called before any frame is decoded. The precision is the fit's later choice
    (engine/train_auto.py), so the check Trainer is built at 32-true; it has no logger and no
    checkpoints, so it writes nothing."""
    import lightning as L
    from lightning.fabric.utilities.exceptions import MisconfigurationException

    kw = trainer_kwargs(cfg, "32-true")
    known = [name for name in inspect.signature(L.Trainer.__init__).parameters if name != "self"]
    for name in kw:
        if name in TRAINER_RESERVED:
            raise AnomalyzooError("set by the fit itself (its logger, checkpoints and run_dir); "
                                  "drop it", key=f"trainer.{name}")
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1)
            hint = f"did you mean 'trainer.{close[0]}'?" if close else "see lightning.Trainer"
            # keyed by the group, as before this check: the line names the setting itself
            raise AnomalyzooError(f"not a Trainer setting: 'trainer.{name}'; {hint}", key="trainer")
    for r in TRAINER_RANGES:
        name = r.key.split(".", 1)[1]
        if name in kw and not r.ok(kw[name]):
            raise AnomalyzooError(f"got {kw[name]!r}; allowed: {r.describe()}", key=r.key)
    try:
        with _quiet_lightning():
            trainer = L.Trainer(**kw, logger=False, enable_checkpointing=False)
    except (ValueError, TypeError, RuntimeError, ZeroDivisionError,
            MisconfigurationException) as exc:
        raise trainer_refusal(exc, kw) from None
    except MemoryError:  # a count Lightning builds a list of (devices on the CPU: one each)
        counts = {n: v for n, v in kw.items() if type(v) is int}
        name = max(counts, key=counts.get, default=None)  # the largest count: the likely cause
        shown = f"trainer.{name}={counts[name]}: " if name else ""
        raise AnomalyzooError(f"{shown}Lightning ran out of memory building the Trainer",
                              key=f"trainer.{name}" if name else "trainer") from None
    have = cores()
    if trainer.accelerator.__class__.__name__ == "CPUAccelerator" and trainer.num_devices > have:
        # each CPU device is a process of its own: far more than the cores only oversubscribe
        # them, and a huge count launches that many processes
        raise AnomalyzooError(f"{trainer.num_devices} CPU devices (one process each) on a "
                              f"machine with {have} cores; at most {have}",
                              key="trainer.devices")
    if trainer.fast_dev_run:
        return (f"trainer.fast_dev_run={kw['fast_dev_run']!r} is a debugging run of "
                f"{int(trainer.fast_dev_run)} batch(es) per loop, not a training")
    if trainer.limit_train_batches == 0:
        return "trainer.limit_train_batches=0 trains on no batch"
    if trainer.max_steps == 0:
        return "trainer.max_steps=0 makes no training step"
    return None


def trainer_refusal(exc: Exception, kw: dict) -> AnomalyzooError:
    """Lightning's refusal of the Trainer arguments ``kw`` as one line, keyed by the argument
    its message names first (``trainer`` when it names none)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    found = [(m.start(), name) for name in kw
             if (m := re.search(rf"\b{name}\b", text, flags=re.IGNORECASE))]
    return AnomalyzooError(f"Lightning refuses it: {text}",
                           key=f"trainer.{min(found)[1]}" if found else "trainer")


@contextmanager
def _quiet_lightning():
    """The check Trainer's device report and warnings are the real Trainer's to give, once."""
    loggers = [logging.getLogger(name) for name in ("lightning.pytorch", "lightning.fabric")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def count_parameters(module) -> int:
    return sum(p.numel() for p in module.parameters())


def load_system(run: RunDir, cfg: DictConfig | None = None):
    """The trained system of ``run`` (or of the run it re-evaluates), weights loaded, on the CPU."""
    trained = run.trained_from()
    system = build_system(cfg if cfg is not None else trained.config())
    try:
        system.load_state_dict(run_state_dict(trained))
    except RuntimeError as exc:
        raise AnomalyzooError(f"checkpoint does not fit the run's model: "
                              f"{str(exc).splitlines()[0]}", path=trained.checkpoint_dir) from None
    return system

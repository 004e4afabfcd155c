"""A fit's training: the splits it reads, its precision and threads, the Lightning Trainer, and
what stops it (Ctrl-C, a loss that is no longer finite, a Trainer setting the data refutes).

``train`` returns a ``Trained`` record for the test stage (engine/test_stage.py) and the
run's record (engine/record.py). Lightning is imported when ``train`` runs, not with this
module: the dispatcher and the tasks that do not train start without it
(tests/project/test_layering.py holds this).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.data import build_splits
from anomalyzoo.data.clips import SINGLE_FRAME, clip_of, clip_splits
from anomalyzoo.engine.members import ObservedFit
from anomalyzoo.engine.train_auto import (TrainingChoice, choose_training, intra_op_threads,
                                          load_choice, save_choice)
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import runtime_precision
from anomalyzoo.runs.layout import BEST, CONFIG, TENSORBOARD, TRAINING_CHOICE
from anomalyzoo.runs.rundir import RunDir

if TYPE_CHECKING:
    import lightning as L

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Trained:
    """What the training left: ``untrained`` says why no weights were trained (a debugging
    flag, a fit that ended before its first step), and then nothing else is to be used."""
    trainer: L.Trainer
    logger: Any                  # the run's TensorBoardLogger; False when untrained
    choice: TrainingChoice
    choice_record: dict
    untrained: str | None = None
    best_path: str = ""          # the checkpoint the test stage loads; "": the weights in hand
    best_score: float | None = None
    seconds: float = 0.0
    epochs: int = 0


def _check_splits(splits, clip=SINGLE_FRAME) -> None:
    for name in ("train", "calib", "test"):
        if len(splits[name]) == 0:
            if clip.temporal:  # every video shorter than the clip's warm-up
                raise AnomalyzooError(f"the '{name}' split has no frame with a full clip of "
                                      f"{clip.length} frames {clip.stride} apart; shorten "
                                      f"the clip or check data.stride", key="model.clip.length")
            raise AnomalyzooError(f"the '{name}' split has no frames; check the split "
                                  f"declarations and data.stride", key=f"data.splits.{name}")


def fit_splits(cfg: DictConfig, net, reads_focus: bool) -> tuple[dict, str]:
    """The fit's splits (a temporal model's frames become clips, every file validated before
    training starts) and the name of the one it fits on, whose batches carry each frame's
    native focus where ``reads_focus``."""
    splits = clip_splits(build_splits(cfg.data), clip_of(net))
    _check_splits(splits, clip_of(net))
    fit_split = getattr(net, "fit_split", "train")
    if reads_focus:
        splits[fit_split] = replace(splits[fit_split], focus=splits[fit_split].native_focus())
    return splits, fit_split


def training_choice(cfg: DictConfig, run: RunDir, system, splits, seed: int, save: bool = True):
    """The run's precision, layout and threads (engine/train_auto.py): a resumed run's own,
    else measured (or fixed), written to the run before training (``save``) so a resume keeps it."""
    saved = run.path / TRAINING_CHOICE
    if cfg.get("resume") and (choice := load_choice(saved)) is not None:
        return choice, {"how": choice.how, "choice": choice.label(), "why": choice.why}
    accelerator = str(cfg.trainer.accelerator)
    on_cpu = accelerator == "cpu" or (accelerator == "auto" and not torch.cuda.is_available())
    choice, record = choose_training(
        cfg, splits[getattr(system.net, "fit_split", "train")], seed=seed,
        rule_precision=runtime_precision(cfg), on_cpu=on_cpu and system.reconstructs)
    if save:
        save_choice(saved, choice)
    return choice, record


def train(cfg: DictConfig, run: RunDir, system, splits: dict, fit_split: str, seed: int,
          resume_from: Path | None, untrained: str | None = None,
          observed: ObservedFit | None = None) -> Trained:
    """Fit ``system`` on ``splits[fit_split]`` with Lightning. ``untrained``: why this fit
    trains no weights (``+trainer.fast_dev_run``): Lightning still runs its loops on the data,
    as a debugging flag does, and the run keeps nothing of it. ``observed``: the system was
    fitted by a pass shared with other members, so Lightning's fitting epoch is skipped (no
    batch is read again); its epochs and time are the pass's."""
    from anomalyzoo.engine.datamodule import FrameDataModule

    choice, choice_record = training_choice(cfg, run, system, splits, seed,
                                            save=untrained is None)
    if system.reconstructs:  # a frame scorer computes its features in fp32 NCHW
        system.set_channels_last(choice.channels_last)
    log.info("train %d / calib %d / test %d frames; precision=%s channels_last=%s threads=%d",
             len(splits["train"]), len(splits["calib"]), len(splits["test"]), choice.precision,
             system.channels_last, choice.threads)
    best, kept = _logs_and_checkpoints(cfg, run, system, untrained)
    trainer, kwargs = _trainer(cfg, run, choice, kept, observed)
    dm = FrameDataModule(splits, batch_size=int(cfg.model.batch_size),
                         num_workers=int(cfg.data.num_workers), seed=seed,
                         fit_split=fit_split,
                         val_stride=int(cfg.fast.val_stride))
    t0 = time.perf_counter()
    if resume_from is not None:
        log.info("resuming from %s", resume_from)
    _fit_loops(cfg, trainer, system, dm, resume_from, choice, kwargs)
    if trainer.interrupted:  # never score half-trained weights
        raise interrupted(run.path, trainer)
    if untrained is None and system.reconstructs and trainer.global_step == 0:
        untrained = "the fit ended before its first training step"  # e.g. trainer.max_time
    if untrained is not None:  # never score untrained weights either
        return Trained(trainer, kept["logger"], choice, choice_record, untrained=untrained)
    best_path = best.best_model_path if best is not None else ""
    if not system.reconstructs:  # its one epoch was its fit: that state is the best
        best_path = str(run.checkpoint_dir / BEST)
        trainer.save_checkpoint(best_path)
    seconds = time.perf_counter() - t0 if observed is None else observed.seconds
    score = None if best is None or best.best_model_score is None else float(best.best_model_score)
    return Trained(trainer, kept["logger"], choice, choice_record, best_path=best_path,
                   best_score=score, seconds=seconds,
                   epochs=trainer.current_epoch if observed is None else observed.epochs)


def _trainer(cfg: DictConfig, run: RunDir, choice: TrainingChoice, kept: dict,
             observed: ObservedFit | None) -> tuple[L.Trainer, dict]:
    """-> (the fit's Trainer, the arguments it was built from)."""
    import lightning as L

    from anomalyzoo.engine.build import trainer_kwargs
    from anomalyzoo.engine.checkpointing import AtomicCheckpointIO

    # the Trainer's arguments were checked before any data (check_trainer), at 32-true
    kwargs = trainer_kwargs(cfg, choice.precision)
    if observed is not None:  # attached and checkpointed as any fit, with no batch to read
        kwargs["limit_train_batches"] = 0
    # AtomicCheckpointIO: a full disk leaves whole checkpoints and one line, not a cut-off one
    trainer = L.Trainer(**kwargs, **kept, plugins=[AtomicCheckpointIO()],
                        default_root_dir=str(run.path))
    return trainer, kwargs


def _logs_and_checkpoints(cfg: DictConfig, run: RunDir, system, untrained: str | None):
    """-> (the best-checkpoint callback or None, the Trainer's logger and callback arguments)."""
    from lightning.pytorch.loggers import TensorBoardLogger

    from anomalyzoo.engine.checkpointing import checkpoint_callbacks

    if untrained is not None:  # none: Lightning's default logs and checkpoints would go to run_dir
        return None, {"logger": False, "callbacks": [], "enable_checkpointing": False}
    logger = TensorBoardLogger(save_dir=str(run.path), name=TENSORBOARD, version="",
                               default_hp_metric=False)
    best, callbacks = checkpoint_callbacks(run.checkpoint_dir, cfg.checkpoint.monitor)
    if not system.reconstructs:  # no optimiser step, so ModelCheckpoint would never save it
        best, callbacks = None, []
    return best, {"logger": logger, "callbacks": callbacks}


def _fit_loops(cfg: DictConfig, trainer: L.Trainer, system, dm, resume_from: Path | None,
               choice: TrainingChoice, kwargs: dict) -> None:
    """``trainer.fit``, its failures as one line each; a Ctrl-C returns (``trainer.interrupted``)."""
    from lightning.fabric.utilities.exceptions import MisconfigurationException

    from anomalyzoo.engine.build import trainer_refusal
    from anomalyzoo.engine.system import Diverged

    try:
        with intra_op_threads(choice.threads):
            trainer.fit(system, datamodule=dm, ckpt_path=resume_from)
    except SystemExit:  # Lightning 2.6 turns Ctrl-C into sys.exit(1) after its own shutdown
        if not trainer.interrupted:
            raise
    except Diverged as exc:
        raise diverged(cfg, exc, choice.precision) from None
    except MisconfigurationException as exc:
        # what Lightning judges only beside the data (a limit_train_batches below one batch)
        refusal = trainer_refusal(exc, kwargs)
        if refusal.key == "trainer":  # no Trainer setting named: not the user's to mend
            raise
        raise refusal from None


def interrupted(out: Path, trainer: L.Trainer | None = None) -> KeyboardInterrupt:
    """Ctrl-C of a fit, as the one line the CLI prints (with exit code 130)."""
    if not (out / CONFIG).exists():  # stopped in its data checks: there is no run to resume
        return KeyboardInterrupt("fit stopped before its run began (no config.yaml yet); "
                                 "rerun the same command to start it")
    where = f" in epoch {trainer.current_epoch}" if trainer is not None else ""
    return KeyboardInterrupt(f"fit stopped{where}, before its metrics were written; continue it "
                             f"with resume=true run_dir={out.resolve()}")


class TrainingDiverged(AnomalyzooError, FloatingPointError):
    """A loss that stopped being finite, as one line: still a FloatingPointError to code that
    catches one."""


def diverged(cfg: DictConfig, exc, precision: str) -> TrainingDiverged:
    """``exc`` (engine/system.Diverged) with the settings that would tame it: the weight of
    each loss term that is not finite itself (``model.kl_weight``), then the learning rate."""
    weights = _term_weights(cfg.model, exc.terms)
    tries = [f"{k} (now {OmegaConf.select(cfg, k)})" for k in (*weights, "model.optim.lr")]
    clipped = cfg.trainer.get("gradient_clip_val") is not None
    other = [] if clipped else ["+trainer.gradient_clip_val=1.0"]
    if precision != "32-true":
        other.append("trainer.precision=32-true")
    terms = [t for t in exc.terms if t != "reconstruction"]
    which = f" (its {' and '.join(terms)} term not finite)" if terms else ""
    return TrainingDiverged(f"{exc}{which}: the fit diverged; lower {' or '.join(tries)}"
                            + (f"; or try {' or '.join(other)}" if other else ""),
                            key=weights[0] if weights else "model.optim.lr")


def _term_weights(model_cfg: DictConfig, terms: list[str], prefix: str = "model.") -> list[str]:
    """The keys under ``model`` that weigh the named loss terms (a term ``kl``: ``kl_weight``)."""
    found = []
    for key, value in model_cfg.items():
        if isinstance(value, DictConfig):
            found += _term_weights(value, terms, f"{prefix}{key}.")
        elif str(key) in {f"{t}_weight" for t in terms}:
            found.append(f"{prefix}{key}")
    return found

"""The tasks behind ``task=<name>``: fit (train + calibrate + test), test, generate.

Each task is a pure function ``cfg -> dict`` of results; ``__main__`` is a thin
Hydra wrapper around ``run``. Tests call these functions directly.

Lightning (which imports torch._dynamo: about 2 s of a command's start) is imported by the
tasks that train or load a LightningModule, when they run, not with this module: the
dispatcher's own checks (keys, ranges) and the tasks that do not train (stream, export,
generate, dashboard) start without it.
"""
from __future__ import annotations

import functools
import logging
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.data import build_splits, generate_dataset
from anomalyzoo.data.clips import SINGLE_FRAME, clip_of, clip_splits
from anomalyzoo.deploy.model import calibration_sample
from anomalyzoo.deploy.paths import INT8_PATHS, Artifacts
from anomalyzoo.deploy.predictor import AUTO, Predictor, compute_errors, concrete_path, predictor
from anomalyzoo.engine.memory_check import check_machine
from anomalyzoo.engine.members import (ObservedFit, check_focus_members, member_rows,
                                       members_to_train, train_members)
from anomalyzoo.engine.train_auto import choose_training, intra_op_threads, load_choice, save_choice
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import runtime_precision
from anomalyzoo.models.weights import load_checkpoint
from anomalyzoo.overrides import check_added_keys, command_line_settings, evaluation_config
from anomalyzoo.ranges import RUN_MODEL_TASKS, check_ranges
from anomalyzoo.registry import SCORES, TASKS, load_all
from anomalyzoo.report.evaluate import evaluate, evaluation_title, write_evaluation
from anomalyzoo.report.metrics import summary_line
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.layout import BEST, CONFIG, LAST, TENSORBOARD, TRAINING_CHOICE
from anomalyzoo.runs.owner import claim_run_dir, owns_run_dir
from anomalyzoo.runs.reading import optional_file
from anomalyzoo.runs.rundir import RunDir, require_from_run
from anomalyzoo.scores import build_score, score_key
from anomalyzoo.decision.thresholds import build_threshold

if TYPE_CHECKING:
    import lightning as L

log = logging.getLogger(__name__)


def _check_splits(splits, clip=SINGLE_FRAME) -> None:
    for name in ("train", "calib", "test"):
        if len(splits[name]) == 0:
            if clip.temporal:  # every video shorter than the clip's warm-up
                raise AnomalyzooError(f"the '{name}' split has no frame with a full clip of "
                                      f"{clip.length} frames {clip.stride} apart; shorten "
                                      f"the clip or check data.stride", key="model.clip.length")
            raise AnomalyzooError(f"the '{name}' split has no frames; check the split "
                                  f"declarations and data.stride", key=f"data.splits.{name}")


def score_functions(cfg: DictConfig) -> dict:
    """All built-in scores with default kwargs, plus the configured one under its key."""
    fns = {name: SCORES.get(name) for name in SCORES.list()}
    fns[score_key(cfg.score)] = build_score(cfg.score)
    return fns


def measure_errors(cfg, predict: Predictor, splits) -> tuple[ErrorStore, float]:
    store = ErrorStore()
    bs = int(cfg.model.batch_size)
    store.add_split("calib", splits["calib"], compute_errors(predict, splits["calib"], batch_size=bs))
    t0 = time.perf_counter()
    store.add_split("test", splits["test"], compute_errors(predict, splits["test"], batch_size=bs))
    fps = len(splits["test"]) / max(time.perf_counter() - t0, 1e-9)
    return store, fps


def test_stage_predictor(cfg: DictConfig, system, precision: str, path: str, score_fns: dict,
                         calib) -> Predictor:
    """The test stage's Predictor: the system's network on ``path`` (``infer.path``; auto: the
    precision's reference path), as the stream runs it (deploy/predictor.py). ``calib``, the
    calibration FrameSet, is what int8 quantizes on when that path is named."""
    system.eval()
    calib_images = calibration_sample(calib.frames) if path in INT8_PATHS else None
    art = Artifacts(system.net, int(cfg.model.input_size), calib_images=calib_images)
    return predictor(art, precision, path, score_fns, device_type=system.device.type)


def _check_training_config(cfg: DictConfig) -> str | None:
    """What can be checked without data, before anything is decoded or trained. ``run``
    checks the ranges for every task; ``fit`` is also called directly (the quickstart
    notebook), so it checks them itself (batch size, epochs, ... : a few dict lookups).
    -> why a fit of ``cfg`` would train no weights (a debugging flag), or None."""
    from anomalyzoo.engine.build import check_trainer

    check_ranges(cfg)
    build_threshold(cfg.threshold)  # percentiles and their order
    concrete_path(str(cfg.infer.path), "32-true")  # the test stage's path: a known name
    return check_trainer(cfg)  # Lightning's own checks of its arguments, and ours


def _resume_checkpoint(cfg: DictConfig, system) -> Path | None:
    """``resume=true``: the run's last.ckpt, checked before Lightning opens it, or None
    when the run stopped before its first epoch ended (it then starts again from epoch 0).
    Whether run_dir holds this same run is the claim's question (runs/owner.py)."""
    if not cfg.get("resume"):
        return None
    from anomalyzoo.engine.resume_check import checked_last_checkpoint, refuse_linked_entries
    from anomalyzoo.runs.owner import check_same_run

    # first, with or without a last.ckpt: a shared run's figures/ or tb/ may link elsewhere
    refuse_linked_entries(RunDir(cfg.run_dir).path)
    last = RunDir(cfg.run_dir).checkpoint_dir / LAST
    # a FIFO or a device is refused: taken for "no last.ckpt", the run would start over
    if optional_file(last, LAST, key="resume") is None:
        return None

    # the claim's own config check, first: another model's last.ckpt is that, not a crafted file
    check_same_run(RunDir(cfg.run_dir).path / CONFIG, cfg)
    # every field Lightning restores, against the system built from this config: a crafted,
    # truncated or foreign file is one line naming the field, and its paths name only the run
    done = checked_last_checkpoint(last, system, str(cfg.checkpoint.monitor))["epoch"] + 1
    if done > cfg.trainer.max_epochs:
        raise AnomalyzooError(f"resume=true with {cfg.trainer.max_epochs} epochs, but {LAST} has "
                              f"finished {done}: resume with at least as many", key="model.epochs")
    return last


class TrainingDiverged(AnomalyzooError, FloatingPointError):
    """A loss that stopped being finite, as one line: still a FloatingPointError to code that
    catches one."""


def _diverged(cfg: DictConfig, exc, precision: str) -> TrainingDiverged:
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


def _interrupted(out: Path, trainer: L.Trainer | None = None) -> KeyboardInterrupt:
    """Ctrl-C of a fit, as the one line the CLI prints (with exit code 130)."""
    if not (out / CONFIG).exists():  # stopped in its data checks: there is no run to resume
        return KeyboardInterrupt("fit stopped before its run began (no config.yaml yet); "
                                 "rerun the same command to start it")
    where = f" in epoch {trainer.current_epoch}" if trainer is not None else ""
    return KeyboardInterrupt(f"fit stopped{where}, before its metrics were written; continue it "
                             f"with resume=true run_dir={out.resolve()}")


@TASKS.register("fit")
@owns_run_dir
def fit(cfg: DictConfig) -> dict:
    """Train on normal frames, calibrate on held-out normals, evaluate on test videos."""
    return _fit(cfg)


def _fit_member(cfg: DictConfig, observed: ObservedFit | None = None) -> dict:
    """A fused run's member, fitted as ``fit`` fits it; ``observed``: its system, already
    fitted by the pass it shared with other members (engine/shared_pass.py)."""
    return owns_run_dir(functools.partial(_fit, observed=observed))(cfg)


def _fit(cfg: DictConfig, observed: ObservedFit | None = None) -> dict:
    import lightning as L

    from anomalyzoo.engine.build import build_system
    from anomalyzoo.engine.shared_pass import observe_together

    seed = L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    claimed = False
    if members_to_train(cfg):  # a fused model's own members: fitted first, into its run_dir
        _check_training_config(cfg)
        check_focus_members(cfg)
        if cfg.get("resume"):
            raise AnomalyzooError("a fused model that trains its members does not resume; "
                                  "rerun it into a new run_dir", key="resume")
        claim_run_dir(cfg.run_dir, "fit")
        claimed = True
        train_members(cfg, _fit_member, observe_together)
        L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    # config mistakes surface before any decoding
    system = observed.system if observed is not None else build_system(cfg)
    untrained = _check_training_config(cfg)
    resume_from = _resume_checkpoint(cfg, system)
    if not claimed:
        # the first write: refused in another run's directory, or on resume with another config
        claim_run_dir(cfg.run_dir, "fit", resuming=cfg if cfg.get("resume") else None)
    run = RunDir(cfg.run_dir)
    try:
        return _train_and_evaluate(cfg, run, system, seed, resume_from, untrained, observed)
    except KeyboardInterrupt as exc:
        if exc.args:  # already says where it stopped
            raise
        raise _interrupted(run.path) from None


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


def _train_and_evaluate(cfg: DictConfig, run: RunDir, system, seed: int,
                        resume_from: Path | None, untrained: str | None = None,
                        observed: ObservedFit | None = None) -> dict:
    """``untrained``: why this fit trains no weights (``+trainer.fast_dev_run``): Lightning still
    runs its loops on the data, as a debugging flag does, and the run keeps nothing of it.
    ``observed``: the system was fitted by a pass shared with other members, so Lightning's
    fitting epoch is skipped (no batch is read again); its epochs and time are the pass's."""
    import lightning as L
    from lightning.fabric.utilities.exceptions import MisconfigurationException
    from lightning.pytorch.loggers import TensorBoardLogger

    from anomalyzoo.engine.build import count_parameters, trainer_kwargs, trainer_refusal
    from anomalyzoo.engine.checkpointing import AtomicCheckpointIO, checkpoint_callbacks
    from anomalyzoo.engine.datamodule import FrameDataModule
    from anomalyzoo.engine.system import Diverged
    from anomalyzoo.report.tensorboard import log_grids, log_hparams

    out = run.path
    splits, fit_split = fit_splits(cfg, system.net, getattr(system, "reads_focus", False))
    # the threshold's calibration minimum, before the training it would otherwise follow;
    # the "merely small" warning is evaluate's, which records it in metrics.json
    build_threshold(cfg.threshold).check_calibration(len(splits["calib"]))
    # config.yaml only now: a run refused for its data leaves no run behind, so the same
    # command can be retried into the same run_dir once the data is mended; a debugging run
    # writes none, so a real fit may follow it there
    if untrained is None:
        RunDir.create(cfg)
    choice, choice_record = training_choice(cfg, run, system, splits, seed,
                                            save=untrained is None)
    precision = choice.precision
    if system.reconstructs:  # a frame scorer computes its features in fp32 NCHW
        system.set_channels_last(choice.channels_last)
    log.info("train %d / calib %d / test %d frames; precision=%s channels_last=%s threads=%d",
             len(splits["train"]), len(splits["calib"]), len(splits["test"]), precision,
             system.channels_last, choice.threads)
    if untrained is None:
        logger = TensorBoardLogger(save_dir=str(out), name=TENSORBOARD, version="",
                                   default_hp_metric=False)
        best, callbacks = checkpoint_callbacks(run.checkpoint_dir, cfg.checkpoint.monitor)
        if not system.reconstructs:  # no optimiser step, so ModelCheckpoint would never save it
            best, callbacks = None, []
        kept = {"logger": logger, "callbacks": callbacks}
    else:  # no logs and no checkpoints: Lightning's default ones would write into run_dir
        best, kept = None, {"logger": False, "callbacks": [], "enable_checkpointing": False}
    # the Trainer's arguments were checked before any data (check_trainer), at 32-true
    kwargs = trainer_kwargs(cfg, precision)
    if observed is not None:  # attached and checkpointed as any fit, with no batch to read
        kwargs["limit_train_batches"] = 0
    # AtomicCheckpointIO: a full disk leaves whole checkpoints and one line, not a cut-off one
    trainer = L.Trainer(**kwargs, **kept, plugins=[AtomicCheckpointIO()], default_root_dir=str(out))
    dm = FrameDataModule(splits, batch_size=int(cfg.model.batch_size),
                         num_workers=int(cfg.data.num_workers), seed=seed,
                         fit_split=fit_split,
                         val_stride=int(cfg.fast.val_stride))
    t0 = time.perf_counter()
    if resume_from is not None:
        log.info("resuming from %s", resume_from)
    try:
        with intra_op_threads(choice.threads):
            trainer.fit(system, datamodule=dm, ckpt_path=resume_from)
    except SystemExit:  # Lightning 2.6 turns Ctrl-C into sys.exit(1) after its own shutdown
        if not trainer.interrupted:
            raise
    except Diverged as exc:
        raise _diverged(cfg, exc, precision) from None
    except MisconfigurationException as exc:
        # what Lightning judges only beside the data (a limit_train_batches below one batch)
        refusal = trainer_refusal(exc, kwargs)
        if refusal.key == "trainer":  # no Trainer setting named: not the user's to mend
            raise
        raise refusal from None
    if trainer.interrupted:  # never score half-trained weights
        raise _interrupted(out, trainer)
    if untrained is None and system.reconstructs and trainer.global_step == 0:
        untrained = "the fit ended before its first training step"  # e.g. trainer.max_time
    if untrained is not None:  # never score untrained weights either
        line = (f"{untrained}: no metrics.json, scores or errors were written, as they would "
                f"come from untrained weights")
        log.warning("%s", line)
        return {"trained": False, "why": line}
    best_path = best.best_model_path if best is not None else ""
    if not system.reconstructs:  # its one epoch was its fit: that state is the best
        best_path = str(run.checkpoint_dir / BEST)
        trainer.save_checkpoint(best_path)
    train_time = time.perf_counter() - t0 if observed is None else observed.seconds
    epochs = trainer.current_epoch if observed is None else observed.epochs
    if not trainer.is_global_zero:
        # `ddp` and SLURM with tasks_per_node > 1 run this whole command once per rank:
        # only rank 0 evaluates and writes metrics.json, the report and TensorBoard grids
        return {}
    if best_path:
        system.load_state_dict(load_checkpoint(Path(best_path))["state_dict"])
    system.to(trainer.strategy.root_device)

    predict = test_stage_predictor(cfg, system, precision, str(cfg.infer.path),
                                   score_functions(cfg), splits["calib"])
    store, fps = measure_errors(cfg, predict, splits)
    run.save_errors(store)
    extra = {
        "params": {"model": cfg.model.name, "data": cfg.data.name, "loss": cfg.loss.name,
                   "score": score_key(cfg.score), "threshold": cfg.threshold.name, "seed": seed,
                   "input_size": int(cfg.model.input_size), "precision": precision,
                   "channels_last": system.channels_last, "train_threads": choice.threads,
                   "infer_path": predict.path,
                   **({"member_paths": predict.member_paths} if predict.member_paths else {}),
                   "clip": clip_of(system.net).as_dict(int(cfg.data.stride)),
                   "parameters": count_parameters(system.net), "epochs": epochs,
                   "best_checkpoint": Path(best_path).name if best_path else None},
        "train_time_s": train_time, "infer_fps": fps, "training_choice": choice_record,
        "best_epoch_error": (float(best.best_model_score)
                             if best is not None and best.best_model_score is not None else None),
    }
    if cfg.model.name == "fused":  # the ablation: each member's own result beside the fusion
        extra["members"] = member_rows(cfg)
    writer = logger.experiment
    if system.reconstructs:  # only reconstructions make grids
        log_grids(writer, lambda x: predict(x).recon, splits["test"])
    metrics = write_evaluation(evaluate(cfg, store, extra=extra), out, evaluation_title(cfg),
                               writer=writer)
    log_hparams(logger, extra["params"], metrics)
    writer.flush()
    log.info("run dir: %s", out)
    for row in extra.get("members", ()):
        ci = row["auroc_ci"]
        log.info("member %d %s (%s): auroc=%s%s", row["member"], row["model"], row["score"],
                 "n/a" if row["auroc"] is None else f"{row['auroc']:.3f}",
                 f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "")
    log.info("%s", summary_line(metrics))
    return metrics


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


@TASKS.register("test")
@owns_run_dir
def test(cfg: DictConfig) -> dict:
    """Re-evaluate a finished run (``from_run=DIR``) with this command's score/threshold."""
    source = RunDir.open(require_from_run(cfg, "test").resolve())
    if Path(cfg.run_dir).resolve() == source.path:
        raise AnomalyzooError("run_dir must differ from from_run: re-evaluation would overwrite "
                              "the run's config and metrics", key="run_dir")
    cfg.from_run = str(source.path)  # absolute in the saved config, so stream/export work from anywhere
    run_cfg = source.config()
    store = source.errors()
    # this command's evaluation settings replace (never merge with) the run's: the score and
    # threshold it names (unnamed, the run's own stay: the default detector's preset must
    # not re-score a run behind the user's back), the event hysteresis and the bootstrap
    eval_cfg = evaluation_config(cfg, run_cfg, command_line_settings())
    # what is evaluated, before anything is written: run() left the rules tied to the model
    # (score.patch <= model.input_size) to the run's own model, here
    check_ranges(eval_cfg)
    for group, build in (("score", build_score), ("threshold", build_threshold)):
        try:
            build(eval_cfg[group])
        except AnomalyzooError as exc:  # the run's own setting: name the file it came from
            if exc.path is None and eval_cfg[group] == run_cfg.get(group):
                raise AnomalyzooError(exc.message, path=source.path / CONFIG, key=exc.key) from None
            raise
    for group in ("score", "threshold"):
        cfg[group] = eval_cfg[group]  # the saved config.yaml says what was evaluated (stream/export read it)
    key = score_key(eval_cfg.score)
    prev = source.metrics() if source.has_metrics() else {}
    params = prev.get("params") if isinstance(prev.get("params"), dict) else {}
    precision = str(params.get("precision") or runtime_precision(eval_cfg))
    # The stored errors ran on the path the run records (a run that records none: its own
    # reference path). auto keeps them; a named infer.path runs as named, as in the stream, so
    # on another path than the stored one every score is computed anew.
    stored_path = params.get("infer_path")
    named = str(cfg.infer.path)
    if named != AUTO:
        concrete_path(named, precision)  # a known name, before anything is written
    other_path = named not in (AUTO, stored_path)
    claim_run_dir(cfg.run_dir, "test")  # the first write: never into another run's directory
    rescored = other_path or not store.has("test", key)
    path = stored_path
    if rescored:
        store, path = _rescore(eval_cfg, source, store, precision, named, every_score=other_path)
    build_threshold(eval_cfg.threshold).check_calibration(len(store.errors("calib", key)))
    # config.yaml only now: a re-evaluation refused for its data or threshold leaves no run
    # behind, so the corrected command can be retried into the same run_dir
    out = RunDir.create(cfg)
    if rescored:  # the new errors go into this directory: the source run is never written to
        out.save_errors(store)
    previous = {k: prev[k] for k in ("params", "train_time_s", "infer_fps") if k in prev}
    if prev:
        previous["params"] = {**params, "threshold": eval_cfg.threshold.name, "score": key,
                              "from_run": str(source.path), "infer_path": path}
        if path is None:  # a run that recorded no path, re-evaluated from its stored errors
            del previous["params"]["infer_path"]
    metrics = write_evaluation(evaluate(eval_cfg, store, extra=previous), out.path,
                               evaluation_title(eval_cfg))
    log.info("run dir: %s", out.path)
    log.info("%s", summary_line(metrics))
    return metrics


def _rescore(cfg: DictConfig, source: RunDir, store: ErrorStore, precision: str, path: str,
             every_score: bool) -> tuple[ErrorStore, str]:
    """Reload the checkpoint and compute the requested score on ``path`` (``auto``: the
    precision's reference path where the system is loaded, the CPU). ``every_score``: every
    built-in score too, and no other stored score kept, so every error in the store comes
    from one path. -> (the store, the concrete path that ran)."""
    from anomalyzoo.engine.build import load_system

    log.info("computing %s on infer.path=%s from the checkpoint of %s",
             "every score" if every_score else f"score {score_key(cfg.score)}", path, source.path)
    system = load_system(source, cfg)
    splits = clip_splits(build_splits(cfg.data), clip_of(system.net))
    fns = (score_functions(cfg) if every_score
           else {score_key(cfg.score): build_score(cfg.score)})
    predict = test_stage_predictor(cfg, system, precision, path, fns, splits["calib"])
    kept = store.frames_only() if every_score else ErrorStore(store.arrays)
    for split in ("calib", "test"):
        errs = compute_errors(predict, splits[split], batch_size=int(cfg.model.batch_size))
        for k, v in errs.items():
            kept.arrays[f"{split}/{k}"] = v
    return kept, predict.path


@TASKS.register("generate")
def generate(cfg: DictConfig) -> dict:
    """Write the synthetic copy of ``data=``'s layout to ``data.root``."""
    if cfg.data.root is None:
        raise AnomalyzooError("task=generate needs data.root=<directory to write>", key="data.root")
    t0 = time.perf_counter()
    root = generate_dataset(cfg.data, Path(cfg.data.root))
    log.info("wrote synthetic %s dataset to %s in %.1f s", cfg.data.name, root, time.perf_counter() - t0)
    return {"root": str(root)}


def run(cfg: DictConfig) -> dict:
    """Dispatch on ``cfg.task``."""
    from hydra.core.hydra_config import HydraConfig

    load_all()  # every task is registered (stream, export, plugins), whoever calls run

    if HydraConfig.initialized():  # the real command line (tests compose configs directly)
        check_added_keys(list(HydraConfig.get().overrides.task))
    # every number in its range before any task does work (anomalyzoo/ranges.py); a task that
    # loads a run's model checks the rules tied to the model against that run's own config
    check_ranges(cfg, own_model=str(cfg.task) not in RUN_MODEL_TASKS)
    check_machine(cfg)  # and every size within this machine's memory and cores
    if cfg.get("threads"):
        # Parallel sweep jobs on few cores: one intra-op thread each avoids
        # OpenMP threads spin-waiting on each other (5x slower when oversubscribed).
        torch.set_num_threads(int(cfg.threads))
    return TASKS.get(str(cfg.task))(cfg)

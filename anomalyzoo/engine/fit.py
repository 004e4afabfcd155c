"""``task=fit``: train on normal frames, calibrate on held-out normals, evaluate on test videos.

The fit's checks come first (config, then the resume's checkpoint), then its claim on
``run_dir`` (runs/owner.py), then three stages, each in its own module: training
(engine/train.py), the test stage (engine/test_stage.py) and the run's record
(engine/record.py). A fused model that trains its own members fits each of them first, by
this same function, into its run directory (engine/members.py).
"""
from __future__ import annotations

import functools
import logging
from pathlib import Path

from omegaconf import DictConfig

from anomalyzoo.deploy.paths import resolve_path
from anomalyzoo.engine.members import (ObservedFit, check_focus_members, members_to_train,
                                       train_members)
from anomalyzoo.engine.record import record
from anomalyzoo.engine.test_stage import run_test_stage
from anomalyzoo.engine.train import fit_splits, interrupted, train
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import check_ranges
from anomalyzoo.registry import TASKS
from anomalyzoo.runs.layout import CONFIG, LAST
from anomalyzoo.runs.owner import claim_run_dir, owns_run_dir
from anomalyzoo.runs.reading import optional_file
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.decision.thresholds import build_threshold

log = logging.getLogger(__name__)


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
        raise interrupted(run.path) from None


def _check_training_config(cfg: DictConfig) -> str | None:
    """What can be checked without data, before anything is decoded or trained. ``run``
    checks the ranges for every task; ``fit`` is also called directly (the quickstart
    notebook), so it checks them itself (batch size, epochs, ... : a few dict lookups).
    -> why a fit of ``cfg`` would train no weights (a debugging flag), or None."""
    from anomalyzoo.engine.build import check_trainer

    check_ranges(cfg)
    build_threshold(cfg.threshold)  # percentiles and their order
    resolve_path(str(cfg.infer.path), "32-true")  # the test stage's path: a known name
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


def _train_and_evaluate(cfg: DictConfig, run: RunDir, system, seed: int,
                        resume_from: Path | None, untrained: str | None = None,
                        observed: ObservedFit | None = None) -> dict:
    """The fit's stages, once its checks passed and run_dir is claimed: the splits, training,
    the test stage and the record. ``untrained`` and ``observed``: see engine/train.train."""
    splits, fit_split = fit_splits(cfg, system.net, getattr(system, "reads_focus", False))
    # the threshold's calibration minimum, before the training it would otherwise follow;
    # the "merely small" warning is evaluate's, which records it in metrics.json
    build_threshold(cfg.threshold).check_calibration(len(splits["calib"]))
    # config.yaml only now: a run refused for its data leaves no run behind, so the same
    # command can be retried into the same run_dir once the data is mended; a debugging run
    # writes none, so a real fit may follow it there
    if untrained is None:
        RunDir.create(cfg)
    trained = train(cfg, run, system, splits, fit_split, seed, resume_from, untrained, observed)
    if trained.untrained is not None:
        line = (f"{trained.untrained}: no metrics.json, scores or errors were written, as they "
                f"would come from untrained weights")
        log.warning("%s", line)
        return {"trained": False, "why": line}
    if not trained.trainer.is_global_zero:
        # `ddp` and SLURM with tasks_per_node > 1 run this whole command once per rank:
        # only rank 0 evaluates and writes metrics.json, the report and TensorBoard grids
        return {}
    measured = run_test_stage(cfg, run, system, trained, splits)
    return record(cfg, run, system, trained, measured, splits["test"], seed)

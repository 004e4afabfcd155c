"""A fit's record: what it ran with (metrics.json ``params``, ``training_choice``, times), its
evaluation, report and TensorBoard grids, a fused run's members beside it, and the log lines
that close the fit."""
from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig

from anomalyzoo.data.clips import clip_of
from anomalyzoo.engine.members import member_rows
from anomalyzoo.engine.test_stage import Measured
from anomalyzoo.engine.train import Trained
from anomalyzoo.report.evaluate import evaluate, evaluation_title, write_evaluation
from anomalyzoo.report.metrics import summary_line
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.scores import score_key

log = logging.getLogger(__name__)


def fit_params(cfg: DictConfig, system, trained: Trained, measured: Measured, seed: int) -> dict:
    """metrics.json ``params``: what the fit trained and the test stage ran."""
    from anomalyzoo.engine.build import count_parameters

    predict = measured.predict
    return {"model": cfg.model.name, "data": cfg.data.name, "loss": cfg.loss.name,
            "score": score_key(cfg.score), "threshold": cfg.threshold.name, "seed": seed,
            "input_size": int(cfg.model.input_size), "precision": trained.choice.precision,
            "channels_last": system.channels_last, "train_threads": trained.choice.threads,
            "infer_path": predict.path,
            **({"member_paths": predict.member_paths} if predict.member_paths else {}),
            "clip": clip_of(system.net).as_dict(int(cfg.data.stride)),
            "parameters": count_parameters(system.net), "epochs": trained.epochs,
            "best_checkpoint": Path(trained.best_path).name if trained.best_path else None}


def record(cfg: DictConfig, run: RunDir, system, trained: Trained, measured: Measured,
           test_frames, seed: int) -> dict:
    """Evaluate the stored errors into metrics.json, the report and TensorBoard (with grids of
    ``test_frames`` where the system reconstructs) -> the metrics."""
    from anomalyzoo.report.tensorboard import log_grids, log_hparams

    extra = {"params": fit_params(cfg, system, trained, measured, seed),
             "train_time_s": trained.seconds, "infer_fps": measured.fps,
             "training_choice": trained.choice_record, "best_epoch_error": trained.best_score}
    if cfg.model.name == "fused":  # the ablation: each member's own result beside the fusion
        extra["members"] = member_rows(cfg)
    writer = trained.logger.experiment
    if system.reconstructs:  # only reconstructions make grids
        log_grids(writer, lambda x: measured.predict(x).recon, test_frames)
    metrics = write_evaluation(evaluate(cfg, measured.store, extra=extra), run.path,
                               evaluation_title(cfg), writer=writer)
    log_hparams(trained.logger, extra["params"], metrics)
    writer.flush()
    log.info("run dir: %s", run.path)
    for row in extra.get("members", ()):
        ci = row["auroc_ci"]
        log.info("member %d %s (%s): auroc=%s%s", row["member"], row["model"], row["score"],
                 "n/a" if row["auroc"] is None else f"{row['auroc']:.3f}",
                 f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "")
    log.info("%s", summary_line(metrics))
    return metrics

"""``task=test``: re-evaluate a finished run (``from_run=DIR``) with this command's score and
threshold, into a new run directory; the source run is never written to.

From the run's stored errors where they hold the score and the inference path asked for, else
from its checkpoint, re-scored through the fit's own test-stage predictor
(engine/test_stage.py).
"""
from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig

from anomalyzoo.data import build_splits
from anomalyzoo.data.clips import clip_of, clip_splits
from anomalyzoo.deploy.paths import AUTO, resolve_path
from anomalyzoo.deploy.predictor import compute_errors
from anomalyzoo.engine.test_stage import score_functions, test_stage_predictor
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import runtime_precision
from anomalyzoo.overrides import command_line_settings, evaluation_config
from anomalyzoo.ranges import check_ranges
from anomalyzoo.registry import TASKS
from anomalyzoo.report.evaluate import evaluate, evaluation_title, write_evaluation
from anomalyzoo.report.metrics import summary_line
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.layout import CONFIG
from anomalyzoo.runs.owner import claim_run_dir, owns_run_dir
from anomalyzoo.runs.rundir import RunDir, require_from_run
from anomalyzoo.scores import build_score, score_key
from anomalyzoo.decision.thresholds import build_threshold

log = logging.getLogger(__name__)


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
        resolve_path(named, precision)  # a known name, before anything is written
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

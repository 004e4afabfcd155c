"""The test stage: a fitted system's per-frame errors on the calibration and test splits,
computed on the inference path the stream runs (deploy/predictor.py), and stored in the run.

A fit runs it on the weights it kept (``run_test_stage``); ``task=test`` runs the same
predictor when it re-scores a finished run (engine/reevaluate.py).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

from omegaconf import DictConfig

from anomalyzoo.deploy.model import calibration_sample
from anomalyzoo.deploy.paths import Artifacts, is_int8, resolve_path
from anomalyzoo.deploy.predictor import Predictor, compute_errors, predictor
from anomalyzoo.engine.train import Trained
from anomalyzoo.models.weights import load_checkpoint
from anomalyzoo.registry import SCORES
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.scores import build_score, score_key


@dataclass(frozen=True)
class Measured:
    """The test stage's result: the predictor that ran, its errors, the test split's rate."""
    predict: Predictor
    store: ErrorStore
    fps: float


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
    """The test stage's Predictor: the system's network on the path ``path`` (``infer.path``)
    names (deploy/paths.resolve_path; auto: the reference path of the precision the model
    runs at), as the stream runs it (deploy/predictor.py). ``calib``, the calibration
    FrameSet, is what int8 quantizes on when that path is named."""
    system.eval()
    art = Artifacts(system.net, int(cfg.model.input_size))
    path = resolve_path(path, precision, system.device.type, scores_frames=art.frame_scorer,
                        bf16_features=getattr(system.net, "bf16_features", False))
    if is_int8(path):
        art = replace(art, calib_images=calibration_sample(calib.frames))
    return predictor(art, precision, path, score_fns, device_type=system.device.type)


def run_test_stage(cfg: DictConfig, run: RunDir, system, trained: Trained,
                   splits: dict) -> Measured:
    """The fit's test stage on its best checkpoint (or the weights in hand), at the precision
    it trained at; every score's errors are written to the run's errors.npz."""
    if trained.best_path:
        system.load_state_dict(load_checkpoint(Path(trained.best_path))["state_dict"])
    system.to(trained.trainer.strategy.root_device)

    predict = test_stage_predictor(cfg, system, trained.choice.precision, str(cfg.infer.path),
                                   score_functions(cfg), splits["calib"])
    store, fps = measure_errors(cfg, predict, splits)
    run.save_errors(store)
    return Measured(predict, store, fps)

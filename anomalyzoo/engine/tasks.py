"""The tasks behind ``task=<name>``: fit (train + calibrate + test), test, generate.

Each task is a pure function ``cfg -> dict`` of results; ``__main__`` is a thin
Hydra wrapper around ``run``. Tests call these functions directly.
"""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import TensorBoardLogger
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.data import build_splits, generate_dataset
from anomalyzoo.engine.build import build_system, count_parameters, runtime_precision, trainer_kwargs
from anomalyzoo.engine.datamodule import FrameDataModule
from anomalyzoo.engine.errors_store import ErrorStore, score_key
from anomalyzoo.engine.evaluate import evaluate
from anomalyzoo.engine.inference import compute_errors, system_predictor
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import SCORES, TASKS
from anomalyzoo.atomic import atomic_write_text
from anomalyzoo.report.tensorboard import log_grids, log_hparams
from anomalyzoo.scores import build_score

log = logging.getLogger(__name__)


RUN_CONFIG = "config.yaml"


def run_dir(cfg: DictConfig) -> Path:
    """The output directory, with the resolved config saved for later re-evaluation."""
    path = Path(cfg.run_dir)
    path.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path / RUN_CONFIG, OmegaConf.to_yaml(cfg, resolve=True))
    return path


def _check_splits(splits) -> None:
    for name in ("train", "calib", "test"):
        if len(splits[name]) == 0:
            raise AnomalyzooError(f"the '{name}' split has no frames; check the split "
                                  f"declarations and data.stride", key=f"data.splits.{name}")


def score_functions(cfg: DictConfig) -> dict:
    """All built-in scores with default kwargs, plus the configured one under its key."""
    fns = {name: SCORES.get(name) for name in SCORES.list()}
    fns[score_key(cfg.score)] = build_score(cfg.score)
    return fns


def measure_errors(cfg, system, splits, precision) -> tuple[ErrorStore, float]:
    store = ErrorStore()
    fns = score_functions(cfg)
    bs = int(cfg.model.batch_size)
    store.add_split("calib", splits["calib"], compute_errors(system, splits["calib"], batch_size=bs,
                                                             precision=precision, score_fns=fns))
    t0 = time.perf_counter()
    store.add_split("test", splits["test"], compute_errors(system, splits["test"], batch_size=bs,
                                                           precision=precision, score_fns=fns))
    fps = len(splits["test"]) / max(time.perf_counter() - t0, 1e-9)
    return store, fps


def _summary_line(metrics: dict) -> str:
    def f(k):
        v = metrics.get(k)
        return "n/a" if v is None else f"{v:.3f}"
    return (f"auroc={f('auroc')} aupr={f('aupr')} precision={f('precision')} "
            f"recall={f('recall')} f1={f('f1')}")


@TASKS.register("fit")
def fit(cfg: DictConfig) -> dict:
    """Train on normal frames, calibrate on held-out normals, evaluate on test videos."""
    out = run_dir(cfg)
    seed = L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    system = build_system(cfg)  # config mistakes surface before any decoding
    splits = build_splits(cfg.data)  # validates every file before training starts
    _check_splits(splits)
    precision = runtime_precision(cfg)
    log.info("train %d / calib %d / test %d frames; precision=%s channels_last=%s",
             len(splits["train"]), len(splits["calib"]), len(splits["test"]), precision,
             system.channels_last)
    logger = TensorBoardLogger(save_dir=str(out), name="tb", version="", default_hp_metric=False)
    ckpt = ModelCheckpoint(dirpath=out / "checkpoints", filename="best", monitor=cfg.checkpoint.monitor,
                           mode="min", save_last=True, save_top_k=1)
    trainer = L.Trainer(**trainer_kwargs(cfg), logger=logger, callbacks=[ckpt],
                        default_root_dir=str(out))
    dm = FrameDataModule(splits, batch_size=int(cfg.model.batch_size),
                         num_workers=int(cfg.data.num_workers), seed=seed)
    t0 = time.perf_counter()
    if getattr(system.net, "trainable", True):
        trainer.fit(system, datamodule=dm)
        best_path = ckpt.best_model_path
    else:  # non-deep baselines (e.g. colorhist) fit in closed form on normal frames
        system.net.fit_normal(splits["train"])
        best_path = out / "checkpoints" / "best.ckpt"
        best_path.parent.mkdir(exist_ok=True)
        torch.save({"state_dict": system.state_dict()}, best_path)
    train_time = time.perf_counter() - t0
    if best_path:
        state = torch.load(best_path, map_location="cpu", weights_only=False)
        system.load_state_dict(state["state_dict"])
    system.to(trainer.strategy.root_device)

    store, fps = measure_errors(cfg, system, splits, precision)
    store.save(out)
    extra = {
        "params": {"model": cfg.model.name, "data": cfg.data.name, "loss": cfg.loss.name,
                   "score": score_key(cfg.score), "threshold": cfg.threshold.name, "seed": seed,
                   "input_size": int(cfg.model.input_size), "precision": precision,
                   "parameters": count_parameters(system.net), "epochs": trainer.current_epoch,
                   "best_checkpoint": Path(best_path).name if best_path else None},
        "train_time_s": train_time, "infer_fps": fps,
        "best_epoch_error": float(ckpt.best_model_score) if ckpt.best_model_score is not None else None,
    }
    writer = logger.experiment
    if not hasattr(system.net, "frame_errors"):  # only reconstructors have grids to show
        log_grids(writer, system_predictor(system, precision), splits["test"])
    metrics = evaluate(cfg, store, out, writer=writer, extra=extra)
    log_hparams(writer, extra["params"], metrics)
    writer.flush()
    log.info("run dir: %s", out)
    log.info("%s", _summary_line(metrics))
    return metrics


def load_run_config(run: Path) -> DictConfig:
    path = run / RUN_CONFIG
    if not path.is_file():
        raise AnomalyzooError(f"not an anomalyzoo run directory (no {RUN_CONFIG})", path=run)
    return OmegaConf.load(path)


@TASKS.register("test")
def test(cfg: DictConfig) -> dict:
    """Re-evaluate a finished run (``from_run=DIR``) with this command's score/threshold."""
    if cfg.from_run is None:
        raise AnomalyzooError("task=test needs from_run=<run directory>", key="from_run")
    run = Path(cfg.from_run).resolve()
    if Path(cfg.run_dir).resolve() == run:
        raise AnomalyzooError("run_dir must differ from from_run: re-evaluation would overwrite "
                              "the run's config and metrics", key="run_dir")
    cfg.from_run = str(run)  # absolute in the saved config, so stream/export work from anywhere
    run_cfg = load_run_config(run)
    store = ErrorStore.load(run)
    eval_cfg = run_cfg.copy()
    eval_cfg.score, eval_cfg.threshold = cfg.score, cfg.threshold  # replace, never merge
    key = score_key(eval_cfg.score)
    if not store.has("test", key):
        store = _rescore(eval_cfg, run, store)
    out = run_dir(cfg)
    previous = {}
    prev_path = run / "metrics.json"
    if prev_path.is_file():
        prev = json.loads(prev_path.read_text())
        previous = {k: prev[k] for k in ("params", "train_time_s", "infer_fps") if k in prev}
        previous["params"] = {**previous.get("params", {}), "threshold": cfg.threshold.name,
                              "score": key, "from_run": str(run)}
    metrics = evaluate(eval_cfg, store, out, extra=previous)
    log.info("run dir: %s", out)
    log.info("%s", _summary_line(metrics))
    return metrics


def _rescore(cfg: DictConfig, run: Path, store: ErrorStore) -> ErrorStore:
    """The requested score was not stored: reload the checkpoint and recompute it."""
    ckpt = run / "checkpoints" / "best.ckpt"
    if not ckpt.is_file():
        ckpt = run / "checkpoints" / "last.ckpt"
    if not ckpt.is_file():
        raise AnomalyzooError("score not stored and no checkpoint to recompute it", path=run)
    log.info("score %s not stored in %s: recomputing from %s", score_key(cfg.score), run, ckpt.name)
    system = build_system(cfg)
    system.load_state_dict(torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"])
    splits = build_splits(cfg.data)
    precision = runtime_precision(cfg)
    fns = {score_key(cfg.score): build_score(cfg.score)}
    for split in ("calib", "test"):
        errs = compute_errors(system, splits[split], batch_size=int(cfg.model.batch_size),
                              precision=precision, score_fns=fns)
        for k, v in errs.items():
            store.arrays[f"{split}/{k}"] = v
    store.save(run)
    return store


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
    if cfg.get("threads"):
        # Parallel sweep jobs on few cores: one intra-op thread each avoids
        # OpenMP threads spin-waiting on each other (5x slower when oversubscribed).
        torch.set_num_threads(int(cfg.threads))
    return TASKS.get(str(cfg.task))(cfg)

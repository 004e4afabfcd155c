"""Build the pieces of a run from its config: system, trainer settings; and a trained system back."""
from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from anomalyzoo.engine.ddp import resolve_strategy
from anomalyzoo.engine.system import FrameScorerSystem, ReconstructionSystem
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import resolve_channels_last, runtime_precision
from anomalyzoo.losses import build_loss
from anomalyzoo.models.protocols import FrameScorer, Reconstructor
from anomalyzoo.models.weights import run_state_dict
from anomalyzoo.models.zoo import build_network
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

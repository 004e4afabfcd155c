"""The members a fused model trains itself: ``model.members`` entries that name a model
(``{model: best}``) rather than a finished run.

Each is fitted first, by the same ``fit``, into ``<run_dir>/members/<i>_<model>``: the
config ``python -m anomalyzoo model=<model> <overrides>`` composes, on the fused run's data,
seed, precision and inference settings. Its own test stage runs too, so each member's
metrics.json is the fused run's ablation row for that member. The entry then names the
member's run, and models/fused.py reads it from there like any finished run.

Two things are done once for all members rather than once per member:

- decoding: before any member trains, every frame-cache entry the fused run will read (each
  member's size and the fused size) is built from one decode of each source
  (``build_splits(..., also_sizes=...)``, data/cache.py);
- the closed-form fit: members fitted by one epoch of sums (FrameScorers such as
  feature_gauss and colorhist) that read the same frames in the same batches (``pass_key``)
  observe one pass over them together (engine/shared_pass.py), each batch read once; each
  member's fit then skips Lightning's fitting epoch and writes its run as before. A
  gradient-trained member (an autoencoder) trains its own epochs: each epoch's batches
  depend on its weights after the previous step, so no pass can be shared with it.
"""
from __future__ import annotations

import logging
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Callable

from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict

from anomalyzoo.config import compose
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.data import build_splits
from anomalyzoo.data.clips import clip_of, clip_spec
from anomalyzoo.deploy.scorer_paths import refuse_focus_path
from anomalyzoo.models.focus import model_reads_focus
from anomalyzoo.models.fused import fused_clip
from anomalyzoo.report.common_frames import evaluate_on_common, run_warmup
from anomalyzoo.runs.layout import MEMBERS
from anomalyzoo.runs.rundir import RunDir

log = logging.getLogger(__name__)
KEY = "model.members"
# what a member shares with the fused run: it must see the same frames, seeded the same way
SHARED = ("data", "seed", "fast", "infer", "bootstrap", "threads", "stream")
SHARED_TRAINER = ("precision", "accelerator", "devices", "enable_progress_bar")


def members_to_train(cfg: DictConfig) -> list[tuple[int, DictConfig]]:
    """(index, entry) of each member that names a model to train."""
    members = cfg.model.get("members")
    if cfg.model.name != "fused" or not isinstance(members, ListConfig):
        return []
    return [(i, e) for i, e in enumerate(members)
            if isinstance(e, DictConfig) and isinstance(e.get("model"), str) and "run" not in e]


def _member_model_name(entry) -> str | None:
    """The model a member entry names, or its finished run's (None where that run cannot be
    read: models/fused.py says why when it builds the member)."""
    if isinstance(entry, DictConfig) and "model" in entry:
        return str(entry.model if isinstance(entry.model, str) else entry.model.get("name"))
    run = entry.get("run") if isinstance(entry, DictConfig) else entry
    try:
        return str(RunDir.open(str(run)).trained_from().config().model.name)
    except AnomalyzooError:
        return None


def check_focus_members(cfg: DictConfig) -> None:
    """Before any member trains: a member that reads the frames' native focus (model=focus)
    runs on its torch path only, so an ONNX or int8 ``infer.path``, which would stop the fused
    run's test stage after every member has trained, is refused now."""
    for i, entry in enumerate(cfg.model.get("members") or []):
        name = _member_model_name(entry)
        if name is not None and model_reads_focus(name):
            refuse_focus_path(str(cfg.infer.path), f"fused (member {i}: {name})")


def member_config(cfg: DictConfig, entry: DictConfig, out: Path, index: int) -> DictConfig:
    overrides = list(entry.get("overrides") or [])
    for item in overrides:
        if str(item).split("=")[0].lstrip("+~").split(".")[0] in SHARED + ("trainer", "run_dir"):
            raise AnomalyzooError(f"member override {item!r} would change what it shares with "
                                  f"the fused run; set it on the fused run instead",
                                  key=f"{KEY}[{index}].overrides")
    member = compose([f"model={entry.model}", *map(str, overrides)])
    with open_dict(member):
        for key in SHARED:  # unresolved: data.image_size follows the member's model.input_size
            member[key] = OmegaConf.create(OmegaConf.to_container(cfg[key], resolve=False)) \
                if isinstance(cfg[key], DictConfig) else cfg[key]
        for key in SHARED_TRAINER:
            member.trainer[key] = cfg.trainer[key]
        member.task, member.run_dir, member.resume = "fit", str(out), False
    return member


@dataclass(frozen=True)
class ObservedFit:
    """A member's system fitted by a pass it shared (engine/shared_pass.py): its fit keeps the
    system, and records the pass's epochs and seconds as its own."""
    system: Any  # the FrameScorerSystem, fitted
    epochs: int
    seconds: float


def pass_key(member: DictConfig, system) -> tuple | None:
    """Members with one key see the same batches in their fitting epoch (same frames, size,
    batch size, split, clip and shuffle seed), so one pass can fit them all; None: the member
    fits alone (a gradient-trained model, or a run on several devices, whose ranks would
    keep the statistics a pass in this process must hand over)."""
    trainer = member.trainer
    if system.reconstructs or str(trainer.devices) != "1" or int(trainer.get("num_nodes", 1)) != 1:
        return None
    clip = clip_of(system.net).as_dict(int(member.data.stride))
    return (int(member.data.image_size), int(member.model.batch_size), int(member.seed),
            getattr(system.net, "fit_split", "train"), tuple(sorted(clip.items())))


def _decode_once(cfg: DictConfig, members: list[DictConfig]) -> None:
    """Every cache entry the fused run reads -- each member's size and its own, every split --
    built from one decode of each source; entries already there are read, not rebuilt."""
    sizes = sorted({int(m.data.image_size) for m in members} | {int(cfg.data.image_size)})
    if len(sizes) > 1:
        build_splits(cfg.data, also_sizes=sizes)


def train_members(cfg: DictConfig, fit: Callable[[DictConfig, ObservedFit | None], dict],
                  observe_together: Callable[[list[DictConfig]], list[ObservedFit | None]]
                  ) -> None:
    """Fit every member ``cfg`` names by model, and point its entry at the run.
    ``observe_together``: the members' configs -> each one's system if a shared pass fitted it."""
    planned = []
    for i, entry in members_to_train(cfg):
        unknown = sorted(set(entry) - {"model", "overrides", "score", "two_sided"})
        if unknown:
            raise AnomalyzooError(f"unknown member key {unknown[0]!r}; known: model, overrides, "
                                  f"score, two_sided (or run)", key=f"{KEY}[{i}]")
        out = Path(cfg.run_dir) / MEMBERS / f"{i}_{entry.model}"
        planned.append((i, entry, out, member_config(cfg, entry, out, i)))
    configs = [member for *_, member in planned]
    _decode_once(cfg, configs)
    for (i, entry, out, member), observed in zip(planned, observe_together(configs)):
        log.info("model=fused: training member %d (model=%s) into %s", i, entry.model, out)
        fit(member, observed)
        with open_dict(entry):
            entry.run = str(out)
            del entry["model"]
            if "overrides" in entry:
                del entry["overrides"]


def member_rows(cfg: DictConfig) -> list[dict]:
    """One row per member of a fused run, from its run's metrics where the run is still
    there: the ablation beside the fused result (metrics.json ``members``). Members whose
    warm-ups differ (a temporal member, data/clips.py) are re-evaluated on the frames the
    fused run scored (report/common_frames.py), so the rows compare like with like."""
    rows, found = [], []
    for i, entry in enumerate(cfg.model.get("members") or []):
        if not isinstance(entry, DictConfig) or "run" not in entry:
            continue
        run = RunDir(entry.run)
        metrics = run.metrics() if run.path.is_dir() and run.has_metrics() else {}
        if metrics:
            found.append((len(rows), run))
        rows.append({"member": i, "model": str(entry.model.name) if "model" in entry else None,
                     "run": str(entry.run), "score": (metrics.get("params") or {}).get("score"),
                     "auroc": metrics.get("auroc"), "auroc_ci": metrics.get("auroc_ci")})
    # the fused run's own warm-up: the longest member clip's, a member run deleted or not
    fused = fused_clip([clip_spec(e.model) for e in cfg.model.get("members") or []
                        if isinstance(e, DictConfig) and "model" in e])
    own = fused.span * int(cfg.data.stride)
    if own or len({run_warmup(run) for _, run in found}) > 1:
        evaluations, common = evaluate_on_common([run for _, run in found], at_least=own)
        for (k, _), e in zip(found, evaluations):
            rows[k].update(auroc=e.metrics["auroc"], auroc_ci=e.metrics.get("auroc_ci"),
                           common_warmup_native_frames=common)
    return rows

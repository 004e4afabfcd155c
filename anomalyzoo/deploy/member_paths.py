"""A fused detector (models/fused.py) scored with each member on its own inference path.

The fused model's arithmetic stays its own: member ``i`` sees the fused input's last
``clip.channels`` channels area-averaged by its ``shrink`` (``Member.member_input``, what
``Member.errors`` reads), its raw error comes from its path, and the robust z
(``FusedDetector._normalise``) and the fusion rule run in fp32 on the fused model's own
``center``/``scale``. Only where each member's network runs changes:

- a Reconstructor member runs on a reconstruction path of deploy/paths.py (``INFER_PATHS``:
  every one whose declaration admits a member, ``InferPath.member``: all but int8, which has
  no calibration frames of the member's) and its own score compares the reconstruction with the last frame;
- a FrameScorer member (colorhist, feature_gauss) runs on a FrameScorer path (the paths
  declared ``frame_scorer``, deploy/scorer_paths.py: fp32 eager, onnx, openvino; bf16 and
  openvino_bf16 for one whose features may run in bf16);
- a model=focus member reads the frames' native focus, which only its torch path takes:
  it runs on its reference path only.

**The member reference path is ``eager`` (``cuda`` on a GPU) for every member**: the fused
test stage evaluates in fp32 whatever the run's precision, so ``infer.path=auto`` in the
test stage runs every member there and the fused scores are those the whole fused network
gives. The test stage records the paths it ran in metrics.json (``params.member_paths``).

``infer.path=P`` runs every member on ``P`` where ``P`` is one of that member's paths, else
on the member's reference path (logged once per build, with why). ``infer.members`` pins
members: a list with one path (or null) per member, or a mapping from a member's index or
model name to a path. ``onnx`` means each member's own ONNX graph, exported on first use
into the member's scratch directory; a fused export's whole-graph model.onnx stays what
external consumers read, and is what a version-1 export (whose network cannot be loaded)
runs. The stream's measuring ``auto`` chooses a path per member (stream/auto_path.py).
A Predictor's ``path`` names the one path when every member runs on it (``eager``), else
each member's: ``members:bf16,onnx,eager``.
"""
from __future__ import annotations

import copy
import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from omegaconf import DictConfig, ListConfig, OmegaConf

from anomalyzoo.data.clips import last_frame
from anomalyzoo.deploy.paths import AUTO, INFER_PATHS, Artifacts, resolve_path
from anomalyzoo.deploy.scorer_paths import scorer_path, scorer_path_names
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.fused import FOCUS_MEMBER, KEY as MEMBERS_MODEL_KEY, FusedDetector, Member

log = logging.getLogger(__name__)

MEMBERS_KEY = "infer.members"
MEMBER_PRECISION = "32-true"  # the fused test stage's arithmetic, whatever the run's precision
LABEL = "members:"  # Predictor.path (and metrics.json infer_path) when members' paths differ
# a member's input [B, C, s, s] on the CPU and the frames' native focus [B] (or None) -> errors [B]
MemberRun = Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor]


def is_fused(art: Artifacts) -> bool:
    """Whether ``art`` holds a fused detector whose members can be run one by one (a
    version-1 export's network cannot be loaded: its whole ONNX graph runs instead)."""
    if art.onnx_only or not art.frame_scorer:
        return False
    if art.net is None and _export_model_name(art) not in (None, FusedDetector.name):
        return False  # another FrameScorer's export: its ONNX paths never read weights.pt
    return isinstance(art.network(), FusedDetector)  # an export's: weights.pt, weights_only


def _export_model_name(art: Artifacts) -> str | None:
    """An export's model name from the model config its loader builds (deploy/model.py's
    ``functools.partial(load_network, model, ...)``), without loading the weights; None
    when the loader is not such a partial."""
    args = getattr(art.load_net, "args", ())
    return args[0].get("name") if args and isinstance(args[0], dict) else None


def member_reference(device: str) -> str:
    """Every member's reference path: ``auto`` at MEMBER_PRECISION (fp32 torch)."""
    return resolve_path(AUTO, MEMBER_PRECISION, device)


def member_path_names(member: Member, device: str = "cpu") -> tuple[str, ...]:
    """The paths ``member`` runs on, its reference first."""
    reference = member_reference(device)
    if member.reads_focus:
        return (reference,)
    if member.scores_frames:
        names = scorer_path_names(member.net, MEMBER_PRECISION, device)
        if getattr(member.net, "bf16_features", False):
            names += tuple(p for p in scorer_path_names(member.net, "bf16-mixed", device)
                           if p not in names)
        return names
    return (reference,) + tuple(p for p in INFER_PATHS.list()
                                if INFER_PATHS.get(p).member and p != reference)


def _entries(setting) -> list | dict | None:
    if isinstance(setting, (DictConfig, ListConfig)):
        return OmegaConf.to_container(setting, resolve=True)
    return setting


def _indices(fused: FusedDetector, key) -> list[int]:
    """A mapping key of ``infer.members`` -> the members it names (an index or a model name)."""
    n = len(fused.members)
    text = str(key)
    if isinstance(key, int) or text.lstrip("-").isdigit():
        index = int(text)
        if not 0 <= index < n:
            raise AnomalyzooError(f"member index {index} is out of range: the fused model has "
                                  f"{n} members (0..{n - 1})", key=f"{MEMBERS_KEY}[{text}]")
        return [index]
    named = [i for i, m in enumerate(fused.members) if m.model_name == text]
    if not named:
        raise AnomalyzooError(f"no member is a model {text!r}; members: "
                              f"{', '.join(m.model_name for m in fused.members)}",
                              key=f"{MEMBERS_KEY}[{text}]")
    return named


def member_pins(fused: FusedDetector, setting, device: str = "cpu") -> list[str | None]:
    """``infer.members`` -> one pinned path (or None) per member; a bad entry is one line
    naming ``infer.members[...]``."""
    n = len(fused.members)
    setting = _entries(setting)
    if setting is None:
        return [None] * n
    if isinstance(setting, (list, tuple)):
        if len(setting) != n:
            raise AnomalyzooError(f"lists one path (or null) per member: the fused model has "
                                  f"{n} members, the list {len(setting)}", key=MEMBERS_KEY)
        pairs = [(str(i), [i], p) for i, p in enumerate(setting)]
    elif isinstance(setting, dict):
        pairs = [(str(k), _indices(fused, k), p) for k, p in setting.items()]
    else:
        raise AnomalyzooError(f"must be a list with one path per member, or a mapping from a "
                              f"member's index or model name to a path, got {setting!r:.80}",
                              key=MEMBERS_KEY)
    pins: list[str | None] = [None] * n
    for label, indices, path in pairs:
        if path is None or path == AUTO:
            continue
        for i in indices:
            names = member_path_names(fused.members[i], device)
            if not isinstance(path, str) or path not in names:
                known = isinstance(path, str) and path in INFER_PATHS
                why = (f"member {i} ({fused.members[i].model_name}) cannot run on {path}"
                       if known else f"unknown inference path {path!r}")
                raise AnomalyzooError(f"{why}; its paths: {', '.join(names)}",
                                      key=f"{MEMBERS_KEY}[{label}]")
            pins[i] = path
    return pins


def member_choices(fused: FusedDetector, infer_path: str, pins: list[str | None],
                   device: str = "cpu") -> list[str]:
    """Each member's path for ``infer.path`` (auto: the reference): a pin, else ``infer_path``
    where the member runs it, else its reference; the fallbacks are logged in one line."""
    reference = member_reference(device)
    paths, fell_back = [], []
    for i, (member, pin) in enumerate(zip(fused.members, pins)):
        names = member_path_names(member, device)
        if pin is not None:
            paths.append(pin)
        elif infer_path in (AUTO, reference) or infer_path in names:
            paths.append(resolve_path(infer_path, MEMBER_PRECISION, device))
        else:
            paths.append(reference)
            why = ("reads the native focus: its torch path only" if member.reads_focus
                   else f"runs on {', '.join(names)}")
            fell_back.append(f"member {i} {member.model_name} ({why})")
    if fell_back:
        log.info("infer.path=%s: on %s instead for %s", infer_path, reference, "; ".join(fell_back))
    return paths


def member_size(fused_size: int, member: Member) -> int:
    return fused_size // member.shrink


def member_run(member: Member, size: int, path: str, *, device: str = "cpu",
               threads: int | None = None, workdir: Path | None = None) -> MemberRun:
    """``member`` on ``path``: its raw errors from its own input (``member.member_input``).
    Any path but the reference runs a copy of its network (channels_last, folding and the
    ONNX export convert a module in place); ``workdir`` holds its on-demand ONNX file."""
    net = member.net if path == member_reference(device) else copy.deepcopy(member.net)
    art = Artifacts(net, size, threads=threads, workdir=workdir)
    if member.scores_frames:
        _, score, _ = scorer_path(art, path, device, member.model_name, MEMBER_PRECISION)
        if member.reads_focus:
            return lambda x, focus: score(x, False, focus)[0]
        return lambda x, focus: score(x, False)[0]
    reconstruct, score_fn = INFER_PATHS.get(path)(art), member.score_fn

    @torch.inference_mode()
    def run(x: torch.Tensor, focus: torch.Tensor | None) -> torch.Tensor:
        return score_fn(reconstruct(x), last_frame(x))

    return run


def label(paths: list[str]) -> str:
    return paths[0] if len(set(paths)) == 1 else LABEL + ",".join(paths)


def scratch_dirs(fused: FusedDetector, base: Path | None) -> list[Path]:
    """One scratch directory per member, under ``base`` (None: a fresh temporary one)."""
    base = Path(base) if base is not None else Path(tempfile.mkdtemp(prefix="anomalyzoo-members-"))
    return [base / f"member{i}_{m.model_name}" for i, m in enumerate(fused.members)]


@dataclass
class MembersScorer:
    """A ScoreFrames (deploy/scorer_paths.py) of a fused detector whose members run on
    ``paths``: the fused errors, and no anomaly map (the fused model has none)."""

    fused: FusedDetector
    runs: list[MemberRun]
    paths: list[str]

    @property
    def label(self) -> str:
        """Predictor.path: the one path every member runs on (what metrics.json's infer_path
        has always named, and a re-test reads back), else ``members:`` and each member's."""
        return label(self.paths)

    @property
    def reads_focus(self) -> bool:
        return self.fused.reads_focus

    def member_errors(self, x: torch.Tensor, focus: torch.Tensor | None = None) -> torch.Tensor:
        """float ``[B, 3*L, S, S]`` -> ``[B, M]``: each member's raw error on its path."""
        if focus is None and self.reads_focus:
            raise AnomalyzooError(FOCUS_MEMBER, key=MEMBERS_MODEL_KEY)
        x = x.float().cpu()
        return torch.stack([run(m.member_input(x), focus).float().cpu()
                            for m, run in zip(self.fused.members, self.runs)], 1)

    @torch.inference_mode()
    def fuse(self, raw: torch.Tensor) -> torch.Tensor:
        """Raw member errors ``[B, M]`` -> fused errors ``[B]``: the fused model's own z and rule."""
        device = self.fused.center.device
        return self.fused.rule(self.fused._normalise(raw.float().to(device))).float().cpu()

    def __call__(self, x: torch.Tensor, with_map: bool = False,
                 focus: torch.Tensor | None = None) -> tuple[torch.Tensor, None]:
        return self.fuse(self.member_errors(x, focus)), None


def members_scorer(art: Artifacts, infer_path: str, device: str = "cpu", members=None,
                   paths: list[str] | None = None) -> MembersScorer:
    """The fused detector of ``art`` with each member on its path: ``paths`` when given,
    else ``infer.path`` and the ``infer.members`` pins (``members``)."""
    fused = art.network()
    if paths is None:
        paths = member_choices(fused, infer_path, member_pins(fused, members, device), device)
    dirs = scratch_dirs(fused, art.workdir)
    runs = [member_run(m, member_size(art.image_size, m), p, device=device, threads=art.threads,
                       workdir=d) for m, p, d in zip(fused.members, paths, dirs)]
    return MembersScorer(fused, runs, list(paths))


def member_records(fused: FusedDetector, paths: list[str], pins: list[str | None]) -> list[dict]:
    """stream_summary.json's ``member_paths`` for members run on named paths (nothing measured)."""
    return [{"member": i, "model": m.model_name, "path": p, "pinned": pin is not None,
             "candidates": {}, "pruned": {}, "parity": {}}
            for i, (m, p, pin) in enumerate(zip(fused.members, paths, pins))]

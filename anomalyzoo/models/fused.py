"""``model=fused``: several finished detectors fused into one FrameScorer.

No single score sees every anomaly: an autoencoder's detail ratio sees the loss of fine
structure (smoke, haze, defocus), pretrained features see a view that is not surgery
(camera out), a colour histogram sees colour shifts. The fused detector runs its members
(each a trained network taken from a finished run on the same data), turns each member's
error into a robust z-score, ``(error - median) / (1.4826 MAD)``, and combines the z-scores
with a rule of ``FUSION_RULES``.

Everything is fitted on **calibration normals only**: the fused model's one fitting epoch
reads the calibration split (``fit_split``), never the training frames (an autoencoder's
errors on its own training frames are biased low) and never a label. The run's threshold is
then fitted on the fused calibration scores, as for any model.

The members' configs are copied into the fused run's config when it is built from member run
directories (``embed_members``), and their weights into its checkpoint: the fused run is
self-contained, re-scores and exports without the member runs.

Temporal members (data/clips.py) join like any other: the fused model takes the longest
member's clip (the members' clip strides must agree), and each member reads the last frames
of it that its own clip needs -- a frame model the last frame only.
"""
from __future__ import annotations

from dataclasses import replace

import torch
import torch.nn.functional as F
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict
from torch import nn
from torch.utils.data import DataLoader

from anomalyzoo.data.clips import SINGLE_FRAME, ClipSpec, clip_of, last_frame
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.focus import reads_focus
from anomalyzoo.models.gaussian import oas_shrinkage
from anomalyzoo.models.protocols import FrameScorer
from anomalyzoo.registry import FUSION_RULES, MODELS
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.scores import build_score

# the fitting epoch, the test stage and the stream from a run directory hand it over beside
# the pixels; an ONNX graph (task=export, infer.path=onnx) takes the pixels only
FOCUS_MEMBER = ("a model=focus member scores each frame's native focus measure, and none was "
                "given with these frames (an ONNX graph takes the pixels only: score the run "
                "on infer.path=eager or auto)")
MAD_TO_SIGMA = 1.4826  # MAD of a normal distribution times this is its standard deviation
KEY = "model.members"


class FusionRule(nn.Module):
    """z-scores ``[B, M]`` -> one fused score per frame; ``fit`` sees calibration z only."""

    def __init__(self, n_members: int):
        super().__init__()

    def fit(self, z: torch.Tensor) -> None:
        pass


@FUSION_RULES.register("max_z")
class MaxZ(FusionRule):
    """The most surprised member decides: one member seeing an anomaly is enough."""

    def forward(self, z):
        return z.amax(1)


@FUSION_RULES.register("mean_z")
class MeanZ(FusionRule):
    """Members vote: quieter on one member's noise, slower on an anomaly only one sees."""

    def forward(self, z):
        return z.mean(1)


@FUSION_RULES.register("gauss_z")
class GaussZ(FusionRule):
    """Mahalanobis distance of the z-vector to a Gaussian fitted on calibration normals
    (OAS-shrunk): learned, so correlated members (two scores of one autoencoder) count once."""

    def __init__(self, n_members: int):
        super().__init__(n_members)
        self.mean = nn.Parameter(torch.zeros(n_members), requires_grad=False)
        self.precision = nn.Parameter(torch.eye(n_members), requires_grad=False)

    def fit(self, z):
        z = z.double()
        cov = torch.cov(z.t()).reshape(len(self.mean), len(self.mean))
        weight = oas_shrinkage(cov, float(len(z)))
        cov = (1 - weight) * cov + weight * torch.eye(len(cov), dtype=cov.dtype) * cov.diagonal().mean()
        self.mean.copy_(z.mean(0))
        self.precision.copy_(torch.linalg.inv(cov))

    def forward(self, z):
        d = z - self.mean
        return ((d @ self.precision) * d).sum(1).clamp_min(0).sqrt()


class Member(nn.Module):
    """One fused member: a trained network and how its error is read."""

    def __init__(self, net: nn.Module, score_cfg: dict | None, two_sided: bool, shrink: int = 1,
                 model_name: str = "member"):
        super().__init__()
        self.net = net.eval().requires_grad_(False)
        self.model_name = model_name  # its model config's name: what infer.members may pin
        # a member trained on smaller frames sees the fused input area-averaged down to its size
        # (an integer factor: what INTER_AREA would make of the fused input, up to rounding)
        self.shrink = shrink
        self.scores_frames = isinstance(net, FrameScorer)
        self.score_fn = None if self.scores_frames else build_score(OmegaConf.create(score_cfg))
        self.two_sided = two_sided
        self.reads_focus = reads_focus(net)  # model=focus: the frames' native focus, not pixels

    def member_input(self, x: torch.Tensor) -> torch.Tensor:
        """The fused clip ``[B, 3*L, S, S]`` -> what this member sees: the last frames of it
        that its own clip holds, area-averaged down to its size."""
        x = x[:, -clip_of(self.net).channels:]
        return F.avg_pool2d(x, self.shrink) if self.shrink > 1 else x

    def errors(self, x: torch.Tensor, focus: torch.Tensor | None = None) -> torch.Tensor:
        """The fused clip ``[B, 3*L, S, S]`` (and the frames' native focus ``[B]``) -> this
        member's errors ``[B]``, from the last frames of it that the member's own clip holds."""
        x = self.member_input(x)
        if self.reads_focus:
            return self.net.frame_errors(x, focus)
        if self.scores_frames:
            return self.net.frame_errors(x)
        return self.score_fn(self.net(x), last_frame(x))


class FusedDetector(FrameScorer):
    name = "fused"
    fit_split = "calib"  # the members are trained: only their calibration errors are unbiased

    def __init__(self, members: list[Member], rule: FusionRule, clip: ClipSpec = SINGLE_FRAME):
        super().__init__()
        self.members, self.rule = nn.ModuleList(members), rule
        self.clip = clip  # the longest member's: every member's clip is its last frames
        n = len(members)
        self.center = nn.Parameter(torch.zeros(n), requires_grad=False)
        self.scale = nn.Parameter(torch.ones(n), requires_grad=False)
        self.register_buffer("fitted", torch.tensor(False))
        self._observed: list[torch.Tensor] = []

    def train(self, mode: bool = True) -> "FusedDetector":
        return super().train(False)  # frozen members: BatchNorm keeps its trained statistics

    @property
    def reads_focus(self) -> bool:
        """A model=focus member needs the frames' native focus beside the pixels."""
        return any(m.reads_focus for m in self.members)

    def member_errors(self, x: torch.Tensor, focus: torch.Tensor | None = None) -> torch.Tensor:
        """[B, 3, S, S] (the fused clip: [B, 3*L, S, S]) and the frames' native focus [B]
        (for a model=focus member) -> [B, M]: each member's raw error."""
        if focus is None and self.reads_focus:
            raise AnomalyzooError(FOCUS_MEMBER, key=KEY)
        return torch.stack([m.errors(x.float(), focus).float() for m in self.members], 1)

    def z_scores(self, x: torch.Tensor, focus: torch.Tensor | None = None) -> torch.Tensor:
        """[B, 3, S, S] -> [B, M]: each member's robust z (|z| for a two-sided member)."""
        return self._normalise(self.member_errors(x, focus))

    def _normalise(self, raw: torch.Tensor) -> torch.Tensor:
        z = (raw - self.center) / self.scale
        two = torch.tensor([m.two_sided for m in self.members], device=z.device)
        return torch.where(two, z.abs(), z)

    @torch.no_grad()
    def observe(self, x, focus=None):
        self._observed.append(self.member_errors(x, focus).double().cpu())

    @torch.no_grad()
    def fit_observed(self, sync=lambda t: t):
        if torch.distributed.is_available() and torch.distributed.is_initialized() \
                and torch.distributed.get_world_size() > 1:
            # medians do not add across ranks as the Gaussian models' sums do
            raise AnomalyzooError("model=fused fits on one process; run it with trainer.devices=1",
                                  key="trainer.devices")
        if not self._observed:
            raise AnomalyzooError("model=fused observed no calibration frames", key="data.calib_videos")
        raw = torch.cat(self._observed)
        self._observed = []
        if len(raw) < 2:
            raise AnomalyzooError(f"model=fused needs at least 2 calibration frames, got {len(raw)}",
                                  key="data.calib_videos")
        center = raw.median(0).values
        mad = MAD_TO_SIGMA * (raw - center).abs().median(0).values
        # a (near-)constant member on calibration: its std, then 1, so no z divides by zero
        floor = 1e-6 * center.abs().clamp_min(1.0)
        std = raw.std(0)
        scale = torch.where(mad > floor, mad, torch.where(std > floor, std, torch.ones_like(std)))
        self.center.copy_(center)
        self.scale.copy_(scale)
        self.rule.fit(self._normalise(raw.float()))
        self.fitted.fill_(True)

    def frame_errors(self, x, focus=None):
        if not self.fitted:
            raise AnomalyzooError("model=fused has not been fitted; call fit(frames) first")
        return self.rule(self.z_scores(x, focus))

    @torch.no_grad()
    def fit(self, frames, batch_size: int = 64) -> None:
        """FrameScorer.fit, handing a model=focus member the frames' native focus."""
        if not self.reads_focus:
            return super().fit(frames, batch_size)
        device = next(self.parameters()).device
        frames = replace(frames, focus=frames.native_focus())  # its batches carry "focus"
        for batch in DataLoader(frames, batch_size=batch_size, shuffle=False):
            self.observe(batch["image"].to(device), batch["focus"].to(device))
        self.fit_observed()


def _member_entries(cfg: DictConfig) -> list:
    members = cfg.get("members")
    if not isinstance(members, (list, ListConfig)) or len(members) < 1:
        raise AnomalyzooError("needs a list of finished run directories, e.g. "
                              "model.members=[runs/ae,runs/features]", key=KEY)
    return list(members)


def embed_members(cfg: DictConfig) -> None:
    """Members given as run directories -> ``{run, model, score, two_sided}``: each member's
    model and score read from its run's config, written into ``cfg`` so that the fused run's
    saved config rebuilds every member without the member runs."""
    entries = []
    for i, entry in enumerate(_member_entries(cfg)):
        if isinstance(entry, str):
            entry = {"run": entry}
        elif isinstance(entry, DictConfig):
            entry = OmegaConf.to_container(entry, resolve=True)
        if not isinstance(entry, dict) or "run" not in entry:
            raise AnomalyzooError(f"member {i} must be a run directory or a mapping with run:",
                                  key=f"{KEY}[{i}]")
        unknown = sorted(set(entry) - {"run", "model", "score", "two_sided"})
        if unknown:
            raise AnomalyzooError(f"unknown member key {unknown[0]!r}; known: run, score, "
                                  f"two_sided", key=f"{KEY}[{i}]")
        if "model" not in entry:
            try:
                trained = RunDir.open(entry["run"]).trained_from()
            except AnomalyzooError as exc:  # the run's own error, keyed to the member
                raise AnomalyzooError(exc.message, path=exc.path or entry["run"],
                                      key=f"{KEY}[{i}]") from None
            run_cfg = trained.config()
            entry["run"] = str(trained.path.resolve())
            entry["model"] = OmegaConf.to_container(run_cfg.model, resolve=True)
            score = entry.get("score") or OmegaConf.to_container(run_cfg.score, resolve=True)
            entry["score"] = {"name": score} if isinstance(score, str) else score
        entry.setdefault("two_sided", False)
        entries.append(entry)
    with open_dict(cfg):
        cfg.members = entries


def _load_member_weights(net: nn.Module, run: str, index: int) -> None:
    from anomalyzoo.models.weights import network_state

    try:
        net.load_state_dict(network_state(RunDir.open(run)))
    except RuntimeError as exc:
        raise AnomalyzooError(f"member {index}'s checkpoint does not fit its model: "
                              f"{str(exc).splitlines()[0]}", path=run, key=f"{KEY}[{index}]") from None


@MODELS.register("fused")
def build_fused(cfg: DictConfig) -> FusedDetector:
    from anomalyzoo.models.zoo import build_network

    fresh = [not isinstance(e, (dict, DictConfig)) or "model" not in e for e in _member_entries(cfg)]
    embed_members(cfg)
    members = []
    for i, (entry, load) in enumerate(zip(cfg.members, fresh)):
        if entry.model.name == "fused":
            raise AnomalyzooError(f"member {i} is itself a fused model; name its members instead",
                                  key=f"{KEY}[{i}]")
        size, fused_size = int(entry.model.input_size), int(cfg.input_size)
        if fused_size % size:
            raise AnomalyzooError(f"member {i} ({entry.run}) sees {size} px frames, which do not "
                                  f"divide the fused model's {fused_size}: one stream feeds them "
                                  f"all (model.input_size: a multiple of every member's)",
                                  key=f"{KEY}[{i}]")
        net = build_network(entry.model)
        if load:  # a saved fused run's checkpoint brings every member's weights
            _load_member_weights(net, entry.run, i)
        members.append(Member(net, OmegaConf.to_container(entry.score, resolve=True),
                              bool(entry.two_sided), shrink=fused_size // size,
                              model_name=str(entry.model.name)))
    rule = FUSION_RULES.get(str(cfg.rule))(len(members))
    return FusedDetector(members, rule, fused_clip([clip_of(m.net) for m in members]))


def fused_clip(clips: list[ClipSpec]) -> ClipSpec:
    """The clip that holds every member's: the longest, when the temporal members' strides agree."""
    temporal = [c for c in clips if c.temporal]
    if not temporal:
        return SINGLE_FRAME
    strides = sorted({c.stride for c in temporal})
    if len(strides) > 1:
        raise AnomalyzooError(f"temporal members take clips of different strides ({strides}); "
                              f"one fused clip feeds them all: train them with one "
                              f"model.clip.stride", key=KEY)
    return ClipSpec(max(c.length for c in temporal), strides[0])

"""The one entry to inference: ``predictor(model, precision, infer_path, score_fns)``.

The test stage (engine/test_stage.py), re-scoring, TensorBoard grids, the stream
(stream/task.py) and its measuring ``auto`` (stream/auto_path.py) all score frames
through a Predictor, so ``infer.path`` means the same in each of them:

- a named path runs as named, in the test stage as in the stream;
- ``auto`` here is the reference path of the precision the model runs at
  (deploy/paths.resolve_path, the one function that reads ``infer.path``: ``32-true`` ->
  eager, ``bf16-mixed`` -> bf16, cuda_* on a GPU), what the test stage runs and what the
  stream's measuring auto checks its choice against. A version-1 export, whose network only
  ONNX Runtime can run, takes ``onnx``.

A fused model (models/fused.py) runs each member on its own path and fuses their errors in
fp32 (deploy/member_paths.py): its ``path`` names the path every member runs on, else is a
label such as ``members:onnx,eager``; its ``member_paths`` are the members' concrete paths
(``auto``: ``eager`` for every member).

A Predictor scores both model kinds (models/protocols.py): a Reconstructor runs on the
path and every score function compares its reconstruction with the input's last frame
(``target``: the input itself for an autoencoder; for a frame predictor, whose input is a
clip, the frame it predicted); a
FrameScorer gives its own per-frame error under every score key (at the precision it was
fitted at: on its torch reference path, ONNX Runtime or OpenVINO, deploy/scorer_paths.py;
a fused model's members each on its own path, deploy/member_paths.py), and its anomaly map
when asked (``with_map``: the stream's dashboard).

All built-in scores are computed in one pass and stored with the run, so a model
trained once can be re-evaluated with another ``score=`` or ``threshold=`` without
touching the network again.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from anomalyzoo.data.clips import SINGLE_FRAME, ClipSpec, last_frame
from anomalyzoo.data.preprocess import to_input
from anomalyzoo.deploy.member_paths import MEMBERS_KEY, is_fused, members_scorer
from anomalyzoo.deploy.paths import AUTO, Artifacts, INFER_PATHS, Reconstruct, is_int8, resolve_path
from anomalyzoo.deploy.scorer_paths import ScoreFrames, refuse_int8, scorer_path
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.focus import reads_focus
from anomalyzoo.registry import SCORES

ScoreFns = dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]]


@dataclass(frozen=True)
class Scored:
    """A batch's per-frame errors under each score key, and what the model reconstructed."""

    errors: dict[str, np.ndarray]      # score key -> float64 [B]
    recon: torch.Tensor | None         # float [B, 3, S, S] in [0, 1]; None for a FrameScorer
    anomaly_map: torch.Tensor | None = None  # a FrameScorer's float [B, h, w], when asked for


class Predictor:
    """Frames in, per-frame errors out, on one concrete inference path (``path``).

    ``view`` is the model's second image beside a frame, for viewers (the dashboard):
    ``reconstruction``, ``anomaly_map`` (a FrameScorer that has one), or None."""

    def __init__(self, path: str, score_fns: ScoreFns, reconstruct: Reconstruct | None = None,
                 score_frames: ScoreFrames | None = None, has_map: bool = False,
                 clip: ClipSpec = SINGLE_FRAME, reads_focus: bool = False,
                 member_paths: list[str] | None = None):
        self.path, self.score_fns, self.clip = path, score_fns, clip
        # a fused model's: each member's concrete path (deploy/member_paths.py); None otherwise
        self.member_paths = member_paths
        self.reads_focus = reads_focus  # its errors need the frames' native focus (models/focus.py)
        self._reconstruct, self._score_frames = reconstruct, score_frames
        self.view = ("reconstruction" if score_frames is None
                     else "anomaly_map" if has_map else None)

    def __call__(self, x: torch.Tensor, with_map: bool = False,
                 focus: torch.Tensor | None = None) -> Scored:
        """float ``[B, 3, S, S]`` in [0, 1] (clips: ``[B, 3*length, S, S]``) -> Scored;
        ``with_map``: a FrameScorer's map too; ``focus``: the frames' native focus ``[B]``,
        which a model that ``reads_focus`` needs."""
        if self._score_frames is not None:
            # focus only for a model that reads it: a ScoreFrames of two arguments stays valid
            err, amap = (self._score_frames(x, with_map, focus) if self.reads_focus
                         else self._score_frames(x, with_map))
            err = err.double().cpu().numpy()
            return Scored({name: err for name in self.score_fns}, None, amap)
        recon = self._reconstruct(x)
        target = last_frame(x)
        return Scored({name: fn(recon, target).double().numpy()
                       for name, fn in self.score_fns.items()}, recon)

    def images(self, images: np.ndarray, with_map: bool = False, focus=None) -> Scored:
        """uint8 RGB ``[B, S, S, 3]`` (clips: ``[B, S, S, 3*length]``), already preprocessed
        (data/preprocess.py), and their native focus ``[B]`` where the model reads it (the
        stream's frames carry it: stream/source.Frame) -> Scored."""
        focus = None if focus is None else torch.as_tensor(np.asarray(focus, np.float64))
        return self(to_input(images), with_map, focus)

    def warm_up(self, image_size: int, batch_sizes) -> None:
        """Run once at each batch size, so compilation and allocation happen before timing."""
        warm_up(self, image_size, batch_sizes)


class FrameScorerView:
    """A FrameScorer's Predictor as the stream's viewers see it. The stream loop hands a
    Scored's ``recon`` to the dashboard as a frame's second image, and no image at all
    without one; so here ``recon`` is the anomaly map, resized to S x S and divided by
    ``scale`` (the threshold's high bound: where the map reaches 1, a frame whose error is
    its map's maximum, as PaDiM's and PatchCore's, alarms; without a bound, each frame's own
    maximum), clipped to [0, 1], grey in three channels for the dashboard to colour. A model
    without a map (``view`` None) passes the input, which the dashboard does not show twice.
    The map is computed on every batch while a dashboard watches."""

    def __init__(self, predict: Predictor, image_size: int, scale: float | None):
        self.predict, self.image_size, self.scale = predict, image_size, scale
        self.path, self.score_fns, self.view = predict.path, predict.score_fns, predict.view
        self.clip, self.reads_focus = predict.clip, predict.reads_focus

    def images(self, images: np.ndarray, focus=None) -> Scored:
        if self.view is None:  # the frame itself (a clip's last frame)
            return replace(self.predict.images(images, focus=focus),
                           recon=last_frame(to_input(images)))
        scored = self.predict.images(images, with_map=True, focus=focus)
        amap = torch.nn.functional.interpolate(scored.anomaly_map[:, None].float(),
                                               size=(self.image_size,) * 2, mode="bilinear",
                                               align_corners=False)
        scale = self.scale or amap.flatten(1).amax(1).clamp_min(1e-12)[:, None, None, None]
        return replace(scored, recon=(amap / scale).clamp(0, 1).expand(-1, 3, -1, -1))

    def warm_up(self, image_size: int, batch_sizes) -> None:
        warm_up(self, image_size, batch_sizes)


def warm_up(predict: Predictor | FrameScorerView, image_size: int, batch_sizes) -> None:
    """Score black frames once at each batch size (with a focus measure where the model reads
    one), so compilation and allocation happen before timing."""
    for n in sorted(set(batch_sizes)):
        images = np.zeros((n, image_size, image_size, predict.clip.channels), np.uint8)
        predict.images(images, focus=np.zeros(n) if predict.reads_focus else None)


def machine_device() -> str:
    """Where a loaded run or export runs when nothing says otherwise: a GPU when there is one."""
    return "cuda" if torch.cuda.is_available() else "cpu"


def _device_type(net: nn.Module | None) -> str:
    """Where a path would run the network: its own device when it sits on an accelerator (a
    system after training on a GPU), else ``machine_device``."""
    tensor = None
    if net is not None:
        tensor = next(iter(net.parameters()), None)
        tensor = tensor if tensor is not None else next(iter(net.buffers()), None)
    if tensor is not None and tensor.device.type != "cpu":
        return tensor.device.type
    return machine_device()


def predictor(model: nn.Module | Artifacts, precision: str, infer_path: str = AUTO,
              score_fns: ScoreFns | None = None, device_type: str | None = None,
              members=None) -> Predictor:
    """A Predictor for a network or an export's Artifacts, at the Lightning ``precision`` the
    run was evaluated at; ``score_fns`` defaults to every registered score. ``device_type``
    ("cpu", "cuda") is where ``auto``'s reference path runs; None: see ``_device_type``.
    ``members``: a fused model's ``infer.members`` pins (deploy/member_paths.py)."""
    art = model if isinstance(model, Artifacts) else Artifacts(model)
    score_fns = score_fns or {name: SCORES.get(name) for name in SCORES.list()}
    device_type = device_type or _device_type(art.net)
    if art.threads:
        torch.set_num_threads(int(art.threads))
    fused = is_fused(art)
    if members is not None and not fused:
        raise AnomalyzooError("pins the members of a model=fused whose network loads (not a "
                              "version-1 export); this model has none: set infer.path", key=MEMBERS_KEY)
    if fused:  # each member on its own path, the fusion in fp32: deploy/member_paths.py
        if is_int8(infer_path):
            raise refuse_int8("fused")
        if infer_path != AUTO:
            resolve_path(infer_path, precision)  # an unknown name: one line naming infer.path
        scorer = members_scorer(art, infer_path, device_type, members)
        return Predictor(scorer.label, score_fns, score_frames=scorer, clip=art.input_clip,
                         reads_focus=scorer.reads_focus, member_paths=scorer.paths)
    if art.frame_scorer:  # fp32, or bf16 features at a bf16 precision: deploy/scorer_paths.py
        name = getattr(art.net, "name", None) or "frame scorer"
        path, score_frames, has_map = scorer_path(art, infer_path, device_type, name, precision)
        return Predictor(path, score_fns, score_frames=score_frames, has_map=has_map,
                         clip=art.input_clip, reads_focus=reads_focus(art.net))
    path = resolve_path(infer_path, precision, device_type, art.onnx_only)
    return Predictor(path, score_fns, reconstruct=INFER_PATHS.get(path)(art), clip=art.input_clip)


def compute_errors(predict: Predictor, frames, *, batch_size: int = 64) -> dict[str, np.ndarray]:
    """A FrameSet's frames in order -> {score key: float64 [N]} for every score of ``predict``."""
    out: dict[str, list[np.ndarray]] = {name: [] for name in predict.score_fns}
    # the frames' native focus (data/cache.py's entry indexes), read once, cut batch by batch
    focus = torch.from_numpy(np.asarray(frames.native_focus())) if predict.reads_focus else None
    start = 0
    for batch in DataLoader(frames, batch_size=batch_size, shuffle=False):
        n = len(batch["image"])
        part = None if focus is None else focus[start:start + n]
        start += n
        for name, v in predict(batch["image"], focus=part).errors.items():
            out[name].append(v)
    return {name: (np.concatenate(v) if v else np.zeros(0)) for name, v in out.items()}

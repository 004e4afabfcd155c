"""Clips: the last ``length`` frames of a video, ``stride`` cached frames apart, as one input.

A temporal model (models/framepred.py, models/motion_gauss.py) scores frame t from the
clip t - (length-1)*stride, ..., t - stride, t: causal, the last frame is the one scored,
and the clip's label is that frame's. A clip is its frames stacked on the channel axis,
oldest first: uint8 ``[S, S, 3*length]``, which ``to_input`` turns into the float
``[3*length, S, S]`` every inference path, ONNX graph and int8 calibration already takes.

``clip_view`` builds the clips of a split from the frame cache it already maps (the
cache is strided at ``data.stride``; the clip stride counts cached frames), so nothing is
decoded twice. A frame without a full history (the first ``span`` frames of each video, and
the first ``span`` frames after a gap in a frame sequence's sampling, data=frames) has no
clip: it is *warming up*. It is left out of the split, offline, and marked as
warming up in the stream (``ClipBuffer``), where it gets no score and no label. A clip holds
frames of its split only: a normal-only split (train, calib) has no clip whose history holds
an anomalous frame, so the normal model never learns the end of an anomaly as normal.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np
from omegaconf import DictConfig

from anomalyzoo.data.framestack import FrameStack
from anomalyzoo.errors import AnomalyzooError

CHANNELS = 3  # RGB per frame
# the most frames a clip may reach back (its warm-up), in cached and in streamed frames: the
# stream keeps them all in memory (12 KB a frame at 64 px, 49 KB at 128 px)
MAX_SPAN = 4096


@dataclass(frozen=True)
class ClipSpec:
    length: int = 1   # frames per clip, the scored one included
    stride: int = 1   # cached frames between consecutive frames of a clip

    @property
    def span(self) -> int:
        """Cached frames before the scored one that its clip reaches back: the warm-up."""
        return (self.length - 1) * self.stride

    @property
    def channels(self) -> int:
        return CHANNELS * self.length

    @property
    def temporal(self) -> bool:
        return self.length > 1

    def as_dict(self, data_stride: int | None = None) -> dict:
        """What metrics.json and stream_summary.json record; the warm-up in native frames
        too when the data stride is known."""
        out = {"length": self.length, "stride": self.stride, "warmup_frames": self.span}
        if data_stride is not None:
            out["warmup_native_frames"] = self.span * data_stride
        return out


SINGLE_FRAME = ClipSpec()


def clip_of(net) -> ClipSpec:
    """The clip a network takes: its ``clip`` attribute, else one frame."""
    return getattr(net, "clip", SINGLE_FRAME)


def clip_spec(model_cfg: DictConfig, default_length: int = 1, min_length: int = 1,
              why: str = "") -> ClipSpec:
    """``model.clip.length`` (an integer >= ``min_length``; ``why`` says why, for a model that
    needs more than one frame) and ``model.clip.stride`` (an integer >= 1), checked."""
    clip = model_cfg.get("clip") or {}
    values = {}
    for name, default, low in (("length", default_length, min_length), ("stride", 1, 1)):
        value = clip.get(name, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            reason = f" ({why})" if why and name == "length" else ""
            raise AnomalyzooError(f"must be an integer >= {low}{reason}, got {value!r}",
                                  key=f"model.clip.{name}")
        values[name] = value
    return checked_span(ClipSpec(**values), "model.clip.stride")


def checked_span(spec: ClipSpec, key: str, unit: str = "cached frames") -> ClipSpec:
    """``spec``, refused naming ``key`` when its warm-up exceeds MAX_SPAN frames."""
    if spec.span > MAX_SPAN:
        raise AnomalyzooError(f"a clip of {spec.length} frames {spec.stride} apart reaches "
                              f"{spec.span} {unit} back; at most {MAX_SPAN} (each is kept in "
                              f"memory while streaming)", key=key)
    return spec


def last_frame(x):
    """A float batch ``[B, 3*length, S, S]`` -> its clips' last frames ``[B, 3, S, S]``: what a
    reconstruction or a prediction is compared with. A batch of frames is returned as it is."""
    return x[:, -CHANNELS:] if x.shape[1] > CHANNELS else x


class ClipFrames:
    """uint8 ``[N, S, S, 3*length]``: the clip of each of ``last`` (rows of ``source``), made
    on indexing from the source frames (memory-mapped), never stored."""

    def __init__(self, source: FrameStack, last: np.ndarray, spec: ClipSpec):
        self.source, self.last, self.spec = source, np.asarray(last, np.int64), spec
        self._offsets = np.arange(spec.length - 1, -1, -1, dtype=np.int64) * spec.stride

    @property
    def shape(self) -> tuple[int, ...]:
        s = self.source.shape
        return (len(self.last), s[1], s[2], s[3] * self.spec.length)

    @property
    def dtype(self) -> np.dtype:
        return self.source.dtype

    def __len__(self) -> int:
        return len(self.last)

    def __getitem__(self, key):
        if isinstance(key, np.ndarray) and key.ndim == 0:
            key = int(key)
        if isinstance(key, (int, np.integer)):
            rows = self.last[int(key)] - self._offsets
            return np.concatenate([self.source._frame(int(r)) for r in rows], axis=-1)
        if isinstance(key, (bool, np.bool_)) or key is None or isinstance(key, tuple):
            raise TypeError(f"ClipFrames index must be an int, slice, mask or index array, "
                            f"not {key!r}")
        return ClipFrames(self.source, np.atleast_1d(self.last[key]), self.spec)

    def __array__(self, dtype=None, copy=None):
        if copy is False:
            raise ValueError("ClipFrames cannot be viewed as one array without copying")
        out = np.empty(self.shape, self.dtype)
        for k in range(len(self)):
            out[k] = self[k]
        return out if dtype is None else out.astype(dtype)


def nominal_step(frame_index: np.ndarray) -> int:
    """The native frames between a video's consecutive kept frames: the most common
    difference of its ``frame_index`` (the smallest on a tie; 1 for a single frame). For a
    video file it is data.stride; a frame sequence's gaps (data=frames) are the exceptions."""
    steps, counts = np.unique(np.diff(np.asarray(frame_index, np.int64)), return_counts=True)
    return int(steps[np.argmax(counts)]) if len(steps) else 1


def video_steps(videos: np.ndarray, frame_index: np.ndarray) -> np.ndarray:
    """Each row's video's ``nominal_step``, the rows of one video taken in their order."""
    ids, which = np.unique(np.asarray(videos), return_inverse=True)
    per_video = [nominal_step(frame_index[which == k]) for k in range(len(ids))]
    return np.asarray(per_video, np.int64)[which] if len(ids) else np.zeros(0, np.int64)


def clip_view(frames, spec: ClipSpec, what: str = "split"):
    """The FrameSet of ``frames``' frames that have a full clip, each frame replaced by its clip;
    a one-frame spec returns ``frames`` itself. Refused for frames with no time order
    (``data=folder``)."""
    if not spec.temporal:
        return frames
    if isinstance(frames.frames, ClipFrames):
        raise ValueError("clip_view of a clip view: build clips from the frames")
    if not frames.time_ordered:
        raise AnomalyzooError(f"a temporal model (model.clip.length={spec.length}) needs "
                              f"video frames in time order; the {what} split's images "
                              f"(data=folder) have none", key="model.clip.length")
    stack = FrameStack.of(frames.frames)
    full = FrameStack(stack.parts)  # every cached frame of every video, in order
    rows = stack.rows
    part = np.searchsorted(full._starts, rows, side="right") - 1
    ready = rows - full._starts[part] >= spec.span  # the history lies in the same video
    # ... and in the split (a normal-only split's clips hold normal frames only), each history
    # frame exactly its steps back in native frames: no clip spans a gap in a frame sequence
    order = np.argsort(rows, kind="stable")
    sorted_rows = rows[order]
    index = np.asarray(frames.frame_index, np.int64)
    step = video_steps(frames.videos, index)
    for back in range(spec.stride, spec.span + 1, spec.stride):
        at = np.minimum(np.searchsorted(sorted_rows, rows - back), max(len(rows) - 1, 0))
        ready &= sorted_rows[at] == rows - back
        ready &= index[order[at]] == index - back * step
    idx = np.flatnonzero(ready)
    return replace(frames, frames=ClipFrames(full, rows[idx], spec), labels=frames.labels[idx],
                   types=frames.types[idx], videos=frames.videos[idx],
                   frame_index=frames.frame_index[idx])


def clip_splits(splits: dict, spec: ClipSpec) -> dict:
    """Every split as clips (``clip_view``); unchanged for a one-frame model."""
    return {name: clip_view(fs, spec, name) for name, fs in splits.items()}


class ClipBuffer:
    """The stream's ring buffer: the last ``span + 1`` frames of one source, ``step`` native
    frames apart (the stream's stride). ``push(image, index)`` returns the clip ending at the
    pushed frame, as ``ClipFrames`` builds it offline, or None while the buffer does not hold
    every frame of that clip: at the start (warming up), after a dropped frame (a realtime
    stream that fell behind) and after a gap in a frame sequence's sampling (data=frames),
    until the buffer is whole again, so a clip never spans more time than the model was
    trained on."""

    def __init__(self, spec: ClipSpec, step: int = 1):
        self.spec, self.step = spec, step
        self._frames: deque[tuple[int, np.ndarray]] = deque(maxlen=spec.span + 1)

    def push(self, image: np.ndarray, index: int | None = None) -> np.ndarray | None:
        if not self.spec.temporal:
            return image
        if index is None:  # consecutive frames, none dropped
            index = self._frames[-1][0] + self.step if self._frames else 0
        self._frames.append((int(index), image))
        if len(self._frames) <= self.spec.span:
            return None
        used = range(0, self.spec.span + 1, self.spec.stride)
        # each of the clip's frames exactly its steps back, as clip_view demands offline
        if any(self._frames[i][0] != index - (self.spec.span - i) * self.step for i in used):
            return None
        return np.concatenate([self._frames[i][1] for i in used], axis=-1)

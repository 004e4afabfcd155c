"""A patient's own normal reference (``threshold.adapt_reference_s``): the threshold follows
the shift of a new patient's normal errors, without labels.

A threshold fitted on the calibration patients may flag most normal frames of a new patient,
or almost none, when that patient's normal errors sit higher or lower (tissue, lighting,
camera). The first ``reference_s`` seconds of each video are taken as that patient's normal:

- during them the calibration threshold applies unchanged, so a stream can alarm from its
  first frame, and their errors are kept;
- from the first frame past them, every bound of the policy moves by
  ``shift = median(reference errors) - median(calibration errors)``, for the rest of the video.

The median keeps a few anomalous reference frames from moving the bounds much. An anomaly
that fills most of the reference window moves them with it: that anomaly, and later ones of
the same size, are then missed (docs/evaluation.md).

Time is the video's own clock, native frame index / fps (as events are timed), counted from
its first scored frame. ``video_scorer`` is the one place the rule lives: the offline
evaluation (``score_videos``) and the stream's Detector both score through it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import MAX_REFERENCE_S

KEY = "threshold.adapt_reference_s"
# the stored state's fields (metrics.json, export.json), absent when the rule is off
SECONDS, CALIB_MEDIAN = "adapt_reference_s", "adapt_calib_median"


def check_reference_s(value, key: str = KEY) -> float | None:
    """``value`` as seconds in (0, MAX_REFERENCE_S], or None (off)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not 0 < value <= MAX_REFERENCE_S:  # NaN fails every comparison
        raise AnomalyzooError(f"must be a number of seconds in (0, {MAX_REFERENCE_S:g}] or null "
                              f"(off), got {value!r}", key=key)
    return float(value)


@dataclass(frozen=True)
class PatientReference:
    seconds: float       # the reference window at the start of each video
    calib_median: float  # the calibration normals' median error, what the reference is set against

    @classmethod
    def fit(cls, seconds, calib_errors: np.ndarray) -> "PatientReference | None":
        seconds = check_reference_s(seconds)
        if seconds is None:
            return None
        return cls(seconds, float(np.median(np.asarray(calib_errors, dtype=np.float64))))

    def state(self) -> dict:
        return {SECONDS: self.seconds, CALIB_MEDIAN: self.calib_median}

    @classmethod
    def from_state(cls, state: dict) -> "PatientReference | None":
        """The reference a stored policy state holds (None: the rule is off)."""
        if state.get(SECONDS) is None:
            return None
        median = state.get(CALIB_MEDIAN)
        if isinstance(median, bool) or not isinstance(median, (int, float)) \
                or not math.isfinite(median):
            raise AnomalyzooError(f"stored {CALIB_MEDIAN} must be a finite number, got {median!r}",
                                  key=f"threshold.{CALIB_MEDIAN}")
        return cls(check_reference_s(state[SECONDS], f"threshold.{SECONDS}"), float(median))


def check_policy(policy, seconds: float | None) -> None:
    """Refuse a reference for a sequential policy (threshold=adaptive): its own per-video
    baseline already follows the patient, and a step in its input at the reference's end
    would read as an anomaly."""
    if seconds is not None and policy.sequential:
        raise AnomalyzooError(f"threshold={policy.name} already follows each video's own normal "
                              f"error: {KEY} must be null", key=KEY)


def attach(policy, reference: PatientReference | None):
    """``policy`` deciding with ``reference`` (None: as fitted); -> the policy."""
    check_policy(policy, None if reference is None else reference.seconds)
    policy.reference = reference
    return policy


def video_scorer(policy) -> Callable[[float, float], float]:
    """One video's scorer, fed ``(error, seconds)`` frame by frame in time order -> the
    policy's score (> 0 anomalous), with the bounds moved by the patient's shift after the
    reference window. The rule, for the offline evaluation and the stream alike."""
    score = policy.scorer()
    reference: PatientReference | None = policy.reference
    if reference is None:
        return lambda error, seconds: float(score(error))
    kept: list[float] = []
    start: float | None = None  # the video's first frame time
    shift: float | None = None  # set once, at the first frame past the reference

    def step(error: float, seconds: float) -> float:
        nonlocal start, shift
        if start is None:
            start = float(seconds)
        if shift is None and seconds - start < reference.seconds:
            kept.append(float(error))
            return float(score(error))
        if shift is None:
            # An additive shift, in the score's own units: it is defined for every score,
            # RMSE-like (>= 0) and z-like (either sign, median near 0) alike, where a ratio
            # of medians is undefined or explodes; a bound b moved to b + shift is the error
            # moved to error - shift, so every policy's bounds (one or two) move alike.
            shift = float(np.median(kept)) - reference.calib_median
        return float(score(float(error) - shift))

    return step


def score_videos(policy, errors: np.ndarray, videos: np.ndarray, frames: np.ndarray,
                 seconds: np.ndarray) -> np.ndarray:
    """A test set's scores, each video fed to its own ``video_scorer`` in frame order, as the
    stream feeds it; ``seconds``: each frame's time (native index / fps). Off: the policy's
    own ``score_videos``, unchanged."""
    if policy.reference is None:
        return policy.score_videos(errors, videos, frames)
    errors, videos = np.asarray(errors, dtype=np.float64), np.asarray(videos)
    frames, seconds = np.asarray(frames), np.asarray(seconds, dtype=np.float64)
    out = np.empty(len(errors), dtype=np.float64)
    for v in dict.fromkeys(videos.tolist()):
        idx = np.flatnonzero(videos == v)
        idx = idx[np.argsort(frames[idx], kind="stable")]
        score = video_scorer(policy)
        out[idx] = [score(e, t) for e, t in zip(errors[idx], seconds[idx])]
    return out

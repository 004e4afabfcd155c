"""Threshold policies (``threshold=<name>``): fitted on calibration-normal errors.

Every policy turns per-frame errors into a 0/1 label *and* a threshold-free
anomaly score (larger = more anomalous), so AUROC is defined for every
policy, two-sided ones included. A fitted policy is a plain dict
(``state()``), stored with the run and with exported models.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from fractions import Fraction
from typing import Callable

import numpy as np

from anomalyzoo.decision import alarm_budget
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import MAX_REFERENCE_S, MAX_WINDOW
from anomalyzoo.registry import THRESHOLDS


# How many calibration frames a fitted threshold needs. A new normal frame falls outside the
# range [min, max] of n calibration frames with probability 2 / (n + 1) (1 / (n + 1) above the
# max) whatever the distribution, and a percentile band lies inside that range: with n frames
# the band flags at least tails / (n + 1) of normal frames, however extreme its percentiles.
# Above MAX_FLOOR_FPR that floor makes the threshold meaningless and the fit is refused (a
# dual band on 2 frames flagged 2 / 3 of them); above WARN_FLOOR_FPR the run goes on with a
# warning in metrics.json, since a 99th percentile meant to flag 1 % flags at least 5 %.
MAX_FLOOR_FPR = Fraction(1, 4)   # refused below: 7 frames for a two-sided band, 3 for one side
WARN_FLOOR_FPR = Fraction(1, 20)  # warned below: 39 frames for a two-sided band, 19 for one side


def min_calibration_frames(tails: int, floor: Fraction = MAX_FLOOR_FPR) -> int:
    """Frames with which ``tails`` fitted thresholds flag at most ``floor`` of normal frames
    by the sample size alone (0 tails: nothing is fitted)."""
    return 0 if tails == 0 else math.ceil(tails / floor) - 1


def check_percentile(q, key: str) -> float:
    if isinstance(q, bool) or not isinstance(q, (int, float)) or not 0.0 <= q <= 100.0:
        raise AnomalyzooError(f"percentile must be a number in [0, 100], got {q!r}", key=key)
    return float(q)


def _percentile(errors: np.ndarray, q: float, key: str) -> float:
    return float(np.percentile(errors, check_percentile(q, key)))


def _stored(state: dict, key: str, *, optional: bool = False, positive: bool = False) -> float | None:
    """One number of a stored state (metrics.json, export.json: crafted or hand-edited), so a
    restored policy never divides by zero or scores against a NaN."""
    value = state[key]
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (positive and value <= 0):
        raise AnomalyzooError(f"stored {key} must be a finite {'positive ' if positive else ''}"
                              f"number, got {value!r}", key=f"threshold.{key}")
    return float(value)


class ThresholdPolicy:
    name = "?"           # the registered name, for messages; plugins may set theirs
    uses_labels = False  # True only for analysis policies fitted on labelled frames
    sequential = False   # True: a frame's score depends on the earlier frames of its video
    timed = False        # True: fit also takes the calibration frames' videos, indices and fps
    # threshold.adapt_reference_s (PatientReference, below): each video's first seconds
    # move the bounds; None: the bounds as fitted. Set by attach_reference.
    reference: PatientReference | None = None

    def hysteresis(self) -> tuple[int, int] | None:
        """(open_frames, close_frames) when the policy fitted its own event hysteresis: the
        offline event scoring and the stream then use it instead of ``stream.*``."""
        return None

    def fit_warnings(self) -> list[str]:
        """What the fit found doubtful, for metrics.json's warnings."""
        return []

    def normal_band(self) -> tuple[float, float] | None:
        """[low, high]: the errors this policy judges normal, whatever the frame's video or
        history; None for a policy without a fixed band (adaptive, most plugins), which
        ``degenerate`` then judges on calibration errors alone."""
        return None

    def fitted_tails(self) -> int:
        """How many thresholds ``fit`` takes from calibration percentiles (0, 1 or 2)."""
        return 1

    def min_calibration_frames(self, floor: Fraction = MAX_FLOOR_FPR) -> int:
        return min_calibration_frames(self.fitted_tails(), floor)

    def check_calibration(self, n_frames: int) -> str | None:
        """Refuse a calibration split too small for this policy (MAX_FLOOR_FPR); -> a warning
        when it is merely small (WARN_FLOOR_FPR), else None."""
        need, enough = self.min_calibration_frames(), self.min_calibration_frames(WARN_FLOOR_FPR)
        if n_frames < need:
            raise AnomalyzooError(
                f"the calibration split has {n_frames} frames; threshold={self.name} fits "
                f"{self.fitted_tails()} percentile threshold(s) and needs at least {need}, or "
                f"more than {float(MAX_FLOOR_FPR):.0%} of normal frames would be flagged (more "
                f"data.calib_videos or a smaller data.stride)", key="data")
        if n_frames < enough:
            return (f"the calibration split has {n_frames} frames; below {enough}, "
                    f"threshold={self.name} flags more than {float(WARN_FLOOR_FPR):.0%} of normal "
                    f"frames by the sample size alone")
        return None

    def fit(self, calib_errors: np.ndarray, val_errors=None, val_labels=None) -> "ThresholdPolicy":
        raise NotImplementedError

    def predict(self, errors: np.ndarray) -> np.ndarray:
        return (self.score(errors) > 0).astype(np.int64)

    def score(self, errors: np.ndarray) -> np.ndarray:
        """Signed distance outside the normal range; > 0 means anomalous."""
        raise NotImplementedError

    def state(self) -> dict:
        raise NotImplementedError

    @classmethod
    def from_state(cls, state: dict) -> "ThresholdPolicy":
        """The fitted policy back from ``state()`` (export, stream); plugins override it."""
        raise NotImplementedError(f"{cls.__name__} cannot be restored from a stored state")

    def scorer(self):
        """A scorer for one video, fed its errors frame by frame in order: what the stream
        runs. A sequential policy keeps its per-video state in it."""
        return lambda error: float(self.score(np.asarray([error], dtype=np.float64))[0])

    def score_videos(self, errors: np.ndarray, videos: np.ndarray,
                     frames: np.ndarray) -> np.ndarray:
        """Scores of a whole test set, each video fed to its own scorer in frame order, as
        the stream would see it; frame-wise policies score all frames at once."""
        errors = np.asarray(errors, dtype=np.float64)
        if not self.sequential:
            return self.score(errors)
        out = np.empty(len(errors), dtype=np.float64)
        for idx in each_video_in_order(videos, frames):
            score = self.scorer()
            out[idx] = [score(e) for e in errors[idx]]
        return out


def each_video_in_order(videos, frames):
    """Each video's row indices in frame order, videos as they first appear: how the stream
    feeds a policy."""
    videos, frames = np.asarray(videos), np.asarray(frames)
    for v in dict.fromkeys(videos.tolist()):
        idx = np.flatnonzero(videos == v)
        yield idx[np.argsort(frames[idx], kind="stable")]


@THRESHOLDS.register("single")
class SingleThreshold(ThresholdPolicy):
    """Anomalous above theta. theta is given (``value``) or a calibration percentile."""

    name = "single"  # as registered: the error messages say threshold=<name>

    def __init__(self, value: float | None = None, percentile: float = 99.0):
        check_percentile(percentile, "threshold.percentile")
        self.value, self.percentile = value, percentile
        self.high = None if value is None else float(value)

    def fitted_tails(self):
        return 0 if self.value is not None else 1

    def fit(self, calib_errors, val_errors=None, val_labels=None):
        self.check_calibration(len(calib_errors))
        if self.value is None:
            self.high = _percentile(calib_errors, self.percentile, "threshold.percentile")
        return self

    def score(self, errors):
        return np.asarray(errors, dtype=np.float64) - self.high

    def normal_band(self):
        return -math.inf, self.high

    def state(self):
        return {"name": "single", "high": self.high, "fitted_from": self._source()}

    @classmethod
    def from_state(cls, state):
        return SingleThreshold(value=_stored(state, "high"))

    def _source(self):
        return "value" if self.value is not None else f"p{self.percentile:g} of calibration"


@THRESHOLDS.register("dual")
class DualThreshold(ThresholdPolicy):
    """Anomalous below theta_low or above theta_high (the paper's Cholec80 rule).

    Smoke, defocus and blocked views smooth the image and can *lower* the
    reconstruction error, so a one-sided threshold misses them entirely.
    The score is the distance outside [low, high], normalised by the band width.
    """

    name = "dual"  # as registered: the error messages say threshold=<name>

    def __init__(self, low: float | None = None, high: float | None = None,
                 low_percentile: float = 1.0, high_percentile: float = 99.0):
        # checked here, when the config is built, not after training
        if low is None and high is None:
            lo = check_percentile(low_percentile, "threshold.low_percentile")
            hi = check_percentile(high_percentile, "threshold.high_percentile")
            if lo > hi:
                raise AnomalyzooError(f"low_percentile {lo:g} is above high_percentile {hi:g}",
                                      key="threshold.low_percentile")
        self.low_value, self.high_value = low, high
        self.low_percentile, self.high_percentile = low_percentile, high_percentile
        self.low = None if low is None else float(low)
        self.high = None if high is None else float(high)

    def fitted_tails(self):
        return (self.low_value is None) + (self.high_value is None)

    def fit(self, calib_errors, val_errors=None, val_labels=None):
        self.check_calibration(len(calib_errors))
        if self.low_value is None:
            self.low = _percentile(calib_errors, self.low_percentile, "threshold.low_percentile")
        if self.high_value is None:
            self.high = _percentile(calib_errors, self.high_percentile, "threshold.high_percentile")
        if self.low > self.high:
            raise AnomalyzooError(f"low threshold {self.low:g} is above high {self.high:g}",
                                  key="threshold")
        if self.low == self.high and self.low_value is None:
            raise AnomalyzooError(f"the calibration errors give a zero-width band "
                                  f"[{self.low:g}, {self.high:g}]: every frame would be flagged",
                                  key="threshold")
        return self

    def score(self, errors):
        e = np.asarray(errors, dtype=np.float64)
        width = max(self.high - self.low, 1e-12)
        return np.maximum(self.low - e, e - self.high) / width

    def normal_band(self):
        return self.low, self.high  # a one-sided percentile's low is -inf

    def state(self):
        return {"name": "dual", "low": self.low, "high": self.high,
                "low_percentile": None if self.low_value is not None else self.low_percentile,
                "high_percentile": None if self.high_value is not None else self.high_percentile}

    @classmethod
    def from_state(cls, state):
        low, high = _stored(state, "low"), _stored(state, "high")
        if low > high:
            raise AnomalyzooError(f"stored low {low:g} is above high {high:g}", key="threshold")
        return DualThreshold(low=low, high=high)


@THRESHOLDS.register("percentile")
class PercentileThreshold(DualThreshold):
    """theta = the n-th percentile of calibration errors; ``low: null`` for one-sided."""

    name = "percentile"  # as registered: the error messages say threshold=<name>

    def __init__(self, high: float = 99.0, low: float | None = None):
        super().__init__(low_percentile=low if low is not None else 0.0, high_percentile=high)
        self.one_sided = low is None

    def fitted_tails(self):
        return 1 if self.one_sided else 2

    def fit(self, calib_errors, val_errors=None, val_labels=None):
        super().fit(calib_errors)
        if self.one_sided:
            self.low = -np.inf
        return self

    def score(self, errors):
        if self.one_sided:
            return np.asarray(errors, dtype=np.float64) - self.high
        return super().score(errors)

    def state(self):
        return {"name": "percentile", "high": self.high,
                "low": None if self.one_sided else self.low,
                "high_percentile": self.high_percentile,
                "low_percentile": None if self.one_sided else self.low_percentile}

    @classmethod
    def from_state(cls, state):
        policy = PercentileThreshold(high=state["high_percentile"], low=state["low_percentile"])
        policy.high = _stored(state, "high")
        low = _stored(state, "low", optional=True)
        if low is not None and low > policy.high:
            raise AnomalyzooError(f"stored low {low:g} is above high {policy.high:g}", key="threshold")
        policy.low = -np.inf if low is None else low
        return policy


@THRESHOLDS.register("adaptive")
class AdaptiveBand(ThresholdPolicy):
    """A dual band around each video's own recent normal error (causal, stream-ready).

    Between-patient offsets of the error are what break a fixed band: a new patient's
    normal error may sit above a band fitted on other patients. Here a frame's error is
    compared with the median of the last ``window`` frames of the *same* video that were
    judged normal (the calibration median until ``warmup`` of them exist), in units of the
    within-video spread of the calibration errors. Frames judged anomalous never enter the
    history, so a long event does not become its own baseline. The z-band [z_low, z_high]
    is the calibration percentiles of the same causal z-scores. Only past frames of the
    video are used: no oracle. It assumes a video starts normal: its first ``warmup``
    frames enter the history whatever their score, so a stream that starts inside an
    anomaly takes it for that video's normal until the history rolls over.
    """

    name = "adaptive"  # as registered: the error messages say threshold=<name>

    sequential = True

    def __init__(self, window: int = 50, warmup: int = 10, low_percentile: float | None = 1.0,
                 high_percentile: float = 99.0):
        # bounded: the history is a deque of `window` frames (10**20 overflowed it)
        for key, value in (("threshold.window", window), ("threshold.warmup", warmup)):
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_WINDOW:
                raise AnomalyzooError(f"must be an integer in [1, {MAX_WINDOW}], got {value!r}",
                                      key=key)
        if warmup > window:
            raise AnomalyzooError(f"warmup {warmup} is longer than the window {window}",
                                  key="threshold.warmup")
        hi = check_percentile(high_percentile, "threshold.high_percentile")
        if low_percentile is not None and check_percentile(low_percentile,
                                                           "threshold.low_percentile") >= hi:
            raise AnomalyzooError(f"low_percentile {low_percentile:g} is not below "
                                  f"high_percentile {hi:g}", key="threshold.low_percentile")
        self.window, self.warmup = window, warmup
        self.low_percentile, self.high_percentile = low_percentile, high_percentile
        self.median = self.scale = self.z_low = self.z_high = None

    def fitted_tails(self):
        return 1 if self.low_percentile is None else 2

    def fit(self, calib_errors, val_errors=None, val_labels=None, calib_videos=None):
        e = np.asarray(calib_errors, dtype=np.float64)
        self.check_calibration(len(e))
        videos = np.zeros(len(e)) if calib_videos is None else np.asarray(calib_videos)
        self.median = float(np.median(e))
        # within-video robust spread: MAD around each video's own median, pooled
        resid = np.concatenate([e[videos == v] - np.median(e[videos == v])
                                for v in dict.fromkeys(videos.tolist())])
        self.scale = float(1.4826 * np.median(np.abs(resid))) or float(np.std(e)) or 1e-12
        self.z_low, self.z_high = -np.inf, np.inf  # every calibration frame enters the history
        z = np.concatenate([self._z_scores(e[videos == v]) for v in dict.fromkeys(videos.tolist())])
        self.z_high = float(np.percentile(z, self.high_percentile))
        self.z_low = (-np.inf if self.low_percentile is None
                      else float(np.percentile(z, self.low_percentile)))
        if not self.z_low < self.z_high:
            raise AnomalyzooError(f"the calibration errors give a zero-width band "
                                  f"[{self.z_low:g}, {self.z_high:g}]", key="threshold")
        return self

    def _z_scores(self, errors: np.ndarray) -> np.ndarray:
        z_of = self._stepper()
        return np.array([z_of(x)[0] for x in errors])

    def _stepper(self):
        history: deque[float] = deque(maxlen=self.window)
        width = (self.z_high - self.z_low) if np.isfinite(self.z_high - self.z_low) else 1.0

        def step(error: float) -> tuple[float, float]:
            base = float(np.median(history)) if len(history) >= self.warmup else self.median
            z = (float(error) - base) / self.scale
            score = max(z - self.z_high, self.z_low - z) / width
            # the video's first `warmup` frames always build its baseline (a stream starts
            # on a normal view); later, only frames judged normal extend it
            if score <= 0 or len(history) < self.warmup:
                history.append(float(error))
            return z, score

        return step

    def scorer(self):
        step = self._stepper()
        return lambda error: step(error)[1]

    def score(self, errors):
        """One video's errors in frame order (use ``score_videos`` for a test set)."""
        score = self.scorer()
        return np.array([score(e) for e in np.asarray(errors, dtype=np.float64)])

    def state(self):
        return {"name": "adaptive", "median": self.median, "scale": self.scale,
                "z_low": None if not np.isfinite(self.z_low) else self.z_low,
                "z_high": self.z_high, "window": self.window, "warmup": self.warmup,
                "low_percentile": self.low_percentile, "high_percentile": self.high_percentile}

    @classmethod
    def from_state(cls, state):
        # window and warmup as stored: __init__ refuses a float (int() would truncate 2.5)
        policy = AdaptiveBand(state["window"], state["warmup"],
                              state["low_percentile"], state["high_percentile"])
        policy.median = _stored(state, "median")
        policy.scale = _stored(state, "scale", positive=True)  # every z-score divides by it
        policy.z_high = _stored(state, "z_high")
        z_low = _stored(state, "z_low", optional=True)
        if z_low is not None and not z_low < policy.z_high:  # the band's width divides the score
            raise AnomalyzooError(f"stored z_low {z_low:g} is not below z_high {policy.z_high:g}",
                                  key="threshold.z_low")
        policy.z_low = -np.inf if z_low is None else z_low
        return policy


@THRESHOLDS.register("f1_optimal")
class F1OptimalThreshold(SingleThreshold):
    """ANALYSIS ONLY -- USES LABELS. theta maximising F1 on a labelled validation split.

    This is an upper bound for a single threshold, not a deployable policy:
    real deployments have no anomaly labels at calibration time.
    """

    uses_labels = True
    name = "f1_optimal"  # as registered

    def fitted_tails(self):
        return 0  # fitted on the labelled validation videos, not on calibration percentiles

    def __init__(self, val_videos: int = 1):
        super().__init__(value=None)
        self.val_videos = val_videos

    def fit(self, calib_errors, val_errors=None, val_labels=None):
        if val_errors is None or len(val_errors) == 0 or np.sum(val_labels) == 0:
            raise AnomalyzooError("f1_optimal needs a labelled validation split with anomalies "
                                  "(threshold.val_videos test videos are held out for it)",
                                  key="threshold.val_videos")
        e = np.asarray(val_errors, dtype=np.float64)
        y = np.asarray(val_labels, dtype=np.int64)
        order = np.argsort(-e)
        tp = np.cumsum(y[order])
        fp = np.cumsum(1 - y[order])
        f1 = 2 * tp / (tp + fp + y.sum())
        best = int(np.argmax(f1))
        # midpoint between the last flagged and the first unflagged error
        nxt = e[order[best + 1]] if best + 1 < len(e) else e[order[best]] - 1e-6
        self.high = float((e[order[best]] + nxt) / 2)
        return self

    def state(self):
        return {"name": "f1_optimal", "high": self.high, "uses_labels": True,
                "val_videos": self.val_videos}


def _grid(values, key: str) -> tuple[int, ...]:
    values = [values] if isinstance(values, int) else list(values)
    if not values or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in values):
        raise AnomalyzooError(f"must be a non-empty list of integers >= 1, got {values!r}", key=key)
    return tuple(sorted(set(values)))


@THRESHOLDS.register("budget")
class BudgetThreshold(ThresholdPolicy):
    """Anomalous above theta, with theta, open_frames and close_frames fitted together so that
    normal video raises at most ``budget_per_hour`` false alarms (anomalyzoo/decision/alarm_budget.py
    says how the rate is estimated: counted, or extrapolated from a GPD tail).

    For each (open_frames, close_frames) of the grid, the lowest theta within budget; of
    those, the lowest theta (the most sensitive detector), ties to the shorter persistence,
    then the shorter hysteresis. Detection delay grows by open_frames - 1 scored frames:
    the grid bounds it. Calibration normals only; one-sided (high errors).
    """

    name = "budget"  # as registered: the error messages say threshold=<name>
    timed = True

    def __init__(self, budget_per_hour: float = 2.0, open_frames=(1, 2, 3, 5),
                 close_frames=(1, 3, 5), tail_quantile: float = 0.98):
        b = budget_per_hour
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not 0 < b < math.inf:
            raise AnomalyzooError(f"must be a positive number of alarms per hour, got {b!r}",
                                  key="threshold.budget_per_hour")
        q = tail_quantile
        if isinstance(q, bool) or not isinstance(q, (int, float)) or not 0.5 <= q < 1:
            raise AnomalyzooError(f"must lie in [0.5, 1), got {q!r}", key="threshold.tail_quantile")
        self.budget, self.tail_quantile = float(b), float(q)
        self.open_grid = _grid(open_frames, "threshold.open_frames")
        self.close_grid = _grid(close_frames, "threshold.close_frames")
        self.high = self.open_frames = self.close_frames = self.rate_per_hour = None
        self.rate_interval: list[float] | None = None
        self.basis: dict = {}

    def fitted_tails(self):
        return 1

    def min_calibration_frames(self, floor: Fraction = MAX_FLOOR_FPR) -> int:
        # MIN_EXCEEDANCES peaks over the tail quantile, whatever the floor
        return math.ceil(alarm_budget.MIN_EXCEEDANCES / (1.0 - self.tail_quantile))

    def check_calibration(self, n_frames: int) -> str | None:
        need = self.min_calibration_frames()
        if n_frames < need:
            raise AnomalyzooError(
                f"the calibration split has {n_frames} frames; threshold=budget fits a tail to "
                f"the {alarm_budget.MIN_EXCEEDANCES} peaks over its {self.tail_quantile:g} "
                f"quantile and needs at least {need} (more data.calib_videos, a smaller "
                f"data.stride or a lower threshold.tail_quantile)", key="data.calib_videos")
        return None

    def fit(self, calib_errors, val_errors=None, val_labels=None, *, calib_videos=None,
            calib_frames=None, calib_fps=None):
        if calib_videos is None or calib_frames is None or calib_fps is None:
            raise AnomalyzooError("threshold=budget needs the calibration frames' videos, frame "
                                  "indices and fps (an alarm rate is per hour)", key="threshold")
        e = np.asarray(calib_errors, dtype=np.float64)
        self.check_calibration(len(e))
        videos, frames = np.asarray(calib_videos), np.asarray(calib_frames)
        fps = np.asarray(calib_fps, dtype=np.float64)
        seconds, order = 0.0, []
        for v in dict.fromkeys(videos.tolist()):  # each video in frame order, as streamed
            idx = np.flatnonzero(videos == v)
            idx = idx[np.argsort(frames[idx], kind="stable")]
            stride = float(np.median(np.diff(frames[idx]))) if len(idx) > 1 else 1.0
            seconds += len(idx) * stride / fps[idx[0]]  # each frame stands for its stride
            order.append(idx)
        order = np.concatenate(order)
        hours = seconds / 3600
        padded = alarm_budget.pad_videos(e[order], videos[order], max(self.close_grid))
        by_count = self.budget * hours >= alarm_budget.MIN_COUNTED
        candidates = [alarm_budget.counted(padded, hours, self.budget, k, c) if by_count else
                      alarm_budget.extrapolated(padded, hours, self.budget, self.tail_quantile, k, c)
                      for k in self.open_grid for c in self.close_grid]
        best = min(candidates, key=lambda c: (c.threshold, c.open_frames, c.close_frames))
        self.high, self.open_frames, self.close_frames = best.threshold, best.open_frames, best.close_frames
        self.rate_per_hour, self.rate_interval = best.rate_per_hour, list(best.rate_interval)
        self.basis = {"method": "counted" if by_count else "extrapolated",
                      "calibration_hours": hours, "frames": len(e),
                      "scored_fps": len(e) / seconds, **(best.tail or {}),
                      "candidates": [c.row() for c in candidates]}
        return self

    def fit_warnings(self):
        far = self.basis.get("expected_calibration_exceedances")
        if self.basis.get("method") == "extrapolated" and far is not None and far < alarm_budget.FAR:
            return [f"threshold=budget extrapolated its threshold far past the calibration's tail "
                    f"({far:.2g} calibration frames expected above it, from "
                    f"{self.basis['calibration_hours']:.2g} h): the estimated alarm rate leans on "
                    f"the GPD fit; more calibration video makes it firmer"]
        return []

    def hysteresis(self):
        return None if self.open_frames is None else (self.open_frames, self.close_frames)

    def score(self, errors):
        return np.asarray(errors, dtype=np.float64) - self.high

    def normal_band(self):
        return -math.inf, self.high

    def state(self):
        return {"name": "budget", "high": self.high, "open_frames": self.open_frames,
                "close_frames": self.close_frames, "budget_per_hour": self.budget,
                "rate_per_hour": self.rate_per_hour, "rate_interval": self.rate_interval,
                "tail_quantile": self.tail_quantile,
                "open_grid": list(self.open_grid), "close_grid": list(self.close_grid),
                "basis": self.basis}

    @classmethod
    def from_state(cls, state):
        policy = BudgetThreshold(state["budget_per_hour"], state["open_grid"],
                                 state["close_grid"], state["tail_quantile"])
        policy.high = _stored(state, "high")
        for key in ("open_frames", "close_frames"):
            value = state[key]
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise AnomalyzooError(f"stored {key} must be an integer >= 1, got {value!r}",
                                      key=f"threshold.{key}")
        policy.open_frames, policy.close_frames = state["open_frames"], state["close_frames"]
        if not isinstance(state["basis"], dict):
            raise AnomalyzooError("stored basis must be a mapping", key="threshold.basis")
        policy.basis = state["basis"]
        policy.rate_per_hour = _stored(state, "rate_per_hour")
        policy.rate_interval = [float(v) for v in state["rate_interval"]]
        return policy


# ------------------------------ a patient's own normal reference (threshold.adapt_reference_s)
# The threshold follows the shift of a new patient's normal errors, without labels. A
# threshold fitted on the calibration patients may flag most normal frames of a new patient,
# or almost none, when that patient's normal errors sit higher or lower (tissue, lighting,
# camera). The first ``reference_s`` seconds of each video are taken as that patient's normal:
#
# - during them the calibration threshold applies unchanged, so a stream can alarm from its
#   first frame, and their errors are kept;
# - from the first frame past them, every bound of the policy moves by
#   ``shift = median(reference errors) - median(calibration errors)``, for the rest of the video.
#
# The median keeps a few anomalous reference frames from moving the bounds much. An anomaly
# that fills most of the reference window moves them with it: that anomaly, and later ones of
# the same size, are then missed (docs/evaluation.md).
#
# Time is the video's own clock, native frame index / fps (as events are timed), counted from
# its first scored frame. ``video_scorer`` is the one place the rule lives: the offline
# evaluation (``score_as_streamed``) and the stream's Detector both score through it.

REFERENCE_KEY = "threshold.adapt_reference_s"
# the config key's and the stored state's fields (metrics.json, export.json); absent from the
# state when the rule is off
REFERENCE_S, CALIB_MEDIAN = "adapt_reference_s", "adapt_calib_median"


def check_reference_s(value, key: str = REFERENCE_KEY) -> float | None:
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
        return {REFERENCE_S: self.seconds, CALIB_MEDIAN: self.calib_median}

    @classmethod
    def from_state(cls, state: dict) -> "PatientReference | None":
        """The reference a stored policy state holds (None: the rule is off)."""
        if state.get(REFERENCE_S) is None:
            return None
        median = state.get(CALIB_MEDIAN)
        if isinstance(median, bool) or not isinstance(median, (int, float)) \
                or not math.isfinite(median):
            raise AnomalyzooError(f"stored {CALIB_MEDIAN} must be a finite number, got {median!r}",
                                  key=f"threshold.{CALIB_MEDIAN}")
        return cls(check_reference_s(state[REFERENCE_S], f"threshold.{REFERENCE_S}"), float(median))


def check_reference_policy(policy: ThresholdPolicy, seconds: float | None) -> None:
    """Refuse a reference for a sequential policy (threshold=adaptive): its own per-video
    baseline already follows the patient, and a step in its input at the reference's end
    would read as an anomaly."""
    if seconds is not None and policy.sequential:
        raise AnomalyzooError(f"threshold={policy.name} already follows each video's own normal "
                              f"error: {REFERENCE_KEY} must be null", key=REFERENCE_KEY)


def attach_reference(policy: ThresholdPolicy,
                     reference: PatientReference | None) -> ThresholdPolicy:
    """``policy`` deciding with ``reference`` (None: as fitted); -> the policy."""
    check_reference_policy(policy, None if reference is None else reference.seconds)
    policy.reference = reference
    return policy


def video_scorer(policy: ThresholdPolicy) -> Callable[[float, float], float]:
    """One video's scorer, fed ``(error, seconds)`` frame by frame in time order -> the
    policy's score (> 0 anomalous), with the bounds moved by the patient's shift after the
    reference window (``policy.reference``; None: ``policy.scorer()`` as it is). The one
    place the rule lives: ``score_as_streamed`` (task=test) and the stream's Detector call it."""
    score = policy.scorer()
    # a policy from a plugin that predates the key has no such attribute: off
    reference: PatientReference | None = getattr(policy, "reference", None)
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


def score_as_streamed(policy: ThresholdPolicy, errors: np.ndarray, videos: np.ndarray,
                      frames: np.ndarray, seconds: np.ndarray) -> np.ndarray:
    """A test set's scores, each video fed to its own ``video_scorer`` in frame order, as the
    stream feeds it; ``seconds``: each frame's time (native index / fps). Off: the policy's
    own ``score_videos``, unchanged."""
    if getattr(policy, "reference", None) is None:
        return policy.score_videos(errors, videos, frames)
    errors, seconds = np.asarray(errors, dtype=np.float64), np.asarray(seconds, dtype=np.float64)
    out = np.empty(len(errors), dtype=np.float64)
    for idx in each_video_in_order(videos, frames):
        score = video_scorer(policy)
        out[idx] = [score(e, t) for e, t in zip(errors[idx], seconds[idx])]
    return out


def _policy_class(name) -> type[ThresholdPolicy]:
    return THRESHOLDS.get(name, key="threshold.name")  # unknown: the list of policies


def build_threshold(cfg) -> ThresholdPolicy:
    """The policy ``cfg`` names, unfitted; ``adapt_reference_s`` is checked here, and joins
    the policy once it is fitted (``fit_reference``)."""
    params = {k: v for k, v in cfg.items() if k not in ("name", REFERENCE_S)}
    seconds = check_reference_s(cfg.get(REFERENCE_S))
    cls = _policy_class(cfg.name)
    try:
        policy = cls(**params)
    except TypeError as exc:
        raise AnomalyzooError(f"bad parameters for threshold '{cfg.name}': {exc}",
                              key="threshold") from None
    check_reference_policy(policy, seconds)  # before any work, not after training
    return policy


def fit_reference(policy: ThresholdPolicy, cfg, calib_errors) -> ThresholdPolicy:
    """The fitted ``policy`` with ``cfg.adapt_reference_s``'s reference set against the
    calibration errors (None: off)."""
    return attach_reference(policy, PatientReference.fit(cfg.get(REFERENCE_S), calib_errors))


def stored_state(policy: ThresholdPolicy) -> dict:
    """``policy.state()`` with its patient reference, when it has one: what metrics.json
    stores and ``policy_from_state`` restores."""
    state = policy.state()
    reference = getattr(policy, "reference", None)
    return state if reference is None else {**state, **reference.state()}


def policy_from_state(state: dict) -> ThresholdPolicy:
    """Rebuild a fitted policy from ``state()`` through the registry (export and streaming),
    so a plugin policy that defines ``from_state`` round-trips too."""
    name = state.get("name")
    cls = _policy_class(name)
    try:
        policy = cls.from_state(state)
    except (KeyError, TypeError, ValueError, NotImplementedError) as exc:
        raise AnomalyzooError(f"stored state of threshold policy '{name}' cannot be restored: "
                              f"{type(exc).__name__} {exc}", key="threshold") from None
    return attach_reference(policy, PatientReference.from_state(state))


# The key that deploys a threshold ``degenerate`` judges to flag every frame or none: fit and
# test only warn (the run's metrics stay meaningful), the stream refuses without it.
FORCE_DEGENERATE = "stream.allow_degenerate_threshold"


def degenerate(policy: ThresholdPolicy, calib_errors=None, calib_videos=None,
               calib_frames=None) -> str | None:
    """Why ``policy`` flags every frame or none, or None. First from its band alone (what an
    export, which holds no calibration errors, is judged by): a high bound <= 0 under errors
    that are >= 0, a zero-width band, a high bound no finite error crosses; then on the
    calibration normals, when given: every one of them flagged."""
    band = policy.normal_band()
    if band is not None:
        low, high = band
        if low <= 0 and not high < math.inf:  # NaN too: no comparison with it is true
            return f"flags no frame: no finite error is above its high bound {high!r}"
        if high <= 0:
            return (f"flags every frame with a non-zero error: its high bound {high:g} is <= 0, "
                    f"and per-frame errors are >= 0")
        if low == high:
            return (f"flags every frame whose error is not exactly {high:g}: its band "
                    f"[{low:g}, {high:g}] has zero width")
        if low > high:
            return f"flags every frame: its band [{low:g}, {high:g}] is empty (low > high)"
    if calib_errors is not None and len(calib_errors):
        e = np.asarray(calib_errors, dtype=np.float64)
        videos = np.zeros(len(e)) if calib_videos is None else calib_videos
        frames = np.arange(len(e)) if calib_frames is None else calib_frames
        if np.all(policy.score_videos(e, videos, frames) > 0):
            return (f"flags every frame: it flags all {len(e)} calibration frames, normal "
                    f"frames all of them")
    return None


def describe(state: dict) -> str:
    """A stored policy in one phrase for the log: its name and the bounds it holds."""
    numbers = [f"{k}={state[k]:.6g}" for k in ("low", "high", "median", "scale", "z_low", "z_high")
               if isinstance(state.get(k), (int, float)) and not isinstance(state.get(k), bool)]
    seconds = state.get(REFERENCE_S)
    adapted = ([f"(bounds move by each video's shift from calibration after its first "
                f"{seconds:g} s)"] if isinstance(seconds, (int, float)) else [])
    return " ".join([f"threshold={state.get('name')}", *numbers, *adapted])

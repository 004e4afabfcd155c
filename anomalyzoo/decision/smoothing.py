"""Temporal smoothing of the anomaly score (``stream.smoothing=<name>``).

Smoothing acts on the policy's score (> 0 = anomalous), so a smoothed frame
is flagged when the smoothed score crosses 0, for one- and two-sided
thresholds alike. ``none`` reproduces the test stage's per-frame labels exactly.
"""
from __future__ import annotations

from collections import deque

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import Registry

SMOOTHERS = Registry("smoothing")


@SMOOTHERS.register("none")
class NoSmoothing:
    def __init__(self, **_):
        pass

    def __call__(self, score: float) -> float:
        return score


@SMOOTHERS.register("moving_average")
class MovingAverage:
    """Mean of the last ``window`` scored frames."""

    def __init__(self, window: int = 5, **_):
        if int(window) < 1:
            raise AnomalyzooError(f"must be >= 1, got {window}", key="stream.window")
        self.values: deque[float] = deque(maxlen=int(window))

    def __call__(self, score: float) -> float:
        self.values.append(score)
        return sum(self.values) / len(self.values)


@SMOOTHERS.register("exponential")
class Exponential:
    """s_t = alpha * score_t + (1 - alpha) * s_{t-1}; larger alpha follows faster."""

    def __init__(self, alpha: float = 0.3, **_):
        if not 0.0 < float(alpha) <= 1.0:
            raise AnomalyzooError(f"must be in (0, 1], got {alpha}", key="stream.alpha")
        self.alpha, self.value = float(alpha), None

    def __call__(self, score: float) -> float:
        self.value = score if self.value is None else self.alpha * score + (1 - self.alpha) * self.value
        return self.value


def build_smoother(name: str, window: int, alpha: float):
    return SMOOTHERS.get(name)(window=window, alpha=alpha)

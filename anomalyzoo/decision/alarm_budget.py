"""How often normal video raises an alarm at a threshold u: what ``threshold=budget``
(thresholds.BudgetThreshold) fits its threshold and hysteresis by.

An alarm is an event of ``decision/events.py``: it opens after ``open_frames`` consecutive
anomalous frames and closes after ``close_frames`` normal ones. The rate of events at u, per hour of normal video, is estimated one of two ways:

- **counted**, when the calibration is long enough to expect at least ``MIN_COUNTED``
  alarms at budget (budget x calibration hours): the events a tracker raises on the
  calibration videos at u, over the calibration hours. Nothing is modelled.
- **extrapolated** (SPOT, Siffer et al. KDD 2017), otherwise, which is the usual case:
  minutes of calibration against an hourly budget. An event opens at frame i exactly when
  the running minimum m_i = min(e_{i-k+1} .. e_i) of the last k = open_frames errors
  exceeds u, so persistence is handled without assuming frames independent: a generalised
  Pareto distribution (shape gamma, scale sigma, maximum likelihood) is fitted to the N_t
  exceedances of m over its ``tail_quantile`` t, and m exceeds u > t with probability
  p(u) = (N_t / n) (1 + gamma (u - t) / sigma)^(-1 / gamma). Exceedances of m still come
  in clusters, which one event covers (and close_frames merges nearby ones), so the event
  rate per frame is p(u) rho, rho = events per exceedance of m (<= 1; the extremal index
  of m when close_frames = 1). rho is measured by the tracker on the calibration at levels
  from t up to the highest that still holds ``MIN_EVENTS`` events, and the largest value
  is kept. The approximation is that rho does not grow past the highest measured level.
  The threshold for a budget B is SPOT's quantile for the per-frame probability
  q = B h / (n rho), h the calibration hours: u = t + (sigma / gamma)((q n / N_t)^(-gamma) - 1),
  never below t, where the fit says nothing. Where the clusters keep shrinking as the
  level rises (a Gaussian AR(1) tends to independence) the rate is under-estimated past
  the measured range; the 95 % interval (delta method on the GPD fit, its variance scaled
  by the mean cluster size of the exceedances over t, plus the binomial and Poisson
  noise of N_t and rho) says how far the extrapolation can be trusted.

The rate is per hour of *scored* video: calibration hours are each video's frames x its
stride / its source fps, so the fitted hysteresis holds for the run's stride and for a
stream at ``stream.smoothing=none``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from anomalyzoo.errors import AnomalyzooError

MIN_EXCEEDANCES = 30  # a GPD fitted to fewer peaks gives a shape too loose to extrapolate with
MIN_EVENTS = 10       # events at a level for its events per exceedance to count
MIN_COUNTED = 10      # expected alarms in calibration at budget above which they are counted
MIN_SHAPE = -0.5      # the GPD likelihood is irregular below, and unbounded below -1
FAR = 0.01            # warn when q n < FAR: the threshold lies 100x past the calibration's tail
_LEVELS = 256         # tail fractions scanned by the counted estimate


@dataclass(frozen=True)
class Tail:
    """A generalised Pareto tail over ``threshold``: N_t = ``exceedances`` of ``frames``,
    ``clusters`` of them separated by a frame below (the extremal index is their ratio)."""

    threshold: float
    shape: float
    scale: float
    exceedances: int
    frames: int
    clusters: int

    def survival(self, u: float) -> float:
        """P(error > u) for u >= threshold."""
        z = max(float(u) - self.threshold, 0.0) / self.scale
        rate = self.exceedances / self.frames
        if abs(self.shape) < 1e-9:
            return rate * math.exp(-z)
        base = 1.0 + self.shape * z
        return rate * base ** (-1.0 / self.shape) if base > 0 else 0.0

    def quantile(self, q: float) -> float:
        """The error a frame exceeds with probability q (q below N_t / n)."""
        ratio = q * self.frames / self.exceedances
        if abs(self.shape) < 1e-9:
            return self.threshold - self.scale * math.log(ratio)
        return self.threshold + self.scale / self.shape * (ratio ** -self.shape - 1.0)

    def log_survival_var(self, u: float) -> float:
        """Variance of log survival(u): the delta method on the GPD's inverse Fisher
        information, (1 + g) [[1 + g, -1], [-1, 2]] / N for (shape, scale / sigma), plus
        N_t's binomial noise; both scaled by N_t / clusters, the cluster size (clustered
        exceedances carry less information than as many independent ones)."""
        g, z = self.shape, max(float(u) - self.threshold, 0.0) / self.scale
        w = 1.0 + g * z
        if abs(g) < 1e-6:
            d_shape, d_scale = z * z / 2, z
        else:
            d_shape, d_scale = math.log(w) / g ** 2 - z / (g * w), z / w
        one = 1.0 + g
        fisher = one * (one * d_shape ** 2 - 2 * d_shape * d_scale + 2 * d_scale ** 2)
        return (fisher + 1.0) / self.clusters
def _profile(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grimshaw's reduction of the GPD likelihood to x = gamma / sigma: for each x the best
    gamma is mean(log(1 + x y)), and -> (log-likelihood, gamma) at each x (x != 0)."""
    s = np.log1p(np.outer(x, y)).sum(1)
    n = len(y)
    gamma = s / n
    return -n * np.log(s / (n * x)) - s - n, gamma


def fit_gpd(excesses) -> tuple[float, float]:
    """Maximum-likelihood (shape, scale) of a generalised Pareto distribution to excesses > 0,
    shape >= MIN_SHAPE: a grid over Grimshaw's x, refined by golden section."""
    y = np.asarray(excesses, dtype=np.float64)
    mean, top = float(y.mean()), float(y.max())
    exponential = -len(y) * math.log(mean) - len(y)  # shape 0: the x -> 0 limit
    xs = np.r_[-(1.0 - np.logspace(-6, 0, 120, endpoint=False)[::-1]) / top,
               np.logspace(-6, 4, 200) / mean]
    ll, gamma = _profile(xs, y)
    ll = np.where(gamma >= MIN_SHAPE, ll, -np.inf)
    i = int(np.argmax(ll))
    if not ll[i] > exponential:
        return 0.0, mean
    lo, hi = xs[max(i - 1, 0)], xs[min(i + 1, len(xs) - 1)]
    if lo < 0 < hi:  # the bracket straddles x = 0, where the profile is only a limit
        lo, hi = (lo, -1e-12 * abs(lo)) if xs[i] < 0 else (1e-12 * hi, hi)
    golden = (math.sqrt(5) - 1) / 2
    for _ in range(60):
        a, b = hi - golden * (hi - lo), lo + golden * (hi - lo)
        (la, lb), (ga, gb) = _profile(np.array([a, b]), y)
        la, lb = (v if g >= MIN_SHAPE else -np.inf for v, g in ((la, ga), (lb, gb)))
        lo, hi = (lo, b) if la >= lb else (a, hi)
    x = (lo + hi) / 2
    (best,), (shape,) = _profile(np.array([x]), y)
    if not best >= ll[i]:
        x, shape = xs[i], gamma[i]
    return float(shape), float(shape / x)


def fit_tail(errors, quantile: float) -> Tail:
    """The GPD tail of the finite ``errors`` (NaN marks a gap between videos)."""
    e = np.asarray(errors, dtype=np.float64)
    finite = e[np.isfinite(e)]
    t = float(np.quantile(finite, quantile))
    excess = finite[finite > t] - t
    if len(excess) < MIN_EXCEEDANCES:
        raise AnomalyzooError(
            f"the calibration errors have {len(excess)} exceedances over their "
            f"{quantile:g} quantile; the tail fit needs {MIN_EXCEEDANCES} (more "
            f"data.calib_videos, a smaller data.stride or a lower threshold.tail_quantile)",
            key="data.calib_videos")
    shape, scale = fit_gpd(excess)
    return Tail(t, shape, scale, len(excess), len(finite), count_events(e > t, 1, 1))


def pad_videos(errors: np.ndarray, videos: np.ndarray, gap: int) -> np.ndarray:
    """The videos' errors in one array, ``gap`` NaN frames between videos (never an
    exceedance), so an event never runs from one video into the next."""
    parts = []
    for v in dict.fromkeys(videos.tolist()):
        parts += [errors[videos == v], np.full(gap, np.nan)]
    return np.concatenate(parts)


def count_events(anomalous: np.ndarray, open_frames: int, close_frames: int) -> int:
    """The events ``decision.events.EventTracker`` raises on a 0/1 sequence, counted without
    stepping it: runs of anomalous frames split by ``close_frames`` or more normal ones form
    one chain each, and a chain is one event when one of its runs has ``open_frames``."""
    d = np.diff(np.r_[0, np.asarray(anomalous, dtype=np.int8), 0])
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    if not len(starts):
        return 0
    chain = np.cumsum(np.r_[0, starts[1:] - ends[:-1] >= close_frames])
    return int(len(np.unique(chain[ends - starts >= open_frames])))


def running_min(padded: np.ndarray, k: int) -> np.ndarray:
    """m_i = min of the k errors ending at frame i (NaN where they cross a gap or the start):
    an event opens at i exactly when m_i exceeds the threshold."""
    out = np.full(len(padded), np.nan)
    if len(padded) >= k:
        out[k - 1:] = np.lib.stride_tricks.sliding_window_view(padded, k).min(1)
    return out


def poisson_interval(count: int, level: float = 0.95) -> tuple[float, float]:
    """Garwood's exact interval for a Poisson mean from ``count`` events: the chi-square
    quantiles chi2((1 - level) / 2, 2 count) / 2 and chi2((1 + level) / 2, 2 count + 2) / 2,
    found as the means at which the regularized incomplete gamma function (torch.special:
    P(a, x) = P(Poisson(x) >= a) for whole a) reaches the tail probability."""
    tail = (1.0 - level) / 2
    lower = 0.0 if count == 0 else _solve(lambda mu: float(torch.special.gammainc(
        torch.tensor(float(count), dtype=torch.float64), mu)) - tail, count)
    upper = _solve(lambda mu: float(torch.special.gammainc(
        torch.tensor(count + 1.0, dtype=torch.float64), mu)) - (1.0 - tail), count + 1)
    return lower, upper


def _solve(f, scale: int) -> float:
    """The root of an increasing f on (0, hi) by bisection: to float64 resolution."""
    lo, hi = 0.0, 10.0 + 4.0 * scale
    while f(torch.tensor(hi, dtype=torch.float64)) < 0:
        hi *= 2
    for _ in range(200):
        mid = (lo + hi) / 2
        if f(torch.tensor(mid, dtype=torch.float64)) < 0:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return (lo + hi) / 2


@dataclass(frozen=True)
class Candidate:
    open_frames: int
    close_frames: int
    threshold: float
    rate_per_hour: float         # estimated false alarms per hour of normal video at threshold
    rate_interval: tuple[float, float]  # its 95 % interval
    events_per_exceedance: float | None = None  # rho (extrapolated only)
    tail: dict | None = None     # the GPD fit of the running minimum (extrapolated only)

    def row(self) -> dict:
        row = {k: v for k, v in self.__dict__.items() if v is not None}
        row["rate_interval"] = list(self.rate_interval)
        return row


def counted(padded: np.ndarray, hours: float, budget: float, k: int, c: int) -> Candidate:
    """The lowest calibration order statistic u at which the events counted at u and at every
    higher level scanned stay within ``budget x hours``."""
    top = np.sort(padded[np.isfinite(padded)])[::-1]
    allowed = budget * hours
    levels = np.unique(np.geomspace(1, len(top) // 2, _LEVELS).astype(int))
    best = (float(top[0]), 0)
    for i in levels:  # tail fractions from the top: the threshold falls
        u = float(top[i])
        events = count_events(padded > u, k, c)
        if events > allowed:
            break
        best = (u, events)
    lo, hi = poisson_interval(best[1])
    return Candidate(k, c, best[0], best[1] / hours, (lo / hours, hi / hours))


def events_per_exceedance(padded: np.ndarray, m: np.ndarray, tail: Tail, k: int, c: int) -> float:
    """rho: the largest events / exceedances of m over levels from the tail threshold up to
    the highest that holds MIN_EVENTS events; at the tail threshold at least one event."""
    top = np.sort(m[np.isfinite(m)])[::-1]
    rho = max(count_events(padded > tail.threshold, k, c), 1) / tail.exceedances
    for n_over in np.unique(np.geomspace(1, tail.exceedances, 24).astype(int))[::-1]:
        u = float(top[n_over])  # the level rises: about n_over exceedances of m above it
        over, events = int((m > u).sum()), count_events(padded > u, k, c)
        if events < MIN_EVENTS or not over:
            break
        rho = max(rho, events / over)
    return min(rho, 1.0)


def extrapolated(padded: np.ndarray, hours: float, budget: float, quantile: float, k: int,
                 c: int) -> Candidate:
    m = running_min(padded, k)
    tail = fit_tail(m, quantile)
    rho = events_per_exceedance(padded, m, tail, k, c)
    q = budget * hours / (tail.frames * rho)
    u = tail.threshold if q >= tail.exceedances / tail.frames else tail.quantile(q)
    rate = tail.survival(u) * rho * tail.frames / hours
    events_seen = max(round(rho * tail.exceedances), 1)
    spread = 1.96 * math.sqrt(tail.log_survival_var(u) + 1.0 / events_seen)
    fit = {"tail_threshold": tail.threshold, "exceedances": tail.exceedances,
           "gpd_shape": tail.shape, "gpd_scale": tail.scale,
           "extremal_index": tail.clusters / tail.exceedances,  # runs estimator, of m over t
           # q n: calibration frames the fitted tail puts above the threshold
           "expected_calibration_exceedances": tail.survival(u) * tail.frames}
    return Candidate(k, c, float(u), float(rate),
                     (rate * math.exp(-spread), rate * math.exp(spread)), float(rho), fit)

"""threshold=budget: the GPD tail, the alarm rate it promises on correlated normal video, its
refusals and stored state, Garwood's interval, and the same events offline and streamed."""
import json
import math

import numpy as np
import pytest
from omegaconf import OmegaConf

from anomalyzoo.decision import alarm_budget as ab
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.evaluate import evaluate
from anomalyzoo.report.events_eval import event_metrics, false_alarm_summary, video_alarms
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.decision.detector import Detector, hysteresis
from anomalyzoo.decision.events import EventTracker
from anomalyzoo.decision.smoothing import build_smoother
from anomalyzoo.decision.thresholds import BudgetThreshold, build_threshold, policy_from_state

FPS, STRIDE = 25.0, 2  # 12.5 scored frames per second


def ar1(videos: int, frames: int, phi: float, seed: int) -> np.ndarray:
    """[videos, frames] lognormal errors of a Gaussian AR(1): correlated like a video's."""
    rng = np.random.default_rng(seed)
    x = np.empty((videos, frames))
    x[:, 0] = rng.standard_normal(videos)
    eps = rng.standard_normal((videos, frames)) * math.sqrt(1 - phi ** 2)
    for t in range(1, frames):
        x[:, t] = phi * x[:, t - 1] + eps[:, t]
    return 20 * np.exp(0.25 * x)


def fit(errors: np.ndarray, **kw) -> BudgetThreshold:
    v, n = errors.shape
    return BudgetThreshold(**kw).fit(
        errors.ravel(), calib_videos=np.repeat([f"c{i}" for i in range(v)], n),
        calib_frames=np.tile(np.arange(n) * STRIDE, v), calib_fps=np.full(v * n, FPS))


def tail_log_p_sd(shape: float, m: float, n: int, survival) -> float:
    """The delta method on the GPD's inverse Fisher information (1 + g)[[1 + g, -1], [-1, 2]]
    / n: the sd of the log true exceedance probability at the quantile fitted for q = 1 / m of
    the tail, by numeric derivatives of ``survival(quantile(shape, log scale))``."""
    def log_p(g, log_s):
        z = math.exp(log_s) * (math.log(m) if abs(g) < 1e-9 else (m ** g - 1) / g)
        return math.log(survival(z))
    h = 1e-5
    grad = np.array([(log_p(shape + h, 0) - log_p(shape - h, 0)) / (2 * h),
                     (log_p(shape, h) - log_p(shape, -h)) / (2 * h)])
    cov = (1 + shape) * np.array([[1 + shape, -1], [-1, 2]]) / n
    return float(math.sqrt(grad @ cov @ grad + 1 / n))  # + 1 / n: N_t's own noise


@pytest.mark.parametrize("shape", [0.0, 0.5])  # exponential, Pareto with tail index 2
def test_the_gpd_fit_recovers_a_known_tail(shape):
    rng = np.random.default_rng(3)
    u = rng.random(20_000)
    x = -np.log(u) if shape == 0 else u ** -shape  # P(X > x) = e^-x, or x^-2
    tail = ab.fit_tail(x, 0.98)
    assert tail.shape == pytest.approx(shape, abs=4 * (1 + shape) / math.sqrt(tail.exceedances))
    q = 1e-3  # 20 x past the tail threshold's 2 %
    true = (lambda z: math.exp(-z)) if shape == 0 else (lambda z: z ** -(1 / shape))
    ratio = math.log(true(tail.quantile(q)) / q)
    # 3 sd of the estimate, the sd from the fit's asymptotic covariance (in the tail's own
    # units: the excess of X over t is GPD(shape, scale) with scale 1 or t / 2)
    scale = 1.0 if shape == 0 else tail.threshold * shape
    sd = tail_log_p_sd(shape, 0.02 / q, tail.exceedances,
                       lambda z: true(tail.threshold + scale * z) / true(tail.threshold))
    assert abs(ratio) < 3 * sd, (ratio, sd)


def test_event_counts_match_the_stream_tracker():
    rng = np.random.default_rng(1)
    for _ in range(200):
        flags = rng.random(rng.integers(1, 50)) < rng.random()
        k, c = (int(v) for v in rng.integers(1, 5, 2))
        tracker, events = EventTracker(k, c), 0
        for i, flag in enumerate(flags):
            events += tracker.update(i, 0.0, int(flag), 0.0) is not None
        events += tracker.finish() is not None
        assert ab.count_events(flags, k, c) == events


def test_garwood_interval_on_known_values():
    lo, hi = ab.poisson_interval(0)
    assert lo == 0 and hi == pytest.approx(3.68888, abs=1e-4)  # -ln(0.025)
    assert ab.poisson_interval(10) == pytest.approx((4.795389, 18.390356), abs=1e-5)

    def poisson_cdf(k, mu):  # the reference: a Poisson sum, not an incomplete gamma
        return sum(math.exp(-mu) * mu ** j / math.factorial(j) for j in range(k + 1))
    for k in (1, 3, 25):
        lo, hi = ab.poisson_interval(k)
        assert 1 - poisson_cdf(k - 1, lo) == pytest.approx(0.025, abs=1e-9)
        assert poisson_cdf(k, hi) == pytest.approx(0.025, abs=1e-9)


def test_the_budget_is_kept_on_long_correlated_normal_video():
    calib = ar1(3, 45_000, 0.9, 0)  # 3 h of calibration: 6 alarms at budget, so extrapolated
    policy = fit(calib, budget_per_hour=2.0)
    state = policy.state()
    assert state["basis"]["method"] == "extrapolated"
    assert state["basis"]["calibration_hours"] == pytest.approx(3.0)
    assert state["rate_per_hour"] == pytest.approx(2.0)
    normal = ar1(600, 7500, 0.9, 99)  # 100 h of fresh normal video, 600 clips
    flags = np.c_[normal > policy.high, np.zeros((600, max(policy.hysteresis())), bool)]
    alarms = ab.count_events(flags.ravel(), *policy.hysteresis())
    hours = normal.size / (FPS / STRIDE) / 3600
    lo, hi = state["rate_interval"]
    measured_lo, _ = ab.poisson_interval(alarms)
    assert measured_lo / hours <= hi and alarms / hours <= hi, (alarms / hours, lo, hi)
    assert alarms / hours >= lo  # honest both ways: not bought by a needlessly high threshold


def test_long_calibration_counts_its_alarms():
    policy = fit(ar1(2, 45_000, 0.9, 5), budget_per_hour=4.0)  # 2 h x 4 / h = 8 ... below 10
    assert policy.basis["method"] == "extrapolated"
    policy = fit(ar1(2, 45_000, 0.9, 5), budget_per_hour=6.0)  # 12 alarms: counted
    assert policy.basis["method"] == "counted" and policy.rate_per_hour <= 6.0


def test_too_short_a_calibration_is_refused_naming_the_key():
    policy = BudgetThreshold()
    assert policy.min_calibration_frames() == 1500
    with pytest.raises(AnomalyzooError, match="needs at least 1500") as err:
        fit(ar1(1, 1499, 0.5, 0))
    assert err.value.key == "data.calib_videos"
    with pytest.raises(AnomalyzooError) as err:
        BudgetThreshold(budget_per_hour=0)
    assert err.value.key == "threshold.budget_per_hour"
    with pytest.raises(AnomalyzooError) as err:
        BudgetThreshold(open_frames=[0, 2])
    assert err.value.key == "threshold.open_frames"


def test_the_state_round_trips_and_names_its_basis():
    policy = fit(ar1(2, 3000, 0.8, 2))
    state = json.loads(json.dumps(policy.state(), allow_nan=False))
    restored = policy_from_state(state)
    assert restored.state() == state and restored.hysteresis() == policy.hysteresis()
    for key in ("calibration_hours", "exceedances", "gpd_shape", "extremal_index", "candidates"):
        assert key in state["basis"]
    assert state["open_frames"] in state["open_grid"] and state["budget_per_hour"] == 2.0
    with pytest.raises(AnomalyzooError):
        policy_from_state({**state, "open_frames": 0})
    cfg = OmegaConf.load("conf/threshold/budget.yaml")
    assert build_threshold(cfg).open_grid == (1, 2, 3, 5)


def test_offline_event_scoring_and_the_stream_raise_the_same_alarms():
    calib = ar1(2, 3000, 0.8, 4)
    test = ar1(2, 3000, 0.8, 6)
    test[0, 500:560] += 40  # an anomaly in the first test video
    n = test.shape[1]
    cal_meta = {"videos": np.repeat(["c0", "c1"], n), "frames": np.tile(np.arange(n) * STRIDE, 2),
                "fps": np.full(2 * n, FPS)}
    types = np.full(test.shape, "normal", dtype=object)
    types[0, 500:560] = "bleeding"
    arrays = {"calib/rmse": calib.ravel(), "calib/labels": np.zeros(2 * n, np.int64),
              "calib/types": np.full(2 * n, "normal"), **{f"calib/{k}": v for k, v in cal_meta.items()},
              "test/rmse": test.ravel(), "test/labels": (types != "normal").astype(np.int64).ravel(),
              "test/types": types.astype(str).ravel(), "test/videos": np.repeat(["t0", "t1"], n),
              "test/frames": np.tile(np.arange(n) * STRIDE, 2), "test/fps": np.full(2 * n, FPS)}
    cfg = OmegaConf.create({"score": {"name": "rmse"}, "threshold": {"name": "budget"},
                            "stream": {"open_frames": 1, "close_frames": 1},
                            "bootstrap": {"resamples": 0}})
    result = evaluate(cfg, ErrorStore(arrays))
    policy = policy_from_state(result.metrics["threshold"])
    events = result.metrics["events"]
    assert (events["open_frames"], events["close_frames"]) == policy.hysteresis() != (1, 1)
    assert events["hysteresis_from"] == "threshold=budget"
    assert events["estimated_rate_per_hour"] == result.metrics["threshold"]["rate_per_hour"]
    assert events["detected"] == 1 and len(events["false_alarms_per_hour_ci"]) == 2
    for v in ("t0", "t1"):
        sel = result.videos == v
        frames, errors = result.frames[sel], result.errors[sel]
        offline, _ = video_alarms(frames, frames / FPS, result.predictions[sel],
                                  result.scores[sel], events["open_frames"],
                                  events["close_frames"])
        # the stream's detector, built as task=stream builds it (stream.* says 1 / 1)
        det = Detector(policy, build_smoother("none", 1, 0.3),
                       EventTracker(*hysteresis(policy, 1, 1)))
        streamed = [s.closed for f, e in zip(frames, errors)
                    if (s := det.step(int(f), f / FPS, float(e))).closed is not None]
        last = det.finish()
        streamed += [last] if last is not None else []
        assert [(e.start_frame, e.end_frame, e.frames) for e in streamed] == \
            [(e.start_frame, e.end_frame, e.frames) for e in offline]


def test_the_summary_shows_false_alarms_once_the_test_set_can_say_something():
    labels = np.zeros(3000, np.int64)
    preds = np.zeros(3000, np.int64)
    preds[[100, 101, 900]] = 1
    ev = event_metrics(np.full(3000, "v"), np.arange(3000) * 2, np.full(3000, "normal"), labels,
                       preds, preds.astype(float), np.full(3000, FPS), 1, 1)
    hours = 3000 * 2 / FPS / 3600  # 4 minutes of normal video
    assert ev["false_alarms"] == 2 and ev["false_alarms_per_hour"] == pytest.approx(2 / hours)
    lo, hi = ab.poisson_interval(2)
    assert ev["false_alarms_per_hour_ci"] == pytest.approx([lo / hours, hi / hours])
    assert false_alarm_summary(ev).startswith(f" fa/h={2 / hours:.2f} [")
    ev["estimated_rate_per_hour"], ev["estimated_budget_per_hour"] = 2.0, 2.0
    assert false_alarm_summary(ev).endswith("(est 2.00, budget 2)")
    short = event_metrics(np.full(30, "v"), np.arange(30), np.full(30, "normal"),
                          labels[:30], preds[:30], preds[:30].astype(float), None, 1, 1)
    assert false_alarm_summary(short) == ""

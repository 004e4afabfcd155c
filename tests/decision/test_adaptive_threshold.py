"""threshold.adapt_reference_s (anomalyzoo/decision/thresholds.py PatientReference): each video's first
seconds are its patient's normal reference; after them the bounds move by median(reference) -
median(calibration).

Generated errors only: calibration normals N(10, 1), test videos at 25 fps.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import check_ranges
from anomalyzoo.report.evaluate import evaluate
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.decision.detector import Detector
from anomalyzoo.decision.events import EventTracker
from anomalyzoo.decision.smoothing import NoSmoothing
from anomalyzoo.decision.thresholds import (build_threshold, fit_reference, policy_from_state,
                                   score_as_streamed, stored_state)

CONF = Path(__file__).resolve().parents[2] / "conf" / "threshold"
FPS, SECONDS, REFERENCE_S = 25.0, 60, 10.0
N = int(FPS * SECONDS)
FRAMES = np.arange(N)
AFTER = FRAMES / FPS >= REFERENCE_S  # frames past the reference window
CALIB = np.random.default_rng(0).normal(10.0, 1.0, 4000)


def _fitted(name: str = "single", reference_s=REFERENCE_S):
    cfg = OmegaConf.merge(OmegaConf.load(CONF / f"{name}.yaml"),
                          {"adapt_reference_s": reference_s})
    policy = build_threshold(cfg).fit(CALIB)
    return fit_reference(policy, cfg, CALIB)


def _scores(policy, errors: np.ndarray) -> np.ndarray:
    """One video of N frames at FPS, scored as task=test scores it."""
    return score_as_streamed(policy, errors, np.zeros(N), FRAMES, FRAMES / FPS)


def _flags(policy, errors: np.ndarray) -> np.ndarray:
    return _scores(policy, errors) > 0


def _patient(seed: int, offset: float = 0.0) -> np.ndarray:
    return np.random.default_rng(seed).normal(10.0 + offset, 1.0, N)


@pytest.mark.parametrize("name", ["single", "dual"])
def test_a_shifted_patient_is_flagged_at_about_the_calibration_rate(name):
    errors = _patient(1, offset=4.0)  # a new patient's normal errors 4 sd above calibration's
    fixed, adapted = _flags(_fitted(name, None), errors), _flags(_fitted(name), errors)
    assert fixed[AFTER].mean() > 0.85          # the calibration band flags most normal frames
    assert adapted[AFTER].mean() < 0.04        # ~1 % above (+ ~1 % below for dual) after it
    assert np.array_equal(adapted[~AFTER], fixed[~AFTER])  # the reference: calibration's band
    policy = _fitted(name)
    scores = _scores(policy, errors)
    # above the band's middle a score is (error - shift - high) / width, for both policies
    upper = AFTER & (errors > np.median(errors[AFTER]) + 0.5)
    width = policy.high - policy.low if name == "dual" else 1.0
    shift = errors[upper] - policy.high - scores[upper] * width
    assert np.allclose(shift, shift[0]) and abs(shift[0] - 4.0) < 0.2  # the bounds moved by ~4
    if name == "dual":  # the low bound moved too: a frame 4 below the patient's normal is flagged
        assert _scores(policy, np.r_[errors[:-1], 10.0])[-1] > 0 > policy.score(np.array([10.0]))[0]


def test_an_anomaly_filling_the_reference_raises_the_threshold_and_is_missed():
    errors = _patient(2)
    start = FRAMES / FPS < 15.0
    errors[start] += 6.0                       # an anomaly from the first frame to 15 s
    later = (FRAMES / FPS >= 30) & (FRAMES / FPS < 35)
    errors[later] += 6.0                       # and one of the same size later
    fixed, adapted = _flags(_fitted("single", None), errors), _flags(_fitted(), errors)
    assert fixed[start].mean() > 0.99 and fixed[later].mean() > 0.99
    assert adapted[~AFTER].all()               # inside the reference: still caught
    assert adapted[start & AFTER].mean() < 0.02  # its rest, past the reference: missed
    assert adapted[later].mean() < 0.02          # and the later anomaly: missed
    policy = _fitted()
    score = _scores(policy, errors)
    assert abs((errors - score)[AFTER][0] - policy.high - 6.0) < 0.2  # the bound rose by ~6


def test_a_few_anomalous_reference_frames_barely_move_the_threshold():
    errors = _patient(3)
    errors[np.arange(0, int(REFERENCE_S * FPS), 20)] = 40.0  # 5 % of the reference, far out
    errors[(FRAMES / FPS >= 30) & (FRAMES / FPS < 35)] += 6.0
    policy = _fitted()
    score = _scores(policy, errors)
    shift = (errors - score)[AFTER][0] - policy.high
    assert abs(shift) < 0.2                    # the median barely moves (the mean moved ~1.5)
    later = (FRAMES / FPS >= 30) & (FRAMES / FPS < 35)
    assert (score[later] > 0).mean() > 0.99


def _store(errors_by_video: dict[str, np.ndarray]) -> ErrorStore:
    videos = np.concatenate([[v] * len(e) for v, e in errors_by_video.items()])
    errors = np.concatenate(list(errors_by_video.values()))
    frames = np.concatenate([np.arange(len(e)) for e in errors_by_video.values()])
    labels = (errors > 14).astype(np.int64)
    n = len(CALIB)
    return ErrorStore({
        "calib/rmse": CALIB, "calib/labels": np.zeros(n, np.int64),
        "calib/types": np.full(n, "normal"), "calib/videos": np.repeat(["c0", "c1"], n // 2),
        "calib/frames": np.tile(np.arange(n // 2), 2), "calib/fps": np.full(n, FPS),
        "test/rmse": errors, "test/labels": labels,
        "test/types": np.where(labels == 1, "bleeding", "normal"), "test/videos": videos,
        "test/frames": frames, "test/fps": np.full(len(errors), FPS)})


def _eval_cfg(threshold: dict):
    return OmegaConf.create({"score": {"name": "rmse"}, "threshold": threshold,
                             "stream": {"open_frames": 1, "close_frames": 1},
                             "bootstrap": {"resamples": 0}})


def test_the_stream_flags_each_frame_as_the_offline_evaluation_does():
    late = _patient(5, offset=-2.0)
    late[900:950] += 9.0
    store = _store({"t0": _patient(4, offset=3.0), "t1": late})
    result = evaluate(_eval_cfg({"name": "dual", "adapt_reference_s": REFERENCE_S}), store)
    assert result.metrics["threshold"]["adapt_reference_s"] == REFERENCE_S
    policy = policy_from_state(result.metrics["threshold"])  # as task=stream restores it
    assert policy.reference.calib_median == pytest.approx(np.median(CALIB))
    for v in ("t0", "t1"):
        sel = result.videos == v
        # one detector per source, fed each frame with its time (native index / fps)
        detector = Detector(policy, NoSmoothing(), EventTracker(1, 1))
        stream = [detector.step(int(f), f / FPS, e).label
                  for f, e in zip(result.frames[sel], result.errors[sel])]
        assert stream == result.predictions[sel].tolist()
    # the adaptation changed what was flagged: the check is not vacuous
    fixed = evaluate(_eval_cfg({"name": "dual"}), store)
    assert (fixed.predictions != result.predictions).sum() > 500


@pytest.mark.parametrize("name", sorted(p.stem for p in CONF.glob("*.yaml")))
def test_null_leaves_every_policy_as_it_was(name):
    cfg = OmegaConf.load(CONF / f"{name}.yaml")
    assert cfg.adapt_reference_s is None
    policy = build_threshold(cfg)
    assert policy.reference is None
    if name in ("single", "dual", "percentile"):
        errors = _patient(6, offset=3.0)
        today = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "adapt_reference_s"])
        before = build_threshold(today).fit(CALIB)
        fit_reference(policy.fit(CALIB), cfg, CALIB)
        assert np.array_equal(_flags(policy, errors), before.predict(errors))
        assert stored_state(policy) == before.state()  # metrics.json as today


@pytest.mark.parametrize("value", [-5, 0, float("nan"), "abc", True, 1e9])
def test_bad_values_are_one_line_errors_naming_the_key(value):
    cfg = OmegaConf.create({"name": "single", "adapt_reference_s": value})
    for check in (build_threshold, lambda c: check_ranges({"threshold": c})):
        with pytest.raises(AnomalyzooError) as err:
            check(cfg)
        assert err.value.key == "threshold.adapt_reference_s" and "\n" not in str(err.value)
        assert repr(value) in str(err.value)


def test_the_adaptive_band_refuses_a_reference_and_a_stored_one_is_checked():
    with pytest.raises(AnomalyzooError) as err:
        build_threshold(OmegaConf.create({"name": "adaptive", "adapt_reference_s": 10}))
    assert err.value.key == "threshold.adapt_reference_s" and "must be null" in str(err.value)
    state = stored_state(_fitted())
    assert policy_from_state(state).reference == _fitted().reference
    with pytest.raises(AnomalyzooError) as err:
        policy_from_state({**state, "adapt_calib_median": "nan"})
    assert err.value.key == "threshold.adapt_calib_median"

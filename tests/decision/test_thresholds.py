import json

import numpy as np
import pytest

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.decision.thresholds import (DualThreshold, F1OptimalThreshold, PercentileThreshold,
                                   SingleThreshold, policy_from_state)

CALIB = np.arange(1, 101, dtype=float)  # 1..100


def test_single_explicit_and_fitted():
    p = SingleThreshold(value=57.4).fit(CALIB)
    assert p.high == 57.4
    assert p.predict(np.array([57.0, 58.0])).tolist() == [0, 1]
    q = SingleThreshold(percentile=90).fit(CALIB)
    assert q.high == pytest.approx(np.percentile(CALIB, 90))


def test_dual_flags_both_sides_and_scores_outside_band():
    p = DualThreshold(low=48, high=65).fit(CALIB)
    errors = np.array([40.0, 50.0, 64.0, 70.0])
    assert p.predict(errors).tolist() == [1, 0, 0, 1]
    s = p.score(errors)
    assert s[0] > 0 and s[3] > 0 and s[1] < 0 and s[2] < 0
    # inside the band the score still ranks: closer to an edge = higher
    assert s[2] == pytest.approx(-1 / 17) and s[1] == pytest.approx(-2 / 17)


def test_dual_fitted_from_percentiles():
    p = DualThreshold(low_percentile=5, high_percentile=95).fit(CALIB)
    assert p.low == pytest.approx(np.percentile(CALIB, 5))
    assert p.high == pytest.approx(np.percentile(CALIB, 95))
    assert p.predict(CALIB).mean() == pytest.approx(0.1, abs=0.02)


def test_percentile_one_and_two_sided():
    one = PercentileThreshold(high=99).fit(CALIB)
    assert one.predict(np.array([0.0])).tolist() == [0]
    two = PercentileThreshold(high=99, low=1).fit(CALIB)
    assert two.predict(np.array([0.0])).tolist() == [1]


def test_bad_percentile_names_key():
    with pytest.raises(AnomalyzooError, match="threshold.percentile"):
        SingleThreshold(percentile=150).fit(CALIB)


def test_f1_optimal_uses_labels_and_finds_separating_threshold():
    val = np.array([1.0, 2.0, 3.0, 10.0, 11.0])
    labels = np.array([0, 0, 0, 1, 1])
    p = F1OptimalThreshold().fit(CALIB, val, labels)
    assert p.uses_labels
    assert 3.0 < p.high < 10.0
    with pytest.raises(AnomalyzooError, match="val_videos"):
        F1OptimalThreshold().fit(CALIB, val, np.zeros(5))


@pytest.mark.parametrize("policy", [SingleThreshold(percentile=95), DualThreshold(),
                                    PercentileThreshold(high=97), PercentileThreshold(high=97, low=2)])
def test_state_round_trip_gives_same_labels(policy):
    policy.fit(CALIB)
    errors = np.linspace(-10, 120, 57)
    restored = policy_from_state(policy.state())
    np.testing.assert_array_equal(restored.predict(errors), policy.predict(errors))
    np.testing.assert_allclose(restored.score(errors), policy.score(errors))


def _offset_videos(rng, offsets, n=200, noise=1.0):
    errors = np.concatenate([o + rng.normal(0, noise, n) for o in offsets])
    videos = np.repeat([f"v{i}" for i in range(len(offsets))], n)
    return errors, videos


def test_adaptive_band_follows_a_new_patients_offset_where_a_fixed_band_alarms():
    from anomalyzoo.decision.thresholds import AdaptiveBand, DualThreshold

    rng = np.random.default_rng(0)
    calib, calib_videos = _offset_videos(rng, [10.0, 11.0, 12.0])
    test = 16.0 + rng.normal(0, 1.0, 300)  # a new patient, 4 points above every calibration one
    test[200:240] += 8.0                    # a 40-frame event on top of it
    frames = np.arange(300)
    fixed = DualThreshold().fit(calib)
    adaptive = AdaptiveBand(window=50, warmup=10).fit(calib, calib_videos=calib_videos)
    fixed_alarm = fixed.score(test) > 0
    adaptive_alarm = adaptive.score_videos(test, np.full(300, "t"), frames) > 0
    assert fixed_alarm[:200].mean() > 0.9  # the fixed band flags the new patient's normal frames
    assert adaptive_alarm[20:200].mean() < 0.05  # once the history exists, they are normal
    assert adaptive_alarm[200:240].mean() > 0.9  # the event is caught, and stays caught:
    assert adaptive_alarm[230:240].all()         # its frames never enter the history


def test_adaptive_band_scores_offline_as_the_stream_does_and_round_trips():
    from anomalyzoo.decision.thresholds import AdaptiveBand

    rng = np.random.default_rng(1)
    calib, calib_videos = _offset_videos(rng, [5.0, 7.0])
    policy = AdaptiveBand(window=20, warmup=5).fit(calib, calib_videos=calib_videos)
    errors = np.r_[6 + rng.normal(0, 1, 60), 3 + rng.normal(0, 1, 60)]
    videos, frames = np.repeat(["a", "b"], 60), np.r_[np.arange(60)[::-1], np.arange(60)]
    offline = policy.score_videos(errors, videos, frames)
    restored = policy_from_state(json.loads(json.dumps(policy.state())))
    for v in ("a", "b"):  # each video fresh, in frame order, one frame at a time
        idx = np.flatnonzero(videos == v)
        idx = idx[np.argsort(frames[idx])]
        stream = restored.scorer()
        np.testing.assert_allclose([stream(e) for e in errors[idx]], offline[idx])


@pytest.mark.parametrize("kwargs,key", [({"window": 0}, "threshold.window"),
                                        ({"window": 5, "warmup": 6}, "threshold.warmup"),
                                        ({"low_percentile": 99.0}, "threshold.low_percentile"),
                                        ({"high_percentile": 101}, "threshold.high_percentile")])
def test_adaptive_band_settings_are_checked_when_built(kwargs, key):
    from anomalyzoo.decision.thresholds import AdaptiveBand

    with pytest.raises(AnomalyzooError, match=key):
        AdaptiveBand(**kwargs)

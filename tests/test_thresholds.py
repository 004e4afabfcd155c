import numpy as np
import pytest

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.thresholds import (DualThreshold, F1OptimalThreshold, PercentileThreshold,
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

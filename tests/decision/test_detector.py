"""Detector.step: the stream's decisions from errors alone (no source, model or clock)."""
import numpy as np
import pytest

from anomalyzoo.decision.detector import Detector
from anomalyzoo.decision.events import EventTracker
from anomalyzoo.decision.smoothing import build_smoother
from anomalyzoo.decision.thresholds import DualThreshold, SingleThreshold


def detector(policy, smoothing="none", window=3, open_frames=1, close_frames=1):
    return Detector(policy, build_smoother(smoothing, window, 0.3),
                    EventTracker(open_frames, close_frames))


def run(det, errors, fps=10.0):
    steps = [det.step(i, i / fps, e) for i, e in enumerate(errors)]
    last = det.finish()
    closed = [s.closed for s in steps if s.closed is not None] + ([last] if last else [])
    return steps, closed


def test_dual_band_flags_both_sides_and_scores_match_the_policy():
    policy = DualThreshold(low=2.0, high=4.0)
    errors = [3.0, 1.0, 3.5, 5.0, 3.0]
    steps, _ = run(detector(policy), errors)
    assert [s.label for s in steps] == [0, 1, 0, 1, 0]  # below low and above high both alarm
    np.testing.assert_allclose([s.score for s in steps], policy.score(np.array(errors)))
    assert steps[1].record() == {"frame": 1, "time": 0.1, "error": 1.0, "score": 0.5,
                                 "smoothed": 0.5, "label": 1, "event": 1}


def test_hysteresis_opens_after_open_frames_and_closes_after_close_frames():
    errors = [0, 9, 0, 9, 9, 0, 9, 0, 0, 0]  # one stray frame, then a run with a one-frame gap
    steps, closed = run(detector(SingleThreshold(value=5.0), open_frames=2, close_frames=2), errors)
    # frame 3 starts the event but is recorded before the second anomalous frame opens it
    assert [s.event for s in steps] == [None, None, None, None, 1, 1, 1, 1, None, None]
    assert len(closed) == 1
    ev = closed[0]
    assert (ev.start_frame, ev.end_frame, ev.frames, ev.closed_by) == (3, 6, 3, "normal frames")
    assert steps[8].closed is ev  # the second normal frame closes it
    assert ev.peak_score == pytest.approx(4.0)


def test_an_event_open_at_the_end_is_closed_by_finish():
    steps, closed = run(detector(SingleThreshold(value=5.0)), [0, 7, 8])
    assert [s.closed for s in steps] == [None, None, None]
    assert len(closed) == 1 and closed[0].closed_by == "end of stream"
    assert (closed[0].start_frame, closed[0].end_frame, closed[0].peak_frame) == (1, 2, 2)


def test_smoothing_decides_labels_but_the_peak_keeps_the_raw_score():
    steps, closed = run(detector(SingleThreshold(value=5.0), "moving_average", window=3),
                        [0, 0, 20, 0, 0, 0])
    # scores -5 -5 15 -5 -5 -5: every window of 3 holding the spike averages 5/3 > 0
    assert [s.label for s in steps] == [0, 0, 1, 1, 1, 0]
    assert steps[2].smoothed == pytest.approx(5 / 3)
    assert closed[0].peak_score == pytest.approx(15.0)


def test_same_errors_give_the_same_steps():
    errors = np.random.default_rng(0).normal(5, 4, 200)
    a, ea = run(detector(DualThreshold(low=2.0, high=8.0), "exponential"), errors)
    b, eb = run(detector(DualThreshold(low=2.0, high=8.0), "exponential"), errors)
    assert [s.record() for s in a] == [s.record() for s in b]
    assert [e.row() for e in ea] == [e.row() for e in eb] and ea

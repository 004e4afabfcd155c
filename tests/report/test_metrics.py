import numpy as np
import pytest

from anomalyzoo.report.metrics import detection_metrics


def test_metrics_on_a_hand_checked_example():
    labels = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    types = np.array(["normal"] * 4 + ["smoke", "smoke", "bleeding", "bleeding"])
    scores = np.array([0.1, 0.2, 0.3, 0.9, 0.8, 0.05, 0.95, 0.7])
    preds = (scores > 0.5).astype(int)
    videos = np.array(["a"] * 8)
    m = detection_metrics(labels, scores, preds, types, videos)
    assert m["confusion"] == {"tp": 3, "fp": 1, "fn": 1, "tn": 3}
    assert m["precision"] == pytest.approx(0.75)
    assert m["recall"] == pytest.approx(0.75)
    # AUROC by hand: positive/negative pairs ranked correctly = 3 + 0 + 4 + 3 of 16
    assert m["auroc"] == pytest.approx(10 / 16)
    assert m["per_type"]["bleeding"]["recall"] == 1.0
    assert m["per_type"]["smoke"]["recall"] == 0.5
    assert m["per_type"]["smoke"]["precision"] == pytest.approx(0.5)  # 1 tp vs the 1 normal fp
    assert m["per_type"]["bleeding"]["frames"] == 2
    assert m["false_positive_rate"] == pytest.approx(0.25)


def test_auroc_undefined_for_one_class_video():
    labels = np.array([0, 0, 1, 1])
    m = detection_metrics(labels, np.array([0.1, 0.2, 0.8, 0.9]), np.array([0, 0, 1, 1]),
                          np.array(["normal", "normal", "x", "x"]), np.array(["a", "a", "b", "b"]))
    assert m["auroc"] == 1.0
    assert m["auroc_per_video"] == {"a": None, "b": None}
    assert m["auroc_video_mean"] is None


def test_per_video_minmax_auroc_removes_between_video_offsets():
    # video b's errors sit 10 above video a's: pooled AUROC suffers, per-video rescaling does not
    labels = np.array([0, 0, 1, 0, 0, 1])
    scores = np.array([0.1, 0.2, 0.5, 10.1, 10.2, 10.5])
    m = detection_metrics(labels, scores, (scores > 5).astype(int), np.where(labels, "x", "normal"),
                          np.array(["a"] * 3 + ["b"] * 3))
    assert m["auroc"] == pytest.approx(6 / 8)
    assert m["auroc_video_minmax"] == pytest.approx(1.0)


def test_scores_far_above_the_threshold_keep_their_order():
    # torchmetrics reads scores outside [0, 1] as logits; sigmoid(40) == sigmoid(60) == 1.0 in
    # float64, which would tie these and give 0.5
    labels = np.array([0, 1, 1])
    scores = np.array([40.0, 50.0, 60.0])
    m = detection_metrics(labels, scores, np.ones(3, int), np.array(["normal", "x", "x"]),
                          np.array(["a"] * 3))
    assert m["auroc"] == 1.0 and m["aupr"] == 1.0
    assert m["auroc_per_video"]["a"] == 1.0

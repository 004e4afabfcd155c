"""benchmarks/real_protocol.py: folds that leave each patient out once, an AUROC that never
compares two folds' scores, and cluster bootstrap intervals."""
import importlib.util
from pathlib import Path

import numpy as np

path = Path(__file__).resolve().parent.parent / "benchmarks" / "real_protocol.py"
spec = importlib.util.spec_from_file_location("real_protocol", path)
protocol = importlib.util.module_from_spec(spec)
spec.loader.exec_module(protocol)


def test_every_patient_is_unseen_once_and_never_in_two_splits():
    folds = protocol.folds()
    assert sorted(f["test"][0] for f in folds) == sorted(protocol.PATIENTS)
    for f in folds:
        ids = f["train"] + f["calib"] + f["test"]
        assert sorted(ids) == sorted(protocol.PATIENTS) and len(f["train"]) == 3


def test_the_auroc_pairs_frames_of_one_patient_only():
    # each fold ranks its anomalies perfectly, but fold 2's model scores everything 10 higher:
    # pooled naively, fold 2's normals outrank fold 1's anomalies
    strata = protocol.Strata()
    strata.add(np.array([2.0, 3.0]), np.array([0, 0]), np.array([0.0, 1.0]), np.array([0, 1]))
    strata.add(np.array([12.0]), np.array([0]), np.array([10.0, 11.0]), np.array([0, 1]))
    assert strata.auroc() == 1.0
    pooled_pos, pooled_neg = np.array([2.0, 3.0, 12.0]), np.array([0.0, 1.0, 10.0, 11.0])
    hit, total = protocol.pair_counts(pooled_pos, pooled_neg)
    assert hit / total < 0.9
    half = protocol.Strata()
    half.add(np.array([1.0]), np.array([0]), np.array([1.0]), np.array([0]))
    assert half.auroc() == 0.5  # a tie counts half


def test_intervals_resample_whole_runs_and_cover_the_estimate():
    rng = np.random.default_rng(0)
    strata = protocol.Strata()
    for _ in range(3):
        strata.add(rng.normal(1, 1, 60), np.arange(60) // 6, rng.normal(0, 1, 200),
                   np.arange(200) // 10)
    lo, hi = strata.interval()
    assert lo < strata.auroc() < hi and 0.05 < hi - lo < 0.4
    units = protocol.clusters(np.array(["a", "a", "a", "b", "b"]), np.array([1, 2, 4, 1, 2]))
    assert units.tolist() == [0, 0, 1, 2, 2]  # a gap (2 -> 4) starts a new run
    rate, lo, hi = protocol.rate_interval(np.array([1, 0, 0, 0] * 25), np.arange(100) // 4)
    assert rate == 0.25 and lo == hi == 0.25  # every run holds one flag: no spread at all

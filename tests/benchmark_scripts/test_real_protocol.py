"""benchmarks/real_protocol.py: folds that leave each patient out once, an AUROC that never
compares two folds' scores, and cluster bootstrap intervals."""
import importlib.util
from pathlib import Path

import numpy as np

path = Path(__file__).resolve().parents[2] / "benchmarks" / "real_protocol.py"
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


def test_a_folds_table_counts_only_its_own_patients_frames():
    # fold VID68: its own frames, plus a smoke clip and two stills in the same test split
    s = {"video": np.array(["VID68"] * 4 + ["desmoke_2"] * 2 + ["haze_hazy_01", "haze_clean_01"]),
         "frame": np.array([1, 2, 3, 4, 0, 1, 0, 0]),
         "score": np.array([-1.0, -2.0, 3.0, 0.5, 2.0, 2.5, 1.0, -1.0]),
         "type": np.array(["normal", "normal", "bleeding", "normal", "smoke", "smoke", "smoke",
                           "normal"]),
         "prediction": np.array([0, 0, 1, 1, 1, 1, 1, 0])}
    kinds = {"VID68": "patient", "desmoke_2": "smoke_clip", "haze_hazy_01": "still",
             "haze_clean_01": "still"}
    types, op, extra = protocol.fold_tables({"VID68": s}, kinds)
    assert set(types) == {"bleeding", "all (censored left out)"}  # the clips' smoke is extra
    assert types["bleeding"].auroc() == 1.0 and types["bleeding"].n_pos == 1
    assert op["fpr"]["VID68"]["rate"][0] == 1 / 3 and op["fpr"]["VID68"]["normals"] == 3
    assert op["recall"] == {"bleeding": 1.0}
    assert extra["hazy stills vs clean stills (same camera)"].auroc() == 1.0
    assert extra["smoke clips vs unseen patient's normals"].auroc() == 1.0

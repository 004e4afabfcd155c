"""The error budget: between/within-video spread and per-type effect sizes, from known arrays."""
import json

import numpy as np
import pytest

from anomalyzoo.report.error_budget import error_budget, render_budget, video_spread
from conftest import deadline


def test_video_spread_separates_offsets_from_noise():
    # Two videos with means 10 and 14 (between std 2) and +-1 around them (within std 1).
    err = np.array([9.0, 11.0, 9.0, 11.0, 13.0, 15.0, 13.0, 15.0])
    vids = np.array(["a"] * 4 + ["b"] * 4)
    between, within = video_spread(err, vids)
    assert between == pytest.approx(2.0) and within == pytest.approx(1.0)


def test_budget_gives_shift_and_effect_size_against_the_same_videos_normals():
    calib = np.array([9.0, 11.0, 9.0, 11.0])
    calib_videos = np.array(["c"] * 4)
    # Test video v: normal frames 9/11 (mean 10, within std 1); three smoke frames at 7.
    test = np.array([9.0, 11.0, 9.0, 11.0, 7.0, 7.0, 7.0])
    labels = np.array([0, 0, 0, 0, 1, 1, 1])
    types = np.array(["normal"] * 4 + ["smoke"] * 3)
    budget = error_budget(calib, calib_videos, test, labels, types, np.array(["v"] * 7))
    smoke = budget["per_type"]["smoke"]
    assert smoke["frames"] == 3 and smoke["shift"] == pytest.approx(-3.0)
    assert smoke["effect_size"] == pytest.approx(-3.0)
    assert smoke["below_band"] == 1.0 and smoke["above_band"] == 0.0
    assert budget["test_minus_calibration_mean"] == pytest.approx(0.0)
    assert budget["band"] == pytest.approx(list(np.percentile(calib, [1, 99])))
    text = "\n".join(render_budget(budget))
    assert "| smoke | 3 | -3 | -3.00 | 100.0 % | 0.0 % |" in text


def test_undefined_cells_are_null_in_strict_json():
    # A type whose video has no normal frame: its shift is undefined, not NaN.
    budget = error_budget(np.array([1.0, 2.0]), np.array(["c", "c"]), np.array([5.0, 1.5]),
                          np.array([1, 0]), np.array(["smoke", "normal"]), np.array(["x", "y"]))
    assert budget["per_type"]["smoke"]["shift"] is None
    json.dumps(budget, allow_nan=False)
    assert "| smoke | 1 | n/a | n/a |" in "\n".join(render_budget(budget))


def test_one_video_has_no_between_video_spread_and_non_finite_errors_are_left_out():
    calib = np.array([1.0, 2.0, np.nan, 3.0])
    budget = error_budget(calib, np.array(["c"] * 4), np.array([2.0, np.inf, 2.5]),
                          np.array([0, 0, 0]), np.array(["normal"] * 3), np.array(["t"] * 3))
    assert budget["calibration"]["frames"] == 3 and budget["test_normal"]["frames"] == 2
    assert budget["calibration"]["between_video_std"] is None  # one video: undefined, not 0
    assert budget["calibration"]["within_video_std"] == pytest.approx(np.std([1.0, 2.0, 3.0]))


def test_the_benchmark_reads_a_run_without_torch(tmp_path):
    """benchmarks/error_budget.py reads the run through anomalyzoo.runs: it runs in a process
    where importing torch fails."""
    import subprocess
    import sys
    from pathlib import Path

    from helpers.stored_runs import stored_run

    run = stored_run(tmp_path / "run")
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "error_budget.py"
    blocked = ("import runpy, sys; sys.modules['torch'] = None; sys.argv = sys.argv[1:]; "
               "runpy.run_path(sys.argv[0], run_name='__main__')")
    done = subprocess.run([sys.executable, "-c", blocked, str(script),
                           str(run)], capture_output=True, text=True, cwd=Path(__file__).parents[1],
                          timeout=deadline(120))
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"run {run}, score rmse" in done.stdout and "between" in done.stdout

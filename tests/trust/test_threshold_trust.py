"""Thresholds that flag every frame or none: a warning where a run is fitted or re-evaluated
(its metrics stay true to the threshold), a refusal where it is deployed (task=stream) unless
stream.allow_degenerate_threshold=true, and the stream logs the threshold it deploys."""
import json
import logging
import math
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import compose_cfg, shared_copy, train_tiny

from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.decision.thresholds import (AdaptiveBand, DualThreshold, PercentileThreshold, SingleThreshold,
                                   degenerate)

FORCE = "stream.allow_degenerate_threshold"
CALIB = np.linspace(0.5, 1.5, 50)  # calibration normals: every error well above 0


def _fitted(policy, errors=CALIB):
    return policy.fit(errors, calib_videos=np.zeros(len(errors))) if policy.sequential \
        else policy.fit(errors)


@pytest.mark.parametrize("policy,calib,reason", [
    (SingleThreshold(value=0.0), None, "flags every frame with a non-zero error: its high bound 0 is <= 0"),
    (DualThreshold(low=0.0, high=0.0), None, "flags every frame with a non-zero error"),
    (DualThreshold(low=0.8, high=0.8), None, r"not exactly 0.8: its band \[0.8, 0.8\] has zero width"),
    (DualThreshold(low=0.9, high=0.8), None, r"flags every frame: its band \[0.9, 0.8\] is empty"),
    (SingleThreshold(value=math.inf), None, "flags no frame: no finite error is above its high bound inf"),
    (SingleThreshold(value=0.1), CALIB, "flags every frame: it flags all 50 calibration frames"),
    # a band with a sound shape can still flag every normal: only the calibration errors tell
    (DualThreshold(low=2.0, high=3.0), CALIB, "it flags all 50 calibration frames"),
])
def test_a_threshold_that_flags_every_frame_or_none_is_named(policy, calib, reason):
    assert re.search(reason, degenerate(policy, calib) or "")


@pytest.mark.parametrize("policy", [
    SingleThreshold(), DualThreshold(), PercentileThreshold(), PercentileThreshold(low=1.0),
    AdaptiveBand(), SingleThreshold(value=1.2), DualThreshold(low=0.0, high=1.4),
], ids=["single", "dual", "percentile", "percentile-2", "adaptive", "single-value", "dual-low-0"])
def test_a_fitted_threshold_that_flags_some_normals_is_not_degenerate(policy):
    """No false alarm of its own: fitted percentiles, and explicit bounds inside the
    calibration errors, flag some calibration frames and not others."""
    fitted = _fitted(policy)
    flagged = fitted.score_videos(CALIB, np.zeros(len(CALIB)), np.arange(len(CALIB))) > 0
    assert not flagged.all()
    assert degenerate(fitted, CALIB, np.zeros(len(CALIB)), np.arange(len(CALIB))) is None


def _warnings(run_dir: Path) -> list[str]:
    return json.loads((run_dir / "metrics.json").read_text())["warnings"]


def test_a_degenerate_threshold_is_a_warning_at_fit(tiny_saras, tmp_path):
    """threshold=single threshold.value=0 flagged every frame with no word: the fit goes on
    (a debugging choice may be meant) and metrics.json says why its numbers are what they are."""
    fitted = train_tiny(tiny_saras, tmp_path, "threshold=single", "threshold.value=0")
    flagged = [w for w in _warnings(fitted) if "flags every frame" in w]
    assert flagged == [f"threshold=single flags every frame with a non-zero error: its high bound 0 "
                       f"is <= 0, and per-frame errors are >= 0; task=stream refuses to deploy it "
                       f"unless {FORCE}=true"]


def _re_evaluated(trained_run: Path, out: Path, *threshold: str) -> Path:
    run(compose_cfg(["task=test", f"from_run={trained_run}", f"run_dir={out}", *threshold]))
    return out


def test_a_threshold_below_every_calibration_normal_is_a_warning_at_test(trained_run, tmp_path):
    """A high bound > 0 whose band looks sound, judged on the run's stored calibration errors."""
    out = _re_evaluated(trained_run, tmp_path / "test", "threshold=single", "threshold.value=1e-6")
    n = json.loads((out / "metrics.json").read_text())["calibration"]["frames"]
    assert any(f"it flags all {n} calibration frames" in w and f"{FORCE}=true" in w
               for w in _warnings(out))
    assert not any("flags every frame" in w for w in _warnings(trained_run))  # its own dual band


def _stream(from_dir: Path, tiny_saras: Path, out: Path, *extra: str) -> dict:
    return run(compose_cfg(["task=stream", f"from_run={from_dir}", "infer.path=eager",
                            f"source={tiny_saras / 'test' / 'test_1.mp4'}", "stream.console=false",
                            "threads=1", f"run_dir={out}", *extra]))


def _single_0(tree: dict) -> None:
    tree["threshold"] = {"name": "single", "high": 0}


def _dual_0_0(tree: dict) -> None:
    tree["threshold"].update(low=0, high=0)


@pytest.fixture(params=["test-run-below-calibration", "metrics-single-0", "export-single-0",
                        "export-dual-0-0"])
def degenerate_deployment(request, trained_run, exported, tmp_path) -> tuple[Path, Path, str]:
    """-> (a run or export directory whose threshold flags every frame, the file that holds
    it, how the refusal says so)."""
    name = request.param
    if name == "test-run-below-calibration":
        out = _re_evaluated(trained_run, tmp_path / "test", "threshold=single", "threshold.value=1e-6")
        return out, out / "metrics.json", "calibration frames"
    if name == "metrics-single-0":
        shared = shared_copy(trained_run, tmp_path / "shared", "metrics.json", _single_0)
        return shared, shared / "metrics.json", "high bound 0 is <= 0"
    edit = _single_0 if name == "export-single-0" else _dual_0_0
    shared = shared_copy(exported, tmp_path / "shared", "export.json", edit)
    return shared, shared / "export.json", "high bound 0 is <= 0"


def test_the_stream_refuses_a_degenerate_threshold_unless_forced(degenerate_deployment, tiny_saras,
                                                                 tmp_path, caplog):
    """30 of 30 frames flagged was a silent answer: now one line naming the file and the key
    that forces it, before any source opens; forced, it streams and flags every frame."""
    directory, holder, why = degenerate_deployment
    with pytest.raises(AnomalyzooError) as err:
        _stream(directory, tiny_saras, tmp_path / "refused")
    message = str(err.value)
    assert err.value.path == str(holder) and err.value.key == "threshold" and "\n" not in message
    assert why in message and f"deploy it anyway with {FORCE}=true" in message
    assert not (tmp_path / "refused" / "stream.jsonl").exists()

    caplog.set_level(logging.INFO, logger="anomalyzoo.stream.task")
    summary = _stream(directory, tiny_saras, tmp_path / "forced", f"{FORCE}=true")
    assert summary["frames_scored"] > 0 and summary["anomalous_frames"] == summary["frames_scored"]
    assert f"as {FORCE}=true asks" in caplog.text
    assert f"from {holder}" in caplog.text


@pytest.mark.parametrize("which", ["run", "export"])
def test_the_stream_logs_the_threshold_it_deploys(which, trained_run, exported, tiny_saras,
                                                  tmp_path, caplog):
    directory, file = (trained_run, "metrics.json") if which == "run" else (exported, "export.json")
    state = json.loads((directory / file).read_text())["threshold"]
    caplog.set_level(logging.INFO, logger="anomalyzoo.stream.task")
    _stream(directory, tiny_saras, tmp_path / "stream")
    line = (f"deploying threshold={state['name']} low={state['low']:.6g} high={state['high']:.6g} "
            f"from {directory / file}")
    assert [r.getMessage() for r in caplog.records if r.getMessage().startswith("deploying")] == [line]


def test_the_forcing_key_is_a_boolean(trained_run, tiny_saras, tmp_path):
    with pytest.raises(AnomalyzooError, match=f"key '{FORCE}': must be true or false, got 'yes'"):
        _stream(trained_run, tiny_saras, tmp_path / "stream", f"{FORCE}=yes")


def test_a_run_saved_before_the_forcing_key_still_resumes(trained_run, tmp_path):
    """The forcing key is a stream setting: a run whose config.yaml predates it (no such key)
    is the same run for resume=true, while another training setting still is not."""
    from omegaconf import OmegaConf

    from anomalyzoo.runs.owner import RunDirRefused, check_same_run

    saved = OmegaConf.load(trained_run / "config.yaml")
    del saved.stream["allow_degenerate_threshold"]
    del saved.threshold["adapt_reference_s"]  # added later too; null now is the run it was
    old = tmp_path / "config.yaml"
    old.write_text(OmegaConf.to_yaml(saved))
    now = OmegaConf.load(trained_run / "config.yaml")
    check_same_run(old, now)
    now.threshold.adapt_reference_s = 60.0  # the key on: a new decision, not the saved run
    with pytest.raises(RunDirRefused, match="adapt_reference_s"):
        check_same_run(old, now)
    now.threshold.adapt_reference_s = None
    now.seed = int(now.seed) + 1
    with pytest.raises(RunDirRefused, match="seed"):
        check_same_run(old, now)


def test_export_refuses_a_threshold_that_flags_every_calibration_normal_unless_forced(
        trained_run, tmp_path):
    """An export keeps no calibration errors, so a band that looks sound but flags every
    calibration normal could no longer be told at its stream: task=export refuses it, naming
    the forcing key, and exports it when that key is given."""
    rescored = _re_evaluated(trained_run, tmp_path / "test", "threshold=single",
                             "threshold.value=1e-6")
    refused = tmp_path / "refused"
    with pytest.raises(AnomalyzooError) as info:
        run(compose_cfg(["task=export", f"from_run={rescored}", f"run_dir={refused}"]))
    assert info.value.key == "threshold" and f"{FORCE}=true" in str(info.value)
    assert "calibration frames" in str(info.value) and not refused.exists()
    forced = tmp_path / "forced"
    run(compose_cfg(["task=export", f"from_run={rescored}", f"run_dir={forced}", f"{FORCE}=true"]))
    assert json.loads((forced / "export.json").read_text())["threshold"]["high"] == 1e-6

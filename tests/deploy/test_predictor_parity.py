"""One predictor: the test stage and the stream give the same per-frame errors on each path.

For ``auto`` and the named paths eager, channels_last and onnx, at both forced
precisions: ``task=test infer.path=P`` computes the run's errors on P (the test stage), and
``task=stream infer.path=P`` streams a test video on P. A named path runs as named in
both; ``auto`` is the reference path in the test stage and the measured choice in the
stream, which must agree with the reference within the stream's parity rule.
"""
import csv
import json

import numpy as np
import pytest
from conftest import compose_cfg
from helpers.streams import read_jsonl, stream_run

from anomalyzoo.tasks import run
from anomalyzoo.stream import auto_path

# auto's measured choice agrees with the reference within auto_path.PARITY_REL_TOL per frame;
# the stream's batch (16) differs from the test stage's (the model's batch size), which moves
# bf16 errors by up to 2e-4 relative and fp32 ones by float rounding only
TOLERANCE = {"auto": 2e-3, "eager": 1e-5, "channels_last": 1e-5, "onnx": 1e-5}
VIDEO = "test_2"


def _test_stage(run_dir, out, path) -> tuple[str, dict[int, float], dict[int, int]]:
    # composed in code, every group counts as named: the fit's own model preset (its score)
    metrics = run(compose_cfg(["task=test", "model=tiny_ae", f"from_run={run_dir}", f"run_dir={out}",
                               f"infer.path={path}", "threads=1", "bootstrap.resamples=0"]))
    with open(out / "scores.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["video"] == VIDEO]
    return (metrics["params"]["infer_path"], {int(r["frame"]): float(r["error"]) for r in rows},
            {int(r["frame"]): int(r["prediction"]) for r in rows})


def _stream(run_dir, source, out, path) -> tuple[str, dict[int, float], dict[int, int]]:
    summary = stream_run(run_dir, source, out, f"infer.path={path}", "stream.smoothing=none")
    rows = read_jsonl(out / "stream.jsonl")
    assert summary["completed"] and summary["frames_dropped"] == 0
    return (summary["infer_path"], {r["frame"]: r["error"] for r in rows},
            {r["frame"]: r["label"] for r in rows})


@pytest.mark.parametrize("path", ["auto", "eager", "channels_last", "onnx"])
def test_test_stage_and_stream_score_alike(run_at_precision, tiny_saras, tmp_path, monkeypatch,
                                           path):
    monkeypatch.setattr(auto_path, "PROBE_S", 0.2)  # the choice, not its timing, is tested here
    precision = json.loads((run_at_precision / "metrics.json").read_text())["params"]["precision"]
    stage_path, stage, stage_labels = _test_stage(run_at_precision, tmp_path / "test", path)
    # from the re-evaluation: its threshold, fitted on P's errors, labels the stream's frames
    stream_path, streamed, labels = _stream(tmp_path / "test", tiny_saras / "test" / f"{VIDEO}.mp4",
                                            tmp_path / "stream", path)
    reference = "bf16" if precision.startswith("bf16") else "eager"
    assert stage_path == (reference if path == "auto" else path)
    if path != "auto":
        assert stream_path == path
    else:  # auto measures the paths of the run's precision family and keeps one that agrees
        family = auto_path.BF16_PATHS if precision.startswith("bf16") else auto_path.FP32_PATHS
        assert stream_path in family
    assert sorted(streamed) == sorted(stage) and len(stage) > 0
    expected = np.array([stage[f] for f in sorted(stage)])
    got = np.array([streamed[f] for f in sorted(stage)])
    assert np.max(np.abs(got - expected) / np.abs(expected)) <= TOLERANCE[path], (stream_path, precision)
    # the same labels, but for a frame closer to a threshold than the errors' tolerance
    threshold = json.loads((tmp_path / "test" / "metrics.json").read_text())["threshold"]
    bounds = [threshold[k] for k in ("low", "high") if threshold.get(k) is not None]
    for frame, error in stage.items():
        if all(abs(error - b) > TOLERANCE[path] * abs(error) for b in bounds):
            assert labels[frame] == stage_labels[frame], (frame, error, bounds)


def test_a_model_that_scores_frames_streams_as_its_test_stage_scored(tiny_saras, tmp_path):
    """The predictor is not reconstruction-only: a FrameScorer (the colour histogram), fitted
    at bf16-mixed, is re-evaluated from its stored errors and streams from its run directory
    on its own fp32 path, with the test stage's errors."""
    from conftest import train_tiny

    trained = train_tiny(tiny_saras, tmp_path / "fit", "model=colorhist", "model.input_size=32",
                         "trainer.precision=bf16-mixed")
    assert json.loads((trained / "metrics.json").read_text())["params"]["infer_path"] == "eager"
    retested = run(compose_cfg(["task=test", "model=colorhist", f"from_run={trained}",
                                f"run_dir={tmp_path / 'test'}", "bootstrap.resamples=0"]))
    assert retested["params"]["infer_path"] == "eager"
    assert not (tmp_path / "test" / "errors.npz").exists()  # nothing recomputed
    stage = {}
    with open(trained / "scores.csv") as f:
        for r in csv.DictReader(f):
            if r["video"] == VIDEO:
                stage[int(r["frame"])] = float(r["error"])
    path, streamed, _ = _stream(trained, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "stream",
                                "auto")
    assert path == "eager" and sorted(streamed) == sorted(stage)
    np.testing.assert_allclose([streamed[f] for f in sorted(stage)],
                               [stage[f] for f in sorted(stage)], rtol=1e-5)


def test_a_fit_on_a_named_path_scores_on_it_and_auto_keeps_its_errors(tiny_saras, tmp_path):
    """fit with infer.path=channels_last runs its test stage there and records it; task=test
    with auto then re-evaluates from those stored errors, and the stream's auto checks its
    candidates against that path."""
    from conftest import train_tiny

    trained = train_tiny(tiny_saras, tmp_path / "fit", "infer.path=channels_last",
                         "trainer.precision=32-true")
    assert json.loads((trained / "metrics.json").read_text())["params"]["infer_path"] == "channels_last"
    retested = run(compose_cfg(["task=test", "model=tiny_ae", f"from_run={trained}",
                                f"run_dir={tmp_path / 'test'}", "bootstrap.resamples=0"]))
    assert retested["params"]["infer_path"] == "channels_last"
    assert not (tmp_path / "test" / "errors.npz").exists()
    from anomalyzoo.deploy.model import load_deployed
    assert load_deployed(trained).reference_path == "channels_last"


def test_an_unknown_infer_path_stops_fit_before_training(tiny_overrides, tmp_path, monkeypatch):
    import lightning as L

    from anomalyzoo.errors import AnomalyzooError

    monkeypatch.setattr(L.Trainer, "fit", lambda *a, **k: pytest.fail("trained with a bad path"))
    with pytest.raises(AnomalyzooError, match="unknown inference path 'fast'") as err:
        run(compose_cfg([*tiny_overrides, "infer.path=fast"]))
    assert err.value.key == "infer.path" and not (tmp_path / "run" / "config.yaml").exists()

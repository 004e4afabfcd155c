"""Inference-path parity: every path's AUROC within 0.005 of fp32 eager on the same frames."""
import importlib.util
from dataclasses import replace

import numpy as np
import pytest
import torch
from torchmetrics.functional.classification import binary_auroc

from anomalyzoo.data import build_splits
from anomalyzoo.deploy import paths as infer_paths
from anomalyzoo.deploy.model import ERROR, load_deployed
from anomalyzoo.deploy.paths import int8_model, resolve_path
from anomalyzoo.deploy.predictor import predictor
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.hardware import cpu_has_bf16
from anomalyzoo.runs.rundir import RunDir

NATIVE_BF16 = pytest.mark.skipif(not cpu_has_bf16(), reason="no native bf16 (AVX512-BF16/AMX) on "
                                                           "this CPU: emulated, ~400x slower")


@pytest.fixture(scope="module")
def test_frames(trained_run):
    frames = build_splits(RunDir.open(trained_run).config().data)["test"]
    return np.asarray(frames.frames), frames.labels


def auroc(model, path, frames, labels):
    errors = model.predictor(path).images(frames).errors[ERROR]
    scores = model.policy.score(errors)
    return float(binary_auroc(torch.as_tensor(scores), torch.as_tensor(labels))), errors


@pytest.mark.parametrize("path", [
    "channels_last", "fused", "onnx", "int8", "openvino", "openvino_int8",
    pytest.param("bf16", marks=NATIVE_BF16),
    pytest.param("bf16_weights", marks=NATIVE_BF16),
    pytest.param("openvino_bf16", marks=NATIVE_BF16),
    pytest.param("cuda_fp16", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no GPU")),
    # the one test of each compiled path: 10-25 s of torch.compile each on a 2-core CPU
    # with a cold Inductor cache (a few s warm)
    pytest.param("compile", marks=pytest.mark.slow),
    pytest.param("compile_bf16", marks=[pytest.mark.slow, NATIVE_BF16]),
])
def test_path_auroc_matches_eager(exported, test_frames, path):
    model = load_deployed(exported)  # the export carries the int8 model quantized on calib frames
    frames, labels = test_frames
    reference, ref_errors = auroc(model, "eager", frames, labels)
    value, errors = auroc(model, path, frames, labels)
    assert abs(value - reference) <= 0.005, (path, value, reference)
    fp32 = path in ("channels_last", "fused", "onnx", "openvino", "compile")
    tolerance = 1e-3 if fp32 else 0.05 * float(np.mean(ref_errors))  # grey levels
    assert np.max(np.abs(errors - ref_errors)) <= tolerance


def test_int8_is_quantized_from_a_run_on_its_calibration_frames(trained_run, exported, test_frames):
    model = load_deployed(trained_run)
    # reuse the export's fp32 ONNX: exporting takes seconds
    art = replace(model.artifacts_for("int8"), onnx_file=exported / "model.onnx")
    assert art.calib_images.shape[1:] == (32, 32, 3) and len(art.calib_images) > 0
    frames, _ = test_frames
    eager = predictor(art, model.precision, "eager", {ERROR: model.score_fn}).images(frames[:8])
    int8 = predictor(art, model.precision, "int8", {ERROR: model.score_fn}).images(frames[:8])
    eager, int8 = eager.errors[ERROR], int8.errors[ERROR]
    assert art.int8_file is None and int8_model(art).is_file()  # quantized into scratch once
    assert np.max(np.abs(int8 - eager)) <= 0.05 * float(np.mean(eager))


def test_auto_is_the_reference_path_of_the_runs_precision(monkeypatch):
    # what the test stage runs at that precision (measuring is the stream's auto, auto_path.py)
    assert resolve_path("auto", "32-true") == "eager"  # fp32, the fp32 test stage's own path
    assert resolve_path("auto", "bf16-mixed") == "bf16"  # whatever this CPU has: parity first
    assert resolve_path("onnx", "bf16-mixed") == "onnx"  # a named path is kept
    with pytest.raises(AnomalyzooError, match="key 'trainer.precision'.*needs a GPU"):
        resolve_path("auto", "16-mixed")
    # a version-1 export's network runs on ONNX Runtime only, at any precision
    assert resolve_path("auto", "bf16-mixed", onnx_only=True) == "onnx"
    assert resolve_path("auto", "32-true", "cuda", onnx_only=True) == "onnx"
    assert resolve_path("auto", "bf16-mixed", "cuda") == "cuda_bf16"
    assert resolve_path("auto", "16-mixed", "cuda") == "cuda_fp16"
    assert resolve_path("auto", "32-true", "cuda") == "cuda"
    net = torch.nn.Conv2d(3, 3, 1)
    assert predictor(net, "32-true", device_type="cpu").path == "eager"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # a network on a CPU-only machine
    assert predictor(net, "32-true").path == "eager" and predictor(net, "bf16-mixed").path == "bf16"
    # auto never depends on onnxruntime being installed, except for a version-1 export
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    assert resolve_path("auto", "32-true") == "eager"
    with pytest.raises(AnomalyzooError, match="ONNX Runtime only"):
        resolve_path("auto", "32-true", onnx_only=True)


def test_the_test_stage_runs_the_path_of_its_precision():
    assert infer_paths.precision_path("32-true", "cpu") == "eager"
    assert infer_paths.precision_path("bf16-mixed", "cpu") == "bf16"
    assert infer_paths.precision_path("bf16-mixed", "cuda") == "cuda_bf16"


def test_unknown_or_unavailable_path_is_a_clear_error(trained_run, monkeypatch):
    with pytest.raises(AnomalyzooError, match="unknown inference path 'fast'; available: .*onnx"):
        resolve_path("fast", "32-true")
    model = load_deployed(trained_run)
    with pytest.raises(AnomalyzooError, match="unknown inference path 'fast'; available: .*onnx"):
        model.predictor("fast")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(AnomalyzooError, match="no CUDA device"):
        model.predictor("cuda")


def test_fused_path_folds_every_batchnorm_and_keeps_the_reconstruction(trained_run, test_frames):
    model = load_deployed(trained_run)  # a training run: nn.BatchNorm2d modules to fold
    net = model.artifacts.net
    folded = infer_paths.fold_batchnorm(net)
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    frames, _ = test_frames
    eager = model.predictor("eager").images(frames[:8]).errors[ERROR]
    fused = model.predictor("fused").images(frames[:8]).errors[ERROR]
    assert np.max(np.abs(fused - eager)) <= 1e-3


def test_native_bf16_can_be_forced_either_way(monkeypatch):
    from anomalyzoo.hardware import resolve_precision

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setenv("ANOMALYZOO_NATIVE_BF16", "0")
    assert not cpu_has_bf16() and resolve_precision("auto", "cpu") == "32-true"
    monkeypatch.setenv("ANOMALYZOO_NATIVE_BF16", "1")
    assert cpu_has_bf16() and resolve_precision("auto", "cpu") == "bf16-mixed"


@pytest.mark.parametrize("path", ["bf16", "bf16_weights"])
def test_bf16_paths_forced_without_native_bf16_warn(trained_run, monkeypatch, caplog, path):
    monkeypatch.setenv("ANOMALYZOO_NATIVE_BF16", "0")
    model = load_deployed(trained_run)
    frames = np.zeros((2, model.image_size, model.image_size, 3), np.uint8)
    scored = model.predictor(path).images(frames)
    errors = scored.errors[ERROR]
    assert errors.dtype == np.float64 and errors.shape == (2,)
    assert tuple(scored.recon.shape) == (2, 3, model.image_size, model.image_size)
    assert f"infer.path={path} on a CPU without native bf16" in caplog.text

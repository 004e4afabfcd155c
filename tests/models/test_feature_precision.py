"""A FrameScorer's precision: feature_gauss computes its backbone features in bf16 at a bf16 run
precision (fit, test stage and stream alike), colorhist stays fp32 whatever the precision, and a
FrameScorer's errors graph runs on OpenVINO as on ONNX Runtime."""
import importlib.util

import numpy as np
import pytest
import torch
from conftest import train_tiny

from anomalyzoo.data import build_splits
from anomalyzoo.deploy.model import ERROR, load_deployed
from anomalyzoo.engine.build import load_system
from anomalyzoo.runs.rundir import RunDir

FEATURES = ("model=feature_gauss", "model.input_size=32",
            "model.backbone=efficientnet_lite0_random", "model.layers=[stage1]")


def _train_frames(run):
    splits = build_splits(RunDir(run).config().data)
    return torch.stack([splits["train"][i]["image"] for i in range(len(splits["train"]))])


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_feature_gauss_fits_and_scores_its_features_at_the_runs_precision(precision, tiny_saras,
                                                                          tmp_path):
    """Either kind of CPU (bf16 is emulated, and tiny, without native bf16)."""
    import json

    run = train_tiny(tiny_saras, tmp_path, *FEATURES, f"trainer.precision={precision}")
    params = json.loads((run / "metrics.json").read_text())["params"]
    bf16 = precision == "bf16-mixed"
    assert params["precision"] == precision and params["infer_path"] == ("bf16" if bf16 else "eager")

    net = load_system(RunDir(run)).net.float().eval()
    x = _train_frames(run)
    with torch.inference_mode():
        fp32 = net.features(x).double().mean(0)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = net.features(x).double().mean(0)
    assert not torch.allclose(fp32, low, rtol=0, atol=1e-6)  # the two precisions differ here
    # the fitted mean is the mean of the features at the run's precision, not the other's
    fitted = net.mean.double()
    torch.testing.assert_close(fitted, low if bf16 else fp32, rtol=1e-5, atol=1e-6)

    # the stream's reference path is the test stage's: its errors are the run's own
    model = load_deployed(run)
    assert model.reference_path == params["infer_path"] and model.bf16_features == bf16
    frames = (x[:4].permute(0, 2, 3, 1) * 255).round().to(torch.uint8).numpy()
    ours = model.predictor("auto").images(frames).errors[ERROR]
    other = model.predictor("eager" if bf16 else "bf16").images(frames).errors[ERROR]
    assert model.predictor("auto").path == params["infer_path"]
    assert np.max(np.abs(ours - other) / np.abs(ours)) > 1e-5


def test_colorhist_stays_fp32_at_a_bf16_precision(tiny_saras, tmp_path):
    import json

    run = train_tiny(tiny_saras, tmp_path, "model=colorhist", "model.input_size=32",
                     "trainer.precision=bf16-mixed")
    params = json.loads((run / "metrics.json").read_text())["params"]
    assert params["infer_path"] == "eager"
    model = load_deployed(run)
    assert model.reference_path == "eager" and not model.bf16_features
    if importlib.util.find_spec("openvino") is None:
        pytest.skip("openvino is not installed")
    # the errors graph on OpenVINO: fp32, as ONNX Runtime runs it
    frames = (_train_frames(run)[:6].permute(0, 2, 3, 1) * 255).round().to(torch.uint8).numpy()
    eager = model.predictor("eager").images(frames).errors[ERROR]
    openvino = model.predictor("openvino")
    assert openvino.path == "openvino"
    np.testing.assert_allclose(openvino.images(frames).errors[ERROR], eager, rtol=1e-4)

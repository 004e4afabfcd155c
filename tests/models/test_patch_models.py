"""Per-position pretrained-feature models: ``padim`` (a Gaussian per position) and ``patchcore``
(a coreset memory bank) fit in one epoch, score an obvious anomaly above the normal frames,
give a map, and a re-score from the checkpoint reproduces the stored errors."""
import json

import numpy as np
import pytest
import torch
from conftest import compose_cfg, train_tiny
from helpers.streams import read_jsonl, stream_run

from anomalyzoo.data import build_splits
from anomalyzoo.engine.build import load_system
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.padim import gaussian_blur
from anomalyzoo.models.patchcore import greedy_k_center
from anomalyzoo.registry import MODELS
from anomalyzoo.runs.rundir import RunDir

RANDOM = ["model.input_size=32", "model.backbone=efficientnet_lite0_random"]
# 32 px: padim's grid is stage2's 8 x 8, patchcore's stage3's 4 x 4 (16 patches a frame)
TINY = {"padim": [*RANDOM, "model.layers=[stage2,stage3]", "model.dims=32",
              "model.eps=1e-9"],  # the random backbone's features vary by ~1e-3,
        "patchcore": [*RANDOM, "model.coreset_size=64", "model.patches_per_frame=8"]}
GRID = {"padim": (8, 8), "patchcore": (4, 4)}


@pytest.fixture(autouse=True)
def one_torch_thread():
    # tiny tensors: on a busy 2-core machine a second OpenMP thread's spin-waits cost more
    # than it computes (conftest's restore_torch_threads gives the count back)
    torch.set_num_threads(1)


def build(model: str, *overrides: str):
    return MODELS.get(model)(compose_cfg([f"model={model}", *TINY[model], *overrides]).model)


def test_greedy_k_center_takes_the_far_corners_before_a_second_point_of_the_cluster():
    cluster = torch.randn(50, 2, generator=torch.Generator().manual_seed(0)) * 0.1
    corners = torch.tensor([[10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    chosen = greedy_k_center(torch.cat([cluster, corners]), 4)
    assert chosen[0] == 0 and chosen[1] == 52  # the corner farthest from the first point
    assert set(chosen[1:].tolist()) == {50, 51, 52}


def test_gaussian_blur_keeps_a_flat_map_and_spreads_a_peak():
    flat = torch.full((1, 5, 5), 3.0)
    torch.testing.assert_close(gaussian_blur(flat, 1.0), flat)  # replicated edges: no dimming
    peak = torch.zeros(1, 5, 5)
    peak[0, 2, 2] = 1.0
    blurred = gaussian_blur(peak, 1.0)
    assert blurred[0, 2, 2] < 1.0 and blurred[0, 2, 1] > 0
    assert torch.equal(gaussian_blur(peak, 0.0), peak)


@pytest.mark.parametrize("overrides, key", [
    (["model=padim", "model.dims=100"], "model.dims"),         # stage2 + stage3: 64 channels
    (["model=padim", "model.eps=0"], "model.eps"),
    (["model=padim", "model.blur_sigma=-1"], "model.blur_sigma"),
    (["model=patchcore", "model.coreset_size=0"], "model.coreset_size"),
    (["model=patchcore", "model.patches_per_frame=1.5"], "model.patches_per_frame"),
    (["model=patchcore", "model.dims=500"], "model.dims"),     # stage3 + stage4: 120 channels
])
def test_a_bad_setting_names_its_key(overrides, key):
    with pytest.raises(AnomalyzooError) as err:
        build(overrides[0].split("=")[1], *overrides[1:])
    assert err.value.key == key and "\n" not in str(err.value)


def test_an_unfitted_model_refuses_to_score():
    for model in TINY:
        with pytest.raises(AnomalyzooError, match="not been fitted"):
            build(model).frame_errors(torch.rand(1, 3, 32, 32))


def test_a_bank_larger_than_the_patches_seen_holds_each_of_them():
    torch.manual_seed(0)
    net = build("patchcore", "model.coreset_size=100")
    net.observe(torch.rand(2, 3, 32, 32))  # 2 frames x 8 patches
    kept = torch.cat(net._patches)
    net.fit_observed()
    assert torch.equal(torch.unique(net.bank, dim=0), torch.unique(kept, dim=0))
    assert len(torch.unique(kept, dim=0)) == 16


def test_padim_keeps_its_random_channels_in_the_state_dict():
    torch.manual_seed(0)
    first = build("padim")
    torch.manual_seed(1)
    second = build("padim")
    assert not torch.equal(first.subset, second.subset)  # drawn from the run's seed
    second.load_state_dict(first.state_dict())
    assert torch.equal(first.subset, second.subset)  # a re-score reads the fitted subset


@pytest.fixture(scope="module")
def fitted(tiny_saras, tmp_path_factory):
    """{model: its tiny run's directory}"""
    return {model: train_tiny(tiny_saras, tmp_path_factory.mktemp(model), f"model={model}",
                              *TINY[model])
            for model in TINY}


@pytest.mark.parametrize("model", list(TINY))
def test_a_solid_or_noise_frame_scores_above_every_normal_training_frame(fitted, model):
    run_dir = RunDir(fitted[model])
    metrics = json.loads((run_dir.path / "metrics.json").read_text())
    assert metrics["params"]["model"] == model and metrics["params"]["parameters"] > 0
    net = load_system(run_dir).net.eval()
    train = build_splits(run_dir.config().data)["train"]
    normal = torch.stack([train[i]["image"] for i in range(len(train))])
    green = torch.zeros(1, 3, 32, 32)
    green[:, 1] = 1.0
    odd = torch.cat([green, torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(0))])
    with torch.no_grad():
        errors, maps = net.frame_errors(normal), net.anomaly_map(normal)
        assert torch.isfinite(errors).all() and errors.min() >= 0
        assert maps.shape == (len(normal), *GRID[model])
        torch.testing.assert_close(errors, maps.flatten(1).amax(1))  # the map's maximum
        assert net.frame_errors(odd).min() > 2 * errors.max()


@pytest.mark.parametrize("model", list(TINY))
def test_a_rescore_from_the_checkpoint_reproduces_the_stored_errors(fitted, model, tmp_path):
    # patch_max[patch=8] is no stored key, so task=test loads the checkpoint and scores anew
    run(compose_cfg(["task=test", f"model={model}", f"from_run={fitted[model]}",
                     f"run_dir={tmp_path}", "score=patch_max", "score.patch=8",
                     "bootstrap.resamples=0", "threads=1"]))
    stored = RunDir(fitted[model]).errors().errors("test", "rmse")
    rescored = RunDir(tmp_path).errors().errors("test", "patch_max[patch=8]")
    np.testing.assert_allclose(rescored, stored, rtol=1e-5, atol=1e-7)


def test_patchcore_streams_its_test_stage_errors(fitted, tiny_saras, tmp_path):
    trained = fitted["patchcore"]
    stage = RunDir(trained).errors()
    videos, frames = stage.arrays["test/videos"], stage.arrays["test/frames"]
    errors = stage.errors("test", "rmse")
    expected = {int(f): float(e) for v, f, e in zip(videos, frames, errors) if v == "test_2"}
    stream_run(trained, tiny_saras / "test" / "test_2.mp4", tmp_path)
    rows = read_jsonl(tmp_path / "stream.jsonl")
    assert sorted(r["frame"] for r in rows) == sorted(expected)
    # a frame that repeats a bank patch scores near 0: the square root of a difference of
    # nearly equal sums, whose rounding a batch of 1 and one of 64 make differently
    np.testing.assert_allclose([r["error"] for r in rows], [expected[r["frame"]] for r in rows],
                               rtol=1e-5, atol=1e-3 * errors.max())


@pytest.mark.parametrize("model", list(TINY))
def test_the_export_graph_scores_any_batch_as_the_model(fitted, model, tmp_path):
    """ONNX with a dynamic batch: the exporter's own check runs a batch of 3 against eager,
    and the export's ONNX path then gives the errors and map of the run's network."""
    from anomalyzoo.deploy.model import ERROR, load_deployed

    run(compose_cfg(["task=export", f"from_run={fitted[model]}", f"run_dir={tmp_path}"]))
    meta = json.loads((tmp_path / "export.json").read_text())
    assert meta["io"] == {"input": "images", "output": "errors", "map": "map"}
    net = load_system(RunDir(fitted[model])).net.eval()
    x = torch.rand(5, 3, 32, 32, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        want = net.frame_errors(x).numpy()
    got = load_deployed(tmp_path).predictor("onnx")(x).errors[ERROR]
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3 * float(want.max()))

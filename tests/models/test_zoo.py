"""The model zoo: every conf/model/*.yaml builds, runs and trains through the one fit path."""
import colorsys
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from anomalyzoo.config import CONF_DIR, compose
from anomalyzoo.data.clips import clip_of, last_frame
from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.engine.build import load_system
from anomalyzoo.engine.fit import fit
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.colorhist import rgb_to_hsv
from anomalyzoo.models.memae import hard_shrink_relu
from anomalyzoo.registry import MODELS, load_all
from data_fixtures import write_saras

load_all()
CONF = Path(CONF_DIR)
ZOO = sorted(p.stem for p in (CONF / "model").glob("*.yaml"))
# frame scorers (fused ones need finished members: tests/models/test_fused.py); best: a preset
FRAME_SCORERS = ("colorhist", "feature_gauss", "padim", "patchcore", "fused", "fused_best",
                 "motion_gauss", "focus")
DEEP = [m for m in ZOO if m not in FRAME_SCORERS + ("best",)]
# Small enough to run in milliseconds, same architecture otherwise.
TINY = ["model.input_size=32", "model.encoder.width=4", "model.encoder.depth=2"]


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    # Tiny tensors: a second OpenMP thread only adds sync cost, and on a busy
    # 2-core machine its spin-waits make each step ~100x slower.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def compose_cfg(model: str, *overrides: str):
    extra = TINY if model in DEEP else ["model.input_size=32"]
    return compose([f"model={model}", *extra, *overrides])


def build(model: str, *overrides: str):
    cfg = compose_cfg(model, *overrides)
    return MODELS.get(cfg.model.name)(cfg.model)


def test_every_model_config_is_registered():
    assert {"resae", "resae_noskip", "unet_ae", "conv_ae", "vae", "memae", "colorhist"} <= set(ZOO)
    # a preset (model=best) names a registered network, not a registry entry of its own
    assert {compose_cfg(m).model.name for m in ZOO} <= set(MODELS.list())


@pytest.mark.parametrize("model", DEEP)
def test_deep_models_reconstruct_input_shaped_images(model):
    torch.manual_seed(0)
    net = build(model)
    x = torch.rand(2, clip_of(net).channels, 32, 32)  # a frame predictor takes a clip
    net.train()
    y, aux = net.reconstruct(x)
    assert y.shape == last_frame(x).shape and 0 <= y.min() and y.max() <= 1
    extra = sum(aux.values(), torch.zeros(()))
    assert torch.isfinite(extra) and extra >= 0
    (y.mean() + extra).backward()  # the regulariser is differentiable with the loss


@pytest.mark.parametrize("model", ["vae", "memae"])
def test_regularised_models_return_a_positive_auxiliary_loss(model):
    net = build(model).train()
    _, aux = net.reconstruct(torch.rand(2, 3, 32, 32))
    assert len(aux) == 1 and next(iter(aux.values())).item() > 0


def test_vae_samples_in_training_and_decodes_the_mean_in_eval():
    torch.manual_seed(0)
    net = build("vae")
    x = torch.rand(2, 3, 32, 32)
    net.train()
    assert not torch.allclose(net(x), net(x))
    net.eval()
    torch.testing.assert_close(net(x), net(x))


def test_vae_kl_weight_scales_the_kl_term():
    torch.manual_seed(0)
    a = build("vae", "model.kl_weight=1.0").eval()
    b = build("vae", "model.kl_weight=0.5").eval()
    b.load_state_dict(a.state_dict())
    x = torch.rand(2, 3, 32, 32)
    (recon_a, aux_a), (recon_b, aux_b) = a.reconstruct(x), b.reconstruct(x)
    torch.testing.assert_close(recon_a, recon_b)
    assert float(aux_b["kl"]) == pytest.approx(0.5 * float(aux_a["kl"]), rel=1e-5)


@pytest.mark.parametrize("model", ["vae", "memae"])
def test_bottleneck_models_refuse_long_skips(model):
    with pytest.raises(AnomalyzooError, match="model.skip"):
        build(model, "model.skip=residual")


def test_hard_shrinkage_zeroes_small_weights_and_renormalises():
    w = torch.tensor([[0.5, 0.3, 0.15, 0.05]])
    out = hard_shrink_relu(w, 0.1)
    torch.testing.assert_close(out, torch.tensor([[0.5, 0.3, 0.15, 0.0]]) / 0.95, atol=1e-6, rtol=0)


def test_memae_addressing_is_sparse_with_shrinkage_and_dense_without():
    torch.manual_seed(0)
    x = torch.rand(4, 3, 32, 32)

    def weights(*overrides):
        torch.manual_seed(0)
        net = build("memae", *overrides).eval()
        with torch.no_grad():
            _, code = net.encoder(x)
            return net.memory.address(code.permute(0, 2, 3, 1).reshape(-1, code.shape[1]))

    sparse, dense = weights(), weights("model.memory.shrink_threshold=0")
    torch.testing.assert_close(sparse.sum(1), torch.ones(len(sparse)))
    assert (sparse == 0).float().mean() > 0.5
    assert (dense > 0).all()


def test_rgb_to_hsv_matches_colorsys():
    x = torch.rand(1, 3, 5, 5)
    x[0, :, 0, 0] = 0.4  # grey: hue and saturation are 0
    hsv = rgb_to_hsv(x)
    for i in range(5):
        for j in range(5):
            expected = torch.tensor(colorsys.rgb_to_hsv(*x[0, :, i, j].tolist()))
            torch.testing.assert_close(hsv[0, :, i, j], expected, atol=1e-5, rtol=0)


def _frames(images: np.ndarray, kind: str) -> FrameSet:
    n = len(images)
    return FrameSet(images, np.full(n, int(kind != "normal")), np.array([kind] * n),
                    np.array(["v"] * n), np.arange(n))


def _tissue(rng, n: int) -> np.ndarray:
    """Reddish textured frames, the colorhist notion of 'normal'."""
    base = np.array([170, 60, 50], np.float32)
    return np.clip(base + rng.normal(0, 25, (n, 32, 32, 3)), 0, 255).astype(np.uint8)


def test_colorhist_separates_smoke_and_blur_from_normal_tissue():
    rng = np.random.default_rng(0)
    net = build("colorhist")
    net.fit(_frames(_tissue(rng, 64), "normal"))
    normal = _tissue(rng, 16)
    smoke = (0.5 * normal + 0.5 * 255).astype(np.uint8)  # alpha-composited toward white
    f = normal.astype(np.float32)
    blurred = (f + np.roll(f, 1, 1) + np.roll(f, 1, 2) + np.roll(f, (1, 1), (1, 2))) / 4  # 2x2 box: defocus

    def errors(images):
        x = torch.from_numpy(np.asarray(images, np.float32) / 255).permute(0, 3, 1, 2)
        return net.frame_errors(x)

    normal_err = errors(normal)
    assert errors(smoke).min() > normal_err.max()
    assert errors(blurred).min() > normal_err.max()


def test_colorhist_state_dict_round_trips_and_unfitted_model_refuses():
    rng = np.random.default_rng(1)
    fitted = build("colorhist")
    fitted.fit(_frames(_tissue(rng, 32), "normal"))
    fresh = build("colorhist")
    x = torch.rand(3, 3, 32, 32)
    with pytest.raises(AnomalyzooError, match="not been fitted"):
        fresh.frame_errors(x)
    fresh.load_state_dict(fitted.state_dict())
    torch.testing.assert_close(fresh.frame_errors(x), fitted.frame_errors(x))


@pytest.fixture(scope="module")
def saras_root(tmp_path_factory):
    base = tmp_path_factory.mktemp("zoo_data")
    root = write_saras(base / "saras", {f"clip_0{i}": 8 for i in range(1, 5)},
                       {"test_01": 8, "test_02": 8}, anomalies=[("test_02", 3, 7, "smoke")])
    return root, base / "cache"


@pytest.mark.parametrize("model", ["vae", "memae", "colorhist"])
def test_new_zoo_models_run_the_shared_fit_path(model, saras_root, tmp_path):
    root, cache = saras_root
    cfg = compose_cfg(model, f"data.root={root}", f"data.cache_dir={cache}", "data.stride=1",
                      "data.calib_videos=1", "trainer.max_epochs=1",
                      "trainer.enable_progress_bar=false", f"run_dir={tmp_path}")
    metrics = fit(cfg)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["params"]["model"] == model
    assert saved["params"]["parameters"] == metrics["params"]["parameters"] > 0
    assert 0.0 <= saved["auroc"] <= 1.0 and 0.0 <= saved["f1"] <= 1.0
    assert set(saved["per_type"]) == {"smoke"}
    assert (tmp_path / "scores.csv").is_file() and (tmp_path / "errors.npz").is_file()


def test_colorhist_is_fitted_by_a_lightning_epoch_equal_to_the_closed_form(saras_root, tmp_path):
    """FrameScorerSystem: one Lightning epoch of summed statistics = fit() in one pass, and
    Lightning (not hand-made code) writes the checkpoint the other tasks load."""
    from anomalyzoo.data import build_splits
    from anomalyzoo.runs.rundir import RunDir

    root, cache = saras_root
    cfg = compose_cfg("colorhist", f"data.root={root}", f"data.cache_dir={cache}", "data.stride=1",
                      "data.calib_videos=1", "model.batch_size=5",  # several shuffled batches
                      "trainer.enable_progress_bar=false", f"run_dir={tmp_path}")
    fit(cfg)
    ckpt = torch.load(tmp_path / "checkpoints" / "best.ckpt", weights_only=True)
    assert "pytorch-lightning_version" in ckpt and ckpt["hyper_parameters"]["model"] == "colorhist"
    system = load_system(RunDir(tmp_path))
    reference = build("colorhist")
    reference.fit(build_splits(cfg.data)["train"])
    torch.testing.assert_close(system.net.mean, reference.mean, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(system.net.precision, reference.precision, rtol=1e-4, atol=1e-3)

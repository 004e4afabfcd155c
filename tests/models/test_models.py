import pytest
import torch
from omegaconf import OmegaConf

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.losses import build_loss
from anomalyzoo.models.autoencoder import build_autoencoder
from anomalyzoo.models.blocks import ResidualUnit
from anomalyzoo.registry import LOSSES, SCORES, SKIPS, load_all
from anomalyzoo.scores import build_score, detail_ratio_score, patch_max_score, rmse_score

load_all()


def _cfg(skip="residual", size=32, depth=2, **enc):
    return OmegaConf.create({"input_size": size, "skip": skip,
                             "encoder": {"name": "conv_stages", "width": 4, "depth": depth,
                                         "units": 1, "unit": "residual", "latent_channels": 8, **enc},
                             "decoder": {"name": "conv_stages", "skip_levels": None}})


def test_residual_unit_is_identity_when_f_is_zero():
    unit = ResidualUnit(4)
    for m in unit.f.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            torch.nn.init.zeros_(m.weight)
    unit.eval()
    x = torch.rand(2, 4, 8, 8)  # non-negative, so ReLU(x) == x
    torch.testing.assert_close(unit(x), x)


@pytest.mark.parametrize("skip", SKIPS.list())
def test_every_skip_style_gives_input_shaped_output(skip):
    net = build_autoencoder(_cfg(skip))
    x = torch.rand(2, 3, 32, 32)
    y = net(x)
    assert y.shape == x.shape and 0 <= y.min() and y.max() <= 1


def test_skip_styles_differ_only_in_the_skip_modules():
    sizes = {s: sum(p.numel() for p in build_autoencoder(_cfg(s)).parameters()) for s in SKIPS.list()}
    assert sizes["residual"] == sizes["none"]  # additive skips add no parameters
    assert sizes["concat"] > sizes["residual"]  # U-Net's merge convs do


def test_residual_skip_changes_the_function():
    torch.manual_seed(0)
    a = build_autoencoder(_cfg("residual"))
    b = build_autoencoder(_cfg("none"))
    b.load_state_dict(a.state_dict())
    a.eval(), b.eval()
    x = torch.rand(1, 3, 32, 32)
    assert not torch.allclose(a(x), b(x))


def test_input_size_must_divide():
    with pytest.raises(AnomalyzooError, match="model.input_size"):
        build_autoencoder(_cfg(size=30))


@pytest.mark.parametrize("name", [n for n in LOSSES.list() if n != "weighted"])
def test_losses_zero_on_perfect_reconstruction(name):
    x = torch.rand(2, 3, 32, 32)
    fn = build_loss(OmegaConf.create({"name": name}))
    assert float(fn(x, x)) == pytest.approx(0.0, abs=1e-4)
    assert float(fn(torch.zeros_like(x), x)) > 0.01


def test_weighted_loss_is_the_weighted_sum():
    x, y = torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32)
    w = build_loss(OmegaConf.create({"name": "weighted", "terms": {"mse": 2.0, "l1": 0.5}}))
    expected = 2.0 * LOSSES.get("mse")(y, x) + 0.5 * LOSSES.get("l1")(y, x)
    assert float(w(y, x)) == pytest.approx(float(expected), rel=1e-5)


def test_rmse_score_in_grey_levels():
    x = torch.zeros(1, 3, 16, 16)
    y = torch.full_like(x, 0.2)
    assert float(rmse_score(y, x)[0]) == pytest.approx(51.0, rel=1e-4)


def test_patch_max_sees_a_small_local_defect_that_rmse_dilutes():
    x = torch.zeros(2, 3, 64, 64)
    y = x.clone()
    y[1, :, :8, :8] = 1.0  # one small bright blob
    assert float(patch_max_score(y, x, patch=8)[1]) > 10 * float(rmse_score(y, x)[1]) / 8
    assert float(patch_max_score(y, x, patch=8)[1]) == pytest.approx(255.0)


# detail_ratio is two-sided (1 = detail kept exactly); it has its own test below.
@pytest.mark.parametrize("name", [n for n in SCORES.list() if n != "detail_ratio"])
def test_every_score_is_per_frame_and_larger_for_worse(name):
    fn = build_score(OmegaConf.create({"name": name}))
    x = torch.rand(3, 3, 32, 32)
    noise = torch.rand_like(x)
    s_good = fn(x * 0.98 + noise * 0.02, x)
    s_bad = fn(x * 0.5 + noise * 0.5, x)
    assert s_good.shape == (3,)
    assert (s_bad > s_good).all()


def test_detail_ratio_drops_when_texture_is_blurred_and_rises_to_one_for_smooth_frames():
    def blur(x):
        return torch.nn.functional.avg_pool2d(x, 3, stride=1, padding=1, count_include_pad=False)

    textured = torch.rand(1, 3, 64, 64)
    blurred = blur(textured)
    flat = torch.full((1, 3, 64, 64), 0.4)
    assert float(detail_ratio_score(textured, textured)[0]) == pytest.approx(1.0)
    # What an autoencoder does to normal tissue: keeps a fraction of the detail.
    assert float(detail_ratio_score(blurred, textured)[0]) < 0.6
    # One value per frame, each frame on its own: [textured, flat] vs their blurs.
    batch = detail_ratio_score(blur(torch.cat([textured, flat])), torch.cat([textured, flat]))
    assert batch.shape == (2,) and batch[0] < 0.6 and float(batch[1]) == pytest.approx(1.0)
    # A smooth (smoked, defocused) frame is reproduced whole; eps keeps it finite.
    assert float(detail_ratio_score(flat, flat)[0]) == pytest.approx(1.0)
    # The same blur of a half-contrast frame gives the same ratio: texture level cancels.
    low = 0.5 + 0.5 * (textured - 0.5)
    assert float(detail_ratio_score(blur(low), low, eps=0.0)[0]) == pytest.approx(
        float(detail_ratio_score(blurred, textured, eps=0.0)[0]), rel=1e-4)


@pytest.mark.parametrize("shape", [(5, 3, 64, 64), (2, 3, 128, 96), (3, 1, 16, 16)])
def test_ssim_equals_torchmetrics(shape):
    """scores.ssim (the window as matrix products) is torchmetrics' SSIM, frame by frame,
    and the ssim loss is its batch mean, under bf16 autocast too (the window sums in fp32)."""
    from torchmetrics.functional.image import structural_similarity_index_measure as tm_ssim

    from anomalyzoo.scores import ssim
    g = torch.Generator().manual_seed(0)
    target = torch.rand(shape, generator=g)
    recon = (target + 0.3 * torch.randn(shape, generator=g)).clamp(0, 1)
    reference = tm_ssim(recon, target, data_range=1.0, reduction="none")
    assert torch.allclose(ssim(recon, target), reference, atol=1e-5)
    assert torch.allclose(ssim(target, target), torch.ones(shape[0]), atol=1e-5)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss = LOSSES.get("ssim")(recon, target)
    assert float(loss) == pytest.approx(1.0 - float(reference.mean()), abs=1e-5)


def test_score_key_names_only_settings_that_differ_from_the_defaults():
    from anomalyzoo.scores import score_key

    assert score_key(OmegaConf.create({"name": "patch_max", "patch": 16})) == "patch_max"
    assert score_key(OmegaConf.create({"name": "patch_max", "patch": 4})) == "patch_max[patch=4]"
    assert score_key(OmegaConf.create({"name": "detail_ratio", "eps": 0.5})) == "detail_ratio"
    # numbers compare by value: an int override of a float default is the same setting
    assert score_key(OmegaConf.create({"name": "detail_ratio", "eps": 1})) == \
        score_key(OmegaConf.create({"name": "detail_ratio", "eps": 1.0})) == "detail_ratio[eps=1]"


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_training_is_channels_last_and_a_diverging_rate_fails_at_either_precision(
        precision, tiny_saras, tmp_path):
    """fast.channels_last=auto builds the system channels-last at either precision (a fit's
    probe then measures both layouts: tests/engine/test_train_auto.py), and the sweep tests'
    diverging cell (lr=1e30) stops at a non-finite loss at both forced precisions, the probe
    refusing nothing when there is no finite reference (bf16 is emulated, and tiny, where the
    CPU has no native bf16)."""
    from conftest import compose_cfg, train_tiny

    from anomalyzoo.engine.build import build_system
    system = build_system(compose_cfg(["model=tiny_ae", f"trainer.precision={precision}"]))
    assert system.channels_last
    with pytest.raises(FloatingPointError, match="training loss is nan"):
        train_tiny(tiny_saras, tmp_path, f"trainer.precision={precision}", "model.optim.lr=1e30")

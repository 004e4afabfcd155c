"""Compose-based config tests: every registered option composes and instantiates."""
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import CONF_DIR, compose_cfg
from hydra.errors import MissingConfigException

from anomalyzoo.data.clips import clip_of
from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.engine.build import build_system
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.losses import build_loss
from anomalyzoo.models.focus import reads_focus
from anomalyzoo.registry import DATASETS, LOSSES, MODELS, SCORES, SKIPS, THRESHOLDS
from anomalyzoo.scores import build_score
from anomalyzoo.decision.thresholds import build_threshold

GROUPS = {"model": MODELS, "loss": LOSSES, "score": SCORES, "threshold": THRESHOLDS, "data": DATASETS}


@pytest.mark.parametrize("group", GROUPS)
def test_every_config_file_names_a_registered_component(group):
    files = {p.stem for p in (Path(CONF_DIR) / group).glob("*.yaml")}
    assert files, group
    for stem in files:
        cfg = compose_cfg([f"{group}={stem}"])
        assert cfg[group].name in GROUPS[group], f"conf/{group}/{stem}.yaml"


def test_default_config_is_the_best_detector_on_the_quick_paper_architecture():
    cfg = compose_cfg([])
    assert (cfg.model.name, cfg.data.name, cfg.threshold.name, cfg.score.name) == \
        ("resae_lite", "saras", "single", "detail_ratio")
    assert cfg.data.image_size == cfg.model.input_size == 64
    assert cfg.checkpoint.monitor == "train/rmse"  # the paper's best epoch, whatever the score


def test_the_missions_command_stays_the_papers_model():
    # model=best's score and threshold are a preset's: naming another model drops them
    cfg = compose_cfg(["model=resae", "data=saras", "threshold=dual"])
    assert (cfg.model.name, cfg.score.name, cfg.threshold.name) == ("resae", "rmse", "dual")
    assert cfg.checkpoint.monitor == "train/rmse"
    # and the command line still wins over the preset
    cfg = compose_cfg(["score=ssim"])
    assert (cfg.model.name, cfg.score.name, cfg.threshold.name) == ("resae_lite", "ssim", "single")


def test_resae_is_the_papers_configuration():
    cfg = compose_cfg(["model=resae"])
    assert cfg.model.input_size == 128 and cfg.model.skip == "residual"
    assert cfg.model.optim.lr == 1e-3 and cfg.model.batch_size == 64
    assert cfg.model.encoder.unit == "residual"


# fused needs finished member runs to build: tests/models/test_fused.py
@pytest.mark.parametrize("model", [m for m in MODELS.list() if m != "fused"])
def test_every_model_instantiates_and_reconstructs(model):
    cfg = compose_cfg([f"model={model}"])
    system = build_system(cfg)
    size = int(cfg.model.input_size)
    channels = clip_of(system.net).channels  # a temporal model takes a clip (data/clips.py)
    system.eval()
    x = torch.rand(2, channels, size, size)
    with torch.no_grad():
        if not system.reconstructs:  # a FrameScorer (colorhist)
            pixels = np.random.default_rng(0).random((8, size, size, channels))
            focus = np.linspace(1.0, 50.0, 8, dtype=np.float32)  # model=focus reads it
            normal = FrameSet((pixels * 255).astype(np.uint8),
                              np.zeros(8, np.int64), np.full(8, "normal"), np.full(8, "v"),
                              np.arange(8), focus=focus)
            system.net.fit(normal)
            if reads_focus(system.net):
                assert system.net.frame_errors(x, torch.ones(2)).shape == (2,)
            else:
                assert system.net.frame_errors(x).shape == (2,)
        else:
            assert system(x).shape == (2, 3, size, size)  # a frame predictor: the last frame


@pytest.mark.parametrize("loss", LOSSES.list())
def test_every_loss_instantiates(loss):
    fn = build_loss(compose_cfg([f"loss={loss}"]).loss)
    x = torch.rand(2, 3, 32, 32)
    assert float(fn(x, x)) == pytest.approx(0.0, abs=1e-4)


@pytest.mark.parametrize("score", SCORES.list())
def test_every_score_instantiates(score):
    fn = build_score(compose_cfg([f"score={score}"]).score)
    assert fn(torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32)).shape == (2,)


@pytest.mark.parametrize("threshold", THRESHOLDS.list())
def test_every_threshold_instantiates(threshold):
    policy = build_threshold(compose_cfg([f"threshold={threshold}"]).threshold)
    assert hasattr(policy, "fit") and hasattr(policy, "score")


@pytest.mark.parametrize("skip", ["none", "residual", "concat"])
def test_skip_style_is_a_one_word_override(skip):
    cfg = compose_cfg(["model=resae", f"model.skip={skip}"])
    net = build_system(cfg).net
    assert len(net.decoder.skips) == cfg.model.encoder.depth - 1
    assert all(type(m) is SKIPS.get(skip) for m in net.decoder.skips.values())


def test_bad_group_option_lists_choices():
    with pytest.raises(MissingConfigException) as err:
        compose_cfg(["model=nope"])
    assert "model/nope" in str(err.value)
    assert "resae" in str(err.value.options) and "unet_ae" in str(err.value.options)


def test_bad_component_name_in_config_lists_available():
    cfg = compose_cfg(["model=resae", "model.skip=bogus"])
    with pytest.raises(AnomalyzooError, match=r"unknown skip style 'bogus'; available: concat, none, residual"):
        build_system(cfg)


def test_bad_threshold_parameter_names_key():
    cfg = compose_cfg(["threshold=single", "+threshold.bogus=1"])
    with pytest.raises(AnomalyzooError, match="threshold 'single'"):
        build_threshold(cfg.threshold)


def test_experiment_best_is_the_default_detector():
    cfg = compose_cfg(["experiment=best"])
    assert cfg == compose_cfg([])
    assert (cfg.model.name, cfg.score.name, cfg.threshold.name) == \
        ("resae_lite", "detail_ratio", "single")
    assert cfg.model.skip == "residual"  # the paper's network, at 64 px
    build_threshold(cfg.threshold).fit(np.linspace(0.5, 1.5, 50))  # percentile fit works

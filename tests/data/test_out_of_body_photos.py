"""The out-of-body view is made of the photographs in the scikit-image wheel, offline."""
from __future__ import annotations

import shutil
import socket

import cv2
import numpy as np
import pytest

from anomalyzoo.data.synthetic import photos
from anomalyzoo.data.synthetic.anomalies import Span
from anomalyzoo.data.synthetic.photos import PHOTOS, photo_view
from anomalyzoo.data.synthetic.render import STYLES, Scene
from anomalyzoo.errors import AnomalyzooError


@pytest.fixture
def offline(monkeypatch):
    """No socket can be opened, and the photographs are read again under that block."""
    def refuse(*args, **kwargs):
        raise OSError("network blocked in this test")

    monkeypatch.setattr(socket, "socket", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    photos.load.cache_clear()
    yield
    photos.load.cache_clear()


def block_texture(image: np.ndarray, height: int = 64, block: int = 8) -> float:
    """Median over 8x8 blocks of the mean |Laplacian| at the model's 64 px: texture everywhere,
    not only along a few edges."""
    width = round(height * image.shape[1] / image.shape[0])
    grey = cv2.cvtColor(cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA),
                        cv2.COLOR_BGR2GRAY).astype(np.float32)
    lap = np.abs(cv2.Laplacian(grey, cv2.CV_32F))
    h, w = height // block * block, width // block * block
    return float(np.median(lap[:h, :w].reshape(h // block, block, w // block, block).mean((1, 3))))


def test_the_view_is_deterministic_full_size_and_built_offline(offline):
    view = photo_view(np.random.default_rng(7), (240, 320))
    assert view.shape == (240, 320, 3) and view.dtype == np.uint8
    assert np.array_equal(view, photo_view(np.random.default_rng(7), (240, 320)))
    assert not np.array_equal(view, photo_view(np.random.default_rng(8), (240, 320)))


def test_the_view_is_textured_all_over_at_the_models_scale(offline):
    textures = [block_texture(photo_view(np.random.default_rng(seed), (240, 320)))
                for seed in range(6)]
    # A room drawn from cv2 primitives (flat fills, anti-aliased edges, a fabric noise) scores
    # 13-29 here, mean 19, over these seeds; the photographs 23-35, mean 31.
    assert np.mean(textures) > 25
    assert min(textures) > 15


def test_out_of_body_frames_are_sharp_and_the_same_for_a_seed(offline):
    def peak(kind):
        spans = [Span(kind, 4, 19)] if kind else []
        scene = Scene((3, 1), STYLES["saras"], (96, 64), 25, 20, spans, 1.0)
        return [f.image for f in scene.frames()][12]

    outside = peak("out_of_body")
    assert outside.shape == (64, 96, 3)
    assert np.array_equal(outside, peak("out_of_body"))
    grey = lambda image: cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    # in focus: more fine structure than the tissue it replaces
    sharpness = lambda image: cv2.Laplacian(grey(image), cv2.CV_32F).var()
    assert sharpness(outside) > 1.5 * sharpness(peak(None))


def test_a_photograph_other_than_the_pinned_one_is_refused_naming_its_file(tmp_path, monkeypatch):
    shutil.copy(photos.data_dir() / PHOTOS[0].file, tmp_path / PHOTOS[0].file)
    with open(tmp_path / PHOTOS[0].file, "ab") as f:
        f.write(b"\0")
    monkeypatch.setattr(photos, "data_dir", lambda: tmp_path)
    photos.load.cache_clear()
    with pytest.raises(AnomalyzooError, match="scikit-image==0.26.0") as error:
        photos.load(PHOTOS[0])
    assert error.value.path == str(tmp_path / PHOTOS[0].file)
    photos.load.cache_clear()


def test_without_scikit_image_the_error_says_what_to_install(monkeypatch):
    monkeypatch.setattr(photos.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(AnomalyzooError, match="pip install 'scikit-image==0.26.0'"):
        photos.data_dir()

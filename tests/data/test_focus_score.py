"""The native focus measure (data/preprocess.focus_measure), its cache sidecar, and model=focus."""
from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest
import torch
from conftest import compose_cfg, train_tiny

from anomalyzoo.data.cache import FrameCache, file_identity
from anomalyzoo.data.clips import ClipSpec, clip_view
from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.data.preprocess import focus_measure, preprocess_frame
from anomalyzoo.data.synthetic.render import STYLES, Scene
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.focus import NativeFocusScorer


@pytest.fixture(scope="module")
def sharp_frame() -> np.ndarray:
    """One generated endoscopic frame at a native size, with its full detail (BGR)."""
    scene = Scene((3,), STYLES["saras"], (774, 434), 25.0, 1, [], 1.0)  # SARAS's native size
    return next(scene.frames()).image


def test_blur_lowers_the_native_measure_where_the_64_px_frame_hides_it(sharp_frame):
    # a defocus of 1 native pixel (the generator's Defocus ramps through it to 2.7 px here)
    blurred = cv2.GaussianBlur(sharp_frame, (0, 0), 1.0)
    native = focus_measure(sharp_frame), focus_measure(blurred)
    assert native[1] < 0.4 * native[0]  # measured: 0.29
    small = [focus_measure(cv2.cvtColor(preprocess_frame(f, 64), cv2.COLOR_RGB2BGR))
             for f in (sharp_frame, blurred)]
    assert small[1] > 0.85 * small[0]  # measured: 0.93; the resize averaged the blur away


def test_the_video_decoder_s_luma_gives_the_measure_of_the_grey_frame(sharp_frame):
    import av

    frame = av.VideoFrame.from_ndarray(sharp_frame, format="bgr24").reformat(format="yuv420p")
    y = frame.to_ndarray()[:frame.height]  # the Y plane of PyAV's yuv420p array
    assert focus_measure(frame) == pytest.approx(focus_measure(np.ascontiguousarray(y)))
    assert focus_measure(np.rot90(sharp_frame).copy()) == pytest.approx(focus_measure(sharp_frame))


def test_the_cache_index_holds_each_frame_s_native_focus_and_frame_sets_read_it(tmp_path,
                                                                              sharp_frame):
    sharp = sharp_frame[100:164, 300:396]  # small images: a detailed part of the frame
    images = [sharp, cv2.GaussianBlur(sharp, (0, 0), 2.0), sharp[::-1].copy()]
    (tmp_path / "imgs").mkdir()
    paths = [tmp_path / "imgs" / f"img_{i}.png" for i in range(3)]
    for path, image in zip(paths, images):
        cv2.imwrite(str(path), image)
    cache = FrameCache(tmp_path / "cache", 16, 1)
    entry = cache.images(paths, [0, 1, 2], "normal")
    want = [focus_measure(cv2.imread(str(p))) for p in paths]
    assert entry.focus.dtype == np.float32
    np.testing.assert_allclose(entry.focus, want, rtol=1e-6)
    npy = cache.entry_path("normal", {"images": [[str(p.resolve()), p.stat().st_size,
                                                  p.stat().st_mtime_ns] for p in paths]})
    index = json.loads(npy.with_suffix(".json").read_text())
    assert index["focus"] == [float(np.float32(f)) for f in want]  # beside the frame indices
    assert sorted(p.name for p in npy.parent.iterdir()) == [npy.stem + ".json", npy.name]
    assert entry.focus[1] < entry.focus[0]  # the blurred copy
    # read again (memory-mapped): a FrameSet over a subset of the entry finds its frames' focus
    again = cache.images(paths, [0, 1, 2], "normal")
    n = len(again.frames)
    fs = FrameSet(again.frames, np.zeros(n, np.int64), np.full(n, "normal"), np.full(n, "v"),
                  again.frame_index)
    picked = FrameSet.concat([fs.subset(np.array([False, True, True])), fs])
    np.testing.assert_allclose(picked.native_focus(), np.asarray(want)[[1, 2, 0, 1, 2]], rtol=1e-6)
    # a temporal model's clips (a fused model's clip): each clip's last frame's focus
    clips = clip_view(fs, ClipSpec(2, 1))
    np.testing.assert_allclose(clips.native_focus(), np.asarray(want)[[1, 2]], rtol=1e-6)
    # an entry from before the measure is read as before, and says which entry lacks it
    del index["focus"]
    npy.with_suffix(".json").write_text(json.dumps(index))
    old = cache.images(paths, [0, 1, 2], "normal")
    assert old.focus is None and old.frames.shape == (3, 16, 16, 3)
    with pytest.raises(AnomalyzooError, match="without native focus") as err:
        FrameSet(old.frames, np.zeros(3, np.int64), np.full(3, "normal"), np.full(3, "v"),
                 old.frame_index).native_focus()
    assert err.value.path == str(npy)


def test_an_image_list_entry_is_keyed_by_its_frame_indices(tmp_path, sharp_frame):
    paths = [tmp_path / f"{n}.png" for n in (5, 6)]
    for path in paths:
        cv2.imwrite(str(path), sharp_frame[:32, :32])
    cache = FrameCache(tmp_path / "cache", 8, 1)
    numbered = cache.images(paths, [5, 6], "v")  # frame numbers from the names
    ordered = cache.images(paths, [0, 1], "v")   # the same images in order: the key of before
    assert numbered.frame_index.tolist() == [5, 6] and ordered.frame_index.tolist() == [0, 1]
    assert len(list(cache.dir.glob("*.npy"))) == 2
    # an entry of before, under the 0..n-1 key, that holds other indices is rebuilt, not read
    old = cache.entry_path("v", {"images": [file_identity(p) for p in paths]}).with_suffix(".json")
    index = json.loads(old.read_text())
    old.write_text(json.dumps({**index, "frame_index": [5, 6]}))
    assert cache.images(paths, [0, 1], "v").frame_index.tolist() == [0, 1]
    assert json.loads(old.read_text())["frame_index"] == [0, 1]


def test_the_focus_score_rises_as_focus_falls():
    net = NativeFocusScorer()
    errors = net.frame_errors(torch.zeros(3, 3, 8, 8), torch.tensor([400.0, 40.0, 0.0]))
    top = np.log1p(1020.0 ** 2)  # the sharpest an 8-bit frame's Laplacian can be: error 0
    assert errors.tolist() == pytest.approx([top - np.log(401.0), top - np.log(41.0), top])
    assert net.frame_errors(torch.zeros(1, 3, 8, 8), torch.tensor([1020.0 ** 2])).item() == 0
    with pytest.raises(AnomalyzooError, match="native focus") as err:
        net.frame_errors(torch.zeros(1, 3, 8, 8))
    assert err.value.key == "model"


def test_a_focus_member_joins_model_fused_by_robust_z(tmp_path, sharp_frame):
    from anomalyzoo.deploy.paths import Artifacts
    from anomalyzoo.deploy.predictor import compute_errors, predictor
    from anomalyzoo.models.fused import FusedDetector, MaxZ, Member

    sharp = cv2.resize(sharp_frame, (194, 108), interpolation=cv2.INTER_AREA)  # small, detailed
    paths = []
    rng = np.random.default_rng(0)
    for i, sigma in enumerate([0, 0, 0.7, 0, 3.0]):  # frames 2 and 4 blurred
        paths.append(tmp_path / f"img_{i}.png")
        image = cv2.GaussianBlur(sharp, (0, 0), sigma) if sigma else sharp
        noise = rng.integers(-1, 2, image.shape)  # each frame its own sensor noise
        cv2.imwrite(str(paths[-1]), np.clip(image + noise, 0, 255).astype(np.uint8))
    entry = FrameCache(tmp_path / "cache", 16, 1).images(paths, range(5), "v")
    fs = FrameSet(entry.frames, np.zeros(5, np.int64), np.full(5, "normal"), np.full(5, "v"),
                  entry.frame_index)
    fused = FusedDetector([Member(NativeFocusScorer(), None, False)], MaxZ(1))
    fused.fit(fs)  # outside Lightning: the members read the frames' native focus
    raw = np.log1p(1020.0 ** 2) - np.log1p(fs.native_focus().astype(np.float64))
    mad = 1.4826 * np.median(np.abs(raw - np.median(raw)))
    want = (raw - np.median(raw)) / mad
    errors = compute_errors(predictor(Artifacts(fused, 16), "32-true", score_fns={"e": None}), fs)
    np.testing.assert_allclose(errors["e"], want, rtol=1e-3)  # the member errors are float32
    z = errors["e"]
    assert z[4] > z[2] > 100 and np.abs(z[[0, 1, 3]]).max() < 1  # measured: 597, 324; <= 0.67
    # pixels alone (an ONNX graph's input): one line naming the members, not a traceback
    with pytest.raises(AnomalyzooError, match="model=focus member") as err:
        fused.observe(torch.zeros(2, 3, 16, 16))
    assert err.value.key == "model.members"


def robust_z(calib: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """model=fused's normalisation of one member's errors by its calibration errors; its
    medians are torch's, the lower middle value of an even count."""
    def median(x):
        return np.sort(x)[(len(x) - 1) // 2]

    center = median(calib)
    return (errors - center) / (1.4826 * median(np.abs(calib - center)))


def test_a_fused_fit_with_a_focus_member_trains_it_and_streams_as_its_test_stage(tiny_saras,
                                                                                 tmp_path):
    from helpers.streams import read_jsonl, stream_run

    from anomalyzoo.tasks import run
    from anomalyzoo.runs.errors_store import ErrorStore

    members = ("model.members=[{model: colorhist, overrides: ['model.input_size=32']}, "
               "{model: focus, overrides: ['model.input_size=32']}]")
    # what cannot work is refused before any member trains: the ONNX graph takes pixels only
    with pytest.raises(AnomalyzooError, match="native focus") as err:
        train_tiny(tiny_saras, tmp_path / "onnx", "model=fused", "model.input_size=32",
                   members, "infer.path=onnx")
    assert err.value.key == "infer.path" and not (tmp_path / "onnx" / "run" / "members").exists()
    fused = train_tiny(tiny_saras, tmp_path, "model=fused", "model.input_size=32", members)
    assert sorted(p.name for p in (fused / "members").iterdir()) == ["0_colorhist", "1_focus"]
    # max_z over each member's robust z, fitted on its calibration errors (its own run's)
    z = []
    for member in ("0_colorhist", "1_focus"):
        store = ErrorStore.load(fused / "members" / member)
        key = store.score_keys("test")[0]
        z.append(robust_z(store.errors("calib", key), store.errors("test", key)))
    got = ErrorStore.load(fused)
    got = got.errors("test", got.score_keys("test")[0])
    np.testing.assert_allclose(got, np.maximum(*z), rtol=1e-4, atol=1e-4)
    assert (z[1] > z[0]).any()  # the focus member decides some frames
    # the stream from the run directory measures each decoded frame: the test stage's errors
    stream_run(fused, tiny_saras / "test" / "test_2.mp4", tmp_path / "stream",
               "stream.smoothing=none")
    rows = read_jsonl(tmp_path / "stream" / "stream.jsonl")
    with open(fused / "scores.csv") as f:
        stage = {int(r["frame"]): float(r["error"]) for r in csv.DictReader(f)
                 if r["video"] == "test_2"}
    assert sorted(r["frame"] for r in rows) == sorted(stage) and len(rows) > 0
    np.testing.assert_allclose([r["error"] for r in rows], [stage[r["frame"]] for r in rows],
                               rtol=1e-4, atol=1e-5)
    with pytest.raises(AnomalyzooError, match="native focus") as err:
        run(compose_cfg(["task=export", f"from_run={fused}", f"run_dir={tmp_path / 'exp'}"]))
    assert err.value.key == "model" and not (tmp_path / "exp").exists()


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])  # what auto picks without/with bf16
def test_model_focus_fits_tests_and_streams_and_export_refuses_it(tiny_saras, tmp_path, precision):
    from omegaconf import OmegaConf
    from data_fixtures import write_frames
    from helpers.streams import read_jsonl, stream_run

    from anomalyzoo.data import build_splits
    from anomalyzoo.tasks import run
    from anomalyzoo.runs.errors_store import ErrorStore

    run_dir = train_tiny(tiny_saras, tmp_path, "model=focus", "model.input_size=32",
                         f"trainer.precision={precision}")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["threshold"]["name"] == "single" and not metrics["warnings"]
    # every stored error is the score of that frame's native focus, in the split's order
    splits = build_splits(OmegaConf.load(run_dir / "config.yaml").data)
    store = ErrorStore.load(run_dir)
    for split in ("calib", "test"):
        focus = splits[split].native_focus()
        assert len(focus) == len(splits[split]) > 0
        for key in store.score_keys(split):
            want = np.log1p(1020.0 ** 2) - np.log1p(focus.astype(np.float64))
            np.testing.assert_allclose(store.errors(split, key), want, rtol=1e-6)
    # the stream measures each decoded frame in its reader: the test stage's errors exactly
    summary = stream_run(run_dir, tiny_saras / "test" / "test_1.mp4", tmp_path / "stream",
                         "stream.smoothing=none")
    assert summary["completed"] and summary["infer_path"] == "eager"
    rows = read_jsonl(tmp_path / "stream" / "stream.jsonl")
    with open(run_dir / "scores.csv") as f:
        stage = [r for r in csv.DictReader(f) if r["video"] == "test_1"]
    assert [r["frame"] for r in rows] == [int(r["frame"]) for r in stage] and len(rows) > 0
    np.testing.assert_allclose([r["error"] for r in rows], [float(r["error"]) for r in stage],
                               rtol=1e-6)
    assert [r["label"] for r in rows] == [int(r["prediction"]) for r in stage]
    # a frame folder (data=frames) is measured on its images as the frame cache reads them
    folder = write_frames(tmp_path / "VID07", [3, 4, 9])
    stream_run(run_dir, folder, tmp_path / "folder", "data=frames", "data.fps=1",
               "stream.stride=1")
    rows = read_jsonl(tmp_path / "folder" / "stream.jsonl")
    focus = [focus_measure(cv2.imread(str(folder / f"{n:06d}.png"))) for n in (3, 4, 9)]
    assert [r["frame"] for r in rows] == [3, 4, 9]
    np.testing.assert_allclose([r["error"] for r in rows],
                               np.log1p(1020.0 ** 2) - np.log1p(np.float32(focus)), rtol=1e-6)
    with pytest.raises(AnomalyzooError, match="infer.path=eager") as err:
        stream_run(run_dir, folder, tmp_path / "onnx", "data=frames", "data.fps=1",
                   "infer.path=onnx")
    assert err.value.key == "infer.path" and not (tmp_path / "onnx").exists()
    with pytest.raises(AnomalyzooError, match="native focus") as err:
        run(compose_cfg(["task=export", f"from_run={run_dir}", f"run_dir={tmp_path / 'exp'}"]))
    assert err.value.key == "model"

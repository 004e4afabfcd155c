"""The synthetic endoscopy generator: layouts, annotations, determinism, effects."""
from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from anomalyzoo.data.synthetic import DEFAULTS, SUPPORTED_TYPES, generate
from anomalyzoo.data.synthetic import writer
from anomalyzoo.data.synthetic.anomalies import Span
from anomalyzoo.data.synthetic.params import resolve
from anomalyzoo.data.synthetic.render import STYLES, Scene
from anomalyzoo.data.synthetic.schedule import (DURATIONS_S, MIN_GAP_SHARE, assign_types,
                                                place_sparse_spans, sparse_events_per_video)
from anomalyzoo.data.synthetic.workflow import PHASES, TOOLS
from anomalyzoo.errors import AnomalyzooError

TINY = dict(width=96, height=64, normal_videos=2, test_videos=1, frames=30, test_frames=50,
            workers=1)


@pytest.fixture(scope="session")
def cholec80(tmp_path_factory) -> Path:
    return generate("cholec80", tmp_path_factory.mktemp("c80") / "cholec80", **TINY)


@pytest.fixture(scope="session")
def saras(tmp_path_factory) -> Path:
    return generate("saras", tmp_path_factory.mktemp("saras") / "saras", **TINY)


def decode(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            return frames
        frames.append(frame)


def read_rows(path: Path, delimiter: str) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f, delimiter=delimiter))
    return rows[0], rows[1:]


def test_cholec80_layout_has_every_file_with_exact_headers(cholec80):
    for n in ("01", "02", "03"):
        assert (cholec80 / "videos" / f"video{n}.mp4").stat().st_size > 0
        header, _ = read_rows(cholec80 / "phase_annotations" / f"video{n}-phase.txt", "\t")
        assert header == ["Frame", "Phase"]
        header, _ = read_rows(cholec80 / "tool_annotations" / f"video{n}-tool.txt", "\t")
        assert header == ["Frame", *TOOLS]
    assert (cholec80 / "anomalies.csv").read_text().splitlines()[0] == "video,start_frame,end_frame,type"


def test_phase_file_has_one_row_per_decoded_frame_in_procedural_order(cholec80):
    for n, length in (("01", 30), ("03", 50)):
        frames = decode(cholec80 / "videos" / f"video{n}.mp4")
        assert len(frames) == length
        assert frames[0].shape == (64, 96, 3)
        _, rows = read_rows(cholec80 / "phase_annotations" / f"video{n}-phase.txt", "\t")
        assert [int(r[0]) for r in rows] == list(range(length))
        order = [PHASES.index(r[1]) for r in rows]
        assert order == sorted(order)  # contiguous segments in the canonical order


def test_tool_rows_every_25_frames_with_binary_values(cholec80):
    _, rows = read_rows(cholec80 / "tool_annotations" / "video03-tool.txt", "\t")
    assert [int(r[0]) for r in rows] == [0, 25]
    assert all(v in ("0", "1") for r in rows for v in r[1:])


def test_anomaly_spans_lie_inside_test_videos(cholec80):
    _, rows = read_rows(cholec80 / "anomalies.csv", ",")
    assert rows, "the test video must contain anomalies"
    for video, start, end, kind in rows:
        assert video == "video03"  # videos 01-02 are normal
        assert 0 <= int(start) <= int(end) < 50
        assert kind in DEFAULTS["cholec80"]["types"]


def test_saras_layout_names_clips_by_stem(saras):
    assert sorted(p.name for p in (saras / "train").iterdir()) == ["clip_01.mp4", "clip_02.mp4"]
    assert [p.name for p in (saras / "test").iterdir()] == ["test_01.mp4"]
    assert len(decode(saras / "test" / "test_01.mp4")) == 50
    _, rows = read_rows(saras / "anomalies.csv", ",")
    assert {r[0] for r in rows} == {"test_01"}
    assert {r[3] for r in rows} <= set(SUPPORTED_TYPES)


def test_same_seed_same_files_other_seed_different(tmp_path):
    small = dict(TINY, normal_videos=1, frames=8, test_frames=24)
    a = generate("cholec80", tmp_path / "a", seed=3, **small)
    b = generate("cholec80", tmp_path / "b", seed=3, **small)
    c = generate("cholec80", tmp_path / "c", seed=4, **small)
    assert (a / "anomalies.csv").read_text() == (b / "anomalies.csv").read_text()
    first = [decode(root / "videos" / "video01.mp4")[0] for root in (a, b, c)]
    assert first[0].tobytes() == first[1].tobytes()
    assert first[0].tobytes() != first[2].tobytes()


def test_existing_root_is_never_overwritten_and_no_staging_dir_is_left(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    (root / "keep.txt").write_text("user data")
    with pytest.raises(AnomalyzooError, match="not empty") as error:
        generate("saras", root, **TINY)
    assert error.value.path == str(root)
    assert (root / "keep.txt").read_text() == "user data"
    assert [p.name for p in tmp_path.iterdir()] == ["data"]


def test_a_failed_render_leaves_neither_root_nor_staging(tmp_path, monkeypatch):
    def crash(*args, **kwargs):
        raise RuntimeError("renderer crashed")
    monkeypatch.setattr(writer, "render_all", crash)
    with pytest.raises(RuntimeError):
        generate("cholec80", tmp_path / "data", **TINY)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("layout, params, key", [
    ("endovis", {}, "layout"),
    ("cholec80", {"colour": "red"}, "colour"),
    ("cholec80", {"types": ["bleeding", "explosion"]}, "types"),
    ("saras", {"width": 95}, "width"),
    ("saras", {"intensity": 0}, "intensity"),
    ("saras", {"schedule": "bursty"}, "schedule"),
    ("saras", {"schedule": "sparse", "gap_s": -5}, "gap_s"),
    ("saras", {"schedule": "sparse", "test_frames": 4000, "durations_s": {"smoke": [9, 3]}},
     "durations_s.smoke"),
    ("saras", {"schedule": "sparse", "test_frames": 4000, "durations_s": {"smoke": 5}},
     "durations_s.smoke"),
    ("saras", {"schedule": "sparse", "test_frames": 4000, "durations_s": {"bleeding": [5, 9]}},
     "durations_s"),  # not one of the copy's types
    ("saras", {"schedule": "sparse", "test_frames": 600}, "test_frames"),  # 24 s: too short
    ("saras", {"calib_videos": 30}, "calib_videos"),
    ("saras", {"calib_frames": 4}, "calib_frames"),
])
def test_bad_arguments_name_their_key(tmp_path, layout, params, key):
    with pytest.raises(AnomalyzooError) as error:
        generate(layout, tmp_path / "x", **params)
    assert error.value.key == key
    assert not (tmp_path / "x").exists()


def render(kind: str | None, frame_indices: list[int], size=(160, 96)) -> list[np.ndarray]:
    """Frames of one cholec80-style scene, with a single span [20, 49] of ``kind``."""
    spans = [Span(kind, 20, 49)] if kind else []
    frames = [f.image for f in Scene((1, 80, 1), STYLES["cholec80"], size, 25, 50, spans, 1.0).frames()]
    return [frames[i] for i in frame_indices]


def inside_circle(image: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    return np.hypot(xx - w / 2, yy - h / 2) < 0.35 * w


def local_contrast(image: np.ndarray) -> float:
    """Mean 7x7 standard deviation of the scene, sensor noise smoothed away first."""
    grey = cv2.GaussianBlur(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32), (0, 0), 1.0)
    local_mean = cv2.blur(grey, (7, 7))
    local_sq = cv2.blur(grey * grey, (7, 7))
    return float(np.sqrt(np.maximum(local_sq - local_mean ** 2, 0))[inside_circle(image)].mean())


def laplacian_variance(image: np.ndarray) -> float:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return float(cv2.Laplacian(grey, cv2.CV_32F)[inside_circle(image)].var())


def saturation(image: np.ndarray) -> float:
    return float(cv2.cvtColor(image, cv2.COLOR_BGR2HSV)[..., 1][inside_circle(image)].mean())


def test_smoke_veil_lowers_saturation_contrast_and_detail_and_brightens():
    before, peak = render("smoke", [19, 35])
    mask = inside_circle(before)
    assert saturation(peak) < 0.85 * saturation(before)
    assert local_contrast(peak) < 0.7 * local_contrast(before)
    assert laplacian_variance(peak) < laplacian_variance(before)
    assert peak[mask].mean() > before[mask].mean()  # scattered light brightens the view


def test_defocus_lowers_laplacian_variance():
    before, peak = render("defocus", [19, 35])
    assert laplacian_variance(peak) < 0.5 * laplacian_variance(before)


def test_bleeding_reddens_a_local_region_absorbing_green_and_blue():
    clean, bleeding = render(None, [42])[0], render("bleeding", [42])[0]
    changed = np.abs(clean.astype(int) - bleeding.astype(int)).max(-1) > 25
    assert 0.005 < changed.mean() < 0.3  # local, not the whole view
    b0, g0, r0 = clean[changed].astype(float).mean(0)
    b1, g1, r1 = bleeding[changed].astype(float).mean(0)
    assert b1 + g1 < b0 + g0  # blood absorbs green and blue (its thin rim can be brighter red)
    assert g1 / r1 < g0 / r0


def test_blocked_view_covers_most_of_the_view():
    clean, blocked = render(None, [35])[0], render("blocked_view", [35])[0]
    changed = np.abs(clean.astype(int) - blocked.astype(int)).max(-1) > 25
    assert changed[inside_circle(clean)].mean() > 0.5


def test_camera_out_passes_a_dark_tube_then_shows_the_outside():
    before, transit, outside = render("camera_out", [19, 26, 35])
    mask = inside_circle(before)
    assert transit[mask].mean() < before[mask].mean()  # inside the trocar: dark
    b, g, r = before[mask].astype(float).mean(0)
    b1, g1, r1 = outside[mask].astype(float).mean(0)
    assert r1 / g1 < 0.7 * r / g  # drapes, gloves, lamp: the red of tissue is gone


def test_a_new_generator_version_never_reuses_an_old_synthetic_copy(monkeypatch):
    import anomalyzoo.data.synthetic as synthetic
    from omegaconf import OmegaConf

    from anomalyzoo.data.sources.roots import synthetic_root

    cfg = OmegaConf.create({"cache_dir": "/cache", "synthetic": {"seed": 0}})
    old = synthetic_root(cfg, "cholec80")
    assert old == synthetic_root(cfg, "cholec80")
    monkeypatch.setattr(synthetic, "GENERATOR_VERSION", synthetic.GENERATOR_VERSION + 1)
    assert synthetic_root(cfg, "cholec80") != old


def test_out_of_body_shows_a_sharp_outside_unlike_camera_outs_blur():
    before, outside = render("out_of_body", [19, 35])
    blurred = render("camera_out", [35])[0]
    mask = inside_circle(before)
    b, g, r = before[mask].astype(float).mean(0)
    b1, g1, r1 = outside[mask].astype(float).mean(0)
    assert r1 / g1 < 0.8 * r / g  # the room, not red tissue
    # in focus: more fine structure than the tissue it replaced, far more than camera_out's
    assert laplacian_variance(outside) > laplacian_variance(before)
    assert laplacian_variance(outside) > 2 * laplacian_variance(blurred)


def test_out_of_body_renders_into_a_tiny_video(tmp_path):
    root = generate("saras", tmp_path / "s", width=64, height=48, normal_videos=0, test_videos=1,
                    test_frames=24, types=["out_of_body"], workers=1)
    assert len(decode(root / "test" / "test_01.mp4")) == 24
    _, rows = read_rows(root / "anomalies.csv", ",")
    assert [r[3] for r in rows] == ["out_of_body"]


LONG = dict(fps=10, test_frames=4200, schedule="sparse", gap_s=90)


def sparse_plan(layout: str, seed: int = 0, **params):
    cfg = resolve(layout, {**LONG, "seed": seed, "test_videos": 12, **params})
    return cfg, [j for j in writer.plan_jobs(layout, cfg) if j.spans]


def test_sparse_spans_are_apart_inside_the_video_and_last_their_types_range():
    cfg, jobs = sparse_plan("saras")
    least = MIN_GAP_SHARE * cfg["gap_s"] * cfg["fps"]
    gaps = []
    for job in jobs:
        starts = np.array([s.start for s in job.spans] + [job.n_frames])
        ends = np.array([-1] + [s.end for s in job.spans])
        stretches = starts - ends - 1  # normal frames before, between and after the spans
        assert (stretches >= least - 1).all()
        gaps += stretches.tolist()
        for s in job.spans:
            lo, hi = DURATIONS_S[s.type]
            assert lo * 10 - 1 <= s.end - s.start + 1 <= hi * 10 + 1
    assert 60 < np.mean(gaps) / cfg["fps"] < 120  # an event every minute and a half or so
    anomalous = sum(s.end - s.start + 1 for j in jobs for s in j.spans)
    assert anomalous / sum(j.n_frames for j in jobs) < 0.15  # sparse, unlike the 30-40 % clips


def test_sparse_schedule_covers_every_type_and_is_deterministic():
    for layout in ("saras", "cholec80"):
        cfg, jobs = sparse_plan(layout)
        kinds = [s.type for j in jobs for s in j.spans]
        assert set(kinds) == set(cfg["types"])
        assert len(kinds) >= 30 and min(kinds.count(t) for t in cfg["types"]) >= 6
    assert sparse_plan("saras")[1] == sparse_plan("saras")[1]
    assert sparse_plan("saras")[1] != sparse_plan("saras", seed=1)[1]


def test_sparse_events_per_video_follow_the_mean_gap():
    durations = {"smoke": (10.0, 10.0)}
    assert sparse_events_per_video(400, 90, durations) == 3  # 4 gaps of 90 + 3 events of 10
    assert sparse_events_per_video(100, 90, durations) == 1
    rng = np.random.default_rng(0)
    spans = place_sparse_spans(rng, 4000, 10, ["smoke"] * 3, 90, durations)
    assert [s.end - s.start + 1 for s in spans] == [100] * 3
    types = assign_types(rng, ("a", "b"), 3, 2)
    assert sorted(sum(types, [])) == ["a", "a", "a", "b", "b", "b"]


def test_calibration_videos_can_be_longer_than_training_videos():
    cfg = resolve("saras", {"normal_videos": 5, "calib_videos": 2, "frames": 40, "calib_frames": 90})
    lengths = [j.n_frames for j in writer.plan_jobs("saras", cfg) if not j.spans][:5]
    assert lengths == [40, 40, 40, 90, 90]


def test_long_data_configs_describe_an_hour_of_sparse_events():
    from anomalyzoo.config import compose
    from anomalyzoo.data.sources.roots import synthetic_params

    for layout in ("saras", "cholec80"):
        data = compose([f"data={layout}_long"]).data
        cfg, jobs = sparse_plan(layout, **{k: v for k, v in synthetic_params(data).items()
                                           if k != "seed"})
        normal = sum(j.n_frames - sum(s.end - s.start + 1 for s in j.spans) for j in jobs)
        assert normal / cfg["fps"] >= 3600
        assert sum(len(j.spans) for j in jobs) >= 30

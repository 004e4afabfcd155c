"""Temporal detectors: clips from the frame cache, the two temporal models, and their parity.

The synthetic test videos encode each frame's native index in its pixels (data_fixtures
``encode_frame``), so a clip's frames can be read back and checked to be the frames before
it in its own video. ``temporal_runs`` trains each temporal model once per session on the
tiny SARAS layout; every other test streams, exports, re-scores or fuses those runs.
"""
import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import compose_cfg, rank_bf16_first
from data_fixtures import data_cfg, frame_ids, write_folder
from helpers.streams import BF16_REL_TOLERANCE, read_jsonl, stream_run

from anomalyzoo.data import build_splits
from anomalyzoo.data.clips import ClipBuffer, ClipSpec, clip_view
from anomalyzoo.engine.build import load_system
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.common_frames import evaluate_on_common
from anomalyzoo.runs.rundir import RunDir

VIDEO = "test_2"
CLIP = {"framepred": ClipSpec(4, 2), "motion_gauss": ClipSpec(5, 2)}  # their conf/model defaults


def fit_tiny(tiny_saras: Path, out: Path, model: str, *overrides: str) -> Path:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: no OpenMP contention on a shared 2-core box
    try:
        run(compose_cfg([f"model={model}", "model.input_size=32", f"data.root={tiny_saras}",
                         "data.stride=2", "data.calib_videos=1", f"data.cache_dir={out / 'cache'}",
                         f"run_dir={out / 'run'}", "trainer.max_epochs=1",
                         "trainer.enable_progress_bar=false", "bootstrap.resamples=0", *overrides]))
    finally:
        torch.set_num_threads(threads)
    return out / "run"


RUNS = ("framepred-32-true", "framepred-bf16-mixed", "motion_gauss")


@pytest.fixture(scope="session")
def temporal_runs(tiny_saras, tmp_path_factory):
    """``temporal_runs(name)``: each temporal model trained once per session, the frame
    predictor at both forced precisions (bf16 emulated, slow but tiny, where the CPU has no
    native bf16)."""
    made: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in made:
            model, _, precision = name.partition("-")
            extra = [f"trainer.precision={precision}"] if precision else []
            made[name] = fit_tiny(tiny_saras, tmp_path_factory.mktemp(name), model, *extra)
        return made[name]

    return get


@pytest.fixture(scope="session")
def temporal_exports(temporal_runs, tmp_path_factory):
    """``temporal_exports(name)``: ``task=export`` of each temporal run, made once (an ONNX
    export takes seconds); a test that edits one edits a copy."""
    made: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in made:
            out = tmp_path_factory.mktemp(f"export-{name}") / "export"
            run(compose_cfg(["task=export", f"from_run={temporal_runs(name)}", f"run_dir={out}"]))
            made[name] = out
        return made[name]

    return get


def model_of(run_dir: Path) -> str:
    return json.loads((run_dir / "metrics.json").read_text())["params"]["model"]


def stage_errors(run_dir: Path, video: str = VIDEO) -> dict[int, float]:
    with open(run_dir / "scores.csv") as f:
        return {int(r["frame"]): float(r["error"]) for r in csv.DictReader(f) if r["video"] == video}


def test_a_clip_is_the_frames_before_it_in_its_own_video(tiny_saras, tmp_path):
    splits = build_splits(data_cfg("saras", tmp_path / "cache", stride=2, calib_videos=1,
                                   root=str(tiny_saras)))
    test, spec = splits["test"], ClipSpec(length=3, stride=2)
    clips = clip_view(test, spec)
    # the first span = 4 cached frames of each of the two test videos have no full history
    assert len(clips) == len(test) - 2 * spec.span
    assert clips.frames.shape == (len(clips), 16, 16, 9)
    for i in range(len(clips)):
        frames = np.asarray(clips.frames[i]).reshape(16, 16, 3, 3).transpose(2, 0, 1, 3)
        last = int(clips.frame_index[i])  # native index; the cache keeps every 2nd frame
        assert frame_ids(frames) == [last - 8, last - 4, last]
    held = test.subset((test.videos == VIDEO) & (test.frame_index >= 2 * spec.span))
    assert list(held.frame_index) == list(clips.frame_index[clips.videos == VIDEO])
    assert list(clips.labels) == list(test.labels[np.isin(test.frame_index, clips.frame_index)
                                                  & (test.frame_index >= 2 * spec.span)])
    # a subset of clips (a strided validation split) keeps them clips
    every_other = clips.subset(np.arange(len(clips)) % 2 == 0)
    np.testing.assert_array_equal(np.asarray(every_other.frames[1]), np.asarray(clips.frames[2]))
    # train and calib hold normal frames only; a clip's history is its video's, anomalous or not
    assert len(clip_view(splits["train"], spec)) == len(splits["train"]) - 3 * spec.span


def test_the_streams_ring_buffer_makes_the_clips_offline_evaluation_makes(tiny_saras, tmp_path):
    splits = build_splits(data_cfg("saras", tmp_path / "cache", stride=2, calib_videos=1,
                                   root=str(tiny_saras)))
    video = splits["test"].subset(splits["test"].videos == VIDEO)
    spec = ClipSpec(length=4, stride=3)
    ring = ClipBuffer(spec, step=2)  # the cache keeps every 2nd native frame
    streamed = [ring.push(np.asarray(video.frames[i]), int(video.frame_index[i]))
                for i in range(len(video))]
    assert all(c is None for c in streamed[:spec.span])  # warming up
    offline = clip_view(video, spec)
    assert len(offline) == len(streamed) - spec.span
    for k, clip in enumerate(streamed[spec.span:]):
        np.testing.assert_array_equal(clip, offline.frames[k])
    first = np.asarray(video.frames[0])
    assert ClipBuffer(ClipSpec()).push(first) is first  # a frame model: the frame itself


def test_a_dropped_frame_leaves_no_clip_until_the_buffer_is_whole_again():
    """A realtime stream that fell behind drops frames; a clip that would hold a dropped frame
    is not made (the frame is marked as warming up), so no clip spans more time than in
    training."""
    spec = ClipSpec(length=3, stride=1)
    ring = ClipBuffer(spec, step=2)  # streamed frames 2 native frames apart
    frame = lambda i: np.full((4, 4, 3), i, np.uint8)  # noqa: E731
    indices = [0, 2, 4, 6, 10, 12, 14, 16]  # 8 was dropped
    made = {i: ring.push(frame(i), i) for i in indices}
    assert [i for i, c in made.items() if c is not None] == [4, 6, 14, 16]
    assert list(made[14][0, 0, ::3]) == [10, 12, 14]  # the clip after the gap: no frame skipped


def test_a_normal_only_split_has_no_clip_whose_history_holds_an_anomaly(tiny_saras, tmp_path):
    """Training and calibration splits hold normal frames only; a clip of theirs must too, so
    the normal model never learns an anomaly's end as normal (real training videos have them)."""
    from anomalyzoo.data.sources.base import normal_only

    splits = build_splits(data_cfg("saras", tmp_path / "cache", stride=2, calib_videos=1,
                                   root=str(tiny_saras)))
    test, spec = splits["test"], ClipSpec(length=3, stride=2)
    normal = clip_view(normal_only(test), spec)
    labels = {(v, int(f)): int(y) for v, f, y in zip(test.videos, test.frame_index, test.labels)}
    assert len(normal) > 0
    for v, last in zip(normal.videos, normal.frame_index):
        assert all(labels[(v, int(last) - back)] == 0 for back in (0, 4, 8))
    # every normal frame with a normal history of its own video is kept
    expected = sum(all(labels.get((v, int(f) - b)) == 0 for b in (0, 4, 8))
                   for v, f in zip(test.videos, test.frame_index))
    assert len(normal) == expected


def test_runs_at_different_data_strides_are_compared_on_the_same_stretch_of_video():
    from anomalyzoo.runs.errors_store import ErrorStore

    def store(frames):
        n = len(frames)
        return ErrorStore({"test/frames": np.array(frames), "test/videos": np.array(["a"] * n),
                           "test/labels": np.zeros(n, np.int64)})

    frame_model = store(list(range(0, 30)))          # data.stride 1, every frame scored
    temporal = store(list(range(10, 30, 5)))         # data.stride 5, warm-up 2 cached = 10 native
    kept = frame_model.after_warmup("test", 0, 10).arrays["test/frames"]
    assert kept.min() == 10 and len(kept) == 20
    assert temporal.after_warmup("test", 10, 10) is temporal


def test_a_temporal_model_refuses_images_without_time_order(tmp_path):
    root = write_folder(tmp_path / "folder", 12, {"scratch": 3})
    with pytest.raises(AnomalyzooError, match="time order") as err:
        run(compose_cfg(["model=motion_gauss", "model.input_size=16", "data=folder",
                         f"data.root={root}", f"data.cache_dir={tmp_path / 'cache'}",
                         f"run_dir={tmp_path / 'run'}"]))
    assert err.value.key == "model.clip.length"
    assert not (tmp_path / "run" / "config.yaml").exists()


@pytest.mark.parametrize("key, value", [("model.clip.length", 1), ("model.clip.stride", 0),
                                        ("model.grid", 5), ("model.clip.stride", 2000)])
def test_clip_settings_out_of_range_name_their_key(tiny_saras, tmp_path, key, value):
    with pytest.raises(AnomalyzooError) as err:
        fit_tiny(tiny_saras, tmp_path, "motion_gauss", f"{key}={value}")
    assert err.value.key == key


@pytest.mark.parametrize("name", RUNS)
def test_a_temporal_run_streams_the_scores_of_its_test_stage(temporal_runs, name, tiny_saras,
                                                             tmp_path):
    """Stream and offline evaluation give the same scores, at each forced precision; the
    frames before the first full clip are marked as warming up, neither scored nor labelled."""
    temporal_run = temporal_runs(name)
    model = model_of(temporal_run)
    spec = CLIP[model]
    metrics = json.loads((temporal_run / "metrics.json").read_text())
    assert metrics["params"]["clip"] == {"length": spec.length, "stride": spec.stride,
                                         "warmup_frames": spec.span,
                                         "warmup_native_frames": 2 * spec.span}  # data.stride 2
    precision = metrics["params"]["precision"]
    path = "bf16" if precision.startswith("bf16") and model == "framepred" else "eager"
    summary = stream_run(temporal_run, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "stream",
                         f"infer.path={path}", "stream.smoothing=none")
    rows = read_jsonl(tmp_path / "stream" / "stream.jsonl")
    warming = [r for r in rows if r.get("warming_up")]
    assert [r["frame"] for r in warming] == [2 * i for i in range(spec.span)]  # data.stride 2
    assert all(r["label"] is None and r["error"] is None for r in warming)
    assert summary["frames_warming_up"] == spec.span
    assert summary["clip"]["length"] == spec.length and summary["frames_scored"] == len(rows) - spec.span
    stage = stage_errors(temporal_run)
    streamed = {r["frame"]: r["error"] for r in rows if not r.get("warming_up")}
    assert sorted(streamed) == sorted(stage) and min(stage) == 2 * spec.span
    # the stream's batch (16) differs from the test stage's (64): float rounding only
    np.testing.assert_allclose([streamed[f] for f in sorted(stage)],
                               [stage[f] for f in sorted(stage)], rtol=1e-3)
    # the replay dashboard's reader skips the warming-up lines instead of refusing them
    from anomalyzoo.runs.stream_files import read_frames
    assert len(read_frames(tmp_path / "stream" / "stream.jsonl")) == len(streamed)


@pytest.mark.parametrize("name", ["framepred-32-true", "motion_gauss"])  # ONNX runs fp32
def test_a_temporal_export_takes_a_clip_and_streams_its_test_stage_on_onnx(
        temporal_runs, temporal_exports, name, tiny_saras, tmp_path):
    pytest.importorskip("onnxruntime")
    import shutil

    import onnxruntime as ort

    temporal_run = temporal_runs(name)
    model = model_of(temporal_run)
    spec = CLIP[model]
    out = Path(shutil.copytree(temporal_exports(name), tmp_path / "export"))  # edited below
    meta = json.loads((out / "export.json").read_text())
    assert meta["preprocessing"]["clip"]["length"] == spec.length
    session = ort.InferenceSession(str(out / "model.onnx"), providers=["CPUExecutionProvider"])
    assert session.get_inputs()[0].shape[1:] == [3 * spec.length, 32, 32]
    stream_run(out, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "stream", "infer.path=onnx",
               "stream.smoothing=none")
    rows = [r for r in read_jsonl(tmp_path / "stream" / "stream.jsonl") if not r.get("warming_up")]
    stage = stage_errors(temporal_run)
    np.testing.assert_allclose([r["error"] for r in rows], [stage[r["frame"]] for r in rows],
                               rtol=1e-3)
    # an export.json whose clip does not fit its graph is one line naming the key
    edited = json.loads((out / "export.json").read_text())
    edited["preprocessing"]["clip"]["length"] = spec.length + 1
    (out / "export.json").write_text(json.dumps(edited))
    with pytest.raises(AnomalyzooError) as err:
        stream_run(out, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "again", "infer.path=onnx")
    assert err.value.key == "preprocessing.clip" and "export.json" in str(err.value)
    # ... and so is one whose clip stride is not the model's, even on ONNX (the graph cannot tell)
    edited["preprocessing"]["clip"].update(length=spec.length, stride=spec.stride + 1)
    (out / "export.json").write_text(json.dumps(edited))
    with pytest.raises(AnomalyzooError, match="apart") as err:
        stream_run(out, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "again2", "infer.path=onnx")
    assert err.value.key == "preprocessing.clip"


@pytest.mark.parametrize("name, path", [("framepred-32-true", "channels_last"),
                                        ("motion_gauss", "onnx")])
def test_a_temporal_run_rescored_on_another_path_scores_the_same_clips(temporal_runs, name, path,
                                                                       tmp_path):
    """task=test on another path reloads the checkpoint and scores the same clips anew."""
    if path == "onnx":
        pytest.importorskip("onnxruntime")
    temporal_run = temporal_runs(name)
    model = model_of(temporal_run)
    run(compose_cfg(["task=test", f"model={model}", f"from_run={temporal_run}",
                     f"run_dir={tmp_path / 'test'}", f"infer.path={path}", "bootstrap.resamples=0"]))
    again = stage_errors(tmp_path / "test")
    stage = stage_errors(temporal_run)
    assert sorted(again) == sorted(stage)
    np.testing.assert_allclose([again[f] for f in sorted(stage)], [stage[f] for f in sorted(stage)],
                               rtol=1e-3)


def test_a_fused_detector_takes_its_temporal_members_clip(temporal_runs, trained_run, tiny_saras,
                                                          tmp_path):
    temporal_run = temporal_runs("motion_gauss")
    fused = fit_tiny(tiny_saras, tmp_path, "fused", f"model.members=[{trained_run},{temporal_run}]")
    metrics = json.loads((fused / "metrics.json").read_text())
    assert metrics["params"]["clip"]["length"] == CLIP["motion_gauss"].length
    assert set(stage_errors(fused)) == set(stage_errors(temporal_run))  # the same clips scored
    # the ablation rows beside it: each member on the frames the fused run scored
    rows = metrics["members"]
    assert [r["common_warmup_native_frames"] for r in rows] == [2 * CLIP["motion_gauss"].span] * 2
    frame_member = evaluate_on_common([RunDir(trained_run), RunDir(temporal_run)])[0][0]
    assert rows[0]["auroc"] == pytest.approx(frame_member.metrics["auroc"])
    summary = stream_run(fused, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "stream",
                         "stream.smoothing=none")
    assert summary["frames_warming_up"] == CLIP["motion_gauss"].span
    rows = [r for r in read_jsonl(tmp_path / "stream" / "stream.jsonl") if not r.get("warming_up")]
    stage = stage_errors(fused)
    # a fused error is a z: (error - median) / MAD of the calibration errors, and the tiny
    # videos' flat frames give the motion member a MAD near its floor, so float rounding
    # between batch sizes moves a z by up to 1e-5 of the largest z (0.1 at a z of 6e4)
    got = np.array([r["error"] for r in rows])
    want = np.array([stage[r["frame"]] for r in rows])
    atol = 1e-5 * np.abs(want).max()
    if "bf16" in metrics["params"]["member_paths"]:
        # the frame member scored in bf16 (its run's precision=auto on a native bf16 CPU): its
        # errors move by up to BF16_REL_TOLERANCE between batch sizes, its z by that much of
        # (error / scale) = z + center / scale
        net = load_system(RunDir(fused)).net
        atol += BF16_REL_TOLERANCE * float((net.center / net.scale).abs().max())
    np.testing.assert_allclose(got, want, rtol=BF16_REL_TOLERANCE, atol=atol)


def test_fused_temporal_members_must_share_a_clip_stride(temporal_runs, tiny_saras, tmp_path):
    temporal_run = temporal_runs("motion_gauss")
    other = fit_tiny(tiny_saras, tmp_path / "other", "motion_gauss", "model.clip.stride=3")
    with pytest.raises(AnomalyzooError, match="strides") as err:
        fit_tiny(tiny_saras, tmp_path, "fused", f"model.members=[{temporal_run},{other}]")
    assert err.value.key == "model.members"


@pytest.mark.parametrize("name", ["framepred-32-true", "motion_gauss"])
def test_a_comparison_scores_every_detector_on_the_frames_the_longest_clip_scores(
        temporal_runs, name, trained_run):
    temporal_run = temporal_runs(name)
    evaluations, common = evaluate_on_common([RunDir(trained_run), RunDir(temporal_run)])
    assert common == 2 * CLIP[model_of(temporal_run)].span  # native frames at data.stride 2
    frame_model, temporal = evaluations
    np.testing.assert_array_equal(frame_model.frames, temporal.frames)
    np.testing.assert_array_equal(frame_model.videos, temporal.videos)
    # the frame model's own metrics counted every frame: here the first span cached frames of
    # each of the two test videos are left out
    every = len(stage_errors(trained_run, "test_1")) + len(stage_errors(trained_run, VIDEO))
    assert len(frame_model.frames) == every - 2 * CLIP[model_of(temporal_run)].span


def test_a_sweep_over_the_clip_length_tabulates_every_run_on_common_frames(tiny_saras, tmp_path,
                                                                          monkeypatch):
    from helpers.cli import anomalyzoo_in_process

    from anomalyzoo.sweep import summary
    from anomalyzoo.sweep.results import find_runs

    sweep = tmp_path / "sweep"
    anomalyzoo_in_process(monkeypatch, tmp_path, "-m", "model=motion_gauss", "model.input_size=32",
                          "model.clip.length=2,4", f"data.root={tiny_saras}", "data.stride=2",
                          "data.calib_videos=1", f"data.cache_dir={tmp_path / 'cache'}",
                          "bootstrap.resamples=0", "threads=1", f"hydra.sweep.dir={sweep}")
    rows = summary.read_summary_csv(sweep / "summary.csv")
    assert [r["model.clip.length"] for r in rows] == [2, 4] and all(r["status"] == "ok" for r in rows)
    runs = find_runs(sweep)
    assert {r.metrics["common_warmup_native_frames"] for r in runs} == {2 * ClipSpec(4, 2).span}
    # the longer clip's run keeps its own frames; the shorter one is re-scored on them
    longer = json.loads((sweep / "1" / "metrics.json").read_text())
    assert runs[1].metrics["auroc"] == pytest.approx(longer["auroc"])
    evaluations, _ = evaluate_on_common([RunDir(sweep / "0"), RunDir(sweep / "1")])
    assert runs[0].metrics["auroc"] == pytest.approx(evaluations[0].metrics["auroc"])
    assert len(evaluations[0].frames) == len(evaluations[1].frames)
    assert "first 12 native frames of each test video" in (sweep / "summary.md").read_text()


def test_the_dashboard_sees_each_scored_frame_and_its_prediction(temporal_runs, tiny_saras,
                                                                 tmp_path, monkeypatch):
    """An observer (the live dashboard) gets every scored frame, never a warming-up one, with
    the clip's last frame and the frame predictor's prediction as its two RGB images."""
    from helpers.streams import Recorder

    from anomalyzoo.stream import task as stream_task
    from anomalyzoo.stream.observer import Guarded

    seen = Recorder()
    monkeypatch.setattr(stream_task, "_observer", lambda cfg, out: Guarded(seen, stream_task.log))
    stream_run(temporal_runs("framepred-32-true"), tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path)
    rows = [r for r in read_jsonl(tmp_path / "stream.jsonl") if not r.get("warming_up")]
    assert seen.frames == [{k: v for k, v in r.items() if k != "latency_ms"} for r in rows]
    assert seen.images and {(a, str(b), c) for a, b, c, _ in seen.images} == {
        ((32, 32, 3), "uint8", (32, 32, 3))}


def test_the_stream_keeps_the_clips_spacing_in_native_frames(temporal_runs, tiny_saras, tmp_path):
    """framepred's clip frames lie 2 cached frames x data.stride 2 = 4 native frames apart:
    stream.stride=1 spaces the ring buffer 4 streamed frames, 3 does not divide 4."""
    run_dir = temporal_runs("framepred-32-true")
    summary = stream_run(run_dir, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "s1",
                         "stream.stride=1")
    assert summary["clip"]["stride_in_stream_frames"] == 4
    assert summary["frames_warming_up"] == 3 * 4
    with pytest.raises(AnomalyzooError, match="does not divide") as err:
        stream_run(run_dir, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "s3", "stream.stride=3")
    assert err.value.key == "stream.stride"


def test_auto_measures_paths_on_clips_and_keeps_one_that_agrees(temporal_runs, temporal_exports,
                                                               tiny_saras, tmp_path, monkeypatch):
    """From the export (its ONNX graph already made): every candidate scores clips."""
    from anomalyzoo.stream import auto_path

    monkeypatch.setattr(auto_path, "PROBE_S", 0.2)  # the choice, not its timing, is tested here
    run_dir = temporal_runs("framepred-32-true")
    summary = stream_run(temporal_exports("framepred-32-true"), tiny_saras / "test" / f"{VIDEO}.mp4",
                         tmp_path / "auto", "infer.path=auto", "stream.smoothing=none")
    auto = summary["infer_auto"]
    assert auto["choice"] == summary["infer_path"] and auto["candidates"]
    rows = [r for r in read_jsonl(tmp_path / "auto" / "stream.jsonl") if not r.get("warming_up")]
    stage = stage_errors(run_dir)
    np.testing.assert_allclose([r["error"] for r in rows], [stage[r["frame"]] for r in rows],
                               rtol=auto_path.PARITY_REL_TOL)


@pytest.mark.parametrize("native", ["0", "1"])
def test_precision_auto_trains_a_frame_predictor_on_clips_on_either_cpu_kind(
        tiny_saras, tmp_path, monkeypatch, native):
    """precision=auto's probe runs the frame predictor's own clips; made to rank bf16 first, a
    CPU with native bf16 trains, tests and streams bf16-mixed, one without stays fp32 on eager
    (bf16 is never a candidate there), and the stream scores as the test stage did."""
    from anomalyzoo.engine import train_auto
    from anomalyzoo.hardware import NATIVE_BF16_ENV

    monkeypatch.setenv(NATIVE_BF16_ENV, native)
    monkeypatch.setenv("ANOMALYZOO_CACHE", str(tmp_path / "probe_cache"))  # probed, not cached
    monkeypatch.setattr(train_auto, "busy_cores_elsewhere", lambda seconds=0.0: 0.0)
    rank_bf16_first(monkeypatch)
    run_dir = fit_tiny(tiny_saras, tmp_path, "framepred", "trainer.precision=auto", "threads=null")
    params = json.loads((run_dir / "metrics.json").read_text())["params"]
    expected = ("bf16-mixed", "bf16") if native == "1" else ("32-true", "eager")
    assert (params["precision"], params["infer_path"]) == expected
    summary = stream_run(run_dir, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "stream",
                         f"infer.path={expected[1]}", "stream.smoothing=none")
    assert summary["frames_warming_up"] == CLIP["framepred"].span
    rows = [r for r in read_jsonl(tmp_path / "stream" / "stream.jsonl") if not r.get("warming_up")]
    stage = stage_errors(run_dir)
    np.testing.assert_allclose([r["error"] for r in rows], [stage[r["frame"]] for r in rows],
                               rtol=1e-3)

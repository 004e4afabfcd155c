"""task=stream on tiny videos: equality with the test stage, events, dropped frames, broken sources.

``trained_run`` and ``exported`` are conftest's session fixtures: one tiny_ae run and one
export, built once per worker and shared with the deploy tests.
"""
import csv
import json

import pytest
from conftest import compose_cfg
from data_fixtures import write_video
from helpers.streams import (BF16_REL_TOLERANCE, Recorder, assert_stream_matches_stage,
                             read_jsonl, run_precision, stage_rows, stream_run)

from anomalyzoo.stream import task as stream_task
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.decision.events import EventTracker
from anomalyzoo.stream.observer import Guarded
from anomalyzoo.decision.smoothing import build_smoother


def test_an_fp32_path_on_a_bf16_run_agrees_within_the_bf16_tolerance(run_at_precision, tiny_saras,
                                                                     tmp_path):
    if run_precision(run_at_precision) != "bf16-mixed":
        pytest.skip("an fp32 stream against a bf16 test stage")
    stream_run(run_at_precision, tiny_saras / "test" / "test_1.mp4", tmp_path,
               "stream.smoothing=none", "infer.path=eager")
    threshold = json.loads((run_at_precision / "metrics.json").read_text())["threshold"]
    assert_stream_matches_stage(read_jsonl(tmp_path / "stream.jsonl"),
                                stage_rows(run_at_precision, "test_1"), BF16_REL_TOLERANCE, threshold)


def test_events_are_the_label_runs_without_hysteresis(trained_run, tiny_saras, tmp_path):
    stream_run(trained_run, tiny_saras / "test" / "test_1.mp4", tmp_path,
               "stream.open_frames=1", "stream.close_frames=1", "stream.stride=1")
    rows = read_jsonl(tmp_path / "stream.jsonl")
    assert len(rows) == 60
    runs, current = [], []
    for r in rows:
        if r["label"]:
            current.append(r)
        elif current:
            runs.append(current)
            current = []
    if current:
        runs.append(current)
    with open(tmp_path / "events.csv") as f:
        events = list(csv.DictReader(f))
    assert len(events) == len(runs) > 0
    for ev, r in zip(events, runs):
        assert (int(ev["start_frame"]), int(ev["end_frame"])) == (r[0]["frame"], r[-1]["frame"])
        assert int(ev["frames"]) == len(r)
        assert float(ev["peak_score"]) == pytest.approx(max(x["score"] for x in r), abs=1e-5)
        assert all(x["event"] == int(ev["event"]) for x in r)


def test_hysteresis_ignores_single_noisy_frames():
    tracker = EventTracker(open_frames=2, close_frames=2)
    labels = [0, 1, 0, 1, 1, 1, 0, 1, 0, 0, 1, 0]
    closed = [tracker.update(i, i / 10, lab, float(i)) for i, lab in enumerate(labels)]
    events = [e for e in closed if e is not None]
    assert len(events) == 1  # frame 1 alone never opens; the gap at 6 does not close
    ev = events[0]
    assert (ev.start_frame, ev.end_frame, ev.frames, ev.peak_frame) == (3, 7, 4, 7)
    assert ev.closed_by == "normal frames"
    assert tracker.finish() is None  # frame 10 alone did not open a second event


def test_smoothers():
    ma = build_smoother("moving_average", window=3, alpha=0.5)
    assert [ma(v) for v in (3.0, 0.0, 0.0, 6.0)] == [3.0, 1.5, 1.0, 2.0]
    ex = build_smoother("exponential", window=3, alpha=0.5)
    assert [ex(v) for v in (4.0, 0.0, 2.0)] == [4.0, 2.0, 2.0]
    none = build_smoother("none", window=3, alpha=0.5)
    assert none(-1.25) == -1.25
    with pytest.raises(AnomalyzooError, match="stream.alpha"):
        build_smoother("exponential", window=3, alpha=0.0)
    with pytest.raises(AnomalyzooError, match="available: exponential, moving_average, none"):
        build_smoother("median", window=3, alpha=0.5)


def test_realtime_drops_and_counts_frames_when_behind(trained_run, tiny_saras, tmp_path):
    # paced far faster than the model runs, with room for one frame: the reader must drop
    summary = stream_run(trained_run, tiny_saras / "test" / "test_1.mp4", tmp_path,
                         "stream.mode=realtime", "stream.pace_fps=20000", "stream.queue_size=1",
                         "stream.stride=1", "infer.path=eager")
    rows = read_jsonl(tmp_path / "stream.jsonl")
    assert summary["frames_read"] == 60
    assert summary["frames_dropped"] > 0
    assert summary["frames_scored"] + summary["frames_dropped"] == 60
    assert len(rows) == summary["frames_scored"]
    frames = [r["frame"] for r in rows]
    assert frames == sorted(frames) and len(set(frames)) == len(frames)


def test_missing_camera_is_a_clear_error(trained_run, tmp_path):
    with pytest.raises(AnomalyzooError, match="camera index 97 cannot be opened"):
        stream_run(trained_run, 97, tmp_path)


def test_missing_video_names_the_file(trained_run, tmp_path):
    with pytest.raises(AnomalyzooError, match="nope.mp4.*does not exist"):
        stream_run(trained_run, tmp_path / "nope.mp4", tmp_path)


def test_video_breaking_mid_stream_keeps_and_flushes_output(trained_run, tmp_path):
    # MJPG-in-AVI declares 60 frames in its header; cutting the file loses the last ones
    video = write_video(tmp_path / "broken.avi", 60, fourcc="MJPG")
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out"
    with pytest.raises(AnomalyzooError, match="broke off at frame (\\d+) of 60"):
        stream_run(trained_run, video, out, "stream.stride=1")
    rows = read_jsonl(out / "stream.jsonl")
    summary = json.loads((out / "stream_summary.json").read_text())
    assert 0 < len(rows) < 60 and [r["frame"] for r in rows] == list(range(len(rows)))
    assert summary["completed"] is False and "broke off" in summary["error"]
    assert summary["frames_scored"] == len(rows)
    assert (out / "events.csv").read_text().startswith("event,start_frame")


def test_unknown_mode_names_the_key(trained_run, tiny_saras, tmp_path):
    with pytest.raises(AnomalyzooError, match="stream.mode"):
        stream_run(trained_run, tiny_saras / "test" / "test_1.mp4", tmp_path, "stream.mode=live")


def test_a_reevaluated_run_streams_with_its_own_score_and_threshold(run_at_precision, tiny_saras,
                                                                    tmp_path):
    """task=test score=detail_ratio threshold=single (the default detector's score and rule),
    then stream that directory: the network comes from the trained run, the score and threshold
    from the re-evaluation. At both forced precisions, so a CPU of either kind is checked."""
    trained_run = run_at_precision
    evaluated = tmp_path / "evaluated"
    metrics = run(compose_cfg(["task=test", f"from_run={trained_run}", "score=detail_ratio",
                               "threshold=single", f"run_dir={evaluated}"]))
    assert metrics["threshold"]["name"] == "single"
    stream_run(evaluated, tiny_saras / "test" / "test_2.mp4", tmp_path / "stream",
               "stream.smoothing=none", "infer.path=auto")  # the precision the run was tested at
    rows = read_jsonl(tmp_path / "stream" / "stream.jsonl")
    expected = stage_rows(evaluated, "test_2")
    assert rows and len(rows) == len(expected)
    assert all(0.0 < r["error"] < 2.0 for r in rows)  # a detail ratio, not RMSE in grey levels
    bf16 = run_precision(trained_run) == "bf16-mixed"
    assert_stream_matches_stage(rows, expected, BF16_REL_TOLERANCE if bf16 else 1e-4,
                                metrics["threshold"])


def test_reevaluation_refuses_to_write_into_the_run_it_reads(trained_run):
    with pytest.raises(AnomalyzooError, match="run_dir must differ from from_run"):
        run(compose_cfg(["task=test", f"from_run={trained_run}", f"run_dir={trained_run}"]))


def test_an_observer_sees_every_frame_and_event_the_files_hold(trained_run, tiny_saras, tmp_path,
                                                               monkeypatch):
    seen = Recorder()
    monkeypatch.setattr(stream_task, "_observer", lambda cfg, out: Guarded(seen, stream_task.log))
    stream_run(trained_run, tiny_saras / "test" / "test_2.mp4", tmp_path, "stream.open_frames=1",
               "stream.close_frames=1")
    rows = read_jsonl(tmp_path / "stream.jsonl")
    assert seen.frames == [{k: v for k, v in r.items() if k != "latency_ms"} for r in rows]
    with open(tmp_path / "events.csv") as f:
        assert len(seen.events) == len(list(csv.reader(f))) - 1 > 0
    size = seen.calls[0][1]["image_size"]
    assert seen.images and all(i == ((size, size, 3), "uint8", (size, size, 3), "uint8")
                               for i in [(a, str(b), c, str(d)) for a, b, c, d in seen.images])
    assert [c[0] for c in seen.calls] == ["started", "finished"]


def test_an_observer_that_fails_is_switched_off_and_the_stream_goes_on(trained_run, tiny_saras,
                                                                       tmp_path, monkeypatch):
    seen = Recorder(fail_on_frame=4)
    monkeypatch.setattr(stream_task, "_observer", lambda cfg, out: Guarded(seen, stream_task.log))
    summary = stream_run(trained_run, tiny_saras / "test" / "test_2.mp4", tmp_path)
    rows = read_jsonl(tmp_path / "stream.jsonl")
    assert summary["completed"] and len(rows) == summary["frames_scored"] > 3
    assert [f["frame"] for f in seen.frames] == [0, 2]  # stride 2: frames 0 and 2, then 4 failed
    assert seen.calls[-1][0] == "started"  # switched off: no finished call


def test_dashboard_without_its_extra_names_the_extra(trained_run, tiny_saras, tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_dashboard(name, *args, **kwargs):
        if name.startswith("anomalyzoo.dashboard"):
            raise ImportError("No module named 'uvicorn'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dashboard)
    with pytest.raises(AnomalyzooError, match=r"stream.dashboard.*anomalyzoo\[dashboard\]"):
        stream_run(trained_run, tiny_saras / "test" / "test_2.mp4", tmp_path, "stream.dashboard=true")


def test_the_stream_leaves_the_decode_thread_a_core_unless_threads_is_set(monkeypatch):
    from anomalyzoo import hardware

    from anomalyzoo.deploy.paths import path_threads

    monkeypatch.setattr(hardware, "cores", lambda: 8)
    assert hardware.stream_threads(None) == 7 and hardware.stream_threads(3) == 3
    # ONNX Runtime's pool sleeps when idle: it keeps its default (all cores) unless threads is set
    assert path_threads(None, "bf16") == 7 and path_threads(None, "onnx") is None
    assert path_threads(2, "int8") == 2 and path_threads(2, "eager") == 2
    monkeypatch.setattr(hardware, "cores", lambda: 1)
    assert hardware.stream_threads(None) == 1


def test_batch_size_auto_is_1_in_realtime_and_a_micro_batch_offline():
    assert stream_task._batch_size("auto", "realtime") == 1
    assert stream_task._batch_size("auto", "realtime", 2) == 2  # a stereo pair's two views
    assert stream_task._batch_size("auto", "offline") == stream_task.OFFLINE_BATCH > 1
    assert stream_task._batch_size(4, "realtime") == 4
    with pytest.raises(AnomalyzooError, match="stream.batch_size"):
        stream_task._batch_size(0, "offline")


def test_offline_micro_batches_give_the_frames_labels_and_events_of_batch_1(trained_run, tiny_saras,
                                                                           tmp_path, monkeypatch):
    import time

    video = tiny_saras / "test" / "test_2.mp4"
    hysteresis = ("stream.open_frames=1", "stream.close_frames=1")
    single = stream_run(trained_run, video, tmp_path / "b1", "stream.batch_size=1", *hysteresis)
    build = stream_task._predictor

    def slow_predictor(cfg, model, batch_size, *source):  # slower than the decoder: batches fill
        predict, auto = build(cfg, model, batch_size, *source)
        images = predict.images
        predict.images = lambda frames: (time.sleep(0.05), images(frames))[1]
        return predict, auto

    monkeypatch.setattr(stream_task, "_predictor", slow_predictor)
    batched = stream_run(trained_run, video, tmp_path / "b16", "stream.batch_size=auto", *hysteresis)
    assert batched["batch_size"] == stream_task.OFFLINE_BATCH and batched["mean_batch"] > 1.5
    assert single["mean_batch"] == 1 and batched["frames_scored"] == single["frames_scored"]
    rows1, rows16 = read_jsonl(tmp_path / "b1" / "stream.jsonl"), read_jsonl(tmp_path / "b16" / "stream.jsonl")
    drop = ("latency_ms", "error", "score")
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows16] == \
           [{k: v for k, v in r.items() if k not in drop} for r in rows1]
    for a, b in zip(rows1, rows16):  # fp32 kernels of another batch size: last-bit differences
        assert b["error"] == pytest.approx(a["error"], rel=1e-5, abs=1e-6)
    assert (tmp_path / "b16" / "events.csv").read_text() == (tmp_path / "b1" / "events.csv").read_text()
    assert single["events"] == batched["events"] > 0


# compile_bf16 (bf16_weights compiled) is checked against eager in test_infer_paths.py, its one
# torch.compile test
@pytest.mark.parametrize("path", ["bf16_weights"])
def test_pure_bf16_paths_give_the_labels_of_a_bf16_test_stage(run_at_precision, tiny_saras, tmp_path, path):
    """bf16 weights (not autocast) on a bf16 run: within the bf16 tolerance of its test stage
    (tiny, so it runs on CPUs that emulate bf16 too)."""
    if run_precision(run_at_precision) != "bf16-mixed":
        pytest.skip("a pure-bf16 stream against a bf16 test stage")
    summary = stream_run(run_at_precision, tiny_saras / "test" / "test_1.mp4", tmp_path,
                         "stream.smoothing=none", f"infer.path={path}")
    threshold = json.loads((run_at_precision / "metrics.json").read_text())["threshold"]
    assert summary["infer_path"] == path
    assert_stream_matches_stage(read_jsonl(tmp_path / "stream.jsonl"),
                                stage_rows(run_at_precision, "test_1"), BF16_REL_TOLERANCE, threshold)


def test_an_adaptive_band_streams_the_labels_of_its_test_stage(run_at_precision, tiny_saras, tmp_path):
    """threshold=adaptive keeps a per-video history: the stream feeds it frame by frame, the
    test stage each video in frame order; at fp32 both give the same scores and labels."""
    if run_precision(run_at_precision) != "32-true":
        pytest.skip("exact sequential parity needs the fp32 stage (a bf16 label flip changes the history)")
    evaluated = tmp_path / "evaluated"
    metrics = run(compose_cfg(["task=test", f"from_run={run_at_precision}", "threshold=adaptive",
                               "threshold.window=8", "threshold.warmup=3", f"run_dir={evaluated}"]))
    assert metrics["threshold"]["name"] == "adaptive"
    stream_run(evaluated, tiny_saras / "test" / "test_2.mp4", tmp_path / "stream",
               "stream.smoothing=none", "infer.path=eager")
    rows = read_jsonl(tmp_path / "stream" / "stream.jsonl")
    expected = stage_rows(evaluated, "test_2")
    assert [r["label"] for r in rows] == [int(e["prediction"]) for e in expected]
    for r, e in zip(rows, expected):
        assert r["score"] == pytest.approx(float(e["score"]), abs=1e-4)

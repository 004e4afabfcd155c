"""Benchmark metrics: the bootstrap over test videos, TPR at a fixed FPR, the flag-all
baseline, event-level scoring with the stream's hysteresis, and its agreement with
``task=stream`` on one video; and the benchmark scripts' use of the package: candidates
composed as the command line composes them, evaluated in memory, streams timed through the
stream's own loop."""
import csv
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import compose_cfg
from helpers.stored_runs import one_video, small_store, stored_run
from torchmetrics.functional.classification import (binary_auroc, binary_average_precision,
                                                    binary_roc)

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.report.bootstrap import Bootstrap, CI_METRICS, weighted_metrics
from anomalyzoo.report.evaluate import evaluate, write_evaluation
from anomalyzoo.report.events_eval import event_metrics, video_alarms
from anomalyzoo.report.metrics import detection_metrics, summary_line
from anomalyzoo.report.paper_tables import render_report
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.rundir import RunDir

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def stack(parts, names):
    scores, labels, preds, types = (np.concatenate(x) for x in zip(*parts))
    videos = np.concatenate([[name] * len(p[0]) for name, p in zip(names, parts)])
    return labels, scores, preds, types, videos


def test_identical_videos_give_zero_width_intervals_at_the_point():
    # every resample of copies of one video pools to the same frame distribution; a bootstrap
    # over frames instead of videos would spread
    labels, scores, preds, types, videos = stack([one_video(0)] * 3, ["a", "b", "c"])
    m = detection_metrics(labels, scores, preds, types, videos, bootstrap=Bootstrap(300, seed=1))
    assert m["bootstrap"]["resamples"] == 300 and m["bootstrap"]["videos"] == 3
    for scope in (m, m["per_type"]["smoke"], m["per_type"]["bleeding"]):
        for key in CI_METRICS:
            assert scope[f"{key}_ci"] == pytest.approx([scope[key]] * 2, abs=1e-6), key
        for level, ci in scope["tpr_at_fpr_ci"].items():
            assert ci == pytest.approx([scope["tpr_at_fpr"][level]] * 2, abs=1e-9)


def test_interval_of_two_videos_by_hand():
    # video a: both anomalous frames flagged; b: neither. A resample is aa, ab or bb with
    # probability 1/4, 1/2, 1/4, so its pooled recall is 1, 0.5 or 0: the 95 % interval is [0, 1]
    a = (np.array([0.1, 0.2, 0.8, 0.9]), np.array([0, 0, 1, 1]), np.array([0, 0, 1, 1]),
         np.array(["normal", "normal", "x", "x"]))
    b = (a[0], a[1], np.zeros(4, int), a[3])
    labels, scores, preds, types, videos = stack([a, b], ["a", "b"])
    m = detection_metrics(labels, scores, preds, types, videos, bootstrap=Bootstrap(1000))
    assert m["recall"] == 0.5 and m["recall_ci"] == [0.0, 1.0]
    assert m["auroc_ci"] == [1.0, 1.0]  # each video separates perfectly on its own
    assert m["bootstrap"]["used"] == {"all": 1000, "x": 1000}


def test_resamples_with_one_class_are_skipped():
    # a holds only normal frames, b only anomalous: aa and bb are undefined, ab is the test set
    labels = np.array([0, 0, 0, 1, 1, 1])
    scores = np.array([0.1, 0.5, 0.3, 0.4, 0.9, 0.2])
    types, videos = np.where(labels, "x", "normal"), np.array(["a"] * 3 + ["b"] * 3)
    boot = Bootstrap(400, seed=3)
    m = detection_metrics(labels, scores, (scores > 0.35).astype(int), types, videos, bootstrap=boot)
    both = int((boot.counts(2) == 1).all(axis=1).sum())
    assert 100 < both < 300 and m["bootstrap"]["used"]["all"] == both
    assert m["auroc_ci"] == pytest.approx([m["auroc"]] * 2)
    assert m["recall_ci"] == pytest.approx([m["recall"]] * 2)


def test_resampled_metrics_equal_torchmetrics_on_the_repeated_frames():
    parts = [one_video(s, n=200) for s in range(4)]
    parts = [(sc + 0.7 * k, *rest) for k, (sc, *rest) in enumerate(parts)]  # between-video offsets
    labels, scores, preds, types, videos = stack(parts, list("abcd"))
    counts = Bootstrap(6, seed=5).counts(4)
    _, video_idx = np.unique(videos, return_inverse=True)
    got = weighted_metrics(counts, video_idx, labels, scores, preds)
    for r, row in enumerate(counts):
        idx = np.concatenate([np.flatnonzero(video_idx == k) for k in range(4) for _ in range(row[k])])
        # scores in [0, 1] by rank (order and ties kept), so torchmetrics applies no sigmoid
        s = torch.tensor(np.unique(scores[idx], return_inverse=True)[1] / len(idx))
        lab = torch.tensor(labels[idx])
        assert got["auroc"][r] == pytest.approx(float(binary_auroc(s, lab)), abs=1e-6)
        assert got["aupr"][r] == pytest.approx(float(binary_average_precision(s, lab)), abs=1e-6)
        fpr, tpr, _ = binary_roc(s, lab)
        for level in (0.01, 0.05):
            assert got[f"tpr@{level:g}"][r] == pytest.approx(float(tpr[fpr <= level].max()))
        tp = int((preds[idx] & labels[idx]).sum())
        assert got["recall"][r] == pytest.approx(tp / labels[idx].sum())


def test_tpr_at_fpr_on_a_hand_made_score_list():
    # 20 normals scored 1..20. FPR <= 1 %: no normal flagged, threshold above 20 -> 30, 20.5
    # of 5 positives; FPR <= 5 %: one normal (20) may be flagged -> 19.5 joins: 3 of 5
    normal = np.arange(1, 21, dtype=float)
    positive = np.array([30, 20.5, 19.5, 18.5, 3])
    scores = np.r_[normal, positive]
    labels = np.r_[np.zeros(20, int), np.ones(5, int)]
    types = np.where(labels, "smoke", "normal")
    m = detection_metrics(labels, scores, (scores > 19).astype(int), types, np.full(25, "v"))
    assert m["tpr_at_fpr"] == pytest.approx({"0.01": 0.4, "0.05": 0.6})
    assert m["per_type"]["smoke"]["tpr_at_fpr"] == pytest.approx({"0.01": 0.4, "0.05": 0.6})
    assert m["false_positive_rate"] == pytest.approx(1 / 20)


def test_prevalence_and_the_flag_all_baseline():
    labels = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    types = np.array(["normal"] * 5 + ["smoke", "bleeding", "bleeding"])
    m = detection_metrics(labels, np.arange(8.0), labels, types, np.full(8, "v"))
    assert m["prevalence"] == pytest.approx(3 / 8)
    assert m["flag_all"] == pytest.approx({"precision": 3 / 8, "recall": 1.0, "f1": 6 / 11})
    assert m["per_type"]["smoke"]["prevalence"] == pytest.approx(1 / 6)
    assert m["per_type"]["bleeding"]["flag_all"]["precision"] == pytest.approx(2 / 7)


def test_per_type_keys_are_present():
    labels, scores, preds, types, videos = stack([one_video(s) for s in range(3)], list("abc"))
    m = detection_metrics(labels, scores, preds, types, videos, bootstrap=Bootstrap(50))
    keys = {f"{k}_ci" for k in CI_METRICS} | {"tpr_at_fpr", "tpr_at_fpr_ci", "prevalence",
                                              "flag_all", "aupr"}
    assert keys <= set(m) and {"false_positive_rate", "bootstrap"} <= set(m)
    for t in ("smoke", "bleeding"):
        assert keys <= set(m["per_type"][t])
        assert set(m["per_type"][t]["tpr_at_fpr_ci"]) == {"0.01", "0.05"}
    assert "resamples_used" not in m and set(m["bootstrap"]["used"]) == {"all", "smoke", "bleeding"}


def test_without_bootstrap_no_interval_is_made_up():
    labels, scores, preds, types, videos = stack([one_video(0)], ["a"])
    m = detection_metrics(labels, scores, preds, types, videos)
    assert "auroc_ci" not in m and "bootstrap" not in m and "tpr_at_fpr" in m


def test_bad_bootstrap_settings_name_the_key():
    with pytest.raises(AnomalyzooError, match="bootstrap.resamples"):
        Bootstrap.from_cfg({"resamples": -1})
    with pytest.raises(AnomalyzooError, match="bootstrap.sed"):
        Bootstrap.from_cfg({"sed": 1})
    assert Bootstrap.from_cfg(None) == Bootstrap(1000, 0)


# one video at 10 fps, frames 0..29: smoke 5..12, bleeding 20..24
EVENT_TYPES = np.array(["normal"] * 5 + ["smoke"] * 8 + ["normal"] * 7 + ["bleeding"] * 5
                       + ["normal"] * 5)
EVENT_PREDS = np.zeros(30, int)
EVENT_PREDS[[2, 7, 8, 9, 11, 15, 16, 22]] = 1  # 2, 22: lone frames; 15-16: on normal frames


def hand_events(open_frames, close_frames, fps=10.0, order=None):
    order = np.arange(30) if order is None else order
    labels = (EVENT_TYPES != "normal").astype(int)
    return event_metrics(np.full(30, "v"), np.arange(30)[order], EVENT_TYPES[order],
                         labels[order], EVENT_PREDS[order], EVENT_PREDS[order].astype(float),
                         None if fps is None else np.full(30, fps), open_frames, close_frames)


def test_event_onset_delay_false_alarm_and_missed_span_with_hysteresis():
    ev = hand_events(open_frames=2, close_frames=2)
    # smoke: 7-8 open the event at frame 8 (0.3 s after onset 5); the gap at 10 does not close
    # it. 15-16 open a false alarm. 2 and 22 alone open nothing, so bleeding is missed.
    assert ev["per_type"]["smoke"] == {"spans": 1, "detected": 1, "recall": 1.0,
                                       "delay_s": {"median": pytest.approx(0.3),
                                                   "p90": pytest.approx(0.3)}}
    assert ev["per_type"]["bleeding"]["detected"] == 0 and ev["per_type"]["bleeding"]["recall"] == 0
    assert (ev["spans"], ev["detected"], ev["recall"]) == (2, 1, 0.5)
    assert (ev["alarms"], ev["false_alarms"]) == (2, 1)
    assert ev["normal_hours"] == pytest.approx(17 * 0.1 / 3600)  # 17 normal frames of 0.1 s
    assert ev["false_alarms_per_hour"] == pytest.approx(3600 / 1.7)
    assert ev["time_basis"] == "native frame index / source fps"


def test_without_hysteresis_every_flagged_run_is_an_event():
    ev = hand_events(open_frames=1, close_frames=1)
    # runs 2, 7-9, 11, 15-16, 22: frames 2 and 15-16 are false alarms; 22 catches bleeding
    assert (ev["alarms"], ev["false_alarms"], ev["detected"]) == (5, 2, 2)
    assert ev["per_type"]["smoke"]["delay_s"]["median"] == pytest.approx(0.2)
    assert ev["per_type"]["bleeding"]["delay_s"]["median"] == pytest.approx(0.2)


def test_events_follow_frame_order_and_fall_back_to_25_fps():
    shuffled = hand_events(2, 2, fps=None, order=np.random.default_rng(0).permutation(30))
    assert shuffled["per_type"]["smoke"]["delay_s"]["median"] == pytest.approx(3 / 25)
    assert shuffled["false_alarms"] == 1 and "assumed" in shuffled["time_basis"]


def test_alarmed_frames_are_the_frames_an_event_is_open_after():
    events, event_of = video_alarms(np.arange(30), np.arange(30) / 10, EVENT_PREDS,
                                    EVENT_PREDS.astype(float), 2, 2)
    assert [(e.start_frame, e.end_frame) for e in events] == [(7, 11), (15, 16)]
    assert np.flatnonzero(event_of == 1).tolist() == [8, 9, 10, 11, 12]
    assert np.flatnonzero(event_of == 2).tolist() == [16, 17]


def test_summary_line_and_report_show_intervals_and_events():
    labels, scores, preds, types, videos = stack([one_video(s) for s in range(3)], list("abc"))
    m = detection_metrics(labels, scores, preds, types, videos, bootstrap=Bootstrap(100))
    m["events"] = event_metrics(videos, np.tile(np.arange(40), 3), types, labels, preds, scores,
                                np.full(120, 25.0), 2, 3)
    m["threshold"] = {"name": "single", "high": 0.8}
    lo, hi = m["auroc_ci"]
    line = summary_line(m)
    assert line.startswith(f"auroc={m['auroc']:.3f} [{lo:.2f}, {hi:.2f}] "
                           f"tpr@5%fpr={m['tpr_at_fpr']['0.05']:.3f} aupr=")
    ev = m["events"]
    assert line.endswith(f"events={ev['detected']}/{ev['spans']} "
                         f"delay={ev['delay_s']['median']:.2f}s")
    # with resamples: recall and median delay carry their bootstrap intervals over spans
    m["events"] = event_metrics(videos, np.tile(np.arange(40), 3), types, labels, preds, scores,
                                np.full(120, 25.0), 2, 3, resamples=200)
    ev = m["events"]
    (rlo, rhi), (dlo, dhi) = ev["recall_ci"], ev["delay_s"]["median_ci"]
    assert rlo <= ev["recall"] <= rhi and dlo <= ev["delay_s"]["median"] <= dhi
    assert summary_line(m).endswith(f"events={ev['detected']}/{ev['spans']} [{rlo:.2f}, {rhi:.2f}] "
                                    f"delay={ev['delay_s']['median']:.2f}s [{dlo:.2f}, {dhi:.2f}]")
    text = render_report(m, "t")
    assert f"{m['auroc']:.3f} [{lo:.3f}, {hi:.3f}]" in text
    assert "## Events" in text and "flag-all" in text and "TPR at 5 % FPR" in text
    assert summary_line({"auroc": None}).startswith("auroc=n/a tpr@5%fpr=n/a")


def test_an_errors_file_without_fps_still_evaluates(tmp_path):
    store = small_store()
    assert "fps" not in store.meta("test") and store.score_keys("test") == ["rmse"]
    cfg = compose_cfg(["threshold=single", "model=tiny_ae", "bootstrap.resamples=20"])
    result = evaluate(cfg, store)
    m = result.metrics
    assert "assumed" in m["events"]["time_basis"] and m["bootstrap"]["resamples"] == 20
    assert not list(tmp_path.iterdir())  # evaluate is pure: write_evaluation stores it
    write_evaluation(result, tmp_path, "t")
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["events"]["spans"] == 2 and "auroc_ci" in on_disk


@pytest.mark.parametrize("run_at_precision", ["32-true"], indirect=True)
def test_offline_events_equal_the_streams_on_one_video(run_at_precision, tiny_saras, tmp_path):
    from helpers.streams import read_jsonl, stage_rows, stream_run

    run_dir = run_at_precision
    summary = stream_run(run_dir, tiny_saras / "test" / "test_1.mp4", tmp_path,
                         "stream.smoothing=none", "infer.path=eager")
    assert summary["completed"]
    config = json.loads((run_dir / "metrics.json").read_text())
    rows = stage_rows(run_dir, "test_1")
    streamed = read_jsonl(tmp_path / "stream.jsonl")
    preds = [int(r["prediction"]) for r in rows]
    assert [r["label"] for r in streamed] == preds  # fp32 eager: the test stage's labels
    frames = np.array([int(r["frame"]) for r in rows])
    open_frames, close_frames = config["events"]["open_frames"], config["events"]["close_frames"]
    events, event_of = video_alarms(frames, frames / 25.0, preds, [float(r["score"]) for r in rows],
                                    open_frames, close_frames)
    with open(tmp_path / "events.csv") as f:
        live = list(csv.DictReader(f))
    assert len(live) == len(events) > 0  # (the tiny fp32 run opens one event on test_1)
    for row, ev in zip(live, events):
        assert (int(row["start_frame"]), int(row["end_frame"]), int(row["frames"]),
                row["closed_by"]) == (ev.start_frame, ev.end_frame, ev.frames, ev.closed_by)
        assert float(row["start_time"]) == pytest.approx(ev.start_time, abs=1e-4)
    assert [r["event"] or 0 for r in streamed] == event_of.tolist()
    # and the run's metrics.json counted the events of this same logic over both test videos
    other = stage_rows(run_dir, "test_2")
    frames_2 = np.array([int(r["frame"]) for r in other])
    events_2, _ = video_alarms(frames_2, frames_2 / 25.0, [int(r["prediction"]) for r in other],
                               [float(r["score"]) for r in other], open_frames, close_frames)
    assert config["events"]["alarms"] == len(events) + len(events_2)


def benchmark(name: str):
    """benchmarks/<name>.py as a module, importable as when run as a script (the scripts
    import each other: fuse_scores and data_size take select_detector's candidate_cfg)."""
    if str(BENCHMARKS) not in sys.path:
        sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_candidate_is_composed_as_task_test_composes_score_and_threshold(tmp_path):
    select = benchmark("select_detector")
    run_cfg = compose_cfg(["model=tiny_ae", "score=rmse", "threshold=dual", "stream.open_frames=5",
                           f"run_dir={tmp_path}"])
    cfg = select.candidate_cfg(run_cfg, "patch_max/adaptive")
    # through the defaults lists, as `task=test score=patch_max threshold=adaptive` composes it
    cli = compose_cfg(["task=test", "score=patch_max", "threshold=adaptive"])
    for group in ("score", "threshold", "stream", "bootstrap"):
        assert cfg[group] == cli[group], group
    assert cfg.score.patch == 16 and cfg.threshold.window == 50  # the configs' own keys
    assert cfg.model == run_cfg.model and cfg.data == run_cfg.data  # the run's, untouched
    assert run_cfg.score.name == "rmse" and run_cfg.stream.open_frames == 5
    with pytest.raises(AnomalyzooError, match="score/threshold"):
        select.candidate_cfg(run_cfg, "rmse")


def test_candidates_are_evaluated_in_memory_from_the_stored_errors(tmp_path):
    select = benchmark("select_detector")
    run = RunDir.open(stored_run(tmp_path / "run"))
    before = sorted(p.name for p in run.path.iterdir())
    m = select.evaluate_candidate(run, "rmse/single")
    expected = evaluate(select.candidate_cfg(run.config(), "rmse/single"), run.errors()).metrics
    assert m == expected and m["threshold"]["name"] == "single" and "auroc_ci" in m
    assert select.evaluate_candidate(run, "ssim/single") is None  # not stored: skipped
    assert sorted(p.name for p in run.path.iterdir()) == before  # nothing written


def test_inference_paths_times_the_stream_through_its_own_loop(tmp_path, monkeypatch):
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")  # what importing the script sets by default
    paths = benchmark("inference_paths")
    loops = []

    def spy(*args, **kwargs):
        loops.append(kwargs)
        return score_stream(*args, **kwargs)

    from anomalyzoo.stream.loop import score_stream
    monkeypatch.setattr(paths, "score_stream", spy)
    video = paths.write_video(tmp_path / "clip.mp4", 12, (160, 120))
    net, size = paths.network("tiny_ae")
    model = paths.bench_model("tiny_ae", net, size, tmp_path, video, threads=1)
    predict = paths.path_predictor(model, "eager", 1)
    fps, core_s = paths.stream_fps(model, predict, video, batch=4)
    latencies, dropped = paths.realtime_latencies(model, predict, video, fps=200.0)
    assert fps > 0 and core_s > 0 and len(latencies) + dropped == 12
    assert len(loops) == 2 and loops == [{}, {}]  # the stream's loop, nothing attached


def test_fused_score_is_the_max_of_z_scores_calibrated_on_calibration_frames_only():
    fuse = benchmark("fuse_scores")

    def store(calib, test):
        arrays = {}
        for split, errs in (("calib", calib), ("test", test)):
            n = len(errs)
            arrays.update({f"{split}/labels": np.zeros(n, int), f"{split}/types": np.array(["normal"] * n),
                           f"{split}/videos": np.array(["v"] * n), f"{split}/frames": np.arange(n),
                           f"{split}/e": np.asarray(errs, float)})
        return ErrorStore(arrays)

    class Run:  # what fuse() reads of a RunDir
        def __init__(self, s, name):
            self.s, self.path = s, name

        def errors(self):
            return self.s

    a = Run(store([1, 2, 3, 4, 5], [3, 9, 3]), "a")      # median 3, MAD 1 -> scale 1.4826
    b = Run(store([10, 10, 12, 8, 10], [10, 10, 4]), "b")  # median 10, MAD 0 -> the std
    fused = fuse.fuse([(a, "e", False), (b, "e", True)])
    za = np.array([0, 6, 0]) / 1.4826
    zb = np.abs(np.array([0, 0, -6]) / np.std([10, 10, 12, 8, 10]))
    np.testing.assert_allclose(fused.errors("test", fuse.CARRIER), np.maximum(za, zb))
    # the test frames never enter the calibration: were they pooled in, the median and MAD
    # of [1..5, 90, 90, 90] would move and the z-score would not be (90 - 3) / 1.4826
    a2 = Run(store([1, 2, 3, 4, 5], [90, 90, 90]), "a")
    fused2 = fuse.fuse([(a2, "e", False), (b, "e", True)]).errors("test", fuse.CARRIER)
    np.testing.assert_allclose(fused2[:2], (90 - 3) / 1.4826)
    other = Run(store([1, 2, 3, 4], [3, 9, 3]), "c")  # other calibration frames: refused
    with pytest.raises(AnomalyzooError, match="one data set"):
        fuse.fuse([(a, "e", False), (other, "e", False)])


def test_failure_analysis_counts_each_members_events_against_its_calibration_line(tmp_path):
    fa = benchmark("failure_analysis")
    # two test videos: v1 smoke at frames 2-4, v2 smoke at 1-2 and bleeding at 4-5
    videos = np.array(["v1"] * 6 + ["v2"] * 6)
    types = np.array(["normal", "normal", "smoke", "smoke", "smoke", "normal",
                      "normal", "smoke", "smoke", "normal", "bleeding", "bleeding"])
    meta = {"videos": videos, "types": types, "labels": (types != "normal").astype(int),
            "frames": np.tile(np.arange(6), 2), "fps": np.full(12, 2.0)}
    assert [(v, t, list(i)) for v, t, i in fa.spans(meta)] == [
        ("v1", "smoke", [2, 3, 4]), ("v2", "smoke", [7, 8]), ("v2", "bleeding", [10, 11])]
    calib = np.linspace(0, 1, 101)  # p99 line: 0.99
    sees_smoke = np.array([0, 0, 5, 5, 5, 0, 0, 0.5, 2, 0, 0.1, 0.2])  # v2's smoke: one frame over
    sees_blood = np.array([0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 3, 3])
    members = {"a": {"calib": calib, "test": sees_smoke}, "b": {"calib": calib, "test": sees_blood}}
    result = fa.analyse(members, meta)
    assert result["lines"]["a"] == pytest.approx(0.99)
    assert result["rows"]["smoke"]["a"]["caught"] == 2 and result["rows"]["smoke"]["b"]["caught"] == 0
    assert result["rows"]["bleeding"]["b"] == {"auroc": 1.0, "caught": 1, "events": 1}
    assert result["rows"]["smoke"]["a"]["auroc"] == 1.0  # over normal + smoke frames only
    # the event shown: the median of the first member's mean in-span z (v1 5.0, v2 1.25)
    assert result["shown"]["smoke"][0] == "v1"
    fa.figure(members, meta, result, tmp_path / "f.png", "t")
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a ranks its bleeding frames above every normal (AUROC 1) yet never crosses its line
    assert fa.table(result).splitlines()[2] == "| bleeding | 1.000, 0 / 1 | 1.000, 1 / 1 |"
    assert result["fpr"] == {"a": 0.0, "b": 0.0}


def test_long_protocol_table_puts_the_budgets_estimate_beside_the_measured_rate():
    table = benchmark("long_protocol_table")
    events = {"spans": 4, "detected": 3, "recall_ci": [0.5, 1.0], "open_frames": 5,
              "close_frames": 3, "delay_s": {"median": 1.0, "median_ci": [0.5, 1.5]},
              "false_alarms_per_hour": 5.36, "false_alarms_per_hour_ci": [2.15, 11.03],
              "normal_hours": 1.31, "per_type": {"smoke": {"spans": 4, "detected": 3}}}
    m = {"auroc": 0.9, "auroc_ci": [0.8, 0.95], "false_positive_rate": 0.04, "events": events,
         "per_type": {"smoke": {"auroc": 0.8}, "normal": {"auroc": None}},
         "threshold": {"name": "budget", "budget_per_hour": 2.0, "rate_per_hour": 2.0,
                       "rate_interval": [0.45, 8.98]}}
    main, types = table.row("b", m)
    assert main == ("| b | 0.900 [0.800, 0.950] | 3 / 4 [0.50, 1.00] | 1.0 s [0.5, 1.5] | "
                    "**5.4** [2.1, 11.0] (budget 2 / h, estimated 2.00 [0.45, 8.98]) | 4.0 % | "
                    "5 / 3 | 1.31 h |")
    assert types == "| b | smoke 0.80, 3/4 |"
    m["threshold"] = {"name": "single"}
    assert "budget" not in table.row("b", m)[0]


def test_span_intervals_resample_events_caught_or_missed():
    from anomalyzoo.report.events_eval import span_intervals

    assert span_intervals([0.5] * 20, 300) == ([1.0, 1.0], [0.5, 0.5])  # nothing varies
    (lo, hi), delay = span_intervals([1.0, None] * 20, 1000)
    # 20 of 40 caught: the binomial's 95 % interval is about 0.5 +- 0.155
    assert 0.30 < lo < 0.40 and 0.60 < hi < 0.70 and delay == [1.0, 1.0]
    assert span_intervals([None] * 5, 100) == ([0.0, 0.0], None)
    assert span_intervals([0.1, 0.2], 0) == (None, None)

"""Several sources in one stream (stream/sources.py, decision/joint.py): per-source records,
events, drops and latency; joint events; one ring buffer per source; the dashboard's lanes."""
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers.streams import read_jsonl, stream_run

from anomalyzoo.data.clips import ClipSpec
from anomalyzoo.deploy.model import ERROR
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.stream_files import read_events
from anomalyzoo.decision.detector import Detector, Step
from anomalyzoo.decision.events import EventNumbers, EventTracker
from anomalyzoo.decision.joint import JOINT, Held, JointEvents
from anomalyzoo.stream.loop import Tally, finish_stream, score_stream
from anomalyzoo.decision.smoothing import build_smoother
from anomalyzoo.stream.source import End, Frame
from anomalyzoo.stream.sources import source_list
from conftest import deadline


def without_source(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in ("source", "latency_ms", "event")} for r in rows]


def test_two_sources_give_each_source_the_records_of_its_own_stream(trained_run, tiny_saras, tmp_path):
    left, right = tiny_saras / "test" / "test_1.mp4", tiny_saras / "test" / "test_2.mp4"
    alone = {}
    for i, video in enumerate((left, right)):
        stream_run(trained_run, video, tmp_path / f"alone_{i}", "stream.stride=1")
        alone[i] = read_jsonl(tmp_path / f"alone_{i}" / "stream.jsonl")
    out = tmp_path / "both"
    summary = stream_run(trained_run, f"[{left},{right}]", out, "stream.stride=1")
    rows = read_jsonl(out / "stream.jsonl")
    for i in (0, 1):
        mine = [r for r in rows if r["source"] == i]
        # one model, batched across sources: each source's errors, labels and frames are its own
        assert [r["frame"] for r in mine] == list(range(60))
        for got, want in zip(without_source(mine), without_source(alone[i])):
            assert got["error"] == pytest.approx(want["error"], rel=1e-4, abs=1e-6)
            assert got["label"] == want["label"]
        entry = summary["sources"][i]
        assert entry["name"] == str((left, right)[i]) and entry["frames_scored"] == 60
        assert entry["frames_read"] == 60 and entry["frames_dropped"] == 0
        assert entry["latency_ms_p99"] >= entry["latency_ms_p50"] > 0
        assert entry["anomalous_frames"] == sum(r["label"] for r in mine)
    assert summary["frames_scored"] == 120 and summary["events_mode"] == "per_source"
    events = read_events(out / "events.csv")
    # numbered 1..n across sources as they open (written as they close: any order)
    assert sorted(e["event"] for e in events) == list(range(1, len(events) + 1))
    for i in (0, 1):
        assert sum(e["source"] == str(i) for e in events) == summary["sources"][i]["events"]
    assert summary["events"] == len(events)
    # a record in an event (its anomalous frames and the normal ones that close it) carries
    # that event's number, raised by its own source
    by_number = {e["event"]: e for e in events}
    for r in rows:
        if r["event"] is not None:
            e = by_number[r["event"]]
            assert e["source"] == str(r["source"]) and r["frame"] >= e["start_frame"]
    # task=dashboard's replay of it: one lane per source, every source's frames counted,
    # and the source buttons even for a stream killed before it wrote its summary
    from anomalyzoo.dashboard.replay import stream_snapshot
    snap = stream_snapshot(out)
    assert sorted(snap["lanes"]) == ["0", "1"] and snap["status"]["frames_scored"] == 120
    (out / "stream_summary.json").unlink()
    assert len(stream_snapshot(out)["info"]["sources"]) == 2


def test_joint_events_are_one_alarm_for_the_rig(trained_run, tiny_saras, tmp_path):
    video = tiny_saras / "test" / "test_1.mp4"  # both views anomalous at the same frames
    out = tmp_path / "joint"
    summary = stream_run(trained_run, f"[{video},{video}]", out, "stream.stride=1",
                         "stream.events=joint")
    alone = stream_run(trained_run, video, tmp_path / "alone", "stream.stride=1")
    events = read_events(out / "events.csv")
    assert summary["events_mode"] == "joint" and all(e["source"] == JOINT for e in events)
    # the same anomaly in both views: the joint events are the one view's, not twice as many
    assert summary["events"] == alone["events"] == len(events)
    rows = read_jsonl(out / "stream.jsonl")
    assert len(rows) == 120 and {r["source"] for r in rows} == {0, 1}
    assert all(s["events"] == 0 for s in summary["sources"])


def step(source: int, frame: int, label: int, score: float = 1.0) -> Step:
    return Step(frame, frame / 25, 0.1, score if label else -score, 0.0, label, None, None, source)


def test_a_rig_frame_is_anomalous_when_any_source_is_and_waits_for_the_slower_source():
    live = {0, 1}
    joint = JointEvents(EventTracker(1, 1, source=JOINT), lambda: live)
    assert joint.add(Held(step(0, 0, 1), 1.0)) == []  # source 1 has not delivered frame 0 yet
    decided = joint.add(Held(step(1, 0, 0), 1.0))
    assert len(decided) == 1 and [h.step.event for h in decided[0][0]] == [1, 1]
    # source 1 dropped frame 1: its arrival at frame 2 decides frame 1 without it
    joint.add(Held(step(0, 1, 0), 1.0))
    decided = joint.add(Held(step(1, 2, 0), 1.0))
    assert [frames[0].step.frame for frames, _ in decided] == [1]
    closed = decided[0][1]
    assert (closed.event, closed.start_frame, closed.end_frame, closed.source) == (1, 0, 0, JOINT)
    live.discard(1)  # source 1 ended: source 0 alone decides from here on
    assert [f[0].step.frame for f, _ in joint.add(Held(step(0, 2, 1), 1.0))] == [2]
    decided, last = joint.finish()
    assert decided == [] and last.start_frame == 2 and last.closed_by == "end of stream"


def _joint_events(first: dict, second: dict, interleaved: bool, max_pending) -> list[tuple]:
    """Source 0's frames, anomalous at ``first`` indices, and source 1's at ``second``
    (100 each), fed one source after the other or interleaved; -> the joint events."""
    live = {0, 1}
    joint = JointEvents(EventTracker(2, 3, source=JOINT), lambda: live, max_pending)
    a = [Held(step(0, i, int(i in first)), 1.0) for i in range(100)]
    b = [Held(step(1, i, int(i in second)), 1.0) for i in range(100)]
    order = [h for pair in zip(a, b) for h in pair] if interleaved else a + b
    decided, seen = [], []
    for held in order:
        decided += joint.add(held)
    rest, last = joint.finish()
    decided += rest
    for frames, _ in decided:
        seen += [h.step.frame for h in frames if h.step.source == 0] or [None]
    events = [(e.start_frame, e.end_frame) for e in [c for _, c in decided] + [last] if e]
    return events, [f for f in seen if f is not None], decided


def test_a_source_far_ahead_decides_each_rig_frame_once_in_order():
    first, second = set(range(30, 34)), set(range(28, 40))
    want, _, _ = _joint_events(first, second, interleaved=True, max_pending=None)
    assert want == [(28, 39)]
    # offline (no bound): source 0 running 100 frames ahead changes nothing
    assert _joint_events(first, second, interleaved=False, max_pending=None)[0] == want
    # realtime: past 64 held rig frames, source 0 alone decides 0-35; source 1's frames of
    # those arrive late, are recorded with the event their rig frame got and decide nothing
    # again; from 36 on both decide (36-39 anomalous in source 1: the event goes on)
    events, order, decided = _joint_events(first, second, interleaved=False, max_pending=64)
    assert events == [(30, 39)] and order == list(range(100))  # each index once, in order
    event_of = {(h.step.source, h.step.frame): h.step.event for frames, _ in decided for h in frames}
    assert sorted(event_of) == [(s, f) for s in (0, 1) for f in range(100)]
    assert all(event_of[1, f] == event_of[0, f] for f in range(100))  # a late one too
    assert {f for f in range(100) if event_of[1, f] is not None} >= set(range(31, 40))


def test_each_source_keeps_its_share_of_the_shared_queue(tiny_saras):
    import time

    from anomalyzoo.stream.sources import MultiSource
    videos = [tiny_saras / "test" / "test_1.mp4", tiny_saras / "test" / "test_2.mp4"]
    reader = MultiSource(videos, 32, queue_size=2)

    def settled() -> None:
        give_up = time.monotonic() + deadline(30)
        while reader.queue.qsize() < 4 and time.monotonic() < give_up:
            time.sleep(0.02)
        time.sleep(deadline(0.3))  # a reader that could take another's room would have by now

    reader.start()
    try:
        settled()
        queued = [reader.queue.get_nowait() for _ in range(reader.queue.qsize())]
        assert sorted(f.source for f in queued) == [0, 0, 1, 1]
        for f in queued:  # given back, as batches() does: each reader queues its next two
            reader.readers[f.source].slots.release()
        settled()
        batch = next(reader.batches(8))
        assert sorted(f.source for f in batch) == [0, 0, 1, 1]
        assert sorted(f.index for f in queued + batch if f.source == 0) == [0, 1, 2, 3]
    finally:
        reader.stop()


class FakeReader:
    """Interleaved frames of two sources, then End; frame pixels encode (source, index)."""

    def __init__(self, frames: int, batch: int):
        self.items = [Frame(i, i / 25, 0.0, np.full((2, 2, 3), 10 * s + i, np.uint8), s)
                      for i in range(frames) for s in (0, 1)]
        self.batch, self.dropped = batch, 0

    def batches(self, batch_size):
        for k in range(0, len(self.items), self.batch):
            yield self.items[k:k + self.batch]
        yield End()


class ClipPredictor:
    """Records the clips it is given; errors are the clip's mean pixel."""
    clip = ClipSpec(3, 1)

    def __init__(self):
        self.seen = []

    def images(self, images):
        self.seen.extend(images.copy())

        class Scored:
            errors = {ERROR: images.reshape(len(images), -1).mean(axis=1).astype(float)}
            recon = None
        return Scored()


class Policy:
    def scorer(self):
        return lambda error: error - 1e9  # never anomalous

    def hysteresis(self):
        return None


def test_a_temporal_model_keeps_one_ring_buffer_per_source():
    predict, tally = ClipPredictor(), Tally()
    detectors = [Detector(Policy(), build_smoother("none", 1, 0.0), EventTracker(), s) for s in (0, 1)]
    assert score_stream(FakeReader(6, 3), predict, detectors, 4, tally) is None
    finish_stream(detectors, None, "end of stream")
    # each source warms up its own clip (2 frames), then every clip holds one source's frames
    assert tally.lane(0).warming_up == tally.lane(1).warming_up == 2 and tally.warming_up == 4
    assert tally.lane(0).scored == tally.lane(1).scored == 4 and len(predict.seen) == 8
    for clip in predict.seen:
        frames = [int(clip[0, 0, 3 * k]) for k in range(3)]
        source, first = divmod(frames[0], 10)
        assert frames == [10 * source + first + k for k in range(3)]


def test_bad_source_lists_name_the_key(trained_run, tiny_saras, tmp_path):
    with pytest.raises(AnomalyzooError, match="empty list"):
        source_list([])
    with pytest.raises(AnomalyzooError, match="source 1 must be"):
        source_list(["a.mp4", ["b.mp4"]])
    video = tiny_saras / "test" / "test_1.mp4"
    with pytest.raises(AnomalyzooError, match=r"nope\.mp4.*source 1: .*does not exist") as err:
        stream_run(trained_run, f"[{video},{tmp_path / 'nope.mp4'}]", tmp_path / "x")
    assert err.value.key == "source"
    with pytest.raises(AnomalyzooError, match="stream.events"):
        stream_run(trained_run, f"[{video},{video}]", tmp_path / "y", "stream.events=both")


def test_realtime_counts_each_sources_drops(trained_run, tiny_saras, tmp_path):
    left, right = tiny_saras / "test" / "test_1.mp4", tiny_saras / "test" / "test_2.mp4"
    summary = stream_run(trained_run, f"[{left},{right}]", tmp_path, "stream.mode=realtime",
                         "stream.pace_fps=20000", "stream.queue_size=1", "stream.stride=1")
    for entry in summary["sources"]:
        assert entry["frames_read"] == 60
        assert entry["frames_scored"] + entry["frames_dropped"] == 60
    assert summary["frames_dropped"] == sum(s["frames_dropped"] for s in summary["sources"]) > 0


def test_the_live_board_keeps_one_lane_per_source(tmp_path):
    from anomalyzoo.dashboard.live import LiveBoard
    from anomalyzoo.decision.events import Event

    board = LiveBoard()
    img = np.zeros((8, 8, 3), np.uint8)
    board.inbox.extend([("started", {"sources": ["l.mp4", "r.mp4"]}),
                        ("frame", (0, 0.0, 0.1, -1.0, -1.0, 0, None, 1.0), 0),
                        ("frame", (0, 0.0, 0.9, 2.0, 2.0, 1, 1, 1.0), 1),
                        ("peak", 1, 0, img, img), ("thumb", 1, 0, img, img)])
    messages = board.drain()
    points = [m for kind, m in messages if kind == "points"]
    assert {m["source"] for m in points} == {0, 1}
    snap = board.snapshot()
    assert snap["lanes"]["0"]["points"]["error"] == [0.1]
    assert snap["lanes"]["1"]["open"]["event"] == 1 and snap["lanes"]["0"]["open"] is None
    assert snap["lanes"]["1"]["thumb"]["source"] == 1 and snap["lanes"]["0"]["thumb"] is None
    assert board.image(1, "input") is not None  # the open event's peak, from source 1's lane
    board.inbox.append(("event", Event(1, 0, 0, 0.0, 0.0, 0, 2.0, 1, "normal frames", source=1)))
    board.drain()
    snap = board.snapshot()
    assert snap["events"][0]["source"] == 1 and snap["lanes"]["1"]["open"] is None
    assert board.image(1, "heat") is not None  # kept with the closed event


def test_event_numbers_are_shared_by_a_streams_trackers():
    numbers = EventNumbers()
    a, b = EventTracker(1, 1, source=0, numbers=numbers), EventTracker(1, 1, source=1, numbers=numbers)
    a.update(0, 0.0, 1, 1.0)
    b.update(0, 0.0, 1, 1.0)
    first, second = a.update(1, 0.04, 0, -1.0), b.update(1, 0.04, 0, -1.0)
    assert (first.event, first.source, second.event, second.source) == (1, 0, 2, 1)
    assert first.row()[-1] == 0 and len(first.row()) == 10  # events.csv's 9 fields + source


def test_a_multi_source_events_file_reads_back(tmp_path: Path):
    from anomalyzoo.stream.writers import StreamWriter
    from anomalyzoo.decision.events import Event

    writer = StreamWriter(tmp_path, with_source=True)
    writer.event(Event(1, 0, 3, 0.0, 0.12, 2, 1.5, 4, "normal frames", source=JOINT))
    writer.flush()
    writer.close()
    assert read_events(tmp_path / "events.csv")[0]["source"] == JOINT
    (tmp_path / "events.csv").write_text("event,start_frame\n")
    with pytest.raises(AnomalyzooError, match="header must be"):
        read_events(tmp_path / "events.csv")


def test_the_live_page_keeps_a_joint_events_peak_whichever_source_was_scored_last(tmp_path):
    """Joint events: a frame's images are asked for when it is scored, but handed over once
    its rig frame is decided, after the other source's frame was scored too."""
    from anomalyzoo.dashboard.live import LiveDashboard

    dash = LiveDashboard(port=0, run_dir=tmp_path)
    try:
        img = np.zeros((8, 8, 3), np.uint8)
        peak, calm = step(0, 5, 1, score=3.0), step(1, 5, 0)
        asked = [dash.wants_images(s) for s in (peak, calm)]  # both scored, then both decided
        dash.last_thumb = {0: float("inf"), 1: float("inf")}  # no thumbnails: peaks only
        for s, wanted in zip((peak, calm), asked):
            s = replace(s, event=1)  # the joint event the rig frame opened
            dash.frame(s, 1.0, img if wanted else None, img if wanted else None)
        peaks = [m for m in dash.inbox if m[0] == "peak"]
        assert asked[0] and [(m[1], m[2]) for m in peaks] == [(0, 5)]
        # source 1's normal frame inside the open joint event does not restart source 0's peak
        dash.frame(replace(step(0, 6, 1, score=2.0), event=1), 1.0, img, img)
        assert [(m[1], m[2]) for m in dash.inbox if m[0] == "peak"] == [(0, 5)]
    finally:
        dash.close()


def test_auto_probes_a_multi_source_stream_at_the_sources_summed_rate(trained_run, tiny_saras,
                                                                       tmp_path, monkeypatch):
    import anomalyzoo.stream.task as stream_task

    asked = {}

    def recorded(model, **kw):
        asked.update(kw)
        raise AnomalyzooError("recorded")  # the probe itself is tested in test_auto_path.py

    monkeypatch.setattr(stream_task, "auto_path", recorded)
    video = tiny_saras / "test" / "test_1.mp4"
    with pytest.raises(AnomalyzooError, match="recorded"):
        stream_run(trained_run, f"[{video},{video},{video}]", tmp_path, "stream.mode=realtime",
                   "stream.pace_fps=20", "stream.queue_size=4", "infer.path=auto")
    assert (asked["pace"], asked["queue_size"], asked["batch_size"]) == (60.0, 12, 3)

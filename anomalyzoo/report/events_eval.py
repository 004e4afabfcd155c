"""Event-level scoring: in surgery a missed event matters, not a missed frame.

Per test video, the run's per-frame predictions go through the stream's own
hysteresis (``anomalyzoo.decision.events.EventTracker``), frame by frame as
``task=stream`` feeds it, so offline evaluation and live streaming raise the same
alarms. A frame is *alarmed* when an event is open after it: what the stream writes
as the frame's ``event`` in stream.jsonl, and what an operator would see. An event
opens on the ``open_frames``-th anomalous frame, and stays open through the first
``close_frames - 1`` normal frames after its last anomalous one.

- Ground-truth spans are maximal runs of one anomaly type within a video.
- A span is detected when one of its frames is alarmed; its delay is the time of
  the first alarmed frame in it minus the time of its first frame.
- A false alarm is an event none of whose alarmed frames is anomalous (it overlaps no
  labelled span); false alarms per hour divide by the hours of normal test video, with
  Garwood's exact Poisson interval: a handful of alarms in minutes of video bounds the
  hourly rate only loosely, and the interval says how loosely.
"""
from __future__ import annotations

import numpy as np

from anomalyzoo.decision.alarm_budget import poisson_interval
from anomalyzoo.decision.events import DEFAULT_FPS, Event, EventTracker
from anomalyzoo.vocabulary import NORMAL


def video_alarms(frames, times, preds, scores, open_frames: int,
                 close_frames: int) -> tuple[list[Event], np.ndarray]:
    """One video's frames, in order, through the stream's hysteresis.

    -> (events, event_of): the closed events, and per frame the number of the event open
    after it (0 = no alarm), as stream.jsonl's ``event`` column."""
    tracker = EventTracker(open_frames, close_frames)
    events, event_of = [], np.zeros(len(frames), dtype=np.int64)
    for i, (frame, time, label, score) in enumerate(zip(frames, times, preds, scores)):
        closed = tracker.update(int(frame), float(time), int(label), float(score))
        if closed is not None:
            events.append(closed)
        if tracker.active:
            event_of[i] = tracker.count
    last = tracker.finish()
    if last is not None:
        events.append(last)
    return events, event_of


def spans(types: np.ndarray) -> list[tuple[str, int, int]]:
    """Maximal runs of one anomaly type: (type, first index, last index)."""
    types = np.asarray(types)
    if not len(types):
        return []
    starts = np.flatnonzero(np.r_[True, types[1:] != types[:-1]])
    ends = np.r_[starts[1:], len(types)] - 1
    return [(str(types[a]), int(a), int(b)) for a, b in zip(starts, ends) if types[a] != NORMAL]


def frame_rates(fps: np.ndarray | None, n: int) -> tuple[np.ndarray, str]:
    """Each frame's source fps (its time is native index / fps, as the stream's file
    reader stamps it), and a line saying which basis was used."""
    rate = np.full(n, np.nan) if fps is None else np.asarray(fps, dtype=np.float64)
    missing = ~(rate > 0)  # NaN (not recorded) or a source that reported none
    if not missing.any():
        return rate, "native frame index / source fps"
    why = "errors.npz records no fps" if fps is None else "the source reported no fps"
    return np.where(missing, DEFAULT_FPS, rate), (
        f"native frame index / {DEFAULT_FPS:g} fps, assumed ({why}; the stream assumes the same)")


def _delays(values: list[float]) -> dict:
    if not values:
        return {"median": None, "p90": None}
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))}


def _recall(found: int, total: int) -> float | None:
    return found / total if total else None


def span_intervals(delays: list[float | None], resamples: int, seed: int = 0,
                   level: float = 0.95) -> tuple[list[float] | None, list[float] | None]:
    """Intervals of event recall and median delay from a bootstrap over spans: each span is
    one event a surgeon meets, caught (its delay) or missed (None), so spans are resampled,
    not frames. Spans of one video are taken as independent (the long protocol's events
    are minutes apart). -> (recall interval, median-delay interval); None without spans or
    resamples (and the delay's without a caught span)."""
    if resamples <= 0 or not delays:
        return None, None
    caught = np.array([d is not None for d in delays])
    delay = np.array([np.nan if d is None else d for d in delays], dtype=np.float64)
    draws = np.random.default_rng(seed).integers(0, len(delays), (resamples, len(delays)))
    tail = (1 - level) / 2
    recall = np.quantile(caught[draws].mean(1), [tail, 1 - tail]).tolist()
    found = caught[draws].any(1)
    if not found.any():
        return recall, None
    medians = np.nanmedian(delay[draws[found]], axis=1)
    return recall, np.quantile(medians, [tail, 1 - tail]).tolist()


def event_metrics(videos, frames, types, labels, preds, scores, fps, open_frames: int,
                  close_frames: int, resamples: int = 0, seed: int = 0, level: float = 0.95) -> dict:
    """Event recall (overall and per type), delay in seconds, false alarms per hour; with
    ``resamples``, intervals of recall and median delay (``span_intervals``)."""
    videos, frames, types = np.asarray(videos), np.asarray(frames), np.asarray(types)
    labels, preds, scores = np.asarray(labels), np.asarray(preds), np.asarray(scores)
    rate, basis = frame_rates(fps, len(frames))
    times = frames / rate
    caught: dict[str, list[float | None]] = {}  # type -> per span: delay, or None if missed
    alarms = false_alarms = 0
    normal_s = 0.0
    for v in dict.fromkeys(videos.tolist()):
        idx = np.flatnonzero(videos == v)
        idx = idx[np.argsort(frames[idx], kind="stable")]
        t = times[idx]
        events, event_of = video_alarms(frames[idx], t, preds[idx], scores[idx],
                                        open_frames, close_frames)
        alarms += len(events)
        false_alarms += sum(not labels[idx][event_of == ev.event].any() for ev in events)
        for kind, a, b in spans(types[idx]):
            hit = np.flatnonzero(event_of[a:b + 1])
            caught.setdefault(kind, []).append(float(t[a + hit[0]] - t[a]) if len(hit) else None)
        # each scored frame stands for the native frames until the next one (the stride)
        stride = float(np.median(np.diff(frames[idx]))) if len(idx) > 1 else 1.0
        normal_s += stride / rate[idx[0]] * int((labels[idx] == 0).sum())
    per_type = {}
    for kind in sorted(caught):
        found = [d for d in caught[kind] if d is not None]
        per_type[kind] = {"spans": len(caught[kind]), "detected": len(found),
                          "recall": _recall(len(found), len(caught[kind])),
                          "delay_s": _delays(found)}
    every = [d for kind in caught for d in caught[kind]]
    found = [d for d in every if d is not None]
    hours = normal_s / 3600
    interval = [v / hours for v in poisson_interval(int(false_alarms))] if hours > 0 else None
    recall_ci, delay_ci = span_intervals(every, resamples, seed, level)
    return {"open_frames": int(open_frames), "close_frames": int(close_frames),
            "time_basis": basis, "spans": len(every), "detected": len(found),
            "recall": _recall(len(found), len(every)), "recall_ci": recall_ci,
            "delay_s": {**_delays(found), "median_ci": delay_ci},
            "alarms": alarms, "false_alarms": int(false_alarms), "normal_hours": hours,
            "false_alarms_per_hour": false_alarms / hours if hours > 0 else None,
            "false_alarms_per_hour_ci": interval, "per_type": per_type}


# The summary line shows false alarms per hour once the test set can tell one alarm a minute
# from none: with 0 alarms, Garwood's 95 % upper bound 3.689 / hours is at most 60 per hour.
SAYS_SOMETHING_HOURS = 3.689 / 60


def false_alarm_summary(events: dict | None) -> str:
    """`` fa/h=1.2 [0.4, 2.9] (est 2.0)``: the measured false alarms per hour with their
    interval, and a budget policy's estimate; empty while the normal test video is too
    short to say anything."""
    if not events or events.get("false_alarms_per_hour_ci") is None \
            or events["normal_hours"] < SAYS_SOMETHING_HOURS:
        return ""
    lo, hi = events["false_alarms_per_hour_ci"]
    text = f" fa/h={events['false_alarms_per_hour']:.2f} [{lo:.2f}, {hi:.2f}]"
    estimate = events.get("estimated_rate_per_hour")
    return text + (f" (est {estimate:.2f}, budget {events['estimated_budget_per_hour']:g})"
                   if estimate is not None else "")

"""``task=dashboard run=DIR``: the dashboard page for a finished run or stream directory.

    python -m anomalyzoo task=dashboard run=outputs/2026-01-01/12-00-00

A ``fit``/``test`` run shows every test video's error curve with its ground-truth
spans shaded by type, the fitted band and the per-type metrics (metrics.json,
scores.csv). A ``task=stream`` directory shows what the live page showed, read back
from stream.jsonl, events.csv and stream_summary.json (no frames: a stream keeps none).
The server binds ``stream.dashboard_host``:``stream.dashboard_port`` and runs until Ctrl-C.

Every file is checked before the page is served: a malformed row, a wrong type, a
NaN, a missing column or random bytes stop the command with one line naming the
file, the line and the field. Only a cut-off last line of stream.jsonl or
events.csv (a stream still writing it) is skipped, with a warning
(stream/writers.py). A FIFO or device in place of any of them is refused, unread.
"""
from __future__ import annotations

import logging
from itertools import groupby
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import TASKS
from anomalyzoo.runs.layout import (CONFIG, EXPORT_META, METRICS, SCORES_COLUMNS, SCORES_CSV,
                                    STREAM_EVENTS, STREAM_FRAMES, STREAM_SUMMARY)
from anomalyzoo.runs.reading import (cell, csv_rows, field, optional_file, read_json_object,
                                     read_text)
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.runs.stream_files import FRAME_KINDS, SOURCE, read_events, read_frames
from anomalyzoo.vocabulary import NORMAL

log = logging.getLogger(__name__)

# scores.csv's columns (report/evaluate.py writes them) and what each holds
SCORE_KINDS = dict(zip(SCORES_COLUMNS, ("text", "index", "number", "number", "flag", "text",
                                        "flag"), strict=True))
# what the page shows of a summary, a threshold and a run's metrics, and what each must be
SUMMARY_KINDS = {"fps": "number or null", "frames_dropped": "index or null",
                 "wall_s": "number or null", "latency_ms_p50": "number or null"}
THRESHOLD_KINDS = {"low": "number or null", "high": "number or null"}
HEADLINE_KINDS = {"auroc": "number or null", "aupr": "number or null",
                  "precision": "number or null", "recall": "number or null",
                  "f1": "number or null", "frames": "index or null"}


def _spans(flags: list[bool]) -> list[tuple[int, int]]:
    """Index ranges [i, j] of consecutive rows whose flag is set."""
    out, start = [], None
    for i, flag in enumerate(flags + [False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            out.append((start, i - 1))
            start = None
    return out


def _checked(obj: dict, kinds: dict, path: Path) -> dict:
    """``obj`` when each of ``kinds`` it holds is of its kind, else one line naming the key."""
    for key, kind in kinds.items():
        field(obj.get(key), kind, key, path)
    return obj


def _threshold(value, path: Path) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise AnomalyzooError(f"'threshold' must be an object, got {type(value).__name__}", path=path)
    return _checked(value, THRESHOLD_KINDS, path)


def _threshold_of(origin: str) -> dict:
    """The fitted policy a stream used: from its run's metrics.json or its export.json. That
    run is not the directory shown: when it is gone or damaged, the page shows no band."""
    for name in (METRICS, EXPORT_META):
        try:
            path = optional_file(Path(origin) / name, name)
            if path is not None:
                return _threshold(read_json_object(path).get("threshold"), path)
        except AnomalyzooError as exc:
            log.warning("no threshold band on the page: %s", exc)
            return {}
    return {}


def stream_snapshot(path: Path) -> dict:
    """A ``task=stream`` directory as the live page's snapshot (kind ``stream``)."""
    frames = read_frames(path / STREAM_FRAMES)
    # a multi-source stream's records: one lane per source, as the live page keeps them
    lanes = {str(source): {"points": {f: [r[f] for r in frames if r.get(SOURCE, 0) == source]
                                      for f in FRAME_KINDS}, "open": None, "thumb": None}
             for source in sorted({r.get(SOURCE, 0) for r in frames}) or [0]}
    points = lanes[min(lanes, key=int)]["points"]
    events = []
    if optional_file(path / STREAM_EVENTS, STREAM_EVENTS) is not None:
        for ev in read_events(path / STREAM_EVENTS):
            ev["duration_s"] = round(ev["end_time"] - ev["start_time"], 4)
            events.append(ev)
    summary = None
    if optional_file(path / STREAM_SUMMARY, STREAM_SUMMARY) is not None:
        summary = _checked(read_json_object(path / STREAM_SUMMARY), SUMMARY_KINDS,
                           path / STREAM_SUMMARY)
        field(summary.get("from"), "text or null", "from", path / STREAM_SUMMARY)
    info = dict(summary or {})
    info["threshold"] = _threshold_of(info["from"]) if info.get("from") else {}
    if len(lanes) > 1 and not info.get("sources"):  # a stream stopped before its summary
        info["sources"] = [f"source {k}" for k in sorted(lanes, key=int)]
    scored = sum(len(lane["points"]["frame"]) for lane in lanes.values())
    status = {"fps": info.get("fps"), "frames_scored": scored,
              "frames_dropped": info.get("frames_dropped"), "elapsed_s": info.get("wall_s"),
              "latency_ms": info.get("latency_ms_p50")}
    return {"kind": "stream", "info": info, "status": status, "points": points, "events": events,
            "open": None, "thumb": None, "lanes": lanes, "summary": summary}


def run_snapshot(path: Path) -> dict:
    """A ``fit``/``test`` run: per test video, its curve, ground-truth and predicted spans."""
    run = RunDir.open(path)
    metrics, cfg = run.metrics(), run.config()
    _checked(metrics, HEADLINE_KINDS, run.metrics_path)
    field(metrics.get("score"), "text or null", "score", run.metrics_path)
    per_type = metrics.get("per_type") or {}
    if not (isinstance(per_type, dict) and all(isinstance(v, dict) for v in per_type.values())):
        raise AnomalyzooError("'per_type' must map each anomaly type to its metrics",
                              path=run.metrics_path)
    if optional_file(path / SCORES_CSV, SCORES_CSV) is None:
        raise AnomalyzooError(f"run has no {SCORES_CSV} (did its test stage finish?)", path=path)
    rows = read_scores(path / SCORES_CSV)
    videos = {}
    for name, v in rows.items():
        spans = []
        for kind, group in groupby(range(len(v["type"])), key=v["type"].__getitem__):
            if kind == NORMAL:
                continue
            idx = list(group)
            scores = np.asarray(v["score"])[idx]
            spans.append({"type": kind, "start_frame": v["frame"][idx[0]],
                          "end_frame": v["frame"][idx[-1]], "frames": len(idx),
                          "peak_frame": v["frame"][idx[int(np.argmax(scores))]],
                          "peak_score": float(scores.max()),
                          "recall": float(np.mean([v["prediction"][i] for i in idx]))})
        predicted = [{"start_frame": v["frame"][i], "end_frame": v["frame"][j]}
                     for i, j in _spans([bool(p) for p in v["prediction"]])]
        videos[name] = {"frame": v["frame"], "error": v["error"], "score": v["score"],
                        "spans": spans, "predicted": predicted}
    model = OmegaConf.select(cfg, "model.name", default="?")
    data = OmegaConf.select(cfg, "data.name", default="?")
    headline = {k: metrics.get(k) for k in ("auroc", "aupr", "precision", "recall", "f1", "frames")}
    return {"kind": "run", "title": f"{model} on {data} ({path.name})", "model": model,
            "threshold": _threshold(metrics.get("threshold"), run.metrics_path),
            "metrics": {**headline, "score": metrics.get("score"), "per_type": per_type},
            "videos": videos}


def read_scores(path: Path) -> dict[str, dict[str, list]]:
    """scores.csv by video: each column (SCORE_KINDS but ``video``) as a list, every cell
    checked. Written atomically, so a cut-off row is damage, not a live write: refused."""
    rows = csv_rows(read_text(path, SCORES_CSV), path)
    header = rows[0][1] if rows else []
    missing = [k for k in SCORE_KINDS if k not in header]
    if missing:
        raise AnomalyzooError(f"header has no {', '.join(missing)} column", path=path, line=1)
    at = {k: header.index(k) for k in SCORE_KINDS}
    videos: dict[str, dict[str, list]] = {}
    for line, row in rows[1:]:
        if len(row) != len(header):
            raise AnomalyzooError(f"expected {len(header)} fields, got {len(row)}",
                                  path=path, line=line)
        values = {k: field(cell(row[at[k]], kind), kind, k, path, line)
                  for k, kind in SCORE_KINDS.items()}
        video = videos.setdefault(values.pop("video"), {k: [] for k in SCORE_KINDS if k != "video"})
        for k, v in values.items():
            video[k].append(v)
    return videos


def snapshot_of(path: Path) -> dict:
    if not path.is_dir():
        raise AnomalyzooError("directory does not exist", path=path, key="run")
    if optional_file(path / STREAM_FRAMES, STREAM_FRAMES) is not None:
        return stream_snapshot(path)
    if (optional_file(path / METRICS, METRICS) is not None
            or optional_file(path / CONFIG, CONFIG) is not None):
        return run_snapshot(path)
    raise AnomalyzooError(f"neither a run ({METRICS}, {SCORES_CSV}) nor a stream directory "
                          f"({STREAM_FRAMES})", path=path, key="run")


class StaticBoard:
    """A finished directory's page: one snapshot, no updates, no images."""

    def __init__(self, snapshot: dict):
        self._snapshot = snapshot

    def snapshot(self) -> dict:
        return self._snapshot

    def drain(self) -> list:
        return []

    def image(self, event: int, kind: str) -> None:
        return None


def serve_directory(path, host: str = "127.0.0.1", port: int = 8765):
    """Start serving ``path``'s page in the background; -> the running ``Server``."""
    board = StaticBoard(snapshot_of(Path(path)))
    try:
        from anomalyzoo.dashboard.server import Server
    except ImportError as exc:
        raise AnomalyzooError(f"the dashboard needs `pip install anomalyzoo[dashboard]` ({exc})",
                              key="task") from None
    return Server(board, host, port)


@TASKS.register("dashboard")
def dashboard(cfg: DictConfig) -> dict:
    """Serve a finished run's or stream's page until Ctrl-C (``run=DIR``, or ``from_run=DIR``)."""
    directory = cfg.get("run") or cfg.get("from_run")
    if directory is None:
        raise AnomalyzooError("task=dashboard needs run=<run or stream directory>", key="run")
    sc = cfg.stream
    server = serve_directory(directory, str(sc.dashboard_host), int(sc.dashboard_port))
    server.announce(f"dashboard of {directory}")
    try:
        server.thread.join()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return {"url": server.url, "run": str(directory)}

"""``task=dashboard run=DIR``: the dashboard page for a finished run or stream directory.

    python -m anomalyzoo task=dashboard run=outputs/2026-01-01/12-00-00

A ``fit``/``test`` run shows every test video's error curve with its ground-truth
spans shaded by type, the fitted band and the per-type metrics (metrics.json,
scores.csv). A ``task=stream`` directory shows what the live page showed, read back
from stream.jsonl, events.csv and stream_summary.json (no frames: a stream keeps none).
The server binds ``stream.dashboard_host``:``stream.dashboard_port`` and runs until Ctrl-C.
"""
from __future__ import annotations

import csv
import json
import logging
from itertools import groupby
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import TASKS
from anomalyzoo.report.files import read_json_object

log = logging.getLogger(__name__)

STREAM_FRAMES, STREAM_EVENTS, STREAM_SUMMARY = "stream.jsonl", "events.csv", "stream_summary.json"
SCORES = "scores.csv"
NORMAL = "normal"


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


def _threshold_of(origin: str) -> dict:
    """The fitted policy a stream used: from its run's metrics.json or its export.json."""
    for name in ("metrics.json", "export.json"):
        path = Path(origin) / name
        if path.is_file():
            try:
                return dict(read_json_object(path).get("threshold") or {})
            except AnomalyzooError:
                return {}
    return {}


def stream_snapshot(path: Path) -> dict:
    """A ``task=stream`` directory as the live page's snapshot (kind ``stream``)."""
    from anomalyzoo.dashboard.live import POINT_FIELDS

    points = {f: [] for f in POINT_FIELDS}
    with open(path / STREAM_FRAMES) as f:
        for n, line in enumerate(f, 1):
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                if n > 1:  # a stream cut mid-write leaves one partial last line
                    break
                raise AnomalyzooError("not a stream.jsonl", path=path / STREAM_FRAMES) from None
            for k in POINT_FIELDS:
                points[k].append(row.get(k))
    events = []
    if (path / STREAM_EVENTS).is_file():
        with open(path / STREAM_EVENTS, newline="") as f:
            for row in csv.DictReader(f):
                ev = {k: (row[k] if k == "closed_by" else float(row[k])) for k in row}
                for k in ("event", "start_frame", "end_frame", "peak_frame", "frames"):
                    ev[k] = int(ev[k])
                ev["duration_s"] = round(ev["end_time"] - ev["start_time"], 4)
                events.append(ev)
    summary = read_json_object(path / STREAM_SUMMARY) if (path / STREAM_SUMMARY).is_file() else None
    info = dict(summary or {})
    info["threshold"] = _threshold_of(info["from"]) if info.get("from") else {}
    status = {"fps": info.get("fps"), "frames_scored": len(points["frame"]),
              "frames_dropped": info.get("frames_dropped"), "elapsed_s": info.get("wall_s"),
              "latency_ms": info.get("latency_ms_p50")}
    return {"kind": "stream", "info": info, "status": status, "points": points, "events": events,
            "open": None, "thumb": None, "summary": summary}


def run_snapshot(path: Path) -> dict:
    """A ``fit``/``test`` run: per test video, its curve, ground-truth and predicted spans."""
    from anomalyzoo.engine.rundir import RunDir

    run = RunDir.open(path)
    metrics, cfg = run.metrics(), run.config()
    if not (path / SCORES).is_file():
        raise AnomalyzooError(f"run has no {SCORES} (did its test stage finish?)", path=path)
    rows: dict[str, dict[str, list]] = {}
    with open(path / SCORES, newline="") as f:
        for r in csv.DictReader(f):
            v = rows.setdefault(r["video"], {k: [] for k in
                                             ("frame", "error", "score", "label", "type", "prediction")})
            v["frame"].append(int(r["frame"]))
            v["error"].append(float(r["error"]))
            v["score"].append(float(r["score"]))
            v["label"].append(int(r["label"]))
            v["type"].append(r["type"])
            v["prediction"].append(int(r["prediction"]))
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
            "threshold": metrics.get("threshold") or {},
            "metrics": {**headline, "score": metrics.get("score"),
                        "per_type": metrics.get("per_type") or {}},
            "videos": videos}


def snapshot_of(path: Path) -> dict:
    if not path.is_dir():
        raise AnomalyzooError("directory does not exist", path=path, key="run")
    if (path / STREAM_FRAMES).is_file():
        return stream_snapshot(path)
    if (path / "metrics.json").is_file() or (path / "config.yaml").is_file():
        return run_snapshot(path)
    raise AnomalyzooError(f"neither a run (metrics.json, {SCORES}) nor a stream directory "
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

"""What a stream directory's files hold, and their checked readers.

``stream.jsonl`` has one record per scored frame (FRAME_KINDS), ``events.csv`` one row
per closed event (EVENT_KINDS); stream/writers.py appends them while the stream runs.
The readers (the replay dashboard's) check every line and name the file, the line and
the field of a bad one. One exception: a last line without its newline is a record
still being written (the stream is live) or cut by a kill, so it is skipped with a
warning rather than refused.
"""
from __future__ import annotations

import logging
from pathlib import Path

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.reading import cell, csv_rows, field, parse_json, read_text

log = logging.getLogger(__name__)

# stream.jsonl's fields (decision/detector.Step.record() and the frame's latency), and what
# each holds (runs/reading.field's kinds)
FRAME_KINDS = {"frame": "index", "time": "number", "error": "number", "score": "number",
               "smoothed": "number", "label": "flag", "event": "index or null",
               "latency_ms": "number"}
# events.csv's columns and what each holds
EVENT_KINDS = {"event": "index", "start_frame": "index", "end_frame": "index",
               "start_time": "number", "end_time": "number", "peak_frame": "index",
               "peak_score": "number", "frames": "index", "closed_by": "text"}
EVENT_FIELDS = list(EVENT_KINDS)
# a multi-source stream's records and events say their source: its index in ``source=[...]``
# (an event raised jointly by all sources, stream.events=joint: "joint")
SOURCE = "source"
WARMING_UP = {"warming_up": True}  # a frame before a temporal model's first full clip
# why an event closed: its normal frames, or the stream stopping while it was open
NORMAL_FRAMES, END_OF_STREAM, INTERRUPTED = "normal frames", "end of stream", "interrupted"
CLOSED_BY = (NORMAL_FRAMES, END_OF_STREAM, INTERRUPTED)


def _lines(path: Path) -> tuple[list[str], bool]:
    """The file's lines (split at the writer's newlines only), and whether the last is
    complete (ends in a newline)."""
    lines = read_text(path, path.name).split("\n")
    complete = lines[-1] == ""
    return lines[:-1] if complete else lines, complete


def _skip_cut_line(path: Path, line: int, exc: AnomalyzooError) -> None:
    log.warning("%s:%d: skipped the cut-off last line (a live stream writing it, or a kill "
                "mid-write): %s", path, line, exc.message)


def read_frames(path: Path) -> list[dict]:
    """stream.jsonl's scored records, each checked (FRAME_KINDS, and a multi-source stream's
    ``source``); other keys are dropped, and
    so are a temporal model's warming-up frames (``"warming_up": true``: no score yet)."""
    lines, complete = _lines(path)
    return [r for r in _parsed(list(enumerate(lines, 1)), _frame, path, complete)
            if r is not WARMING_UP]


def _parsed(numbered: list[tuple[int, object]], parse, path: Path, complete: bool) -> list[dict]:
    """``parse(item, path, line)`` of each (line, item); a bad last item of a file that does
    not end in a newline (a live stream writing it) is skipped with a warning, any other fails."""
    out = []
    for i, (line, item) in enumerate(numbered, 1):
        try:
            out.append(parse(item, path, line))
        except AnomalyzooError as exc:
            if i == len(numbered) and not complete:
                _skip_cut_line(path, line, exc)
                break
            raise
    return out


def _frame(text: str, path: Path, line: int) -> dict:
    try:
        row = parse_json(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, NaN or a too-deep nesting
        raise AnomalyzooError(f"not a JSON record: {exc}", path=path, line=line) from None
    if not isinstance(row, dict):
        raise AnomalyzooError(f"not a JSON object: {text[:40]!r}", path=path, line=line)
    if row.get("warming_up") is True:
        field(row.get("frame"), "index", "frame", path, line)
        return WARMING_UP
    missing = [k for k in FRAME_KINDS if k not in row]
    if missing:
        raise AnomalyzooError(f"record has no {', '.join(missing)}", path=path, line=line)
    record = {k: field(row[k], kind, k, path, line) for k, kind in FRAME_KINDS.items()}
    if SOURCE in row:  # a multi-source stream's
        record[SOURCE] = field(row[SOURCE], "index", SOURCE, path, line)
    return record


def read_events(path: Path) -> list[dict]:
    """events.csv's events, each checked (EVENT_KINDS, closed_by one of CLOSED_BY)."""
    lines, complete = _lines(path)
    rows = csv_rows("\n".join(lines), path)
    if not rows or rows[0][1] not in (EVENT_FIELDS, EVENT_FIELDS + [SOURCE]):
        raise AnomalyzooError(f"header must be {','.join(EVENT_FIELDS)}[,{SOURCE}]", path=path,
                              line=1)
    kinds = EVENT_KINDS if len(rows[0][1]) == len(EVENT_FIELDS) else {**EVENT_KINDS, SOURCE: "text"}
    return _parsed(rows[1:], lambda row, path, line: _event(row, path, line, kinds), path, complete)


def _event(row: list[str], path: Path, line: int, kinds: dict) -> dict:
    if len(row) != len(kinds):
        raise AnomalyzooError(f"expected {len(kinds)} fields, got {len(row)}",
                              path=path, line=line)
    event = {k: field(cell(text, kind), kind, k, path, line)
             for (k, kind), text in zip(kinds.items(), row)}
    if event["closed_by"] not in CLOSED_BY:
        raise AnomalyzooError(f"'closed_by' must be one of {', '.join(CLOSED_BY)}, got "
                              f"{event['closed_by'][:40]!r}", path=path, line=line)
    return event

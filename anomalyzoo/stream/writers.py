"""Append-only stream outputs, flushed after every batch, and their checked readers.

Unlike run results (written atomically once), a stream's outputs grow while
it runs: whatever was scored before a crash or a broken source stays on disk.
Each flush is one write of whole lines, and a write that fails part-way (a full
disk) is cut back to the last whole line before the error is raised, so neither
file ends in a cut-off record that a reader would have to guess about.

The readers (the replay dashboard's) check every line and name the file, the
line and the field of a bad one. One exception: a last line without its newline
is a record still being written (the stream is live) or cut by a kill, so it is
skipped with a warning rather than refused.
"""
from __future__ import annotations

import csv
import io
import json
import logging
import os
from pathlib import Path

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.fileio import cell, csv_rows, field, parse_json, read_text, write_failed
from anomalyzoo.stream.events import CLOSED_BY, EVENT_FIELDS, EVENT_KINDS, Event

log = logging.getLogger(__name__)

FRAMES_FILE, EVENTS_FILE = "stream.jsonl", "events.csv"
# stream.jsonl's fields, Step.record() and the frame's latency, and what each holds
FRAME_KINDS = {"frame": "index", "time": "number", "error": "number", "score": "number",
               "smoothed": "number", "label": "flag", "event": "index or null",
               "latency_ms": "number"}


class _WholeLines:
    """One output file that only ever holds whole lines."""

    def __init__(self, path: Path):
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pending: list[str] = []
        self._size = 0  # bytes of whole lines on disk

    def add(self, line: str) -> None:
        self._pending.append(line)

    def flush(self) -> None:
        data = "".join(self._pending).encode()
        self._pending.clear()
        done = 0
        try:
            while done < len(data):
                done += os.write(self._fd, data[done:])
        except OSError as exc:
            try:
                os.ftruncate(self._fd, self._size)  # frees, so it works on a full disk too
            except OSError:  # the disk failing outright: a reader skips a cut-off last line
                pass
            raise write_failed(self.path, exc, f"cut back to its last whole line "
                                               f"({self._size} bytes)") from None
        self._size += done

    def close(self) -> None:
        os.close(self._fd)


class StreamWriter:
    def __init__(self, out_dir: Path):
        out_dir.mkdir(parents=True, exist_ok=True)
        self.frames_path, self.events_path = out_dir / FRAMES_FILE, out_dir / EVENTS_FILE
        self._frames, self._events = _WholeLines(self.frames_path), _WholeLines(self.events_path)
        self.failed = False  # a write failed: the files end where they were whole, no more
        self._event_row(EVENT_FIELDS)
        self.flush()

    def frame(self, row: dict) -> None:
        self._frames.add(json.dumps(row) + "\n")

    def event(self, event: Event) -> None:
        self._event_row(event.row())

    def _event_row(self, row: list) -> None:
        buf = io.StringIO()
        csv.writer(buf).writerow(row)
        self._events.add(buf.getvalue())

    def flush(self) -> None:
        """Both files, whole lines only; after a failed write (raised once) nothing more."""
        if self.failed:
            return
        try:
            self._frames.flush()
            self._events.flush()
        except AnomalyzooError:
            self.failed = True
            raise

    def close(self) -> None:
        self._frames.close()
        self._events.close()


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
    """stream.jsonl's records, each checked (FRAME_KINDS); other keys are dropped."""
    lines, complete = _lines(path)
    return _parsed(list(enumerate(lines, 1)), _frame, path, complete)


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
    missing = [k for k in FRAME_KINDS if k not in row]
    if missing:
        raise AnomalyzooError(f"record has no {', '.join(missing)}", path=path, line=line)
    return {k: field(row[k], kind, k, path, line) for k, kind in FRAME_KINDS.items()}


def read_events(path: Path) -> list[dict]:
    """events.csv's events, each checked (EVENT_KINDS, closed_by one of CLOSED_BY)."""
    lines, complete = _lines(path)
    rows = csv_rows("\n".join(lines), path)
    if not rows or rows[0][1] != EVENT_FIELDS:
        raise AnomalyzooError(f"header must be {','.join(EVENT_FIELDS)}", path=path, line=1)
    return _parsed(rows[1:], _event, path, complete)


def _event(row: list[str], path: Path, line: int) -> dict:
    if len(row) != len(EVENT_FIELDS):
        raise AnomalyzooError(f"expected {len(EVENT_FIELDS)} fields, got {len(row)}",
                              path=path, line=line)
    event = {k: field(cell(text, kind), kind, k, path, line)
             for (k, kind), text in zip(EVENT_KINDS.items(), row)}
    if event["closed_by"] not in CLOSED_BY:
        raise AnomalyzooError(f"'closed_by' must be one of {', '.join(CLOSED_BY)}, got "
                              f"{event['closed_by'][:40]!r}", path=path, line=line)
    return event

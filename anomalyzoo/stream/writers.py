"""Append-only stream outputs, flushed after every batch (their readers: runs/stream_files.py).

Unlike run results (written atomically once), a stream's outputs grow while
it runs: whatever was scored before a crash or a broken source stays on disk.
Each flush is one write of whole lines, and a write that fails part-way (a full
disk) is cut back to the last whole line before the error is raised, so neither
file ends in a cut-off record that a reader would have to guess about.
"""
from __future__ import annotations

import csv
import io
import json
import logging
import os
from pathlib import Path

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.layout import STREAM_EVENTS, STREAM_FRAMES
from anomalyzoo.runs.stream_files import EVENT_FIELDS, SOURCE
from anomalyzoo.runs.writing import make_dir, write_failed
from anomalyzoo.decision.events import Event

log = logging.getLogger(__name__)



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
    """``with_source``: a multi-source stream's, whose events.csv has a last ``source`` column."""

    def __init__(self, out_dir: Path, with_source: bool = False):
        make_dir(out_dir)
        self.frames_path, self.events_path = out_dir / STREAM_FRAMES, out_dir / STREAM_EVENTS
        self._frames, self._events = _WholeLines(self.frames_path), _WholeLines(self.events_path)
        self.failed = False  # a write failed: the files end where they were whole, no more
        self._event_row(EVENT_FIELDS + [SOURCE] if with_source else EVENT_FIELDS)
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

"""Append-only stream outputs, flushed after every batch.

Unlike run results (written atomically once), a stream's outputs grow while
it runs: whatever was scored before a crash or a broken source stays on disk.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

from anomalyzoo.stream.events import EVENT_FIELDS, Event

FRAMES_FILE, EVENTS_FILE = "stream.jsonl", "events.csv"


class StreamWriter:
    def __init__(self, out_dir: Path):
        out_dir.mkdir(parents=True, exist_ok=True)
        self.frames_path, self.events_path = out_dir / FRAMES_FILE, out_dir / EVENTS_FILE
        self._frames = open(self.frames_path, "w")
        self._events_file = open(self.events_path, "w", newline="")
        self._events = csv.writer(self._events_file)
        self._events.writerow(EVENT_FIELDS)

    def frame(self, row: dict) -> None:
        self._frames.write(json.dumps(row) + "\n")

    def event(self, event: Event) -> None:
        self._events.writerow(event.row())

    def flush(self) -> None:
        self._frames.flush()
        self._events_file.flush()

    def close(self) -> None:
        self._frames.close()
        self._events_file.close()

"""Parsers for anomalies.csv and the Cholec80 phase / tool files.

Every parse error names the file and line. Cholec80 phases are mapped by
name, never by integer, because public loaders disagree on the phase order.
"""
from __future__ import annotations

import csv
import io
import itertools
import logging
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.reading import read_text
from anomalyzoo.vocabulary import CHOLEC80_PHASES, CHOLEC80_TOOLS, NORMAL

ANOMALIES_HEADER = ("video", "start_frame", "end_frame", "type")
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AnomalySpan:
    video: str
    start: int        # first anomalous frame, native rate
    end: int          # last anomalous frame (inclusive)
    type: str
    path: Path        # the csv and line it came from, for later errors
    line: int


# ASCII digits only (int() would take '1_0' and Arabic-Indic digits); 18 digits
# always fit the int64 arrays that frame numbers become
_INTEGER = re.compile(r"[+-]?[0-9]{1,18}")


def _shown(text: str) -> str:
    """``text`` quoted for a one-line message, cut if long."""
    return repr(text) if len(text) <= 60 else repr(text[:60]) + "..."


def _int(text: str, what: str, path: Path, line: int) -> int:
    if not _INTEGER.fullmatch(text):
        raise AnomalyzooError(f"{what} must be an integer of at most 18 digits, got "
                              f"{_shown(text)}", path=path, line=line)
    return int(text)


def _csv_rows(path: Path, what: str) -> Iterator[tuple[int, list[str]]]:
    """``(line, row)`` of a CSV file; csv's own errors (an overlong field) name the line."""
    # runs/reading.read_text: UTF-8 with the BOM that Excel and Notepad write skipped, and a FIFO
    # or a device refused from its stat (reading one blocks or never ends)
    reader = csv.reader(io.StringIO(read_text(path, what), newline=""))
    try:
        for row in reader:
            yield reader.line_num, row
    except csv.Error as exc:
        raise AnomalyzooError(f"not valid CSV: {exc}", path=path, line=reader.line_num) from None


def read_anomalies(path: Path) -> list[AnomalySpan]:
    """Parse ``video,start_frame,end_frame,type`` rows (inclusive intervals)."""
    path = Path(path)
    spans = []
    rows = _csv_rows(path, "anomaly label file")  # missing or special: one line naming it
    _, header = next(rows, (1, None))
    if header is None or tuple(h.strip() for h in header) != ANOMALIES_HEADER:
        raise AnomalyzooError(f"header must be exactly '{','.join(ANOMALIES_HEADER)}', "
                              f"got {_shown(','.join(header or []))}", path=path, line=1)
    for line, row in rows:
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != len(ANOMALIES_HEADER):
            raise AnomalyzooError(f"expected 4 comma-separated fields, got {len(row)}: "
                                  f"{_shown(','.join(row))}", path=path, line=line)
        video, start, end, kind = (cell.strip() for cell in row)
        start = _int(start, "start_frame", path, line)
        end = _int(end, "end_frame", path, line)
        if not video or not kind:
            raise AnomalyzooError("video and type must not be empty", path=path, line=line)
        if kind == NORMAL:
            raise AnomalyzooError(f"type '{NORMAL}' is reserved for normal frames",
                                  path=path, line=line)
        if start < 0 or start > end:
            raise AnomalyzooError(f"need 0 <= start_frame <= end_frame, got "
                                  f"{start} > {end}" if start > end else
                                  f"start_frame must be >= 0, got {start}",
                                  path=path, line=line)
        spans.append(AnomalySpan(video, start, end, kind, path, line))
    if not spans:
        # a valid file, but every test frame becomes normal: AUROC and recall are undefined
        log.warning("%s: holds the header but no span: every frame is labelled normal", path)
    _check_overlaps(spans)
    return spans


def _check_overlaps(spans: list[AnomalySpan]) -> None:
    """A frame has one type: spans of different types must not share a frame, or
    label_frames would let the later row win silently. Spans of one type may overlap
    (their union is labelled), so a pair of annotators' rows can simply be merged."""
    for video, group in itertools.groupby(sorted(spans, key=lambda s: (s.video, s.start)),
                                          key=lambda s: s.video):
        furthest: dict[str, AnomalySpan] = {}  # type -> its span reaching furthest so far
        for span in group:
            for other in furthest.values():
                if other.type != span.type and other.end >= span.start:
                    a, b = sorted((other, span), key=lambda s: s.line)
                    raise AnomalyzooError(
                        f"lines {a.line} and {b.line} overlap with different types in video "
                        f"'{video}': {a.type} {a.start}-{a.end} and {b.type} {b.start}-{b.end}; "
                        f"a frame has one type, so trim one span", path=span.path, line=b.line)
            if span.type not in furthest or span.end > furthest[span.type].end:
                furthest[span.type] = span


def check_spans(spans: list[AnomalySpan], known_videos: Iterable[str],
                frame_counts: dict[str, int]) -> None:
    """Every span names a known video and ends inside it (where its length is known)."""
    known = set(known_videos)
    for s in spans:
        if s.video not in known:
            raise AnomalyzooError(f"video '{s.video}' is not in the dataset (known: "
                                  f"{', '.join(sorted(known))})", path=s.path, line=s.line)
        count = frame_counts.get(s.video)
        if count is not None and s.end >= count:
            raise AnomalyzooError(f"end_frame {s.end} is past the end of video '{s.video}' "
                                  f"({count} frames, last index {count - 1})",
                                  path=s.path, line=s.line)


def label_frames(spans: list[AnomalySpan], video: str,
                 frame_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame labels (int64 0/1) and types for one video's kept frames.

    A span no kept frame falls in (shorter than data.stride, between two kept frames) would
    vanish from the evaluation without a trace: each is logged, naming its file and line."""
    labels = np.zeros(len(frame_index), dtype=np.int64)
    types = np.full(len(frame_index), NORMAL, dtype=object)
    for s in spans:
        if s.video == video:
            inside = (frame_index >= s.start) & (frame_index <= s.end)
            labels[inside] = 1
            types[inside] = s.type
            if not inside.any() and len(frame_index):
                step = int(frame_index[1] - frame_index[0]) if len(frame_index) > 1 else 1
                log.warning("%s:%d: the %s span %d-%d of '%s' holds no kept frame (every %d-th "
                            "native frame is kept: data.stride), so it is not evaluated; lower "
                            "data.stride or widen the span", s.path, s.line, s.type, s.start,
                            s.end, video, step)
    return labels, types.astype(str)


def _read_table(path: Path, header: tuple[str, ...]) -> list[tuple[int, list[str]]]:
    """Whitespace-separated rows of a Cholec80 label file, header checked."""
    path = Path(path)
    lines = read_text(path, "label file").splitlines()
    if not lines or tuple(lines[0].split()) != header:
        raise AnomalyzooError(f"header must be {'<TAB>'.join(header)!r}, got "
                              f"{_shown(lines[0] if lines else '')}", path=path, line=1)
    rows = []
    for number, text in enumerate(lines[1:], start=2):
        fields = text.split()
        if not fields:
            continue
        if len(fields) != len(header):
            raise AnomalyzooError(f"expected {len(header)} fields, got {len(fields)}: "
                                  f"{_shown(text)}", path=path, line=number)
        rows.append((number, fields))
    return rows


def read_phases(path: Path) -> np.ndarray:
    """Phase name per native frame from ``videoNN-phase.txt``."""
    phases = []
    for line, (frame, phase) in _read_table(path, ("Frame", "Phase")):
        if _int(frame, "Frame", path, line) != len(phases):
            raise AnomalyzooError(f"expected Frame {len(phases)} (one row per frame from 0), "
                                  f"got {frame}", path=path, line=line)
        if phase not in CHOLEC80_PHASES:
            raise AnomalyzooError(f"unknown phase {_shown(phase)}; known: "
                                  f"{', '.join(CHOLEC80_PHASES)}", path=path, line=line)
        phases.append(phase)
    return np.asarray(phases, dtype=str)


def read_tools(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(frame int64 [K], presence uint8 [K, 7])`` from ``videoNN-tool.txt``."""
    frames, presence = [], []
    for line, fields in _read_table(path, ("Frame", *CHOLEC80_TOOLS)):
        frame = _int(fields[0], "Frame", path, line)
        if frame < 0:
            raise AnomalyzooError(f"Frame must be >= 0, got {frame}", path=path, line=line)
        frames.append(frame)
        values = [_int(v, "tool presence", path, line) for v in fields[1:]]
        if any(v not in (0, 1) for v in values):
            raise AnomalyzooError(f"tool presence must be 0 or 1, got {fields[1:]}",
                                  path=path, line=line)
        presence.append(values)
    return (np.asarray(frames, dtype=np.int64),
            np.asarray(presence, dtype=np.uint8).reshape(-1, len(CHOLEC80_TOOLS)))


def truncate_to_video(n_rows: int, n_frames: int, path: Path) -> int:
    """Real Cholec80 label files and decoded videos differ by a frame or so:
    keep the shorter length and warn how many rows/frames were dropped."""
    if n_rows != n_frames:
        dropped = abs(n_rows - n_frames)
        what = "label rows" if n_rows > n_frames else "trailing video frames"
        warnings.warn(f"{path}: {n_rows} label rows but the video has {n_frames} frames; "
                      f"dropped {dropped} {what}", stacklevel=2)
    return min(n_rows, n_frames)

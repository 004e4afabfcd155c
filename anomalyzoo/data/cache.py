"""On-disk uint8 frame cache: decode and resize once, memory-map ever after.

An entry is ``<name>.npy`` (frames, uint8 RGB ``[N, S, S, 3]``) plus
``<name>.json`` (the native index of each kept frame). The name carries a hash of
the source files' identity (resolved path, size, mtime_ns), the image size, the
stride, the preprocessing version (data/preprocess.py) and CACHE_VERSION, so an
edited video, a new size/stride or another preprocessing never hits a stale entry; an
image list's also carries its frame indices unless they are 0 .. n-1, so another
``frame_numbers`` or ``timestamps`` setting never reads stale indices.

Writes are atomic: frames stream into a temp file in the cache dir, the json is
written next, and only then is the temp file renamed onto ``<name>.npy``. A
reader only ever opens ``<name>.npy``, so a crash mid-write leaves a stray temp
file that is never read, never a half-written cache; a full disk mid-write
deletes the temp file and stops the run with one line naming the entry. An
entry that is damaged anyway (copied in part, overwritten) is found on reading,
logged as a warning naming the file, and rebuilt. Concurrent runs build an
entry once: a lock beside it makes the others wait and read it.

The index also holds each kept frame's focus measured at its native size (``"focus"``,
float32 values; preprocess.focus_measure), computed in the same pass that resizes the frame,
because the resized frame has lost most of what blur takes away. The entry's name is as
before; an entry from before the measure has none in its index, is read as before, and gives
no focus (``focus_of`` says which entry to delete to rebuild it).

A cache may also write other sizes (``also_at``): the decode that builds a missing entry then
writes the same source's missing entries at each of those sizes too, one decode for all, each
entry as its single-size build writes it (same name, bytes and index, focus included), so a
later run at one size reads it. A run that reads one source at several sizes (model=fused
with members at their own sizes) thus decodes each source once.

A source's load reads its videos (data=folder: its image lists) inside ``decoding(total)``: the
decodes it needs, from any thread, advance one progress bar over the ``total`` entries, and one
line says what was decoded when all of them are done; a load that fails says nothing more than
its error (a decode outside it says so in a line of its own).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import struct
import threading
import time
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np

from anomalyzoo.data import video as video_io
from anomalyzoo.data.framestack import FrameStack, _file_view
from anomalyzoo.data.progress import Progress
from anomalyzoo.data.preprocess import (LEGACY_VERSION, PREPROCESS_VERSION, checked_version,
                                        focus_measure, preprocess_frame, uses_pyav)
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.reading import parse_json
from anomalyzoo.runs.writing import (atomic_file, atomic_write_bytes, exclusive_lock, make_dir,
                                     writing)

log = logging.getLogger(__name__)

CACHE_VERSION = 1   # bump when preprocessing changes, so old entries are not reused
_HEADER_BYTES = 128  # fixed .npy header length: rewritable in place once N is known
# What reading a damaged entry raises: np.load on a truncated file or a bad header,
# json on a cut or non-UTF-8 index, a missing key or a wrong type in it.
_DAMAGE = (OSError, ValueError, EOFError, KeyError, TypeError)
# A failed write (a full disk) is one line naming the entry; atomic_file has deleted its temp
# file, and a reader needs both files of an entry, so nothing partial is ever read.
_KEPT, _KEY = "no partial entry is kept", "data.cache_dir"
# Entries are read from several threads (sources/base.py decodes one video per core). The .npy
# header is parsed by ast.literal_eval, which CPython 3.11 can fail from two threads at once
# with a spurious "SystemError: AST constructor recursion depth mismatch" (python/cpython#106905).
_HEADER_LOCK = threading.Lock()


@dataclass(frozen=True)
class CachedFrames:
    frames: np.ndarray        # read-only memmap, uint8 RGB [N, S, S, 3]
    frame_index: np.ndarray   # int64 [N], native index of each kept frame
    focus: np.ndarray | None = None  # float32 [N], native focus (None: an entry without it)


def file_identity(path: Path) -> list:
    st = path.stat()
    return [str(path.resolve()), st.st_size, st.st_mtime_ns]


def _npy_header(n: int, size: int) -> bytes:
    """A format-1.0 .npy header padded to a fixed length.

    Fixed length lets frames stream to disk before their count is known: the
    header is rewritten at the end without moving the data.
    """
    desc = {"descr": "|u1", "fortran_order": False, "shape": (n, size, size, 3)}
    body = repr(desc).encode("latin1")
    body = body.ljust(_HEADER_BYTES - 10 - 1) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(body)) + body


@dataclass(frozen=True)
class _Entry:
    """One entry a decode writes: the cache of its size, and its file."""
    cache: FrameCache
    npy: Path


class _Decodes:
    """What one load read, from any thread: its videos, a bar shown from its first decode on
    (a load that finds every entry cached shows none), and the line saying what it decoded."""

    def __init__(self, total: int, cache: FrameCache, unit: str):
        self.total, self.cache, self.unit = total, cache, unit
        self.read = self.decoded = self.frames = 0
        self.bar: Progress | None = None
        self._start = time.perf_counter()
        self._lock = threading.Lock()

    def decode_starts(self) -> None:
        with self._lock:
            if self.bar is None:
                self.bar = Progress(self.total, self.unit, "frame cache", initial=self.read)

    def video_read(self, frames: int | None) -> None:
        """One more video read; ``frames``: it was decoded, into that many frames."""
        with self._lock:
            self.read += 1
            if frames is not None:
                self.decoded += 1
                self.frames += frames
            if self.bar is not None:
                self.bar.advance()

    def close(self, summary: bool) -> None:
        """Take the bar away; ``summary``: the load succeeded, so say what it decoded."""
        if self.bar is None:
            if summary:
                log.debug("frame cache: all %d %ss read from %s", self.read, self.unit,
                          self.cache.dir)
            return
        self.bar.close()
        if summary and self.decoded:  # else another run decoded them while this one waited
            log.info("frame cache: decoded %d %s%s (%d frames at %s px) in %.0f s -> %s",
                     self.decoded, self.unit, "" if self.decoded == 1 else "s", self.frames,
                     ", ".join(map(str, self.cache.sizes)), time.perf_counter() - self._start,
                     self.cache.dir)


class FrameCache:
    """Decoded frames of videos / image lists at one image size and stride; with
    ``also_sizes``, a build writes the same entries at those sizes too (``also_at``)."""

    def __init__(self, cache_dir: str | Path, image_size: int, stride: int,
                 preprocess_version: int = PREPROCESS_VERSION, also_sizes: Iterable[int] = ()):
        self.dir = Path(cache_dir).expanduser() / "frames"
        self.image_size = int(image_size)
        self.stride = int(stride)
        self.preprocess_version = checked_version(preprocess_version)
        self.also_sizes = tuple(sorted({int(s) for s in also_sizes} - {self.image_size}))
        self._decodes: _Decodes | None = None

    @property
    def sizes(self) -> tuple[int, ...]:
        """Every size a build writes: this cache's, then ``also_sizes``."""
        return (self.image_size, *self.also_sizes)

    @contextmanager
    def decoding(self, total: int, unit: str = "video"):
        """Reads of ``total`` entries (videos, or ``unit``s), from any thread, share one
        progress bar and one summary line of what they decoded, said when all of them are
        done; a read that fails takes the bar away and says nothing (its error is the line).
        Every read must have returned by the end of the block (a pool shut down in it)."""
        if self._decodes is not None:  # inside a load already: its bar counts these too
            yield
            return
        decodes = self._decodes = _Decodes(total, self, unit)
        done = False
        try:
            yield
            done = True
        finally:
            self._decodes = None
            decodes.close(summary=done)

    def at_size(self, image_size: int) -> FrameCache:
        """The same cache (directory, stride, preprocessing) at another size, alone."""
        return FrameCache(self.dir.parent, image_size, self.stride, self.preprocess_version)

    def also_at(self, sizes: Iterable[int]) -> FrameCache:
        """This cache, whose builds also write each entry at ``sizes`` from the same decode."""
        return FrameCache(self.dir.parent, self.image_size, self.stride,
                          self.preprocess_version, sizes)

    def video(self, path: Path) -> CachedFrames:
        """Every ``stride``-th frame of one video, decoded on the first call only."""
        path = Path(path)
        key = {"video": file_identity(path), "stride": self.stride}

        def decode() -> Iterator[tuple[int, object]]:
            return video_io.iter_frames(path, self.stride,
                                        pyav=uses_pyav(self.preprocess_version))

        return self._get_or_build(path.stem, key, decode, frames_of=path)

    def images(self, paths: list[Path], indices: Iterable[int], name: str) -> CachedFrames:
        """One entry for a list of image files; ``indices`` become its frame_index, and its key
        unless they are 0 .. n-1 (the key entries had before indices were in it). An entry
        whose index holds other indices (one from before) is rebuilt, never read with them."""
        indices = [int(i) for i in indices]
        key = {"images": [file_identity(p) for p in paths]}
        if indices != list(range(len(paths))):  # data=frames' frame numbers, data=folder's stride
            key["indices"] = indices

        def decode() -> Iterator[tuple[int, np.ndarray]]:
            for index, path in zip(indices, paths):
                bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if bgr is None:
                    raise AnomalyzooError("cannot read image (corrupt or unsupported)",
                                          path=path)
                yield index, bgr

        return self._get_or_build(name, key, decode, indices)

    def entry_path(self, stem: str, key: dict) -> Path:
        key = {**key, "size": self.image_size, "version": CACHE_VERSION}
        if self.preprocess_version != LEGACY_VERSION:  # version-1 entries keep the key they had
            key["preprocess"] = self.preprocess_version
        digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
        return self.dir / f"{stem}-{self.image_size}px-s{self.stride}-{digest}.npy"

    def _get_or_build(self, stem: str, key: dict, decode, indices: list[int] | None = None,
                      frames_of: Path | None = None) -> CachedFrames:
        """This size's entry, built (with every ``also_sizes`` entry missing beside it) from
        one pass of ``decode()``: native frames ``(index, frame)``. ``indices``: the
        frame_index the entries must hold (None: whatever they hold); ``frames_of``: the video
        a frame's preprocessing error names."""
        decodes = self._decodes  # read once: the load's, from start to end of this read
        wanted = [_Entry(c, c.entry_path(stem, key))
                  for c in (self, *map(self.at_size, self.also_sizes))]
        missing = [e for e in wanted if self._readable(e, indices, warn=True) is None]
        frames = (self._build_missing(stem, missing, decode, indices, frames_of, decodes)
                  if missing else None)
        if decodes is not None:
            decodes.video_read(frames)
        elif frames is not None:
            log.info("frame cache: decoded %s (%d frames at %s px) -> %s", stem, frames,
                     ", ".join(map(str, self.sizes)), self.dir)
        return self._readable(wanted[0], indices) or self._written(wanted[0])

    def _readable(self, entry: _Entry, indices: list[int] | None,
                  warn: bool = False) -> CachedFrames | None:
        """The entry, or None when it is missing or damaged (warned about with ``warn``)."""
        try:
            return entry.cache._read(entry.npy, indices)
        except _DAMAGE as exc:
            if warn:
                log.warning("frame cache: %s is damaged (%s); rebuilding it", entry.npy, exc)
            return None

    def _build_missing(self, stem: str, missing: list[_Entry], decode,
                       indices: list[int] | None, frames_of: Path | None,
                       decodes: _Decodes | None) -> int | None:
        """-> how many frames it decoded; None: every entry was built by another run.
        ``decodes``: the load this read belongs to, whose bar it starts."""
        # Concurrent runs on one cache decode an entry once: the others wait, then read it.
        # Locks are taken in path order, so two runs wanting overlapping sizes never deadlock.
        # Creating a lock file or the cache directory on a full disk is the entry's one line too.
        with ExitStack() as held:
            for e in sorted(missing, key=lambda e: str(e.npy)):
                held.enter_context(writing(e.npy, _KEPT, key=_KEY))
                held.enter_context(exclusive_lock(e.npy.with_name(f".{e.npy.name}.lock")))
            # another run may have built some while this one waited
            todo = [e for e in missing if self._readable(e, indices) is None]
            if not todo:
                return None
            for e in todo:
                log.debug("frame cache: decoding %s -> %s", stem, e.npy)
            if decodes is not None:
                decodes.decode_starts()
            frames = self._build(todo, self._prepared(decode(), [e.cache for e in todo],
                                                      frames_of))
            for e in todo:
                self._written(e)
            return frames

    @staticmethod
    def _written(entry: _Entry) -> CachedFrames:
        try:
            return entry.cache._read(entry.npy)
        except _DAMAGE as exc:
            raise AnomalyzooError(f"frame cache entry unreadable right after it was "
                                  f"written ({exc})", path=entry.npy) from exc

    @staticmethod
    def _prepared(frames, caches: list[FrameCache], frames_of: Path | None):
        """``(index, [model input at each cache's size], native focus)`` of each decoded
        frame: every size from the one decoded frame."""
        for index, frame in frames:
            try:
                images = [preprocess_frame(frame, c.image_size, c.preprocess_version)
                          for c in caches]
                focus = focus_measure(frame)
            except AnomalyzooError as exc:  # the frame, not the cache, is at fault
                if frames_of is None:
                    raise
                raise AnomalyzooError(f"frame {index}: {exc.message}", path=frames_of) from None
            yield index, images, focus

    def _read(self, npy: Path, indices: list[int] | None = None) -> CachedFrames | None:
        """The entry; None when it is missing; one of ``_DAMAGE`` when it is damaged (or holds
        other frame indices than ``indices``).

        Damage (a truncated or overwritten file, an index from another build) is
        found here from the header, the file size and the index, not by a
        traceback deep in training.
        """
        meta = npy.with_suffix(".json")
        if not (npy.is_file() and meta.is_file()):
            return None
        # .npy only (np.load would also take a zip as an .npz); checks that all the data is there
        with _HEADER_LOCK:
            frames = np.lib.format.open_memmap(npy, mode="r")
        index = parse_json(meta.read_text())
        frame_index = np.asarray(index["frame_index"], dtype=np.int64)
        expected = (self.image_size, self.image_size, 3)
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != expected:
            raise ValueError(f"holds {frames.dtype} {list(frames.shape)}, "
                             f"not uint8 [N, {', '.join(map(str, expected))}]")
        if frame_index.shape != (len(frames),):
            raise ValueError(f"{len(frames)} frames but {frame_index.size} in {meta.name}")
        if indices is not None and frame_index.tolist() != indices:
            raise ValueError(f"{meta.name} holds other frame indices than these images'")
        return CachedFrames(frames, frame_index, _index_focus(index, len(frames), meta))

    def _build(self, entries: list[_Entry],
               frames: Iterator[tuple[int, list[np.ndarray], float]]) -> int:
        """Stream ``frames`` into each entry's temp file (``frames`` holds one image per
        entry); every entry's files are renamed into place only once all are written.
        -> how many frames each entry holds."""
        make_dir(entries[0].npy.parent)
        with ExitStack() as stack:
            tmps = [stack.enter_context(atomic_file(e.npy, kept=_KEPT, key=_KEY))
                    for e in entries]
            files = [stack.enter_context(open(tmp, "wb")) for tmp in tmps]
            indices: list[int] = []
            focus: list[float] = []
            for f, e in zip(files, entries):
                f.write(_npy_header(0, e.cache.image_size))
            for index, images, sharpness in frames:
                for f, rgb in zip(files, images):
                    f.write(np.ascontiguousarray(rgb, dtype=np.uint8).tobytes())
                indices.append(int(index))
                focus.append(sharpness)
            for f, e in zip(files, entries):
                f.seek(0)
                f.write(_npy_header(len(indices), e.cache.image_size))
                f.flush()
                os.fsync(f.fileno())
                f.close()
            # float32 values, written as the float64 numbers that hold them exactly
            index = json.dumps({"frame_index": indices,
                                "focus": np.asarray(focus, np.float32).astype(np.float64).tolist()})
            for e in entries:
                atomic_write_bytes(e.npy.with_suffix(".json"), index.encode(),
                                   kept=_KEPT, key=_KEY)
        return len(indices)


def _index_focus(index: dict, n: int, meta: Path) -> np.ndarray | None:
    """The entry's native focus, float32 [n]; None for an entry from before the measure; one
    of ``_DAMAGE`` when it does not fit the entry, so that the entry is rebuilt."""
    if "focus" not in index:
        return None
    focus = np.asarray(index["focus"], dtype=np.float32)
    if focus.shape != (n,):
        raise ValueError(f"{n} frames but {focus.size} focus values in {meta.name}")
    return focus


def focus_of(frames) -> np.ndarray:
    """float32 ``[N]``: the native focus of each frame of ``frames`` (a cache entry's memmap,
    a slice of one, or a FrameStack over them, as FrameSets hold), read from the entries'
    indexes; one line naming the entry when one has none."""
    stack = FrameStack.of(frames)
    parts = []
    for part in stack.parts:
        view = _file_view(part)  # (kind, file, byte offset, shape, dtype) of a memmap view
        if view is None:
            raise AnomalyzooError("these frames are not read from the frame cache, so they carry "
                                  "no native focus measure", key="model")
        _, filename, offset, shape, _ = view
        npy = Path(filename)
        with _HEADER_LOCK:
            entry = np.lib.format.open_memmap(npy, mode="r")
        meta = npy.with_suffix(".json")
        try:
            focus = _index_focus(parse_json(meta.read_text()), len(entry), meta)
        except _DAMAGE as exc:
            raise AnomalyzooError(f"cache index damaged ({exc}); delete the entry to rebuild "
                                  f"it", path=meta) from None
        if focus is None:
            raise AnomalyzooError("this cache entry was built without native focus measures; "
                                  "delete it (and its .json) to rebuild it with them", path=npy)
        first = (offset - int(entry.offset)) // int(np.prod(shape[1:]))
        parts.append(focus[first:first + shape[0]])
    return np.concatenate(parts)[stack.rows]

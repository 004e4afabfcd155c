"""Atomic file writes: write a temporary file beside the target, then rename.

A crash never leaves a half-written cache entry, metrics.json or report, and a
failed write (a full disk above all) is one line naming the file
(``fileio.writing``), whoever wrote it. And ``exclusive_lock`` lets concurrent
processes (a sweep's first runs on a fresh cache) build a shared artefact once
instead of racing to write it.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from anomalyzoo.fileio import writing

# what a failed atomic write leaves: the file as it was, absent or its earlier whole version
KEPT = "the file is left as it was before this write"


@contextmanager
def atomic_file(path: str | Path, suffix: str = ".tmp", *, kept: str = KEPT,
                key: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path``, on any
    error it is deleted. Every result, cache entry and checkpoint is written through this.

    An OS error here or in the caller's block (a full disk, a quota, no permission) is one
    AnomalyzooError naming ``path``, saying ``kept`` (what is left of it) and ``key``.
    """
    path = Path(path)
    with writing(path, kept, key):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
        os.close(fd)
        try:
            yield Path(tmp)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def atomic_write_bytes(path: str | Path, data: bytes, *, kept: str = KEPT,
                       key: str | None = None) -> Path:
    with atomic_file(path, kept=kept, key=key) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


@contextmanager
def exclusive_lock(path: str | Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``path`` (created if missing) across processes.

    The holder deletes the lock file on release, so none is left behind. A waiter
    that then gets the lock of the deleted file sees that ``path`` no longer
    names the file it holds, and queues again on the file there now: at most one
    process is ever inside. POSIX only (fcntl).
    """
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            held = os.fstat(fd)
            current = os.stat(path)
        except FileNotFoundError:  # deleted by the holder we waited for
            os.close(fd)
            continue
        except BaseException:
            os.close(fd)
            raise
        if (held.st_dev, held.st_ino) == (current.st_dev, current.st_ino):
            break
        os.close(fd)
    try:
        yield
    finally:
        path.unlink(missing_ok=True)  # while locked: see the docstring for the waiters
        os.close(fd)

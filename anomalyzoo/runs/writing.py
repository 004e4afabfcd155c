"""Every write the project makes: atomic, and its failure one line naming the file.

Atomic: a temporary file beside the target, then a rename, so a crash never leaves a
half-written cache entry, metrics.json, report or figure. A failed write (a full disk
above all) is one line naming the file (``writing``), whoever wrote it.
``exclusive_lock`` lets concurrent processes (a sweep's first runs on a fresh cache)
build a shared artefact once instead of racing to write it.
"""
from __future__ import annotations

import csv
import errno
import io
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from anomalyzoo.errors import AnomalyzooError

# what a write fails with when the space runs out: the disk, the user's quota, a size limit
_FULL = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is used up",
         errno.EFBIG: "the file size limit is reached"}

# what a failed atomic write leaves: the file as it was, absent or its earlier whole version
KEPT = "the file is left as it was before this write"


def write_failed(path: str | Path, exc: OSError, kept: str = "", key: str | None = None
                 ) -> AnomalyzooError:
    """The one-line error for a failed write of ``path``; ``kept`` says what is left of it."""
    why = _FULL.get(exc.errno)
    reason = f"{exc.strerror}: {why}" if why else (exc.strerror or str(exc))
    return AnomalyzooError(f"cannot write ({reason})" + (f"; {kept}" if kept else ""),
                           path=path, key=key)


@contextmanager
def writing(path: str | Path, kept: str = "", key: str | None = None) -> Iterator[None]:
    """Inside, an OS error (a full disk, a quota, no permission) is one line naming ``path``."""
    try:
        yield
    except OSError as exc:
        raise write_failed(path, exc, kept, key) from None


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


def make_dir(path: str | Path) -> Path:
    """``path`` and its parents, made if missing; a failure is one line naming it."""
    path = Path(path)
    with writing(path):
        path.mkdir(parents=True, exist_ok=True)
    return path


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not np.isfinite(o):
        return None
    raise TypeError(f"not JSON serialisable: {type(o)}")


def write_json(path, obj) -> Path:
    text = json.dumps(obj, indent=2, default=_jsonable, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def write_csv(path, header: list[str], rows) -> Path:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def save_npz(path, **arrays) -> Path:
    with atomic_file(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)  # the suffix stops np.savez appending one
    return Path(path)


def save_figure(fig, path, **savefig_kwargs) -> Path:
    """A matplotlib figure as an image file, written atomically (the format from the suffix)."""
    path = Path(path)
    with atomic_file(path, suffix=path.suffix) as tmp:
        fig.savefig(tmp, **savefig_kwargs)
    return path

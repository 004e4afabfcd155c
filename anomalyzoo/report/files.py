"""Run output files: atomic writers (a crash never leaves a half-written result), and the
checked JSON reader."""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from anomalyzoo.atomic import atomic_file, atomic_write_text


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and not np.isfinite(o):
        return None
    raise TypeError(f"not JSON serialisable: {type(o)}")


def write_json(path, obj) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, default=_jsonable, allow_nan=False) + "\n")


def read_json_object(path: Path) -> dict:
    """A JSON file that must hold an object; a cut, non-UTF-8 or non-object file names itself."""
    from anomalyzoo.errors import AnomalyzooError

    try:
        obj = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise AnomalyzooError(f"corrupt {Path(path).name}: {exc}", path=path) from None
    if not isinstance(obj, dict):
        raise AnomalyzooError(f"{Path(path).name} is not a JSON object", path=path)
    return obj


def write_csv(path, header: list[str], rows) -> Path:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    return atomic_write_text(path, buf.getvalue())


def save_npz(path, **arrays) -> Path:
    with atomic_file(path, suffix=".npz") as tmp:  # the suffix stops np.savez appending one
        np.savez(tmp, **arrays)
    return Path(path)

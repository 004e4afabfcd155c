"""Run output files: atomic writers (a crash or a full disk never leaves a half-written
result), and the checked JSON reader."""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from anomalyzoo.atomic import atomic_file, atomic_write_text
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.fileio import parse_json, read_text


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


def read_json_object(path: Path) -> dict:
    """A JSON file that must hold an object; a FIFO or device, a cut, non-UTF-8, NaN-holding
    or non-object file names itself."""
    path = Path(path)
    text = read_text(path, path.name)
    try:
        obj = parse_json(text)
    except ValueError as exc:  # JSONDecodeError (it names the line and column) or a constant
        raise AnomalyzooError(f"corrupt {path.name}: {exc}", path=path) from None
    except RecursionError:
        raise AnomalyzooError(f"corrupt {path.name}: nested too deeply", path=path) from None
    if not isinstance(obj, dict):
        raise AnomalyzooError(f"{path.name} is not a JSON object", path=path)
    return obj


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

"""The cache of what a probe measured on this machine (``infer.path=auto``, training's
``precision=auto``): one JSON file per probe in ``$ANOMALYZOO_CACHE`` (else
``~/.cache/anomalyzoo``), one entry per key, so a probe runs once per machine and workload."""
from __future__ import annotations

import logging
import os
import platform
from pathlib import Path

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.reading import read_json_object
from anomalyzoo.runs.writing import write_json

log = logging.getLogger(__name__)


def cache_path(name: str) -> Path:
    root = os.environ.get("ANOMALYZOO_CACHE") or Path.home() / ".cache" / "anomalyzoo"
    return Path(root) / name


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def read_cache(path: Path, what: str) -> dict:
    """The cache's entries; a missing file is empty, a corrupt one is ignored with a warning."""
    if not path.is_file():
        return {}
    try:
        return read_json_object(path, f"the {what} cache")
    except AnomalyzooError as exc:
        log.warning("ignoring the corrupt %s cache %s (%s); measuring again", what, path, exc)
        return {}


def write_cache(path: Path, key: str, entry: dict, what: str) -> None:
    try:
        write_json(path, {**read_cache(path, what), key: entry})
    # a read-only home: the choice is still made, only not kept (atomic writes raise the
    # project's error for an OSError, naming the file)
    except (OSError, AnomalyzooError) as exc:
        log.warning("cannot write the %s cache %s (%s)", what, path, exc)

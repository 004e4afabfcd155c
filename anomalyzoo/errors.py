"""The one exception type for user mistakes: bad data, bad config, bad paths.

It carries *where* the problem is (a file, a line, a config key) so the CLI can
print one clear line instead of a traceback.
"""
from __future__ import annotations

from pathlib import Path


class AnomalyzooError(Exception):
    """A user-facing error that names the file/line or config key at fault."""

    def __init__(self, message: str, *, path: str | Path | None = None,
                 line: int | None = None, key: str | None = None):
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        self.key = key
        super().__init__(str(self))

    def __str__(self) -> str:
        where = []
        if self.path is not None:
            where.append(self.path if self.line is None else f"{self.path}:{self.line}")
        if self.key is not None:
            where.append(f"key '{self.key}'")
        return f"{', '.join(where)}: {self.message}" if where else self.message

"""What a run directory holds, to prove a task left it byte for byte as it was."""
import hashlib
from pathlib import Path


def snapshot(root: Path) -> dict[str, str]:
    """Every file and directory under ``root``, with each file's sha256."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            if p.is_file() else "dir" for p in sorted(root.rglob("*"))}

"""Loading weights without running code: checkpoints and exports are data.

Every checkpoint and ``weights.pt`` loads through ``load_weights_only``
(``torch.load(weights_only=True)``): a pickle that would call code is refused with
one line naming what it wanted to call, never executed, and never retried unsafely.
"""
from __future__ import annotations

import logging
import pickle
import re
import zipfile
from pathlib import Path

import torch

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.rundir import RunDir

log = logging.getLogger(__name__)

# the global torch's weights_only unpickler refused, in either of its messages:
# "GLOBAL posix.system whose module ..." or "GLOBAL eval was not an allowed global ..."
_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")


class RefusedCheckpoint(AnomalyzooError):
    """A checkpoint that would run code when unpickled: never fall back past it."""


def load_checkpoint(path: Path) -> dict:
    """A Lightning checkpoint's dict, loaded without executing anything it contains."""
    ckpt = load_weights_only(path)
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("state_dict"), dict):
        raise AnomalyzooError("not a Lightning checkpoint (no state_dict)", path=path)
    return ckpt


def load_weights_only(path: Path):
    """What ``path`` holds (a checkpoint, or the bare weights Lightning's spawn launcher hands
    back), on the CPU, loaded with ``weights_only=True``; refused or unreadable: one line."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        # weights_only refuses any pickle that would call code (os.system, eval, ...); name only
        # what it wanted to call: torch's message goes on to advise weights_only=False or
        # allow-listing that very global, advice never to give about a file a stranger sent
        wanted = _GLOBAL.search(str(exc))
        culprit = (f"it would call {wanted.group(1)}" if wanted
                   else "it holds objects other than tensors and plain data")
        raise RefusedCheckpoint(f"refused to load, it may be crafted: {culprit}", path=path) from None
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError) as exc:
        raise AnomalyzooError(f"cannot read the checkpoint (truncated or corrupt?): "
                              f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
                              path=path) from None


def run_state_dict(run: RunDir) -> dict:
    """The system's state dict from ``run``'s best readable checkpoint: a truncated best.ckpt
    falls back to last.ckpt with a warning; a refused (crafted) one stops everything."""
    candidates = run.checkpoints()
    for i, path in enumerate(candidates):
        try:
            return load_checkpoint(path)["state_dict"]
        except RefusedCheckpoint:
            raise
        except AnomalyzooError as exc:
            if i == len(candidates) - 1:
                raise
            log.warning("%s; using %s instead", exc, candidates[i + 1].name)
    raise AssertionError("unreachable")


def network_state(run: RunDir) -> dict:
    """The network's own weights (``net.*`` of the system's state dict, the prefix dropped)."""
    prefix = "net."
    return {k[len(prefix):]: v for k, v in run_state_dict(run).items() if k.startswith(prefix)}

"""Checkpoints written like every other result: whole, or not at all.

Lightning's TorchCheckpointIO stages a checkpoint in the system temp directory and
then moves it into place: across filesystems that move is a copy, so a full disk
leaves a cut-off ``last.ckpt`` and a traceback. Here the bytes go to a temp file
beside the checkpoint (anomalyzoo.atomic), which is renamed only once it is
whole, and a failed write is one line naming the checkpoint, with the earlier
checkpoint of that name left as it was. torch.save runs into memory first (as
Lightning's does): writing to a file, its zip writer reports a full disk as a
RuntimeError about stream positions, not as the OSError it is.
"""
from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins import TorchCheckpointIO

from anomalyzoo.atomic import atomic_write_bytes
from anomalyzoo.fileio import writing
from anomalyzoo.report.files import KEPT


class AtomicCheckpointIO(TorchCheckpointIO):
    """``Trainer(plugins=[AtomicCheckpointIO()])``; loading is Lightning's own."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any = None) -> None:
        if storage_options is not None:  # as TorchCheckpointIO: there is nothing to pass them to
            raise TypeError(f"storage_options are not supported by {type(self).__name__}")
        buf = io.BytesIO()
        torch.save(checkpoint, buf)
        with writing(path, KEPT):
            atomic_write_bytes(Path(path), buf.getvalue())

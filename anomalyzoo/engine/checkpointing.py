"""The checkpoints of a fit: best.ckpt, last.ckpt every epoch, the state a resume needs, and
how each is written.

Lightning restores weights, optimizer, schedulers and loop progress from a checkpoint.
For a resumed run to equal an uninterrupted one, three more things are needed:

- ``last.ckpt`` every epoch: ``ModelCheckpoint(monitor=..., save_last=True)`` writes it only
  in a step that also saved a top-k checkpoint, i.e. when the monitored value improved
  (Lightning 2.6 ``on_train_epoch_end``), so after a plateau it held an old epoch;
- the global RNG states (torch, CUDA, numpy, Python), which ``RngState`` carries;
- the best score after the directory moved: ModelCheckpoint keeps absolute paths and drops
  ``best_model_score`` when its ``dirpath`` changed, so the next epoch, however bad,
  replaced best.ckpt. ``RunCheckpoint`` re-roots the saved paths instead.

The shuffle needs nothing here: ``datamodule.EpochShuffle`` makes it a function of the epoch.

Checkpoints are written like every other result, whole or not at all (``AtomicCheckpointIO``).
"""
from __future__ import annotations

import io
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.fabric.plugins import TorchCheckpointIO
from lightning.pytorch.callbacks import Callback, ModelCheckpoint

from anomalyzoo.models.weights import load_weights_only
from anomalyzoo.runs.layout import BEST, LAST
from anomalyzoo.runs.writing import atomic_write_bytes


class AtomicCheckpointIO(TorchCheckpointIO):
    """``Trainer(plugins=[AtomicCheckpointIO()])``: a checkpoint lands whole, or the earlier
    checkpoint of that name stays as it was; one is loaded as every checkpoint here is, with
    ``weights_only=True`` (rundir.load_weights_only).

    Lightning's TorchCheckpointIO stages a checkpoint in the system temp directory and then
    moves it into place: across filesystems that move is a copy, so a full disk left a cut-off
    ``last.ckpt`` and a traceback. Here the bytes go to a temp file beside the checkpoint,
    renamed once whole, and a failed write is one line naming the checkpoint
    (anomalyzoo.runs.writing). torch.save runs into memory first (as Lightning's does): writing to a
    file, its zip writer reports a full disk as a RuntimeError about stream positions, not as
    the OSError it is.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any = None) -> None:
        if storage_options is not None:  # as TorchCheckpointIO: there is nothing to pass them to
            raise TypeError(f"storage_options are not supported by {type(self).__name__}")
        buf = io.BytesIO()
        torch.save(checkpoint, buf)
        atomic_write_bytes(Path(path), buf.getvalue())

    def load_checkpoint(self, path, map_location: Any = None, weights_only: bool | None = None
                        ) -> dict[str, Any]:
        # Lightning's resume passes weights_only=None, which TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD=1
        # turns into a full unpickle of a file a shared run directory holds; on the CPU, as
        # Lightning's default map_location leaves it. Not only checkpoints: the spawn launcher
        # hands rank 0's bare weights back through here too
        return load_weights_only(Path(path))


class RunCheckpoint(ModelCheckpoint):
    """A ModelCheckpoint whose saved paths follow its run directory when it is moved or copied."""

    @property
    def state_key(self) -> str:
        # ModelCheckpoint's own key (its class name, not this one's): runs saved before
        # RunCheckpoint keep their best score on resume, as Lightning matches callbacks by key
        return "ModelCheckpoint" + super().state_key.removeprefix(type(self).__qualname__)

    def load_state_dict(self, state_dict: dict) -> None:
        old = state_dict.get("dirpath")
        if old and self.dirpath and old != self.dirpath:
            def moved(path):
                # only paths inside the old directory: anything else is left as Lightning saved it
                if isinstance(path, str) and path and Path(path).parent == Path(old):
                    return str(Path(self.dirpath) / Path(path).name)
                return path

            state_dict = {**state_dict, "dirpath": self.dirpath,
                          **{k: moved(state_dict.get(k)) for k in
                             ("best_model_path", "kth_best_model_path", "last_model_path")},
                          "best_k_models": {moved(p): v for p, v in
                                            state_dict.get("best_k_models", {}).items()}}
        super().load_state_dict(state_dict)


class RngState(Callback):
    """The global RNG states, saved into every checkpoint and set again on resume.

    Saved as tensors, ints and lists, so a checkpoint still loads with ``weights_only=True``.
    CUDA states are set again only on as many devices as were saved.
    """

    def state_dict(self) -> dict:
        _, keys, pos, has_gauss, gauss = np.random.get_state(legacy=True)
        return {"torch": torch.get_rng_state(), "python": random.getstate(),
                "numpy": {"keys": keys.tolist(), "pos": int(pos), "has_gauss": int(has_gauss),
                          "gauss": float(gauss)},
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []}

    def load_state_dict(self, state: dict) -> None:
        torch.set_rng_state(state["torch"])
        version, internal, gauss = state["python"]
        random.setstate((version, tuple(internal), gauss))
        n = state["numpy"]
        np.random.set_state(("MT19937", np.array(n["keys"], dtype=np.uint32), n["pos"],
                             n["has_gauss"], n["gauss"]))
        cuda = state["cuda"]
        if cuda and torch.cuda.is_available() and torch.cuda.device_count() == len(cuda):
            torch.cuda.set_rng_state_all(cuda)


def checkpoint_callbacks(dirpath: Path, monitor: str) -> tuple[ModelCheckpoint, list[Callback]]:
    """The callback of best.ckpt (its score and path), and all the callbacks of a fit:
    best.ckpt at the lowest ``monitor``, last.ckpt at the end of every epoch, RNG states in both.

    ``last`` saves at the end of every training epoch, whatever
    ``trainer.check_val_every_n_epoch`` is; ``best`` where Lightning decides, never later in
    the epoch than that (validation runs inside the epoch). ``last`` comes after ``best`` (Lightning keeps their order), so
    last.ckpt holds the best score of its own epoch.
    """
    # enable_version_counter=False: a run directory holds one run's checkpoints, never best-v1.ckpt
    best = RunCheckpoint(dirpath=dirpath, filename=Path(BEST).stem, monitor=monitor, mode="min",
                         save_top_k=1, enable_version_counter=False)
    last = RunCheckpoint(dirpath=dirpath, filename=Path(LAST).stem, monitor=None, save_top_k=1,
                         save_on_train_epoch_end=True, enable_version_counter=False)
    return best, [RngState(), best, last]

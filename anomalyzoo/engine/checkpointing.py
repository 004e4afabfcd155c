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
  replaced best.ckpt. ``RunCheckpoint`` rebuilds the saved paths from the run instead.

A resumed last.ckpt may come from a shared run directory, and ModelCheckpoint later removes
(``fs.rm(recursive=True)``) the paths its state names: ``RunCheckpoint`` keeps none of them,
it rebuilds each from its own directory and refuses any that named something else, and it
never removes anything but a file directly inside that directory (engine/resume_check.py
checks the rest of the file before Lightning opens it).

The shuffle needs nothing here: ``datamodule.EpochShuffle`` makes it a function of the epoch.

Checkpoints are written like every other result, whole or not at all (``AtomicCheckpointIO``).
"""
from __future__ import annotations

import io
import math
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lightning.fabric.plugins import TorchCheckpointIO
from lightning.pytorch.callbacks import Callback, ModelCheckpoint

from anomalyzoo.errors import AnomalyzooError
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


# the ModelCheckpoint state fields that name a checkpoint file (best_k_models' keys do too)
PATH_FIELDS = ("best_model_path", "kth_best_model_path", "last_model_path")
SCORE_FIELDS = ("best_model_score", "current_score", "kth_value")


def refused(key: str, message: str) -> AnomalyzooError:
    """A field of the checkpoint being resumed from that is not what Lightning wrote; the
    caller that knows the file's path (resume_check) adds it."""
    return AnomalyzooError(f"{message}; refused (the checkpoint may be crafted)", key=key)


def _plain_local(value: str) -> bool:
    # a URL (local://, file://, s3://) or an fsspec chain skips ModelCheckpoint's own check
    # that a removed path lies inside its directory; a NUL byte is no file name at all
    return ("://" not in value and "::" not in value and "\0" not in value
            and ".." not in Path(value).parts)


class RunCheckpoint(ModelCheckpoint):
    """A ModelCheckpoint whose saved paths are rebuilt from its run directory on resume, so a
    moved or copied run keeps its best score, and that removes nothing outside that directory."""

    @property
    def state_key(self) -> str:
        # ModelCheckpoint's own key (its class name, not this one's): runs saved before
        # RunCheckpoint keep their best score on resume, as Lightning matches callbacks by key
        return "ModelCheckpoint" + super().state_key.removeprefix(type(self).__qualname__)

    @property
    def file_name(self) -> str:
        """The one file this callback writes (best.ckpt or last.ckpt): no version counter."""
        return f"{self.filename}{self.FILE_EXTENSION}"

    def checked_state(self, state: Any, key: str) -> dict:
        """``state`` (this callback's entry of a checkpoint's ``callbacks``, under ``key``) with
        every path rebuilt from this callback's directory; a path that named anything but this
        callback's own file in the directory it was saved from is refused."""
        if not isinstance(state, dict):
            raise refused(key, "not a ModelCheckpoint state")
        saved_dir = state.get("dirpath", self.dirpath)
        if not (isinstance(saved_dir, str) and Path(saved_dir).is_absolute()
                and _plain_local(saved_dir)):
            raise refused(f"{key}.dirpath", f"{saved_dir!r} is not a local absolute directory")
        own = Path(self.dirpath) / self.file_name

        def rebuilt(field: str, value: Any) -> str:
            if isinstance(value, str) and not value:  # not written yet: Lightning's default
                return value
            if not (isinstance(value, str) and _plain_local(value)
                    and Path(value) == Path(saved_dir) / self.file_name):
                raise refused(f"{key}.{field}", f"{value!r} is not {self.file_name} in the "
                                                f"checkpoint's dirpath")
            if own.is_symlink():
                raise refused(f"{key}.{field}", f"{own} is a symlink")
            return str(own)

        for field in ("best_model_path", "best_model_score"):  # read without a default
            if field not in state:
                raise refused(f"{key}.{field}", "missing")
        for field in SCORE_FIELDS:
            score = state.get(field)
            # a tensor of the monitored value's dtype: an int one for checkpoint.monitor=epoch
            if not (score is None or isinstance(score, float)
                    or (isinstance(score, torch.Tensor) and score.numel() == 1
                        and score.dtype != torch.bool and not score.is_complex())):
                raise refused(f"{key}.{field}", "not a score (a number or None)")
            # NaN is never better, so no epoch would replace the best; a best of -inf is never
            # beaten either. kth_value may still be the infinity Lightning starts from (the
            # last-epoch callback, which keeps no top k, never moves it)
            if not (score is None or math.isfinite(float(score))
                    or (field == "kth_value" and float(score) == float(self.kth_value))):
                start = f" (nor the {float(self.kth_value)} it starts from)" if (
                    field == "kth_value") else ""
                raise refused(f"{key}.{field}", f"{float(score)} is not a finite score{start}")
        if not isinstance(state.get("monitor"), (str, type(None))):
            raise refused(f"{key}.monitor", "not a metric name")
        paths = {field: rebuilt(field, state.get(field, "")) for field in PATH_FIELDS}
        best_k = state.get("best_k_models", {})
        if not isinstance(best_k, dict):
            raise refused(f"{key}.best_k_models", "not a mapping of paths to scores")
        rebuilt_k = {}
        for path, score in best_k.items():
            # finite too: Lightning takes the best and the k-th value from these scores
            if not (isinstance(score, torch.Tensor) and score.numel() == 1
                    and not score.is_complex() and math.isfinite(float(score))):
                raise refused(f"{key}.best_k_models", f"the score of {path!r} is not a finite "
                                                      f"number")
            rebuilt_k[rebuilt("best_k_models", path)] = score
        return {**state, **paths, "dirpath": self.dirpath, "best_k_models": rebuilt_k}

    def load_state_dict(self, state_dict: dict) -> None:
        # the dirpath is now this callback's own, so Lightning keeps the best score too
        super().load_state_dict(self.checked_state(state_dict, f"callbacks.{self.state_key}"))

    def _remove_checkpoint(self, trainer, filepath: str) -> None:
        # the last guard: whatever state a checkpoint brought, only a file directly inside this
        # callback's directory is ever removed (Lightning's removal is recursive)
        # self.dirpath is Lightning's realpath of the directory this callback was built with
        # (never a checkpoint's), so it is compared as it stands: were that directory swapped
        # for a link since, its files would resolve elsewhere and be no match
        inside = (isinstance(filepath, str) and _plain_local(filepath)
                  and not os.path.islink(filepath) and not os.path.isdir(filepath)
                  and Path(filepath).resolve().parent == Path(self.dirpath))
        if not inside:
            raise AnomalyzooError(f"refused to remove {filepath!r}: not a checkpoint file "
                                  f"directly inside {self.dirpath}", path=self.dirpath)
        super()._remove_checkpoint(trainer, filepath)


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
        # the states are set next, so this may start CUDA to learn its state's size
        check_rng_state(state, f"callbacks.{self.state_key}", may_init_cuda=True)
        torch.set_rng_state(state["torch"])
        version, internal, gauss = state["python"]
        random.setstate((version, tuple(internal), gauss))
        n = state["numpy"]
        np.random.set_state(("MT19937", np.array(n["keys"], dtype=np.uint32), n["pos"],
                             n["has_gauss"], n["gauss"]))
        cuda = state["cuda"]
        if cuda and torch.cuda.is_available() and torch.cuda.device_count() == len(cuda):
            torch.cuda.set_rng_state_all(cuda)


_MT_WORDS = 624  # the Mersenne Twister's state: this many words, then a position in them


def _words(value: Any, n: int) -> bool:
    return (isinstance(value, (list, tuple)) and len(value) == n
            and all(type(w) is int and 0 <= w < 2 ** 32 for w in value))


def check_rng_state(state: Any, key: str, *, may_init_cuda: bool = False) -> None:
    """``state`` as ``RngState.state_dict`` writes it, before any of it reaches a generator
    (which would fail with a ValueError, an IndexError or a RuntimeError of its own).

    ``may_init_cuda``: whether the CUDA states' sizes may be learnt by starting CUDA. The
    process that launches a forked fit (``ddp_fork``) must not start it, so there the sizes
    are checked only if CUDA has started already, and otherwise by ``RngState`` where it sets
    the states."""
    if not isinstance(state, dict) or not {"torch", "python", "numpy", "cuda"} <= state.keys():
        raise refused(key, "not an RNG state (torch, python, numpy, cuda)")
    t = state["torch"]
    size = torch.get_rng_state().numel()
    if not (isinstance(t, torch.Tensor) and t.dtype == torch.uint8 and t.dim() == 1
            and t.numel() == size):
        raise refused(f"{key}.torch", f"not torch's RNG state (a uint8 tensor of {size} bytes)")
    py = state["python"]
    if not (isinstance(py, (list, tuple)) and len(py) == 3 and type(py[0]) is int
            and py[0] == random.Random.VERSION
            and _words(py[1], _MT_WORDS + 1) and py[1][-1] <= _MT_WORDS
            and (py[2] is None or isinstance(py[2], float))):
        raise refused(f"{key}.python", f"not Python's RNG state (a version, {_MT_WORDS + 1} "
                                       f"words ending in a position, a gauss)")
    n = state["numpy"]
    if not (isinstance(n, dict) and _words(n.get("keys"), _MT_WORDS)
            and type(n.get("pos")) is int and 0 <= n["pos"] <= _MT_WORDS
            and type(n.get("has_gauss")) is int and n["has_gauss"] in (0, 1)
            and type(n.get("gauss")) in (int, float)):
        raise refused(f"{key}.numpy", f"not numpy's RNG state ({_MT_WORDS} keys, pos, "
                                      f"has_gauss, gauss)")
    cuda = state["cuda"]
    sizes = None
    if isinstance(cuda, list) and (may_init_cuda or torch.cuda.is_initialized()):
        sizes = cuda_rng_sizes(len(cuda))
    check_cuda_rng_states(cuda, f"{key}.cuda", sizes)


def cuda_rng_sizes(count: int) -> list[int] | None:
    """The byte count of each of this machine's CUDA RNG states, where ``count`` saved states
    would be set (``RngState`` sets them only on as many devices as were saved), else None."""
    if count and torch.cuda.is_available() and torch.cuda.device_count() == count:
        return [torch.cuda.get_rng_state(i).numel() for i in range(count)]
    return None


def check_cuda_rng_states(cuda: Any, key: str, sizes: list[int] | None) -> None:
    """``cuda``, the saved CUDA RNG states: a list of 1-D uint8 tensors, each of ``sizes``'
    byte count where they would be set (``cuda_rng_sizes``; torch refuses another size with a
    RuntimeError in the middle of the restore)."""
    if not (isinstance(cuda, list) and all(isinstance(c, torch.Tensor) and c.dtype == torch.uint8
                                           and c.dim() == 1 for c in cuda)):
        raise refused(key, "not a list of CUDA RNG states (uint8 tensors)")
    if sizes is not None:
        for i, (c, size) in enumerate(zip(cuda, sizes)):
            if c.numel() != size:
                raise refused(f"{key}.{i}", f"{c.numel()} bytes where this machine's CUDA RNG "
                                            f"state has {size}")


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

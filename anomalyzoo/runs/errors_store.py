"""errors.npz: every per-frame error of a run, so re-evaluation needs no retraining.

Layout: ``<split>/<score key>`` float arrays plus ``<split>/labels|types|videos|frames``
for split in calib, test, and ``<split>/fps`` (each frame's source fps, NaN where the
source has none), which stores written before it was added lack.
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Protocol

import numpy as np

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.layout import ERRORS as FILENAME
from anomalyzoo.runs.reading import optional_file
from anomalyzoo.runs.writing import save_npz

META = ("labels", "types", "videos", "frames")
OPTIONAL_META = ("fps",)  # absent from older errors.npz: meta() leaves it out


class Frames(Protocol):
    """What a split must say about its frames (data/frameset.FrameSet does)."""

    labels: np.ndarray
    types: np.ndarray
    videos: np.ndarray
    frame_index: np.ndarray
    fps: dict


class ErrorStore:
    def __init__(self, arrays: dict[str, np.ndarray] | None = None):
        self.arrays = dict(arrays or {})

    def add_split(self, split: str, frames: Frames, errors: dict[str, np.ndarray]) -> None:
        self.arrays[f"{split}/labels"] = frames.labels
        self.arrays[f"{split}/types"] = frames.types.astype(str)
        self.arrays[f"{split}/videos"] = frames.videos.astype(str)
        self.arrays[f"{split}/frames"] = frames.frame_index
        ids, video_of = np.unique(frames.videos.astype(str), return_inverse=True)
        self.arrays[f"{split}/fps"] = np.array([frames.fps.get(v, np.nan) for v in ids],
                                               dtype=np.float64)[video_of]
        for key, v in errors.items():
            self.arrays[f"{split}/{key}"] = v

    def has(self, split: str, key: str) -> bool:
        return f"{split}/{key}" in self.arrays

    def errors(self, split: str, key: str) -> np.ndarray:
        try:
            return self.arrays[f"{split}/{key}"]
        except KeyError:
            raise AnomalyzooError(f"no stored '{key}' errors for split '{split}'; stored: "
                                  f"{', '.join(self.score_keys(split))}", path=FILENAME) from None

    def meta(self, split: str) -> dict[str, np.ndarray]:
        return {m: self.arrays[f"{split}/{m}"] for m in META + OPTIONAL_META
                if m in META or f"{split}/{m}" in self.arrays}

    def score_keys(self, split: str) -> list[str]:
        pre = f"{split}/"
        return sorted(k[len(pre):] for k in self.arrays
                      if k.startswith(pre) and k[len(pre):] not in META + OPTIONAL_META)

    def after_warmup(self, split: str, own: int, common: int) -> "ErrorStore":
        """The store with the first ``common`` native frames of each video of ``split`` left
        out, for a run that already left out its first ``own`` (a temporal model's warm-up):
        every detector of a comparison scored after the longest clip's warm-up, whatever its
        data.stride (report/common_frames.py)."""
        if common <= own:
            return self
        videos, frames = self.arrays[f"{split}/videos"], self.arrays[f"{split}/frames"]
        start = np.zeros(len(videos), np.int64)  # each video's first native frame
        for v in np.unique(videos):
            rows = np.flatnonzero(videos == v)
            start[rows] = frames[rows].min() - own
        keep = frames >= start + common
        return ErrorStore({k: (a[keep] if k.startswith(f"{split}/") else a)
                           for k, a in self.arrays.items()})

    def frames_only(self) -> "ErrorStore":
        """The same frames without any errors: the start of a store computed anew."""
        return ErrorStore({k: v for k, v in self.arrays.items()
                           if k.split("/", 1)[1] in META + OPTIONAL_META})

    def save(self, run_dir: Path) -> Path:
        return save_npz(Path(run_dir) / FILENAME, **self.arrays)

    @classmethod
    def load(cls, run_dir: Path) -> "ErrorStore":
        path = Path(run_dir) / FILENAME
        if optional_file(path, FILENAME) is None:  # np.load would block on a FIFO
            raise AnomalyzooError("run has no stored errors (did its test stage finish?)", path=path)
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise AnomalyzooError(f"cannot read the stored errors (truncated or corrupt?): {exc}",
                                  path=path) from None
        check_arrays(arrays, path)
        return cls(arrays)


SPLITS = ("calib", "test")
# what each array must hold (numpy dtype kinds: i/u integer, f float, U str); any other array
# of a split is one score's errors
_KINDS = {"labels": ("iu", "integer"), "types": ("U", "str"), "videos": ("U", "str"),
          "frames": ("iu", "integer"), "fps": ("f", "float")}
_ERRORS = ("f", "float")


def check_arrays(arrays: dict[str, np.ndarray], path: Path) -> None:
    """A readable errors.npz can still be wrong: every split's arrays present, one value per
    frame, of their type, and every error finite. Checked on load, so re-scoring, export and
    the stream never compute on a short or NaN array; one line naming the array."""
    for split in SPLITS:
        for m in META:
            if f"{split}/{m}" not in arrays:
                raise AnomalyzooError(f"array '{split}/{m}' is missing", path=path)
        n = len(arrays[f"{split}/frames"]) if arrays[f"{split}/frames"].ndim == 1 else -1
        keys = [k for k in arrays if k.startswith(f"{split}/")]
        if not any(k.split("/", 1)[1] not in META + OPTIONAL_META for k in keys):
            raise AnomalyzooError(f"split '{split}' holds no errors", path=path)
        for key in keys:
            a, name = arrays[key], key.split("/", 1)[1]
            kinds, kind_name = _KINDS.get(name, _ERRORS)
            if a.dtype.kind not in kinds:
                raise AnomalyzooError(f"array '{key}' has dtype {a.dtype}; expected {kind_name}",
                                      path=path)
            if a.ndim != 1 or len(a) != n:
                raise AnomalyzooError(f"array '{key}' has shape {a.shape}; the split has "
                                      f"{max(n, 0)} frames ('{split}/frames')", path=path)
            if name == "labels" and not np.isin(a, (0, 1)).all():
                raise AnomalyzooError(f"array '{key}' holds labels other than 0 and 1", path=path)
            if name not in _KINDS and not np.isfinite(a).all():  # fps may be NaN: none recorded
                bad = int(np.flatnonzero(~np.isfinite(a))[0])
                raise AnomalyzooError(f"array '{key}' holds a non-finite error ({a[bad]}) at "
                                      f"row {bad}", path=path)
        if split == "calib" and n == 0:  # the threshold is fitted on them: a percentile of nothing
            raise AnomalyzooError("split 'calib' has no frames; the threshold is fitted on them",
                                  path=path)

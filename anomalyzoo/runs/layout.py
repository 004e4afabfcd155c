"""Every file name of a run, stream and export directory: its one owner.

Every reader and writer, the dashboard included, spells a name through these
constants; ``tests/runs/test_run_ownership.py`` checks that every file a task writes is
in RUN_ENTRIES, so a new output cannot slip past the owner check (runs/owner.py).
"""
from __future__ import annotations

# a fit or test run
CONFIG = "config.yaml"
METRICS = "metrics.json"
FAILED = "failed.json"  # a sweep job that raised: the summary table shows it with its error
ERRORS = "errors.npz"   # every per-frame error of calib and test (runs/errors_store.py)
SCORES_CSV = "scores.csv"  # one row per evaluated test frame, these columns in this order:
SCORES_COLUMNS = ("video", "frame", "error", "score", "label", "type", "prediction")
REPORT = "report.md"
FIGURES = "figures"
TENSORBOARD = "tb"
CHECKPOINTS = "checkpoints"
BEST, LAST = "best.ckpt", "last.ckpt"
TRAINING_CHOICE = "training_choice.json"  # precision, layout, threads a fit chose (engine/train_auto.py)
MEMBERS = "members"  # model=fused: the member runs its fit trained first (engine/members.py)

# an export (deploy/export_task.py)
EXPORT_META = "export.json"
WEIGHTS = "weights.pt"
ONNX_MODEL = "model.onnx"
ONNX_INT8 = "model_int8.onnx"
PT2 = "model.pt2"  # a version-1 export's torch.export archive: never opened (it unpickles)

# a stream (stream/task.py, stream/writers.py)
STREAM_FRAMES = "stream.jsonl"
STREAM_EVENTS = "events.csv"
STREAM_SUMMARY = "stream_summary.json"

# held with flock for as long as a task writes here; left behind on exit, where it is no lock
LOCK = ".anomalyzoo.lock"

# Any of these means the directory holds a run: a fit or test, an export, or a stream.
# Hydra's own ``.hydra/`` and ``<job>.log``, written before a task starts, are not among them.
RUN_ENTRIES = frozenset({
    CONFIG, METRICS, FAILED, CHECKPOINTS, ERRORS, SCORES_CSV, REPORT, FIGURES, TENSORBOARD, MEMBERS,
    TRAINING_CHOICE,
    EXPORT_META, WEIGHTS, ONNX_MODEL, ONNX_INT8, PT2,
    STREAM_FRAMES, STREAM_EVENTS, STREAM_SUMMARY,
})

"""The names of what tasks write into a run directory, and what it means to hold a run.

Other modules write some of these under their own constants (errors.npz, export.json,
the stream files); ``tests/test_run_ownership.py`` checks that every file a task writes
is named here, so a new output cannot slip past the owner check.
"""
from __future__ import annotations

CONFIG = "config.yaml"
METRICS = "metrics.json"
FAILED = "failed.json"  # a sweep job that raised: the summary table shows it with its error
CHECKPOINTS = "checkpoints"
BEST, LAST = "best.ckpt", "last.ckpt"
# held with flock for as long as a task writes here; left behind on exit, where it is no lock
LOCK = ".anomalyzoo.lock"

# Any of these means the directory holds a run: a fit or test (config, metrics, errors,
# checkpoints, TensorBoard, report, figures), an export, or a stream. Hydra's own
# ``.hydra/`` and ``<job>.log``, written before a task starts, are not among them.
RUN_ENTRIES = frozenset({
    CONFIG, METRICS, FAILED, CHECKPOINTS, "errors.npz", "scores.csv", "report.md", "figures", "tb",
    "export.json", "weights.pt", "model.onnx", "model_int8.onnx", "model.pt2",
    "stream.jsonl", "events.csv", "stream_summary.json",
})

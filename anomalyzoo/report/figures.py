"""matplotlib figures: error over time with thresholds and shaded ground truth
(the paper's Figure 4), and reconstruction grids."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from anomalyzoo.runs.writing import save_figure  # noqa: E402
from anomalyzoo.vocabulary import ANOMALY_TYPES, NORMAL  # noqa: E402

# strict: a new anomaly type must get its own colour here
TYPE_COLOURS = dict(zip(ANOMALY_TYPES, ("tab:red", "tab:grey", "tab:brown", "tab:purple", "tab:cyan",
                                         "tab:olive"),
                        strict=True))


def _spans(frames: np.ndarray, types: np.ndarray):
    """Contiguous runs of one anomaly type, as (start_frame, end_frame, type)."""
    spans, i, n = [], 0, len(types)
    while i < n:
        j = i
        while j + 1 < n and types[j + 1] == types[i]:
            j += 1
        if types[i] != NORMAL:
            spans.append((frames[i], frames[j], types[i]))
        i = j + 1
    return spans


def error_over_time(video: str, frames, errors, types, threshold: dict, score_name: str):
    """One test video: error vs frame index, thresholds, anomaly spans shaded."""
    frames, errors, types = np.asarray(frames), np.asarray(errors), np.asarray(types)
    fig, ax = plt.subplots(figsize=(10, 3.2), dpi=100)
    seen = set()
    for s, e, t in _spans(frames, types):
        ax.axvspan(s, e, color=TYPE_COLOURS.get(t, "tab:orange"), alpha=0.25,
                   label=None if t in seen else t)
        seen.add(t)
    ax.plot(frames, errors, color="black", lw=1.0, label=f"{score_name} error")
    for key, style in (("high", "--"), ("low", ":")):
        v = threshold.get(key)
        if v is not None and np.isfinite(v):
            ax.axhline(v, color="tab:blue", ls=style, lw=1.2, label=f"θ_{key} = {v:.3g}")
    ax.set_xlabel("frame")
    ax.set_ylabel(f"reconstruction error ({score_name})")
    ax.set_title(f"{video}: error over time")
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    fig.tight_layout()
    return fig


def save(fig, path) -> None:
    """Atomically, as every result file: a full disk is one line and leaves no cut-off image."""
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)

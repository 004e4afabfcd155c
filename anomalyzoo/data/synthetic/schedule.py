"""Where the anomalies go: spans inside test videos, types spread evenly."""
from __future__ import annotations

import numpy as np

from .anomalies import Span

FRAMES_PER_SPAN = 130        # a 400-frame test video gets three spans
ANOMALOUS_SHARE = (0.30, 0.40)


def assign_types(rng: np.random.Generator, types: tuple[str, ...], n_videos: int,
                 spans_per_video: int) -> list[list[str]]:
    """Cycle through the types from a random start so each appears about equally,
    shuffled within each video so no type always comes first."""
    offset = int(rng.integers(len(types)))
    order = [types[(offset + j) % len(types)] for j in range(n_videos * spans_per_video)]
    return [list(rng.permutation(order[v * spans_per_video:(v + 1) * spans_per_video]))
            for v in range(n_videos)]


def place_spans(rng: np.random.Generator, n: int, types: list[str]) -> list[Span]:
    """Non-overlapping spans covering 30-40 % of ``n`` frames, with normal frames
    before the first, between each pair and after the last."""
    k = len(types)
    anomalous = int(round(rng.uniform(*ANOMALOUS_SHARE) * n))
    lengths = np.maximum(3, np.floor(rng.dirichlet(np.full(k, 6.0)) * anomalous)).astype(int)
    lead, gap = max(4, int(0.08 * n)), max(3, int(0.05 * n))
    spare = n - lengths.sum() - lead - gap * k
    if spare < 0:
        raise ValueError(f"{n} frames are too few for {k} anomaly spans")
    extra = np.floor(rng.dirichlet(np.ones(k + 1)) * spare).astype(int)
    spans, cursor = [], lead + extra[0]
    for j, (kind, length) in enumerate(zip(types, lengths)):
        spans.append(Span(kind, int(cursor), int(cursor + length - 1)))
        cursor += length + gap + extra[j + 1]
    return spans


def spans_per_video(n: int) -> int:
    return max(1, int(round(n / FRAMES_PER_SPAN)))

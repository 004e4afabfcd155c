"""Where the anomalies go: spans inside test videos, types spread evenly.

Two schedules: ``dense`` packs 30-40 % anomalous frames into short clips (the powered
short protocol); ``sparse`` spaces events minutes apart in long videos, each lasting as
long as that type does in real surgery, so false alarms per hour can be measured.
"""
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


# How long each type lasts in real footage, seconds (drawn log-uniformly: short ones are
# commoner). Bleeding persists until suction; haze builds over a second or two and clears
# over seconds; a pull-out through the trocar takes a second or a few; a scope out of the
# body (lens cleaning, waiting) stays out for tens of seconds; a flap or gauze on the lens
# and a loss of focus are wiped or corrected within seconds (../FIELD.md).
DURATIONS_S = {"bleeding": (10.0, 45.0), "smoke": (4.0, 20.0), "camera_out": (1.5, 8.0),
               "out_of_body": (8.0, 40.0), "blocked_view": (2.0, 10.0), "defocus": (2.0, 8.0)}
MIN_GAP_SHARE = 0.3      # no normal stretch shorter than this share of the mean gap
GAP_CONCENTRATION = 4.0  # Dirichlet concentration of the normal stretches: neither even nor bursty


def mean_duration(lo: float, hi: float) -> float:
    """Mean of a log-uniform draw from [lo, hi]."""
    return lo if hi <= lo else (hi - lo) / float(np.log(hi / lo))


def sparse_events_per_video(seconds: float, gap_s: float, durations: dict) -> int:
    """Events that fit ``seconds`` with a mean normal stretch of ``gap_s`` before, between
    and after them: ``seconds ~ (k + 1) gap + k mean duration``."""
    mean = float(np.mean([mean_duration(*d) for d in durations.values()]))
    return max(1, int(round((seconds - gap_s) / (gap_s + mean))))


def place_sparse_spans(rng: np.random.Generator, n: int, fps: float, types: list[str],
                       gap_s: float, durations: dict) -> list[Span]:
    """One span per entry of ``types``, in that order, each of its type's duration, with
    normal stretches of mean ``gap_s`` seconds (at least ``MIN_GAP_SHARE`` of it) before
    the first, between each pair and after the last."""
    lengths = []
    for kind in types:
        lo, hi = durations[kind]
        seconds = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        lengths.append(max(2, int(round(seconds * fps))))
    k = len(types)
    least = int(round(MIN_GAP_SHARE * gap_s * fps))
    spare = n - sum(lengths) - least * (k + 1)
    if spare < 0:
        raise ValueError(f"{n} frames at {fps} fps are too few for {k} sparse events")
    stretches = least + np.floor(rng.dirichlet(np.full(k + 1, GAP_CONCENTRATION)) * spare).astype(int)
    spans, cursor = [], int(stretches[0])
    for kind, length, after in zip(types, lengths, stretches[1:]):
        spans.append(Span(kind, cursor, cursor + length - 1))
        cursor += length + int(after)
    return spans

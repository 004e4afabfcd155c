"""The surgical workflow: phases and which instruments each phase uses.

Cholec80 annotates seven cholecystectomy phases and seven tools; the tool sets
below follow what each phase typically needs (hook for dissection, clipper then
scissors for clipping/cutting, bag for packaging, ...). Each tool is held in a
*slot*: the surgeon's left/right hand, the assistant's port or the bag port.
"""
from __future__ import annotations

import numpy as np

from anomalyzoo.vocabulary import CHOLEC80_PHASES as PHASES
from anomalyzoo.vocabulary import CHOLEC80_TOOLS as TOOLS

# Relative phase durations (Cholec80 averages, roughly) and per phase a list of
# sequential steps, each step a list of alternative {slot: tool} sets.
PHASE_WEIGHT = {"Preparation": 0.6, "CalotTriangleDissection": 2.0, "ClippingCutting": 1.0,
                "GallbladderDissection": 1.8, "GallbladderPackaging": 0.6,
                "CleaningCoagulation": 0.8, "GallbladderRetraction": 0.6}
PHASE_STEPS = {
    "Preparation": [[{"left": "Grasper"}, {"left": "Grasper", "right": "Hook"}, {}]],
    "CalotTriangleDissection": [[{"left": "Grasper", "right": "Hook"},
                                 {"left": "Grasper", "right": "Hook", "assist": "Grasper"}]],
    "ClippingCutting": [[{"left": "Grasper", "right": "Clipper"}],
                        [{"left": "Grasper", "right": "Scissors"}]],
    "GallbladderDissection": [[{"left": "Grasper", "right": "Hook"},
                               {"left": "Grasper", "right": "Hook", "assist": "Grasper"}]],
    "GallbladderPackaging": [[{"left": "Grasper", "bag": "SpecimenBag"}]],
    "CleaningCoagulation": [[{"left": "Grasper", "right": "Irrigator"}, {"right": "Bipolar"},
                             {"left": "Grasper", "right": "Bipolar"}]],
    "GallbladderRetraction": [[{"left": "Grasper", "bag": "SpecimenBag"}, {"left": "Grasper"}]],
}
# Robotic (da Vinci) clips have no phase labels; steps are drawn from these.
ROBOTIC_STEPS = [{"left": "Bipolar", "right": "Scissors"},
                 {"left": "Grasper", "right": "Scissors"},
                 {"left": "Bipolar", "right": "Scissors", "assist": "Irrigator"},
                 {"left": "Grasper", "right": "Bipolar"},
                 {"left": "Bipolar"}]


def split_phases(rng: np.random.Generator, n: int) -> list[tuple[str, int, int]]:
    """Contiguous (phase, first, last) segments covering frames 0..n-1 in order."""
    weights = np.array([PHASE_WEIGHT[p] for p in PHASES]) * rng.uniform(0.6, 1.4, len(PHASES))
    bounds = np.round(np.cumsum(weights) / weights.sum() * n).astype(int)
    bounds = np.maximum(bounds, np.arange(1, len(PHASES) + 1))  # every phase >= 1 frame
    bounds = np.minimum(bounds, n)
    bounds[-1] = n
    segments, first = [], 0
    for phase, end in zip(PHASES, bounds):
        if end > first:
            segments.append((phase, first, int(end) - 1))
            first = int(end)
    return segments


def phase_steps(rng: np.random.Generator, phases) -> list[tuple[dict, int, int]]:
    """Tool sets over time: (slot->tool, first, last) following the phases."""
    steps = []
    for phase, first, last in phases:
        options = PHASE_STEPS[phase]
        edges = np.linspace(first, last + 1, len(options) + 1).round().astype(int)
        for alternatives, a, b in zip(options, edges[:-1], edges[1:]):
            if b > a:
                steps.append((alternatives[rng.integers(len(alternatives))], int(a), int(b) - 1))
    return steps


def robotic_steps(rng: np.random.Generator, n: int, fps: float) -> list[tuple[dict, int, int]]:
    steps, first = [], 0
    while first < n:
        last = min(n - 1, first + int(rng.uniform(3, 7) * fps))
        steps.append((ROBOTIC_STEPS[rng.integers(len(ROBOTIC_STEPS))], first, last))
        first = last + 1
    return steps

"""The names the project shares: anomaly types and the Cholec80 phases and tools.

One list each, so the synthetic generator, the label parsers and the figures
cannot drift apart. Cholec80's phase and tool names are the ones its label
files use; phases are matched by name because loaders disagree on their order.
"""
from __future__ import annotations

NORMAL = "normal"  # the anomaly type of a normal frame
ANOMALY_TYPES = ("bleeding", "smoke", "camera_out", "blocked_view", "defocus", "out_of_body")
CHOLEC80_PHASES = ("Preparation", "CalotTriangleDissection", "ClippingCutting",
                   "GallbladderDissection", "GallbladderPackaging", "CleaningCoagulation",
                   "GallbladderRetraction")
# in the column order of videoNN-tool.txt
CHOLEC80_TOOLS = ("Grasper", "Bipolar", "Hook", "Scissors", "Clipper", "Irrigator", "SpecimenBag")

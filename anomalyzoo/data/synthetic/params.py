"""Per-layout defaults and validation of ``generate``'s keyword parameters."""
from __future__ import annotations

import json

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.vocabulary import ANOMALY_TYPES as SUPPORTED_TYPES

_COMMON = {"seed": 0, "fps": 25, "intensity": 1.0, "workers": None}
# The powered protocol: many short normal videos (between-patient spread is what thresholds
# must cover, so more patients beat longer clips at the same training frames) and 96 short
# test videos with one span each: the bootstrap resamples videos, and their number, not their
# length, sets the interval width (the paper model's AUROC: +-0.09 with 16 videos of 240
# frames, +-0.066 with 48 of 160, +-0.053 with 80 of 120, same checkpoint). Training takes
# 900 frames (18 videos x 100 native frames at stride 2), which keeps the mission's command
# within its time budget.
DEFAULTS: dict[str, dict] = {
    # Cholec80: video01-24 normal (18 train, 6 calib in conf/data/cholec80.yaml), video25-120
    # with the paper's three surgical anomalies.
    "cholec80": {**_COMMON, "width": 854, "height": 480, "normal_videos": 24, "test_videos": 96,
                 "frames": 100, "test_frames": 120, "types": ("bleeding", "smoke", "camera_out")},
    # SARAS: 24 normal clips (the last 6 calibrate: 18 train, the paper's count), test clips
    # with the technical anomalies.
    "saras": {**_COMMON, "width": 720, "height": 480, "normal_videos": 24, "test_videos": 96,
              "frames": 100, "test_frames": 120,
              "types": ("blocked_view", "defocus", "camera_out", "smoke")},
}

_INT_MIN = {"seed": 0, "width": 32, "height": 32, "normal_videos": 0, "test_videos": 0,
            "frames": 8, "test_frames": 24, "workers": 1}


def resolve(layout: str, params: dict) -> dict:
    """Defaults overlaid with ``params``; every problem names its key."""
    if layout not in DEFAULTS:
        raise AnomalyzooError(f"unknown synthetic layout {layout!r}; known: {sorted(DEFAULTS)}",
                              key="layout")
    unknown = sorted(set(params) - set(DEFAULTS[layout]))
    if unknown:
        raise AnomalyzooError(f"unknown synthetic parameter {unknown[0]!r}; known: "
                              f"{sorted(DEFAULTS[layout])}", key=unknown[0])
    cfg = {**DEFAULTS[layout], **params}
    for key, lowest in _INT_MIN.items():
        value = cfg[key]
        if value is None and key == "workers":
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < lowest:
            raise AnomalyzooError(f"must be an integer >= {lowest}, got {value!r}", key=key)
    for key in ("width", "height"):
        if cfg[key] % 2:
            raise AnomalyzooError(f"must be even (the mp4v codec needs it), got {cfg[key]}", key=key)
    for key, highest in (("fps", 240.0), ("intensity", 5.0)):
        value = cfg[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= highest:
            raise AnomalyzooError(f"must be a number in (0, {highest}], got {value!r}", key=key)
    types = cfg["types"]
    if isinstance(types, str) or not types:
        raise AnomalyzooError(f"must be a non-empty list of anomaly types, got {types!r}", key="types")
    bad = [t for t in types if t not in SUPPORTED_TYPES]
    if bad:
        raise AnomalyzooError(f"unknown anomaly type {bad[0]!r}; supported: {SUPPORTED_TYPES}",
                              key="types")
    cfg["types"] = tuple(dict.fromkeys(types))
    return cfg


def copy_identity(layout: str, cfg: dict) -> str:
    """What a synthetic copy holds, as JSON: its layout, ``GENERATOR_VERSION`` and every
    resolved parameter but ``workers`` (how many processes render it does not change the
    videos). Hashed into the copy's directory name (data/sources/roots.py) and written into
    the copy as its marker (writer.py), so the two can never disagree."""
    from anomalyzoo.data.synthetic import GENERATOR_VERSION

    params = {k: v for k, v in cfg.items() if k != "workers"}
    return json.dumps({"layout": layout, "generator": GENERATOR_VERSION, **params},
                      sort_keys=True, default=list)

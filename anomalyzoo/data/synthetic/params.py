"""Per-layout defaults and validation of ``generate``'s keyword parameters."""
from __future__ import annotations

import json

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.vocabulary import ANOMALY_TYPES as SUPPORTED_TYPES

from .schedule import DURATIONS_S, MIN_GAP_SHARE, sparse_events_per_video

# schedule: "dense" (short clips, one or a few spans each) or "sparse" (long videos, events
# minutes apart: gap_s, the mean normal stretch, and durations_s, per-type [lo, hi] seconds
# over schedule.DURATIONS_S). The last calib_videos normal videos get calib_frames frames
# (None: frames), so calibration can be long while training stays within its budget.
_COMMON = {"seed": 0, "fps": 25, "intensity": 1.0, "workers": None, "schedule": "dense",
           "gap_s": 90.0, "durations_s": None, "calib_videos": 0, "calib_frames": None}
# The powered protocol: many short normal videos (between-patient spread is what thresholds
# must cover, so more patients beat longer clips at the same training frames) and 96 short
# test videos with one span each: the bootstrap resamples videos, and their number, not their
# length, sets the interval width (the paper model's AUROC: +-0.09 with 16 videos of 240
# frames, +-0.066 with 48 of 160, +-0.053 with 80 of 120, same checkpoint). Training takes
# 900 frames (18 videos x 100 native frames at stride 2), which keeps the mission's command
# within its time budget.
DEFAULTS: dict[str, dict] = {
    # Cholec80: video01-24 normal (18 train, 6 calib in conf/data/cholec80.yaml), video25-120
    # with the paper's three surgical anomalies and the in-focus out-of-body view.
    "cholec80": {**_COMMON, "width": 854, "height": 480, "normal_videos": 24, "test_videos": 96,
                 "frames": 100, "test_frames": 120,
                 "types": ("bleeding", "smoke", "camera_out", "out_of_body")},
    # SARAS: 24 normal clips (the last 6 calibrate: 18 train, the paper's count), test clips
    # with the technical anomalies.
    "saras": {**_COMMON, "width": 720, "height": 480, "normal_videos": 24, "test_videos": 96,
              "frames": 100, "test_frames": 120,
              "types": ("blocked_view", "defocus", "camera_out", "out_of_body", "smoke")},
}

_INT_MIN = {"seed": 0, "width": 32, "height": 32, "normal_videos": 0, "test_videos": 0,
            "frames": 8, "test_frames": 24, "workers": 1, "calib_videos": 0, "calib_frames": 8}
_OPTIONAL = ("workers", "calib_frames")  # None: all cores; the same as frames
SCHEDULES = ("dense", "sparse")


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
        if value is None and key in _OPTIONAL:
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
    if cfg["calib_videos"] > cfg["normal_videos"]:
        raise AnomalyzooError(f"must be at most normal_videos ({cfg['normal_videos']}), got "
                              f"{cfg['calib_videos']}", key="calib_videos")
    if cfg["schedule"] not in SCHEDULES:
        raise AnomalyzooError(f"must be one of {SCHEDULES}, got {cfg['schedule']!r}", key="schedule")
    if cfg["schedule"] == "sparse":
        _check_sparse(cfg)
    return cfg


def _seconds(value, key: str, highest: float = 3600.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= highest:
        raise AnomalyzooError(f"must be a number of seconds in (0, {highest:g}], got {value!r}",
                              key=key)
    return float(value)


def _check_sparse(cfg: dict) -> None:
    """Sparse events: a mean gap, a duration range per type, and test videos long enough
    for the longest events of every type with the shortest gaps between them."""
    gap = cfg["gap_s"] = _seconds(cfg["gap_s"], "gap_s")
    given = cfg["durations_s"] or {}
    if not isinstance(given, dict):
        raise AnomalyzooError(f"must map anomaly types to [shortest, longest] seconds, got "
                              f"{given!r}", key="durations_s")
    durations = {}
    for kind in cfg["types"]:
        pair = given.get(kind, DURATIONS_S[kind])
        key = f"durations_s.{kind}"
        if isinstance(pair, (str, bytes)) or not hasattr(pair, "__len__") or len(pair) != 2:
            raise AnomalyzooError(f"must be [shortest, longest] seconds, got {pair!r}", key=key)
        lo, hi = _seconds(pair[0], key), _seconds(pair[1], key)
        if lo > hi:
            raise AnomalyzooError(f"shortest {lo:g} s is longer than longest {hi:g} s", key=key)
        durations[kind] = [lo, hi]
    extra = sorted(set(given) - set(cfg["types"]))
    if extra:
        raise AnomalyzooError(f"{extra[0]!r} is not one of this copy's types {cfg['types']}",
                              key="durations_s")
    cfg["durations_s"] = durations
    fps, n = float(cfg["fps"]), cfg["test_frames"]
    k = sparse_events_per_video(n / fps, gap, durations)
    worst = k * max(hi for _, hi in durations.values()) + (k + 1) * MIN_GAP_SHARE * gap
    if worst * fps > n:
        raise AnomalyzooError(f"{n} frames ({n / fps:.0f} s) are too short for {k} sparse "
                              f"event(s) of up to {max(hi for _, hi in durations.values()):g} s "
                              f"with gaps of at least {MIN_GAP_SHARE * gap:g} s: need "
                              f"{worst:.0f} s", key="test_frames")


def video_frames(cfg: dict) -> list[int]:
    """The frame count of each video of a resolved ``cfg``, in the order the videos are
    planned: the normal videos (the last ``calib_videos`` of them calibrate), then the tests."""
    n_normal, n_calib = cfg["normal_videos"], cfg["calib_videos"]
    calib = cfg["calib_frames"] or cfg["frames"]
    return ([cfg["frames"]] * (n_normal - n_calib) + [calib] * n_calib
            + [cfg["test_frames"]] * cfg["test_videos"])


def copy_identity(layout: str, cfg: dict) -> str:
    """What a synthetic copy holds, as JSON: its layout, ``GENERATOR_VERSION`` and every
    resolved parameter but ``workers`` (how many processes render it does not change the
    videos). Hashed into the copy's directory name (data/sources/roots.py) and written into
    the copy as its marker (writer.py), so the two can never disagree."""
    from anomalyzoo.data.synthetic import GENERATOR_VERSION

    params = {k: v for k, v in cfg.items() if k != "workers"}
    return json.dumps({"layout": layout, "generator": GENERATOR_VERSION, **params},
                      sort_keys=True, default=list)

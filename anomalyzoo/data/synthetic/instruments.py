"""Laparoscopic instruments: where each one is, and how it is drawn.

A tool is a straight shaft coming through a trocar port outside the image,
shaded like a cylinder (dark edges, a specular line), ending in a tip whose
shape names the tool. Tips move smoothly; tools slide in when a workflow step
needs them and slide out when it ends. Drawing uses cv2 polygons only, so a
frame's instruments cost well under a millisecond.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .noise import smooth_signal, smoothstep

# Port direction (degrees, image y axis points down) from the image centre.
PORT_ANGLES = {"left": (150, 215), "right": (-35, 25), "assist": (235, 300), "bag": (30, 80)}
METAL = np.array([165, 166, 180], np.float32)      # BGR, with the cavity's red in it
INSULATED = np.array([40, 40, 45], np.float32)
SLEEVE = np.array([150, 118, 92], np.float32)       # the bipolar's blue-grey sleeve
SHAFTS = {"Grasper": INSULATED, "Hook": INSULATED, "Scissors": INSULATED,
          "Bipolar": SLEEVE, "Clipper": METAL, "Irrigator": METAL}
SUBPIXEL = 4  # cv2 drawing with shift=2


@dataclass
class ToolTrack:
    tool: str
    entry: np.ndarray   # [2] far end of the shaft, outside the image
    tips: np.ndarray    # [n, 2] tip position per frame (meaningful where present)
    present: np.ndarray  # bool [n]: in the body (maybe still outside the view)
    opening: np.ndarray  # [n] jaw opening, radians
    width: float         # shaft width at the tip, pixels


def plan_tracks(rng: np.random.Generator, steps, n: int, fps: float,
                frame_size: tuple[int, int], robotic: bool) -> list[ToolTrack]:
    """One track per continuous use of a tool in a slot."""
    w, h = frame_size
    centre = np.array([w / 2, h / 2], np.float32)
    ports = {slot: np.deg2rad(rng.uniform(*rng_range)) for slot, rng_range in PORT_ANGLES.items()}
    uses: list[tuple[str, str, int, int]] = []
    for slot in PORT_ANGLES:
        current = None
        for tools, first, last in steps:
            tool = tools.get(slot)
            if current and current[1] == tool:
                current[3] = last
                continue
            if current:
                uses.append(tuple(current))
            current = [slot, tool, first, last] if tool else None
        if current:
            uses.append(tuple(current))

    tracks = []
    insert_frames = max(2, int(0.9 * fps))
    for slot, tool, first, last in uses:
        direction = np.array([np.cos(ports[slot]), np.sin(ports[slot])], np.float32)
        entry = centre + direction * 1.1 * w
        anchor = centre + direction * rng.uniform(0.05, 0.25) * w + rng.normal(0, 0.04 * w, 2)
        wander = np.stack([0.08 * w * smooth_signal(rng, n, fps, (0.05, 0.35)),
                           0.07 * h * smooth_signal(rng, n, fps, (0.05, 0.35))], 1)
        target = anchor + wander
        # Depth of insertion: 0 at the port, 1 at the working position.
        frames = np.arange(n)
        start = first + (0 if first == 0 else int(rng.integers(0, max(1, (last - first) // 6 + 1))))
        stop = last - (0 if last == n - 1 else int(rng.integers(0, max(1, (last - first) // 6 + 1))))
        depth = np.minimum(smoothstep(frames, start - (insert_frames if first == 0 else 0),
                                      start + insert_frames),
                           smoothstep(-frames, -(stop + 1), -(stop + 1) + insert_frames))
        depth[(frames < start) | (frames > stop)] = 0.0
        tips = entry + (target - entry) * (0.45 + 0.55 * depth[:, None])
        opening = 0.45 * np.clip(smooth_signal(rng, n, fps, (0.2, 0.8)), 0, 1)
        scale = 1.35 if robotic else 1.0
        tracks.append(ToolTrack(tool, entry, tips.astype(np.float32), depth > 0, opening,
                                rng.uniform(0.045, 0.06) * w * scale))
    return tracks


def _pts(points) -> np.ndarray:
    return np.round(np.asarray(points, np.float32) * SUBPIXEL).astype(np.int32)


def _fill(img, points, colour):
    cv2.fillConvexPoly(img, _pts(points), tuple(min(255.0, max(0.0, float(c))) for c in colour),
                       cv2.LINE_AA, shift=2)


_STRIP_EDGES = np.linspace(-1, 1, 8)
_STRIP_MID = 0.5 * (_STRIP_EDGES[:-1] + _STRIP_EDGES[1:])
_STRIP_LIGHT = 0.3 + 0.7 * np.sqrt(1 - _STRIP_MID ** 2)       # Lambert on a cylinder
_STRIP_GLINT = np.exp(-((_STRIP_MID - 0.35) / 0.18) ** 2)       # the specular line


def _draw_shaft(img, far, tip, w_far, w_tip, base, shine):
    """A cylinder as parallel strips: brightness follows the surface normal."""
    axis = tip - far
    normal = np.array([-axis[1], axis[0]], np.float32) / (np.linalg.norm(axis) + 1e-6)
    at_far = far + np.outer(_STRIP_EDGES * w_far / 2, normal)
    at_tip = tip + np.outer(_STRIP_EDGES * w_tip / 2, normal)
    quads = _pts(np.stack([at_far[:-1], at_far[1:], at_tip[1:], at_tip[:-1]], 1))
    colours = np.clip(base * _STRIP_LIGHT[:, None] + 255 * shine * _STRIP_GLINT[:, None], 0, 255)
    for quad, colour in zip(quads, colours.tolist()):
        cv2.fillConvexPoly(img, quad, colour, cv2.LINE_AA, shift=2)


def _rotate(v, angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]], np.float32)


def _draw_jaws(img, tip, d, n, w, opening, length, thickness):
    """Two tapered metal jaws hinged at the tip, opening symmetrically."""
    for side in (-1, 1):
        jd = _rotate(d, side * opening / 2)
        jn = np.array([-jd[1], jd[0]], np.float32) * side
        root_in, root_out = tip + n * side * 0.02 * w, tip + n * side * thickness * w
        end = tip + jd * length
        _fill(img, [root_in, root_out, end + jn * 0.1 * w, end], METAL * 0.62)
        _fill(img, [root_in, tip + n * side * 0.6 * thickness * w,
                    end + jn * 0.05 * w, end], METAL * 0.95)  # the lit face
        cv2.line(img, tuple(_pts(tip + n * side * 0.45 * thickness * w)),
                 tuple(_pts(end - jd * 0.2 * length)), (215, 215, 225), max(1, int(0.04 * w)),
                 cv2.LINE_AA, shift=2)


def _draw_bag(img, tip, d, w):
    """A translucent specimen bag gathered at the grasper tip."""
    h_img, w_img = img.shape[:2]
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    centre = tip + d * 2.4 * w
    wobble = 1 + 0.12 * np.sin(3 * t + tip[0] * 0.01)
    outline = centre + np.stack([np.cos(t) * 3.2 * w * wobble, np.sin(t) * 2.2 * w * wobble], 1)
    x0, y0 = np.clip(outline.min(0).astype(int) - 2, 0, [w_img, h_img])
    x1, y1 = np.clip(outline.max(0).astype(int) + 3, 0, [w_img, h_img])
    if x1 <= x0 or y1 <= y0:
        return outline
    roi = img[y0:y1, x0:x1]
    layer = roi.copy()
    local = _pts(outline - [x0, y0])
    cv2.fillPoly(layer, [local], (200, 208, 212), cv2.LINE_AA, shift=2)
    cv2.polylines(layer, [local], True, (150, 150, 160), max(1, int(0.08 * w)), cv2.LINE_AA, shift=2)
    cv2.addWeighted(layer, 0.6, roi, 0.4, 0, dst=roi)
    return outline


def draw_tool(img: np.ndarray, track: ToolTrack, i: int, robotic: bool) -> np.ndarray:
    """Draw the tool at frame ``i``; return sample points of what was drawn."""
    tip, far = track.tips[i], track.entry
    d = (tip - far) / (np.linalg.norm(tip - far) + 1e-6)
    n = np.array([-d[1], d[0]], np.float32)
    w = track.width
    if track.tool == "SpecimenBag":
        return _draw_bag(img, tip, d, w)
    base = INSULATED if robotic else SHAFTS[track.tool]
    _draw_shaft(img, far, tip, 1.9 * w, w, base, 0.55 if base is INSULATED else 0.35)
    if robotic:  # the metal wrist of a da Vinci instrument
        wrist = tip + d * 0.9 * w
        _draw_shaft(img, tip, wrist, w, 0.85 * w, METAL, 0.3)
        tip = wrist
    _fill(img, [tip - n * w / 2 - d * 0.15 * w, tip + n * w / 2 - d * 0.15 * w,
                tip + n * w / 2, tip - n * w / 2], METAL * 1.1)  # collar
    opening = track.opening[i]
    reach = tip
    if track.tool in ("Grasper", "Scissors"):
        length = (1.8 if track.tool == "Grasper" else 2.2) * w
        _draw_jaws(img, tip, d, n, w, opening if track.tool == "Grasper" else 0.6 * opening,
                   length, 0.45 if track.tool == "Grasper" else 0.35)
        reach = tip + d * length
    elif track.tool == "Clipper":
        _draw_jaws(img, tip, d, n, w, 0.3 * opening, 1.8 * w, 0.5)
        reach = tip + d * 1.8 * w
    elif track.tool == "Bipolar":
        _draw_jaws(img, tip, d, n, w, 0.5 * opening, 1.9 * w, 0.28)
        reach = tip + d * 1.9 * w
    elif track.tool == "Hook":
        bend = tip + d * 1.5 * w
        reach = bend + n * 0.55 * w
        hook = _pts([tip, bend, reach])
        cv2.polylines(img, [hook], False, (110, 112, 125), max(2, int(0.32 * w)), cv2.LINE_AA, shift=2)
        cv2.polylines(img, [hook], False, (205, 205, 215), max(1, int(0.1 * w)), cv2.LINE_AA, shift=2)
    elif track.tool == "Irrigator":
        axes = (max(1, int(0.12 * w)), max(1, int(0.38 * w)))
        cv2.ellipse(img, tuple(int(v) for v in tip), axes, float(np.degrees(np.arctan2(d[1], d[0]))),
                    0, 360, (25, 22, 30), -1, cv2.LINE_AA)
    return np.linspace(far, reach, 24)

"""The procedural tissue map: one large textured image per video.

The camera later looks at a moving window of this map, so all the expensive
per-pixel work (organ shapes, shading, textures, vessels, wet highlights)
happens once here. Colours are linear RGB floats until the final uint8 BGR.
"""
from __future__ import annotations

import cv2
import numpy as np

from .noise import fbm, smoothstep

# Base albedo (RGB) and surface character of each tissue kind.
MATERIALS = {
    #             albedo              texture  gloss  vessels
    "liver":     ((0.46, 0.10, 0.08), 0.07,    1.0,   0.15),
    "fat":       ((0.90, 0.66, 0.28), 0.16,    0.6,   0.9),
    "peritoneum": ((0.84, 0.42, 0.38), 0.10,   0.7,   1.0),
    "muscle":    ((0.66, 0.15, 0.13), 0.12,    0.8,   0.6),
    "gallbladder": ((0.60, 0.60, 0.50), 0.04,  1.0,   0.8),
}
DEEP = ((0.45, 0.10, 0.09), 0.12, 0.5, 0.5)  # what shows between organs
VESSEL_RGB = np.array([0.40, 0.04, 0.12], np.float32)


def sample_palette(rng: np.random.Generator, bias: dict[str, float]) -> dict[str, float]:
    """Per-video material mix: the layout's bias times a random Dirichlet draw."""
    names = list(MATERIALS)
    draw = rng.dirichlet(np.ones(len(names)) * 2.0)
    weights = {n: bias.get(n, 1.0) * d for n, d in zip(names, draw)}
    total = sum(weights.values())
    return {n: w / total for n, w in weights.items()}


def _organ_fields(rng, low_shape, unit, cells):
    """Wobbly elliptic domes (one per organ); > 0 inside the organ.

    Sizes are in frame heights (``unit`` low-res pixels), so organs look the
    same size on screen whatever the map's extent.
    """
    h, w = low_shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32) / unit
    n_blobs = max(2, int(round(h * w / unit ** 2 * rng.uniform(0.8, 1.3))))
    fields = []
    for _ in range(n_blobs):
        cx, cy = rng.uniform(-0.2, w / unit + 0.2), rng.uniform(-0.2, h / unit + 0.2)
        a, b = rng.uniform(0.45, 1.4), rng.uniform(0.4, 0.95)
        angle = rng.uniform(0, np.pi)
        dx, dy = xx - cx, yy - cy
        u = (dx * np.cos(angle) + dy * np.sin(angle)) / a
        v = (-dx * np.sin(angle) + dy * np.cos(angle)) / b
        fields.append(1.0 - (u * u + v * v) + 0.3 * fbm(rng, low_shape, cells(1.0), octaves=3))
    return np.stack(fields)


def _draw_vessels(rng, shape, count, frame_height):
    """Branching vessel trees as a float mask in [0, 1] (1 = vessel centre)."""
    mask = np.zeros(shape, np.uint8)
    h, w = shape
    scale = frame_height / 480.0

    def branch(x, y, angle, width, length, depth):
        points = [(x, y)]
        step = max(2.0, 6.0 * scale)
        for _ in range(int(length / step)):
            angle += rng.normal(0, 0.18)
            x += step * np.cos(angle)
            y += step * np.sin(angle)
            points.append((x, y))
        pts = np.round(np.array(points) * 4).astype(np.int32)  # 2 fractional bits
        shade = int(255 * min(1.0, 0.35 + 0.3 * width))
        cv2.polylines(mask, [pts], False, shade, max(1, int(round(width))), cv2.LINE_AA, shift=2)
        if depth > 0 and width > 0.6:
            for sign in (-1, 1):
                if rng.random() < 0.85:
                    branch(x, y, angle + sign * rng.uniform(0.3, 0.8), width * 0.68,
                           length * rng.uniform(0.55, 0.85), depth - 1)

    for _ in range(count):
        branch(rng.uniform(0, w), rng.uniform(0, h), rng.uniform(0, 2 * np.pi),
               rng.uniform(2.0, 4.5) * scale, rng.uniform(0.3, 0.65) * frame_height, 4)
    mask = cv2.GaussianBlur(mask, (0, 0), 0.6 + 0.4 * scale)
    return mask.astype(np.float32) / 255.0


def build_tissue_map(rng: np.random.Generator, shape: tuple[int, int],
                     palette: dict[str, float], frame_height: int) -> np.ndarray:
    """Render the tissue map, uint8 BGR of ``shape`` (h, w).

    Every feature size is given per frame height, so the tissue looks the same
    on screen at any resolution and whatever the map's extent.
    """
    h, w = shape
    low = (max(8, h // 4), max(8, w // 4))
    scale = frame_height / 480.0
    cells = lambda per_frame_height: per_frame_height * max(h, w) / frame_height
    names = list(MATERIALS)
    fields = _organ_fields(rng, low, frame_height / 4, cells)
    n_blobs = len(fields)
    kinds = rng.choice(len(names), size=n_blobs, p=[palette[n] for n in names])

    # Soft organ membership, with the deep background where no organ is.
    sharp = 10.0
    logits = np.concatenate([sharp * fields, np.full((1, *low), -sharp * 0.2, np.float32)])
    logits -= logits.max(0, keepdims=True)
    member = np.exp(logits)
    member /= member.sum(0, keepdims=True)
    height = np.log(np.exp(sharp * fields).sum(0) + np.exp(-sharp * 0.2)) / sharp

    # Coaxial light: surfaces facing the lens are bright, creases and depth dark.
    gy, gx = np.gradient(0.24 * height, 4.0 / frame_height)  # slopes per frame height
    facing = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    depth = smoothstep(height, -0.5, 0.9)
    shade_low = (0.35 + 0.65 * facing ** 2) * (0.45 + 0.55 * depth)

    # Per-pixel material properties, mixed by membership (low resolution).
    props = np.zeros((6, *low), np.float32)  # r, g, b, texture, gloss, vessels
    table = [MATERIALS[names[k]] for k in kinds] + [DEEP]
    for i, (rgb, tex, gloss, vess) in enumerate(table):
        props += member[i] * np.array([*rgb, tex, gloss, vess], np.float32)[:, None, None]
    props[:3] *= 1.0 + 0.06 * fbm(rng, low, cells(1.3), octaves=3)
    wet = smoothstep(fbm(rng, low, cells(1.6), octaves=2), -0.3, 1.2)
    spot_gain = props[4] * facing ** 4 * wet
    sheen = props[4] * 0.18 * facing ** 40
    up = lambda a: cv2.resize(a, (w, h), interpolation=cv2.INTER_CUBIC)
    albedo = up(cv2.merge([props[0], props[1], props[2]]))
    texture_amp, vessel_amount = up(props[3]), up(props[5])
    shade = up(shade_low)

    # Multi-scale surface texture: fat lobules (with reddish borders), fibres, mottling.
    lobules = smoothstep(np.abs(fbm(rng, shape, cells(4.5), octaves=2)), 0.0, 0.5)
    texture = (0.6 * (lobules - 0.6) + 0.4 * fbm(rng, shape, cells(13), octaves=3, stretch=4.0)
               + 0.5 * fbm(rng, shape, cells(14.5), octaves=2))
    border = 3.0 * (1.0 - lobules) * texture_amp
    albedo *= (1.0 + texture_amp * texture)[..., None]
    albedo *= 1.0 - border[..., None] * np.array([0.05, 0.35, 0.5], np.float32)

    n_vessels = int(round(h * w / frame_height ** 2 * rng.uniform(2.3, 4.0)))
    vessels = _draw_vessels(rng, shape, n_vessels, frame_height) * vessel_amount
    albedo += (VESSEL_RGB - albedo) * (0.75 * vessels)[..., None]
    shade *= 1.0 - 0.25 * vessels  # vessels sit in slight grooves

    # Light bounced off the red cavity walls makes shadows redder, not greyer.
    shadow = (1.0 - shade)[..., None]
    rgb = albedo * shade[..., None] * (1.0 - shadow * np.array([0.0, 0.35, 0.45], np.float32))

    # Wet highlights: tiny spots on micro-bumps plus a broad sheen on domes.
    spots = smoothstep(fbm(rng, shape, cells(22), octaves=2), 2.2, 3.0) * up(spot_gain)
    spots += 0.5 * cv2.GaussianBlur(spots, (0, 0), 2.5 * scale)  # glare halo
    specular = 1.6 * spots + up(sheen)
    rgb += specular[..., None] * np.array([1.0, 0.97, 0.95], np.float32)

    return np.clip(rgb[..., ::-1] * 255.0, 0, 255).astype(np.uint8)

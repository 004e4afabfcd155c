"""The five anomaly effects, each a span of frames with onset and offset ramps.

An effect's strength follows an envelope that is already non-zero on the span's
first labelled frame and back to zero just after its last, so the label covers
exactly the frames where the effect is present. ``intensity`` scales how strong
the effect gets (1.0 is the realistic, subtle default).

Bleeding edits the tissue map (so it moves and deforms with the tissue); the
others are composited onto the rendered frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .noise import fbm, smoothstep


@dataclass(frozen=True)
class Span:
    type: str
    start: int  # first anomalous frame (inclusive)
    end: int    # last anomalous frame (inclusive)


def envelope(i: int, start: int, end: int, ramp_in: int, ramp_out: int) -> float:
    """Strength in (0, 1] inside [start, end], 0 outside."""
    if i < start or i > end:
        return 0.0
    rise = (i - start + 1) / (ramp_in + 1)
    fall = (end - i + 1) / (ramp_out + 1)
    return float(smoothstep(min(rise, fall, 1.0)) * 0.98 + 0.02)


class Effect:
    """One anomaly span; subclasses override the stage they act on."""

    def __init__(self, span: Span, rng: np.random.Generator, scene, intensity: float):
        self.span, self.rng, self.intensity = span, rng, intensity
        length = span.end - span.start + 1
        self.ramp = int(np.clip(0.3 * length, 2, 2 * scene.fps))
        self.w, self.h = scene.frame_size
        self.scale = self.h / 480.0

    def strength(self, i: int) -> float:
        return envelope(i, self.span.start, self.span.end, self.ramp, self.ramp)

    def edit_tissue(self, work_map: np.ndarray, base_map: np.ndarray, i: int) -> None:
        """Change the tissue map before the camera looks at it (default: nothing)."""

    def zoom_factor(self, i: int) -> float:
        return 1.0

    def hides_tools(self, i: int) -> bool:
        return False

    def composite(self, frame: np.ndarray, i: int) -> np.ndarray:
        return frame


def _lerp_to(frame: np.ndarray, colour: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """frame·(1−α) + colour·α for uint8 images and a float32 [h, w] α."""
    alpha = np.ascontiguousarray(alpha, np.float32)
    return cv2.blendLinear(frame, colour, 1.0 - alpha, alpha)


class Bleeding(Effect):
    """Dark glossy blood spreading from a source on the tissue, running downhill."""

    def __init__(self, span, rng, scene, intensity):
        super().__init__(span, rng, scene, intensity)
        cam = scene.camera
        # A source that stays well inside the view for the whole span.
        best, best_margin = None, -np.inf
        for _ in range(24):
            p = np.array([scene.optics.centre], np.float32) + rng.uniform(-1, 1, (1, 2)) * [
                0.35 * scene.optics.radius, 0.3 * self.h]
            src = cam.to_map(span.start, p)
            seen = np.stack([cam.to_frame(i, src)[0] for i in range(span.start, span.end + 1, 5)])
            margin = -np.max(np.hypot(*(seen - scene.optics.centre).T) / scene.optics.radius)
            if margin > best_margin:
                best, best_margin = src[0], margin
        self.radius = 0.13 * self.h * intensity / float(cam.zoom[span.start])  # map pixels
        flow = rng.uniform(0, 2 * np.pi)
        half = int(self.radius * 2.6) + 4
        cx, cy = np.round(best).astype(int)
        mh, mw = scene.base_map.shape[:2]
        self.box = (max(0, cy - half), min(mh, cy + half), max(0, cx - half), min(mw, cx + half))
        y0, y1, x0, x1 = self.box
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
        dx, dy = xx - best[0], yy - best[1]
        along = dx * np.cos(flow) + dy * np.sin(flow)
        across = -dx * np.sin(flow) + dy * np.cos(flow)
        along = np.where(along > 0, along / (1 + 1.3 * smoothstep(along, 0, self.radius)), along)
        shape = (y1 - y0, x1 - x0)
        self.distance = np.hypot(along, across) * (1 + 0.15 * fbm(rng, shape, 3, octaves=3))
        self.gloss = smoothstep(fbm(rng, shape, 30 / self.scale, octaves=2), 2.2, 3.2)
        self.edge = 1.2 * self.scale

    def edit_tissue(self, work_map, base_map, i):
        y0, y1, x0, x1 = self.box
        s = self.span
        if i == s.end + 1:
            work_map[y0:y1, x0:x1] = base_map[y0:y1, x0:x1]
        if not s.start <= i <= s.end:
            return
        length = s.end - s.start + 1
        growth = float(smoothstep((i - s.start + 1) / (0.75 * length))) ** 0.8
        radius = self.radius * (0.05 + 0.95 * growth) + 1.0
        fade = envelope(i, s.start, s.end, 1, self.ramp)  # suction clears it at the end
        cover = smoothstep(radius - self.distance, -self.edge, self.edge)
        depth = np.clip(1 - self.distance / radius, 0, 1)
        # Thin at the rim (translucent, brighter red), thick and near-black at the core.
        alpha = cover * (0.5 + 0.45 * np.sqrt(depth)) * fade
        thin, thick = np.array([22, 16, 150], np.float32), np.array([4, 3, 45], np.float32)
        blood = thin + (thick - thin) * np.sqrt(depth)[..., None]  # BGR
        blood += (255 * 0.9 * self.gloss * cover)[..., None]  # wet glints on the pool
        blood = np.clip(blood, 0, 255).astype(np.uint8)
        work_map[y0:y1, x0:x1] = _lerp_to(base_map[y0:y1, x0:x1], blood, alpha)


class Smoke(Effect):
    """Cautery smoke: a drifting multi-octave haze composited toward white."""

    def __init__(self, span, rng, scene, intensity):
        super().__init__(span, rng, scene, intensity)
        self.low = (max(8, self.h // 4), max(8, self.w // 4))
        lh, lw = self.low
        self.field = fbm(rng, (lh * 2, lw * 2), 3, octaves=4, persistence=0.55)
        self.detail = fbm(rng, (lh * 2, lw * 2), 8, octaves=3)
        self.velocity = rng.uniform([-0.3, -0.8], [0.3, -0.3]) * lh / scene.fps  # rises
        self.source = np.array(scene.optics.centre) / 4 + rng.normal(0, 0.12, 2) * [lw, lh]
        self.alpha_max = min(0.95, 0.5 * intensity)
        self.colour = np.empty((self.h, self.w, 3), np.uint8)
        self.colour[:] = (210, 218, 224)  # BGR, warm white
        self.yy, self.xx = np.mgrid[0:lh, 0:lw].astype(np.float32)

    def composite(self, frame, i):
        e = self.strength(i)
        if e <= 0:
            return frame
        lh, lw = self.low
        t = i - self.span.start
        oy, ox = (np.array([lh, lw]) / 2 + self.velocity[::-1] * t).astype(int) % [lh, lw]
        billows = smoothstep(0.5 + 0.35 * self.field[oy:oy + lh, ox:ox + lw]
                             + 0.2 * self.detail[(oy * 2) % lh:(oy * 2) % lh + lh, ox:ox + lw], 0.1, 1.0)
        spread = (0.25 + 0.45 * e) * lw
        sx, sy = self.source + self.velocity * t * 0.5
        plume = np.exp(-((self.xx - sx) ** 2 + (self.yy - sy) ** 2) / (2 * spread ** 2))
        # A veil that fills the cavity, thicker in billows and near the source.
        alpha = self.alpha_max * e * (0.45 + 0.55 * billows) * (0.5 + 0.5 * plume)
        alpha = cv2.resize(alpha, (self.w, self.h), interpolation=cv2.INTER_LINEAR)
        return _lerp_to(frame, self.colour, alpha)


CAMERA_OUT_PULL_BACK = 0.3  # how far the view zooms out while leaving the cavity


class CameraOut(Effect):
    """The scope is pulled back into the trocar: dark tube interior, motion blur."""

    def __init__(self, span, rng, scene, intensity):
        super().__init__(span, rng, scene, intensity)
        self.ramp = int(np.clip(0.2 * (span.end - span.start + 1), 2, 0.6 * scene.fps))
        self.depth = min(1.0, 0.55 + 0.45 * intensity)
        lh, lw = max(8, self.h // 2), max(8, self.w // 2)
        yy, xx = np.mgrid[0:lh, 0:lw].astype(np.float32)
        cx, cy = lw * rng.uniform(0.4, 0.6), lh * rng.uniform(0.4, 0.6)
        rho = np.hypot(xx - cx, yy - cy) / (0.5 * lh)
        walls = 0.08 + 0.35 * smoothstep(rho, 0.2, 1.4)             # near walls are lit
        ribs = 0.03 * np.sin(rho * rng.uniform(14, 22)) * smoothstep(rho, 0.3, 0.8)
        ring = 0.5 * np.exp(-((rho - rng.uniform(0.75, 1.0)) / 0.06) ** 2)  # lip reflection
        grain = 0.05 * fbm(rng, (lh, lw), 10, octaves=3)
        luma = np.clip(walls + ribs + ring + grain, 0, 1)
        tint = np.array([0.78, 0.85, 1.0], np.float32) * rng.uniform(0.9, 1.1, 3)  # brownish grey
        self.tube = np.clip(luma[..., None] * tint * 170, 0, 255).astype(np.uint8)
        self.blur_axis = int(rng.integers(2))

    def zoom_factor(self, i):
        return 1.0 - CAMERA_OUT_PULL_BACK * self.strength(i)

    def hides_tools(self, i):
        return self.strength(i) * self.depth > 0.5

    def composite(self, frame, i):
        e = self.strength(i)
        if e <= 0:
            return frame
        tube = cv2.resize(self.tube, (self.w, self.h), interpolation=cv2.INTER_LINEAR)
        out = cv2.addWeighted(frame, 1 - e * self.depth, tube, e * self.depth, 0)
        speed = abs(e - self.strength(i - 1))  # fast while moving in or out
        k = int(min(60, 1 + 250 * speed * self.scale + 3 * e * self.scale))
        if k > 1:
            out = cv2.blur(out, (k, 1) if self.blur_axis else (1, k))
        return out


class BlockedView(Effect):
    """Something close to the lens (tissue flap, gauze, a shaft) covers the view."""

    KINDS = ("flap", "gauze", "shaft")

    def __init__(self, span, rng, scene, intensity):
        super().__init__(span, rng, scene, intensity)
        self.cover_max = float(np.clip(0.45 + 0.3 * intensity, 0.2, 0.97))
        self.low = (max(8, self.h // 4), max(8, self.w // 4))
        lh, lw = self.low
        angle = rng.uniform(0, 2 * np.pi)
        yy, xx = np.mgrid[0:lh, 0:lw].astype(np.float32)
        u = ((xx - lw / 2) * np.cos(angle) + (yy - lh / 2) * np.sin(angle)) / (lw / 2)
        self.coord = u + 0.25 * fbm(rng, self.low, 2, octaves=2)  # wavy edge
        self.sorted_coord = np.sort(self.coord.ravel())
        kind = self.KINDS[rng.integers(len(self.KINDS))]
        if kind == "flap":  # overexposed wet tissue right at the lens
            base = np.array([120, 140, 235], np.float32)
            tex = 1 + 0.12 * fbm(rng, self.low, 3, octaves=3)
        elif kind == "gauze":
            base = np.array([228, 236, 242], np.float32)
            stain = smoothstep(fbm(rng, self.low, 3, octaves=2), 0.6, 1.6)[..., None]
            tex = 1 + 0.06 * fbm(rng, self.low, 12, octaves=2, stretch=3.0)
            base = base * (1 - stain) + np.array([60, 60, 170], np.float32) * stain
        else:  # a shaft across the lens: metallic band, lit along its length
            base = np.array([95, 95, 105], np.float32)
            tex = 1 + 0.8 * np.exp(-((self.coord - rng.uniform(0.2, 0.8)) / 0.15) ** 2)
        colour = np.clip(base * np.asarray(tex, np.float32)[..., None], 0, 255)
        colour = cv2.GaussianBlur(colour, (0, 0), 2.0)  # far out of focus
        self.colour = cv2.resize(colour, (self.w, self.h),
                                 interpolation=cv2.INTER_LINEAR).astype(np.uint8)
        self.softness = 0.12

    def composite(self, frame, i):
        e = self.strength(i)
        if e <= 0:
            return frame
        cover = e * self.cover_max
        threshold = self.sorted_coord[int((1 - cover) * (len(self.sorted_coord) - 1))]
        alpha = smoothstep(self.coord, threshold - self.softness, threshold + self.softness)
        alpha = cv2.resize(alpha * min(1.0, 4 * e), (self.w, self.h), interpolation=cv2.INTER_LINEAR)
        return _lerp_to(frame, self.colour, alpha)


class Defocus(Effect):
    """The lens loses focus: Gaussian blur whose sigma ramps up and back down."""

    def __init__(self, span, rng, scene, intensity):
        super().__init__(span, rng, scene, intensity)
        self.sigma_max = 3.0 * intensity * self.scale

    def composite(self, frame, i):
        sigma = self.strength(i) * self.sigma_max
        return cv2.GaussianBlur(frame, (0, 0), sigma) if sigma > 0.05 else frame


EFFECTS = {"bleeding": Bleeding, "smoke": Smoke, "camera_out": CameraOut,
           "blocked_view": BlockedView, "defocus": Defocus}
# Order of compositing: scene-level haze first, the lens last.
COMPOSITE_ORDER = ("bleeding", "smoke", "blocked_view", "camera_out", "defocus")

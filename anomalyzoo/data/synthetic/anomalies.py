"""The six anomaly effects, each a span of frames with onset and offset ramps.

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

from .noise import fbm, smooth_signal, smoothstep
from .photos import photo_view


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
        # How far the pool spreads, drawn per event: real bleeding ranges from a small ooze to
        # a pool over a sizeable part of the view within seconds (../FIELD.md). Log-uniform
        # reach: at its peak it covers 3-44 % of the visible disk (median 11 % over 16 events,
        # benchmarks/bleeding_extent.py); version 2's one reach, 0.13, covered 1-7 % (median 3 %).
        reach = float(np.exp(rng.uniform(np.log(0.12), np.log(0.48))))
        self.radius = reach * self.h * intensity / float(cam.zoom[span.start])  # map pixels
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
        # Thin at the rim (translucent, brighter red), thick and near-black at the core;
        # pooled blood a few millimetres deep hides the tissue under it, so the pool is
        # opaque past its outer quarter (version 2 stayed see-through up to the core).
        alpha = cover * (0.5 + 0.48 * smoothstep(depth, 0.0, 0.25)) * fade
        thin, thick = np.array([22, 16, 150], np.float32), np.array([4, 3, 45], np.float32)
        blood = thin + (thick - thin) * np.sqrt(depth)[..., None]  # BGR
        blood += (255 * 0.9 * self.gloss * cover)[..., None]  # wet glints on the pool
        blood = np.clip(blood, 0, 255).astype(np.uint8)
        work_map[y0:y1, x0:x1] = _lerp_to(base_map[y0:y1, x0:x1], blood, alpha)


class Smoke(Effect):
    """Cautery haze: a smooth, low-contrast veil of scattered light, plus a local whiter plume.

    Smoke attenuates the light from the tissue behind it and scatters the scope's light
    back at the lens: out = scene·(1 − α) + airlight·α. Inside the closed, red-lit cavity
    the scattered light carries the colour of the tissue around it, so the airlight is
    the scene's own colour blurred over a large area, lifted only a little toward a warm
    grey: the view loses contrast, saturation and (by forward scattering, a blur) detail,
    and brightens mildly. The veil itself is smooth; only the plume near the cautery
    source is denser and whiter.
    """

    LIFT = 0.25  # how far the airlight moves from the scene's colour toward the warm grey

    def __init__(self, span, rng, scene, intensity):
        super().__init__(span, rng, scene, intensity)
        self.low = (max(8, self.h // 8), max(8, self.w // 8))
        lh, lw = self.low
        self.field = fbm(rng, (lh * 2, lw * 2), 1.5, octaves=2)  # the veil thickens slowly
        self.velocity = rng.uniform([-0.15, -0.4], [0.15, -0.15]) * lh / scene.fps  # rises
        self.source = np.array(scene.optics.centre) / 8 + rng.normal(0, 0.15, 2) * [lw, lh]
        self.veil_max = min(0.9, 0.45 * intensity)
        self.plume_max = min(0.95, 0.4 * intensity)
        self.plume_size = rng.uniform(0.1, 0.2) * lw
        self.blur = 2.5 * self.scale  # forward scattering at full strength, px
        self.grey = np.array([190, 196, 212], np.float32) * rng.uniform(0.95, 1.05)  # BGR
        self.white = np.array([222, 226, 232], np.float32)
        self.yy, self.xx = np.mgrid[0:lh, 0:lw].astype(np.float32)

    def composite(self, frame, i):
        e = self.strength(i)
        if e <= 0:
            return frame
        lh, lw = self.low
        t = i - self.span.start
        oy, ox = (np.array([lh, lw]) / 2 + self.velocity[::-1] * t).astype(int) % [lh, lw]
        veil = self.veil_max * e * np.clip(1.0 + 0.2 * self.field[oy:oy + lh, ox:ox + lw], 0.5, 1.5)
        sx, sy = self.source + self.velocity * t
        size = self.plume_size * (0.6 + 0.8 * e)
        plume = self.plume_max * e * np.exp(-((self.xx - sx) ** 2 + (self.yy - sy) ** 2)
                                            / (2 * size ** 2))
        up = lambda a: cv2.resize(a, (self.w, self.h), interpolation=cv2.INTER_LINEAR)
        alpha = up(np.clip(veil + plume * (1 - veil), 0, 0.97))[..., None]
        whiteness = up(plume / (veil + plume + 1e-6))[..., None]
        # The scene's colour over about a fifth of the view, computed small.
        small = cv2.resize(frame, (lw, lh), interpolation=cv2.INTER_AREA)
        ambient = up(cv2.GaussianBlur(small.astype(np.float32), (0, 0), 0.1 * lw + 1))
        airlight = ambient + (self.grey - ambient) * self.LIFT
        airlight += (self.white - airlight) * whiteness
        sigma = self.blur * e
        seen = cv2.GaussianBlur(frame, (0, 0), sigma) if sigma > 0.3 else frame
        out = seen.astype(np.float32) * (1 - alpha) + airlight * alpha
        return np.clip(out, 0, 255).astype(np.uint8)


CAMERA_OUT_PULL_BACK = 0.3  # how far the view zooms out while leaving the cavity


class CameraOut(Effect):
    """The scope leaves the body through its trocar and looks at the operating room.

    On the way out and back in the view passes the trocar tube (a dark centre inside a
    bright lip ring, motion-blurred); in between it shows the outside: surgical drapes
    with folds, a gloved hand, tubing, a bright lamp reflection, a printed label.
    A short event may never get past the tube.
    """

    steady_blur = 3.0    # a hand-held scope on its way out keeps moving
    transit_share, transit_s = 0.25, 0.8  # frames inside the tube: a share of the span, capped

    def __init__(self, span, rng, scene, intensity):
        super().__init__(span, rng, scene, intensity)
        length = span.end - span.start + 1
        self.fps = scene.fps
        self.ramp = int(np.clip(0.2 * length, 2, 0.6 * scene.fps))
        self.transit = int(np.clip(self.transit_share * length, 2, self.transit_s * scene.fps))
        self.depth = min(1.0, 0.55 + 0.45 * intensity)
        self.tube = _trocar_tube(rng, self.w, self.h)
        self.outside = self.outside_view(rng, scene, length)
        self.blur_axis = int(rng.integers(2))

    def outside_view(self, rng: np.random.Generator, scene, length: int) -> np.ndarray:
        """The operating room, larger than the frame; sets how the view pans over it."""
        outside = _operating_room(rng, (int(1.4 * self.h), int(1.4 * self.w)), self.scale)
        pan = rng.uniform(-1, 1, 2) * [0.35 * self.w, 0.35 * self.h] / max(1, length)
        self.offset = lambda t: pan * t
        return outside

    def outside_strength(self, i: int) -> float:
        s = self.span
        return envelope(i, s.start + self.transit, s.end - self.transit, self.ramp, self.ramp)

    def zoom_factor(self, i):
        return 1.0 - CAMERA_OUT_PULL_BACK * self.strength(i)

    def hides_tools(self, i):
        return self.strength(i) * self.depth > 0.5

    def composite(self, frame, i):
        e = self.strength(i)
        if e <= 0:
            return frame
        out = cv2.addWeighted(frame, 1 - e * self.depth, self.tube, e * self.depth, 0)
        o = self.outside_strength(i) * self.depth
        if o > 0:
            t = i - self.span.start
            oh, ow = self.outside.shape[:2]
            dx, dy = self.offset(t)
            x0 = int(np.clip((ow - self.w) / 2 + dx, 0, ow - self.w))
            y0 = int(np.clip((oh - self.h) / 2 + dy, 0, oh - self.h))
            view = self.outside[y0:y0 + self.h, x0:x0 + self.w]
            out = cv2.addWeighted(out, 1 - o, view, o, 0)
        # motion blur follows the speed per second, not per frame: a lower frame rate takes
        # bigger steps per frame but the sensor's exposure time stays the same
        speed = abs(e - self.strength(i - 1)) + abs(o - self.outside_strength(i - 1) * self.depth)
        speed *= 25.0 / self.fps
        k = int(min(60, 1 + 250 * speed * self.scale + self.steady_blur * e * self.scale))
        if k > 1:
            out = cv2.blur(out, (k, 1) if self.blur_axis else (1, k))
        return out


class OutOfBody(CameraOut):
    """The scope is out of the body and held still: the room, in focus.

    Real out-of-body footage (the scope resting while its lens is cleaned, before insertion,
    a recorded talk cutting to the room) is mostly sharp: people, walls, tables, screens and
    text. It keeps or adds fine structure, unlike camera_out's blurred pull-back, so a score
    that only sees lost detail has a blind spot here. The view is composed of photographs
    (photos.py), because a drawn room lacks the fine texture of a real one. The trocar is
    passed quickly at both ends; in between the view only drifts a little with the hand
    holding the scope.
    """

    steady_blur = 0.0
    transit_share, transit_s = 0.15, 0.4

    def outside_view(self, rng, scene, length):
        margin = max(2, int(0.06 * self.w))
        room = photo_view(rng, (self.h + 2 * margin, self.w + 2 * margin))
        # the room is lit by the ceiling lamps, not the scope: often brighter than tissue,
        # with highlights clipping; partial auto-exposure only half corrects it
        exposure = rng.uniform(0.85, 1.25)
        room = np.clip(room.astype(np.float32) * exposure, 0, 255).astype(np.uint8)
        drift = margin * np.stack([smooth_signal(rng, max(2, length), scene.fps, (0.03, 0.25))
                                   for _ in range(2)], 1)
        self.offset = lambda t: np.round(drift[min(t, len(drift) - 1)])  # whole pixels: no resampling blur
        return room


def _trocar_tube(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """The inside of the trocar: a dark centre, lit near walls, ribs and a bright lip ring."""
    lh, lw = max(8, h // 2), max(8, w // 2)
    yy, xx = np.mgrid[0:lh, 0:lw].astype(np.float32)
    cx, cy = lw * rng.uniform(0.4, 0.6), lh * rng.uniform(0.4, 0.6)
    rho = np.hypot(xx - cx, yy - cy) / (0.5 * lh)
    walls = 0.08 + 0.35 * smoothstep(rho, 0.2, 1.4)             # near walls are lit
    ribs = 0.03 * np.sin(rho * rng.uniform(14, 22)) * smoothstep(rho, 0.3, 0.8)
    ring = 0.5 * np.exp(-((rho - rng.uniform(0.75, 1.0)) / 0.06) ** 2)  # lip reflection
    grain = 0.05 * fbm(rng, (lh, lw), 10, octaves=3)
    luma = np.clip(walls + ribs + ring + grain, 0, 1)
    tint = np.array([0.78, 0.85, 1.0], np.float32) * rng.uniform(0.9, 1.1, 3)  # brownish grey
    return cv2.resize(np.clip(luma[..., None] * tint * 170, 0, 255).astype(np.uint8),
                      (w, h), interpolation=cv2.INTER_LINEAR)


def _operating_room(rng: np.random.Generator, shape: tuple[int, int], scale: float) -> np.ndarray:
    """What a scope pulled out of the patient sees: drapes, a glove, tubing, a lamp, a label."""
    h, w = shape
    drape = np.array([[150, 120, 40], [120, 130, 60], [170, 150, 110]], np.float32)[rng.integers(3)]
    folds = fbm(rng, shape, 2.5, octaves=3, stretch=2.5)
    img = drape * (0.85 + 0.18 * folds)[..., None] * rng.uniform(0.9, 1.1, 3).astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    # a gloved hand or a bright gown, out of focus
    gx, gy = rng.uniform(0.2, 0.8) * w, rng.uniform(0.2, 0.8) * h
    ga, gb, angle = rng.uniform(0.15, 0.3) * w, rng.uniform(0.1, 0.2) * h, rng.uniform(0, np.pi)
    u = ((xx - gx) * np.cos(angle) + (yy - gy) * np.sin(angle)) / ga
    v = (-(xx - gx) * np.sin(angle) + (yy - gy) * np.cos(angle)) / gb
    glove = smoothstep(1.0 - (u * u + v * v) + 0.2 * fbm(rng, shape, 3, octaves=2), 0.0, 0.25)
    glove_colour = np.array([[185, 205, 225], [120, 170, 190], [215, 220, 222]], np.float32)[rng.integers(3)]
    img += (glove_colour * (0.9 + 0.1 * folds[..., None]) - img) * glove[..., None]
    # tubing: a translucent bright curve
    t = np.linspace(0, 1, 40)
    x = w * (rng.uniform(-0.1, 0.3) + rng.uniform(0.6, 1.0) * t)
    y = h * (rng.uniform(0.2, 0.8) + 0.25 * np.sin(t * rng.uniform(2, 5) + rng.uniform(0, 6)))
    tube = np.zeros(shape, np.uint8)
    cv2.polylines(tube, [np.stack([x, y], 1).astype(np.int32)], False, 255,
                  max(2, int(0.04 * h)), cv2.LINE_AA)
    tube_mask = cv2.GaussianBlur(tube, (0, 0), 1.5 * scale + 0.5).astype(np.float32)[..., None] / 255
    img += (np.array([225, 230, 232], np.float32) - img) * 0.7 * tube_mask
    # a printed label: dark text on white
    label = np.full((max(8, int(0.12 * h)), max(16, int(0.3 * w)), 3), 235, np.uint8)
    cv2.putText(label, "".join(rng.choice(list("ABCDEFGHKLMNPRSTUVXZ0123456789"), 6)),
                (2, int(0.75 * label.shape[0])), cv2.FONT_HERSHEY_SIMPLEX,
                label.shape[0] / 30.0, (30, 30, 30), max(1, int(label.shape[0] / 12)), cv2.LINE_AA)
    ly, lx = int(rng.uniform(0.1, 0.8) * (h - label.shape[0])), int(rng.uniform(0.1, 0.8) * (w - label.shape[1]))
    img[ly:ly + label.shape[0], lx:lx + label.shape[1]] = label
    # the operating lamp's reflection: a saturated white spot with a halo
    lx, ly = rng.uniform(0.1, 0.9) * w, rng.uniform(0.1, 0.9) * h
    r = np.hypot(xx - lx, yy - ly) / (0.08 * h)
    img += 255 * (np.exp(-r ** 2) + 0.25 * np.exp(-r / 3))[..., None]
    img = cv2.GaussianBlur(img, (0, 0), 1.2 * scale + 0.3)  # a scope focused on the near field
    return np.clip(img, 0, 255).astype(np.uint8)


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
           "out_of_body": OutOfBody, "blocked_view": BlockedView, "defocus": Defocus}
# Order of compositing: scene-level haze first, the lens last.
COMPOSITE_ORDER = ("bleeding", "smoke", "blocked_view", "camera_out", "out_of_body", "defocus")
# The effects that pull the scope back out of the cavity (the tissue map must cover it).
PULLS_BACK = ("camera_out", "out_of_body")

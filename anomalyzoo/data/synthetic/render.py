"""One video's scene: tissue, camera, instruments, optics, anomalies -> frames.

Everything random is drawn from the video's own seed when the scene is built,
so frames are a pure function of (seed, style, size, spans, intensity).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import cv2
import numpy as np

from .anomalies import CAMERA_OUT_PULL_BACK, COMPOSITE_ORDER, EFFECTS, PULLS_BACK, Span
from .camera import CameraPath
from .instruments import draw_tool, plan_tracks
from .optics import AutoExposure, Optics
from .tissue import build_tissue_map, sample_palette
from .workflow import phase_steps, robotic_steps, split_phases


@dataclass(frozen=True)
class Style:
    """What distinguishes the two datasets' look."""
    robotic: bool                      # da Vinci tools, no phase labels
    radius: tuple[float, float]        # field-stop radius range, in frame widths
    palette_bias: dict[str, float] = field(default_factory=dict)


STYLES = {
    # Cholec80: handheld scope, the circle cuts the image top and bottom.
    "cholec80": Style(robotic=False, radius=(0.45, 0.53)),
    # SARAS (da Vinci prostatectomy): wider field, pinker and less fat.
    "saras": Style(robotic=True, radius=(0.58, 0.66),
                   palette_bias={"fat": 0.5, "liver": 0.4, "gallbladder": 0.2, "muscle": 1.6,
                                 "peritoneum": 1.6}),
}


@dataclass(frozen=True)
class Frame:
    image: np.ndarray        # uint8 BGR
    tools: frozenset[str]    # instruments visible in it


class Scene:
    def __init__(self, seed: tuple[int, ...], style: Style, frame_size: tuple[int, int],
                 fps: float, n_frames: int, spans: list[Span], intensity: float):
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        self.frame_size, self.fps, self.n_frames, self.style = frame_size, fps, n_frames, style
        self.phases = split_phases(rng, n_frames)
        steps = (robotic_steps(rng, n_frames, fps) if style.robotic
                 else phase_steps(rng, self.phases))
        self.tracks = plan_tracks(rng, steps, n_frames, fps, frame_size, style.robotic)
        self.optics = Optics.random(rng, frame_size, style.radius)
        self.camera = CameraPath.random(rng, n_frames, fps, frame_size)
        pull_back = any(s.type in PULLS_BACK for s in spans)
        map_shape = self.camera.fit_map(1.0 - CAMERA_OUT_PULL_BACK if pull_back else 1.0)
        palette = sample_palette(rng, style.palette_bias)
        self.base_map = build_tissue_map(rng, map_shape, palette, frame_size[1])
        self.light = rng.uniform(0.9, 1.1)
        # Each span draws from its own stream, so changing how one effect is rendered
        # leaves every other effect of the video exactly as it was.
        self.effects = sorted(
            (EFFECTS[s.type](s, np.random.default_rng(np.random.SeedSequence((*seed, 1, k))),
                             self, intensity) for k, s in enumerate(spans)),
            key=lambda e: COMPOSITE_ORDER.index(e.span.type))

    def frames(self) -> Iterator[Frame]:
        work_map = self.base_map.copy()
        exposure = AutoExposure(self.optics.target_luma, self.fps)
        w, h = self.frame_size
        for i in range(self.n_frames):
            for effect in self.effects:
                effect.edit_tissue(work_map, self.base_map, i)
            zoom = float(np.prod([e.zoom_factor(i) for e in self.effects]))
            image = cv2.warpAffine(work_map, self.camera.matrix(i, zoom), (w, h),
                                   flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_REPLICATE)
            visible = set()
            for track in self.tracks:
                if track.present[i]:
                    drawn = draw_tool(image, track, i, self.style.robotic)
                    if self.optics.inside(drawn).any():
                        visible.add(track.tool)
            for effect in self.effects:
                image = effect.composite(image, i)
                if effect.hides_tools(i):
                    visible.clear()
            # Closer tissue reflects more of the scope's light.
            light = self.light * float(self.camera.zoom[i] * zoom) ** 0.5
            exposure.update(self.optics.meter(image) * light)
            yield Frame(self.optics.expose(image, exposure.gain * light, i), frozenset(visible))

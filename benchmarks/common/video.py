"""The shared test clip: a cv2-drawn 854x480, 25 fps mp4 (a textured endoscope view with a
slow camera drift and a moving "instrument"), and the same clip at other sizes."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

WIDTH, HEIGHT, FPS = 854, 480, 25.0


def write_test_video(path: Path, n_frames: int) -> None:
    rng = np.random.default_rng(0)
    texture = cv2.resize(rng.integers(0, 255, (120, 214, 3), dtype=np.uint8), (WIDTH * 2, HEIGHT * 2),
                         interpolation=cv2.INTER_CUBIC)
    scope = np.zeros((HEIGHT, WIDTH, 1), np.uint8)  # endoscope view: black outside a circle
    cv2.circle(scope, (WIDTH // 2, HEIGHT // 2), 260, 1, -1)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (WIDTH, HEIGHT))
    for i in range(n_frames):
        x, y = int(200 + 150 * np.sin(i / 40)), int(100 + 80 * np.cos(i / 55))  # slow camera drift
        frame = texture[y:y + HEIGHT, x:x + WIDTH].copy()
        cv2.line(frame, (WIDTH, HEIGHT), (300 + i % 200, 200), (170, 170, 175), 18)  # instrument
        writer.write(frame * scope)
    writer.release()


def write_video(path: Path, frames: int, size: tuple[int, int]) -> Path:
    """The shared 854x480 clip, resized to ``size`` (w, h) when another size is asked for."""
    if size == (WIDTH, HEIGHT):
        write_test_video(path, frames)
        return path
    small = path.with_name(f"clip_{WIDTH}x{HEIGHT}.mp4")
    write_test_video(small, frames)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, size)
    for frame in upscaled(small, size):
        out.write(frame)
    out.release()
    return path


def upscaled(path: Path, size: tuple[int, int]):
    """Each frame of the video at ``path``, resized to ``size`` (w, h) by INTER_CUBIC."""
    cap = cv2.VideoCapture(str(path))
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield cv2.resize(frame, size, interpolation=cv2.INTER_CUBIC)
    finally:
        cap.release()


def video_size(text: str) -> tuple[int, int]:
    """``WxH`` (an argparse type) -> (w, h)."""
    w, h = text.lower().split("x")
    return int(w), int(h)

"""What the stream benchmarks (inference_paths.py, stereo_stream.py) time alike: a
random-weight network as a deployed model, its Predictor on a named path, a reader drained
with nothing scored, the pipeline ceiling and the fused detector's measuring auto."""
from __future__ import annotations

import functools
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig

from anomalyzoo.config import compose
from anomalyzoo.data.clips import ClipBuffer, clip_of
from anomalyzoo.data.preprocess import PREPROCESS_VERSION
from anomalyzoo.deploy.model import DeployedModel
from anomalyzoo.deploy.paths import Artifacts
from anomalyzoo.deploy.predictor import Predictor
from anomalyzoo.hardware import cores
from anomalyzoo.models.zoo import build_network
from anomalyzoo.stream.auto_path import fused_auto_path
from anomalyzoo.stream.source import End, FrameReader

from .measure import probe_cache


@functools.lru_cache(maxsize=None)
def model_config(model: str) -> DictConfig:
    """``model=<model>`` as the command line composes it (plugin models included)."""
    return compose([f"model={model}"]).model


def network(model: str = "resae") -> tuple[torch.nn.Module, int]:
    """The model's network with seed-0 random weights (a FrameScorer's pretrained backbone
    keeps its weights: the speed is the same), and its input size."""
    cfg = model_config(model)
    torch.manual_seed(0)
    return build_network(cfg).eval(), int(cfg.input_size)


def first_frames(video: Path, size: int, n: int):
    reader = FrameReader(video, size, stride=1, realtime=False, queue_size=n + 1)
    reader.start()
    frames = []
    for batch in reader.batches(n):
        if isinstance(batch, End) or len(frames) >= n:
            break
        frames.extend(batch)
    reader.stop()
    return frames[:n]


def bench_model(name: str, net, size: int, work: Path, video: Path, threads: int | None) -> DeployedModel:
    """Random weights as a deployed model (score rmse, a dual band), int8 calibrated on the
    clip's first frames (a temporal model's: its clips of them, data/clips.py)."""
    ring = ClipBuffer(clip_of(net))
    clips = [ring.push(f.image, f.index) for f in first_frames(video, size, 64 + clip_of(net).span)]
    clips = [c for c in clips if c is not None]
    if not clips:
        sys.exit(f"error: the clip has no frame beyond the model's warm-up of "
                 f"{clip_of(net).span}: use a longer --video-frames")
    calib = np.stack(clips)
    return DeployedModel(name, size, 1, {"name": "rmse"}, {"name": "dual", "low": 40.0, "high": 60.0},
                         Artifacts(net, size, calib_images=calib, threads=threads, workdir=work),
                         origin=work, weights_from=work, precision="32-true",
                         preprocess_version=PREPROCESS_VERSION)  # a new run's


def path_predictor(model: DeployedModel, path: str, threads: int | None,
                   net: torch.nn.Module | None = None) -> Predictor:
    """The model's Predictor on ``path`` (DeployedModel.predictor: the stream's entry), on a
    fresh copy of the network when given (channels_last and CUDA convert it in place)."""
    if net is not None:
        model = replace(model, artifacts=replace(model.artifacts, net=net))
    return model.predictor(path, threads)


def drained(reader) -> tuple[float, float]:
    """Start a reader (FrameReader, MultiSource) and read it to its end, nothing scored:
    (frames/s, core-s/frame)."""
    start, cpu, n = time.perf_counter(), time.process_time(), 0
    reader.start()
    for frames in reader.batches(64):
        if isinstance(frames, End):
            break
        n += len(frames)
    return n / (time.perf_counter() - start), (time.process_time() - cpu) / n


def ceiling(decode_fps: float, decode_cs: float, model_cs: float) -> float:
    """The pipeline ceiling: cores / (decode + model core-s/frame), capped by decode alone."""
    return min(decode_fps, cores() / (decode_cs + model_cs))


def fused_auto(model: DeployedModel, threads: int | None, batch: int, shared_cache: bool):
    """stream/auto_path.fused_auto_path as task=stream calls it -> (label, Predictor, record)."""
    with probe_cache(shared_cache):
        return fused_auto_path(model, threads=threads, batch_size=batch)


def auto_choice(record: dict) -> str:
    """Each member's chosen path and what was measured, in one line."""
    return "; ".join(f"member {r['member']} {r['model']}: {r['path']} ({r.get('cache', 'pinned')}; "
                     + ", ".join(f"{p} {ms:.2f}" for p, ms in r["candidates"].items())
                     + " ms/frame)" for r in record["member_paths"])

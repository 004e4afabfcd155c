"""``model=framepred``: future-frame prediction with the paper's residual autoencoder blocks.

Liu et al. (CVPR 2018, "Future frame prediction for anomaly detection") predict frame t
from frames t-k..t-1 and score t by how badly it was predicted: trained on normal video
only, the network learns how normal scenes look *and* move, so an anomaly is both an
unfamiliar picture and an unexpected change. Here the predictor is the paper's encoder and
decoder (models/autoencoder.py, with its additive long skips) whose first convolution takes
the ``length - 1`` past frames of a clip (data/clips.py) stacked on the channel axis, and
whose output is the predicted last frame.

It is a Reconstructor whose "reconstruction" is the prediction: every score compares it
with the clip's last frame (``target``), so rmse, psnr and detail_ratio (the default
detector's score: how much of the frame's detail the prediction lacks) all apply, and
every inference path, the export and int8 run it as they run an autoencoder.
"""
from __future__ import annotations

import torch
from omegaconf import DictConfig

from anomalyzoo.data.clips import CHANNELS, clip_spec
from anomalyzoo.models.autoencoder import Autoencoder, build_parts
from anomalyzoo.registry import MODELS


class FramePredictor(Autoencoder):
    def __init__(self, encoder, decoder, clip):
        super().__init__(encoder, decoder)
        self.clip = clip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Clip ``[B, 3*length, S, S]`` -> the predicted last frame ``[B, 3, S, S]``; only the
        past frames are read."""
        return super().forward(x[:, :-CHANNELS])


@MODELS.register("framepred")
def build_framepred(cfg: DictConfig) -> FramePredictor:
    clip = clip_spec(cfg, default_length=4, min_length=2,
                     why="frame prediction needs at least one past frame")
    return FramePredictor(*build_parts(cfg, in_channels=CHANNELS * (clip.length - 1)), clip)

"""The training configurations the training benchmarks compare, and the plain-torch step
they time, profile or trace (train_throughput.py, train_profile.py, onednn_kernels.py)."""
from __future__ import annotations

import torch
from torch.utils.data import Dataset

from anomalyzoo.config import compose
from anomalyzoo.data.clips import clip_spec
from anomalyzoo.engine import train_auto
from anomalyzoo.engine.build import build_system
from anomalyzoo.losses import build_loss

# (label, Lightning precision, fast.channels_last)
CONFIGS = [("fp32", "32-true", False), ("fp32 channels-last", "32-true", True),
           ("bf16-mixed (channels-last)", "bf16-mixed", True),
           ("bf16-true (channels-last)", "bf16-true", True)]


def input_channels(cfg) -> int:
    """3, or a temporal model's clip of 3 * length channels (data/clips.py)."""
    return clip_spec(cfg.model).channels


class Frames(Dataset):
    """Fixed random frames as the DataModule yields them: {"image": float [C, S, S] in [0, 1]}
    (C = 3, or a clip's 3 * length)."""

    def __init__(self, n: int, size: int, channels: int = 3):
        self.images = torch.rand(n, channels, size, size,
                                 generator=torch.Generator().manual_seed(0))

    def __len__(self):
        return len(self.images)

    def __getitem__(self, i):
        return {"image": self.images[i]}


def config(model: str, precision: str, channels_last: bool):
    return compose([f"model={model}", f"trainer.precision={precision}",
                    f"fast.channels_last={channels_last}", "trainer.accelerator=cpu"])


def plain_step(cfg, channels_last: bool, precision: str | None = None):
    """The plain-torch training step (engine/train_auto.plain_step, as the precision=auto probe
    runs it) over the run's network (seed-0 weights), loss and Adam; ``step(images)`` runs one."""
    torch.manual_seed(0)
    net = build_system(cfg).net  # the same network, same seed, as the framework run
    return train_auto.plain_step(net, build_loss(cfg.loss), float(cfg.model.optim.lr),
                                 precision or str(cfg.trainer.precision), channels_last)

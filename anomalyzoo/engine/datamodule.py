"""LightningDataModule over the data layer's FrameSets (train / calib / test)."""
from __future__ import annotations

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, RandomSampler

from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.hardware import at_most_cores


class EpochShuffle(RandomSampler):
    """A shuffle whose order in epoch ``e`` is a function of ``(seed, e)`` alone.

    A plain shuffle draws its order from the global torch RNG, so it depends on
    everything that drew before it; this one needs no state restored for a resumed run
    to see the orders of an uninterrupted one. Lightning calls ``set_epoch`` before every
    epoch, resumed or not; under DDP it swaps any RandomSampler for its
    DistributedSampler, which is seeded by epoch the same way.
    """

    def __init__(self, data: FrameSet, seed: int):
        super().__init__(data, generator=torch.Generator())
        self.seed = seed
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        # seed and epoch in separate halves of 64 bits: seed 0 epoch 1 is not seed 1 epoch 0
        self.generator.manual_seed(((self.seed & 0xFFFFFFFF) << 32) | (epoch & 0xFFFFFFFF))


def capped_workers(num_workers: int) -> int:
    """``data.num_workers``, at most the cores: each worker is a process that imports torch,
    so a thousand of them spend minutes starting before the first batch, and more workers
    than cores decode no faster."""
    return at_most_cores("data.num_workers", num_workers)


class FrameDataModule(L.LightningDataModule):
    def __init__(self, splits: dict[str, FrameSet], batch_size: int, num_workers: int = 0,
                 seed: int = 0, fit_split: str = "train", val_stride: int = 1):
        super().__init__()
        self.splits, self.fit_split = splits, fit_split
        self.val_stride = val_stride
        self.batch_size, self.num_workers, self.seed = batch_size, capped_workers(num_workers), seed

    def _loader(self, split: str, shuffle: bool, stride: int = 1) -> DataLoader:
        data = self.splits[split]
        if stride > 1:  # every stride-th frame, across all of the split's videos
            data = data.subset(np.arange(len(data)) % stride == 0)
        sampler = EpochShuffle(data, self.seed) if shuffle else None
        return DataLoader(data, batch_size=self.batch_size, sampler=sampler,
                          num_workers=self.num_workers, drop_last=False,
                          persistent_workers=self.num_workers > 0)

    def train_dataloader(self):
        return self._loader(self.fit_split, shuffle=True)

    def val_dataloader(self):
        # Validation uses held-out *normal* calibration frames, never test frames: a diagnostic
        # (best.ckpt follows train/rmse), so every val_stride-th frame is enough
        return self._loader("calib", shuffle=False, stride=self.val_stride)

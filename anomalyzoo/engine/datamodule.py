"""LightningDataModule over the data layer's FrameSets (train / calib / test)."""
from __future__ import annotations

import lightning as L
from torch.utils.data import DataLoader

from anomalyzoo.data.frameset import FrameSet


class FrameDataModule(L.LightningDataModule):
    def __init__(self, splits: dict[str, FrameSet], batch_size: int, num_workers: int = 0,
                 seed: int = 0):
        super().__init__()
        self.splits = splits
        self.batch_size, self.num_workers, self.seed = batch_size, num_workers, seed

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        return DataLoader(self.splits[split], batch_size=self.batch_size, shuffle=shuffle,
                          num_workers=self.num_workers, drop_last=False,
                          persistent_workers=self.num_workers > 0)

    def train_dataloader(self):
        return self._loader("train", shuffle=True)

    def val_dataloader(self):
        # Validation uses held-out *normal* calibration frames, never test frames.
        return self._loader("calib", shuffle=False)

"""The LightningModule: a *system* wrapping an injected network, loss and score.

Method order follows Lightning's style guide. ``forward`` is inference only
(image -> reconstruction); errors for thresholds come from ``score_fn``.
"""
from __future__ import annotations

import lightning as L
import torch
from torch import nn


class ReconstructionSystem(L.LightningModule):
    def __init__(self, net: nn.Module, loss_fn, score_fn, lr: float = 1e-3,
                 weight_decay: float = 0.0, channels_last: bool = False,
                 hparams: dict | None = None):
        super().__init__()
        self.net = net
        self.loss_fn = loss_fn
        self.score_fn = score_fn
        self.lr, self.weight_decay = lr, weight_decay
        self.channels_last = channels_last
        if channels_last:
            self.net = self.net.to(memory_format=torch.channels_last)
        self.save_hyperparameters(hparams or {}, logger=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        return self.net(images)

    def extra_loss(self) -> torch.Tensor | float:
        """Model-specific regulariser (KL for a VAE, entropy for MemAE) from the last forward."""
        fn = getattr(self.net, "extra_loss", None)
        return fn() if fn is not None else 0.0

    def training_step(self, batch, batch_idx):
        x = batch["image"]
        recon = self(x)
        loss = self.loss_fn(recon, x) + self.extra_loss()
        if not torch.isfinite(loss):
            raise FloatingPointError(f"training loss is {loss.item()} at step {self.global_step}")
        n = x.shape[0]
        # sync_dist: under DDP each epoch value is the frame-weighted mean over all
        # ranks, so the monitored value (and best checkpoint) is the same on every
        # rank; a no-op on one device.
        self.log("train/loss", loss, prog_bar=True, on_step=True, on_epoch=True, batch_size=n,
                 sync_dist=True)
        # The paper picks the epoch with the lowest mean reconstruction error
        # over the training samples; ModelCheckpoint monitors this.
        self.log("train/error_mean", self.score_fn(recon.detach(), x).mean(),
                 on_step=False, on_epoch=True, batch_size=n, sync_dist=True)
        return loss

    def validation_step(self, batch, batch_idx):
        x = batch["image"]
        recon = self(x)
        n = x.shape[0]
        self.log("val/loss", self.loss_fn(recon, x), prog_bar=True, batch_size=n, sync_dist=True)
        self.log("val/error_mean", self.score_fn(recon, x).mean(), prog_bar=True, batch_size=n,
                 sync_dist=True)

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.lr, weight_decay=self.weight_decay)

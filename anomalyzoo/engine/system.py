"""The LightningModules: one per model protocol (``models/protocols.py``).

``build.build_system`` picks the system from the network's kind, once; the system
says how to train it, and deploy/predictor.py how to score it:

- ``ReconstructionSystem`` trains a ``Reconstructor`` by gradient on
  loss(reconstruction, input) + its auxiliary losses.
- ``FrameScorerSystem`` fits a ``FrameScorer`` in one Lightning epoch (statistics
  accumulated per batch, the closed-form fit at the epoch's end), so Lightning writes
  its checkpoint like any other run's.

Method order follows Lightning's style guide. ``forward`` is inference only.
"""
from __future__ import annotations

import contextlib

import lightning as L
import torch

from anomalyzoo.data.clips import last_frame
from anomalyzoo.models.focus import reads_focus
from anomalyzoo.models.protocols import FrameScorer, Reconstructor
from anomalyzoo.scores import rmse_score


class Diverged(FloatingPointError):
    """The training loss stopped being a finite number; the fit (engine/train.py) says it in
    one line with the settings to change, which it knows and the system does not."""

    def __init__(self, epoch: int, step: int, loss: float, terms: list[str]):
        self.epoch, self.step, self.loss = epoch, step, loss
        self.terms = terms  # the loss terms that are not finite themselves ([]: only their sum)
        super().__init__(f"training loss is {loss} in epoch {epoch}, step {step}")

    def __reduce__(self):  # pickled whole (a spawned rank's error), not from its message
        return Diverged, (self.epoch, self.step, self.loss, self.terms)


class ReconstructionSystem(L.LightningModule):
    reconstructs = True  # gradient training, reconstruction grids and export apply

    def __init__(self, net: Reconstructor, loss_fn, score_fn, lr: float = 1e-3,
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

    def set_channels_last(self, on: bool) -> None:
        """The layout a run trains in (engine/train_auto.py may choose it after building)."""
        self.channels_last = on
        self.net = self.net.to(memory_format=torch.channels_last if on else torch.contiguous_format)

    def _layout(self, images: torch.Tensor) -> torch.Tensor:
        return images.contiguous(memory_format=torch.channels_last) if self.channels_last else images

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(self._layout(images))

    def training_step(self, batch, batch_idx):
        # a clip's target is its last frame (data/clips.py): what a frame predictor predicts
        inputs = batch["image"]
        x = last_frame(inputs)
        recon, aux = self.net.reconstruct(self._layout(inputs))
        terms = {"reconstruction": self.loss_fn(recon, x), **aux}
        loss = terms["reconstruction"] + sum(aux.values())
        if not torch.isfinite(loss):
            bad = [name for name, t in terms.items() if not torch.isfinite(torch.as_tensor(t))]
            raise Diverged(self.current_epoch, self.global_step, loss.detach().item(), bad)
        n = x.shape[0]
        # sync_dist: under DDP each epoch value is the frame-weighted mean over all
        # ranks, so the monitored value (and best checkpoint) is the same on every
        # rank; a no-op on one device.
        self.log("train/loss", loss, prog_bar=True, on_step=True, on_epoch=True, batch_size=n,
                 sync_dist=True)
        for name, value in aux.items():  # e.g. a VAE's KL term, logged beside the total
            self.log(f"train/{name}", value, on_step=False, on_epoch=True, batch_size=n,
                     sync_dist=True)
        # The paper keeps the epoch with the lowest mean reconstruction error (RMSE) over
        # the training samples; ModelCheckpoint monitors train/rmse whatever the score, so
        # re-scoring a run (task=test score=...) keeps the checkpoint a fresh run would keep.
        detached = recon.detach()
        self.log("train/rmse", rmse_score(detached, x).mean(),
                 on_step=False, on_epoch=True, batch_size=n, sync_dist=True)
        self.log("train/error_mean", self.score_fn(detached, x).mean(),
                 on_step=False, on_epoch=True, batch_size=n, sync_dist=True)
        return loss

    def validation_step(self, batch, batch_idx):
        recon = self(batch["image"])
        x = last_frame(batch["image"])
        n = x.shape[0]
        self.log("val/loss", self.loss_fn(recon, x), prog_bar=True, batch_size=n, sync_dist=True)
        self.log("val/error_mean", self.score_fn(recon, x).mean(), prog_bar=True, batch_size=n,
                 sync_dist=True)

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.lr, weight_decay=self.weight_decay)


class FrameScorerSystem(L.LightningModule):
    reconstructs = False  # no grids, no export: the model gives errors, not images

    def __init__(self, net: FrameScorer, hparams: dict | None = None):
        super().__init__()
        self.net = net
        self.channels_last = False
        self.automatic_optimization = False  # closed-form fit: no optimiser steps
        # model=focus, or model=fused with a focus member: its errors need the native focus
        self.reads_focus = reads_focus(net)
        self.save_hyperparameters(hparams or {}, logger=False)

    def training_step(self, batch, batch_idx):
        # features in fp32 whatever trainer.precision is (histograms need exact values), except a
        # model whose features run under the run's bf16 autocast (a backbone: bf16_features)
        with torch.autocast(self.device.type, enabled=False) if not self.net.bf16_features \
                else contextlib.nullcontext():
            if self.reads_focus:  # the fit split carries each frame's native focus (tasks.py)
                self.net.observe(batch["image"].float(), batch["focus"])
            else:
                self.net.observe(batch["image"].float())

    def on_train_epoch_end(self):
        self.net.fit_observed(sync=lambda t: self.trainer.strategy.reduce(t, reduce_op="sum"))
        self.trainer.should_stop = True  # one pass over the normal frames is the whole fit

    def configure_optimizers(self):
        return None

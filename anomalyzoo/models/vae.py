"""``model=vae``: a convolutional variational autoencoder on the shared encoder stages.

The encoder's deterministic bottleneck projection is replaced by two 1x1 conv
heads giving a spatial latent mean and log-variance; training samples
z = mu + sigma * eps (reparameterisation) and eval decodes the mean, so the
anomaly score is deterministic. The KL term is returned beside the
reconstruction by ``reconstruct`` (ReconstructionSystem adds it to the loss).
"""
from __future__ import annotations

import torch
from omegaconf import DictConfig
from torch import nn

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.autoencoder import build_autoencoder
from anomalyzoo.models.protocols import Reconstructor
from anomalyzoo.registry import MODELS


class ConvVAE(Reconstructor):
    def __init__(self, encoder: nn.Module, decoder: nn.Module, latent_channels: int,
                 kl_weight: float):
        super().__init__()
        self.encoder = encoder
        # The mean/log-variance heads take over the encoder's deterministic code.
        self.encoder.to_code = nn.Identity()
        self.to_mean = nn.Conv2d(encoder.widths[-1], latent_channels, 1)
        self.to_logvar = nn.Conv2d(encoder.widths[-1], latent_channels, 1)
        self.decoder = decoder
        self.kl_weight = kl_weight

    def encode(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
        feats, h = self.encoder(x)
        # Clamped so exp() cannot overflow in the first steps of training.
        return feats, self.to_mean(h), self.to_logvar(h).clamp(-10.0, 10.0)

    def reconstruct(self, x: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        feats, mean, logvar = self.encode(x)
        z = mean + torch.randn_like(mean) * torch.exp(0.5 * logvar) if self.training else mean
        # KL(q(z|x) || N(0, I)) averaged per latent element, so kl_weight does not
        # depend on the latent map's size; the ELBO would sum it instead.
        kl = 0.5 * (mean.pow(2) + logvar.exp() - 1.0 - logvar).mean()
        return self.decoder(feats, z), {"kl": self.kl_weight * kl}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.reconstruct(x)[0]


@MODELS.register("vae")
def build_vae(cfg: DictConfig) -> ConvVAE:
    if cfg.skip != "none":
        # A long skip lets the decoder bypass the sampled latent entirely.
        raise AnomalyzooError(f"the VAE needs model.skip=none, got '{cfg.skip}'", key="model.skip")
    ae = build_autoencoder(cfg)
    return ConvVAE(ae.encoder, ae.decoder, int(cfg.encoder.latent_channels), float(cfg.kl_weight))

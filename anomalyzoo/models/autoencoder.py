"""The convolutional autoencoder assembled from registry parts.

encoder (ENCODERS) -> code -> decoder (DECODERS) with a skip style (SKIPS) at
each joined level. resae, resae_noskip, unet_ae and conv_ae are all this class
with different parts; see conf/model/*.yaml.
"""
from __future__ import annotations

from omegaconf import DictConfig, OmegaConf
from torch import nn

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.models.protocols import Reconstructor
from anomalyzoo.registry import DECODERS, ENCODERS


class Autoencoder(Reconstructor):
    def __init__(self, encoder: nn.Module, decoder: nn.Module):
        super().__init__()
        self.encoder = encoder
        self.decoder = decoder

    def forward(self, x):
        feats, code = self.encoder(x)
        return self.decoder(feats, code)


def build_autoencoder(cfg: DictConfig) -> Autoencoder:
    """Build from ``model.encoder``, ``model.decoder`` and ``model.skip``."""
    return Autoencoder(*build_parts(cfg))


def build_parts(cfg: DictConfig, in_channels: int = 3) -> tuple[nn.Module, nn.Module]:
    """The encoder and decoder ``model.encoder``, ``model.decoder`` and ``model.skip`` name; the
    encoder takes ``in_channels`` (a frame predictor's past frames), the decoder gives RGB."""
    enc_cfg = OmegaConf.to_container(cfg.encoder, resolve=True)
    dec_cfg = OmegaConf.to_container(cfg.decoder, resolve=True)
    enc_name, dec_name = enc_cfg.pop("name"), dec_cfg.pop("name")
    size, depth = int(cfg.input_size), int(enc_cfg.get("depth", 4))
    if size % 2 ** depth:
        raise AnomalyzooError(f"input_size {size} is not divisible by 2**depth = {2 ** depth}",
                              key="model.input_size")
    encoder = ENCODERS.get(enc_name)(in_channels=in_channels, **enc_cfg)
    shared = {k: enc_cfg[k] for k in ("units", "unit", "latent_channels") if k in enc_cfg}
    decoder = DECODERS.get(dec_name)(widths=encoder.widths, skip=cfg.skip, **shared, **dec_cfg)
    return encoder, decoder

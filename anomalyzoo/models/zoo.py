"""The model zoo: every ``model=<name>`` maps to one builder registered here."""
from __future__ import annotations

from omegaconf import DictConfig

from anomalyzoo.models import focus  # noqa: F401  (registration: model=focus)
from anomalyzoo.models.autoencoder import build_autoencoder
from anomalyzoo.registry import MODELS

# resae (paper), resae_noskip (authors' released code), unet_ae (concat skips)
# and conv_ae (Hasan et al. 2016) are one Autoencoder class with different
# parts; their YAML files say which.
for _name in ("resae", "resae_lite", "resae_noskip", "unet_ae", "conv_ae"):
    MODELS.register(_name)(build_autoencoder)


def build_network(model_cfg: DictConfig):
    """The network ``model_cfg`` names, built by its registered builder."""
    return MODELS.get(model_cfg.name)(model_cfg)

"""Example plugin: a one-stage residual autoencoder, registered from outside anomalyzoo.

Drop a file like this into plugins/ (or ship it in a package that declares the
``anomalyzoo.plugins`` entry point) and ``model=tiny_ae`` works on the command
line -- no YAML inside conf/ and no edit to anomalyzoo itself. The ``config``
dict becomes the ``model=tiny_ae`` config node.
"""
from anomalyzoo.models.autoencoder import build_autoencoder
from anomalyzoo.registry import MODELS

MODELS.register("tiny_ae", config={
    "input_size": 32,
    "batch_size": 16,
    "epochs": 1,
    "skip": "residual",
    "encoder": {"name": "conv_stages", "width": 8, "depth": 2, "units": 1, "unit": "residual",
                "latent_channels": 16},
    "decoder": {"name": "conv_stages", "skip_levels": None},
    "optim": {"lr": 1e-3, "weight_decay": 0.0},
})(build_autoencoder)

"""Composing a config the way the command line does: one conf directory, one helper.

``python -m anomalyzoo`` (Hydra's main), the tests, the benchmarks and the notebooks
all compose through here, so each sees the defaults lists, the experiment presets and
the configs that plugins publish (registry.load_all runs first).
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterable, Iterator

from omegaconf import DictConfig

from anomalyzoo.registry import load_all

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
CONFIG_NAME = "config"
VERSION_BASE = "1.3"


@contextmanager
def composing(hydra_config: bool = False) -> Iterator[Callable[[Iterable[str]], DictConfig]]:
    """Inside, ``compose(overrides)`` composes as many configs as asked, initialising Hydra
    once; ``hydra_config`` keeps Hydra's own node (its sweeper, callbacks, run dirs)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    load_all()  # plugins register (and publish their configs) before Hydra composes
    if GlobalHydra.instance().is_initialized():
        # inside the command line's own Hydra app (model=fused composing its members): its
        # conf directory is already the search path
        yield lambda overrides=(): compose(config_name=CONFIG_NAME, overrides=list(overrides),
                                           return_hydra_config=hydra_config)
        return
    with initialize_config_dir(config_dir=CONF_DIR, version_base=VERSION_BASE):
        yield lambda overrides=(): compose(config_name=CONFIG_NAME, overrides=list(overrides),
                                           return_hydra_config=hydra_config)


def compose(overrides: Iterable[str] = (), hydra_config: bool = False) -> DictConfig:
    """The config that ``python -m anomalyzoo <overrides>`` would run with (Hydra's own
    ``hydra`` node only with ``hydra_config``)."""
    with composing(hydra_config) as one:
        return one(overrides)

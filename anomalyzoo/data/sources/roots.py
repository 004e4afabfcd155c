"""Where a source's files live: the configured ``data.root``, or, when it is
null, a synthetic copy in the real layout generated on first use and reused."""
from __future__ import annotations

import hashlib
import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from anomalyzoo.errors import AnomalyzooError

log = logging.getLogger(__name__)

SYNTHETIC_LAYOUTS = ("cholec80", "saras")


def synthetic_params(cfg: DictConfig) -> dict:
    params = cfg.get("synthetic")
    return {} if params is None else OmegaConf.to_container(params, resolve=True)


def synthetic_root(cfg: DictConfig, layout: str) -> Path:
    """``<cache_dir>/synthetic/<layout>-<hash>``: new params or a new generator, new copy.

    The hash covers every resolved parameter (the layout's defaults included, so a change
    of the built-in protocol's sizes makes a new copy) and ``GENERATOR_VERSION``, so a copy
    rendered by an older generator is never reused after its rendering changed."""
    from anomalyzoo.data.synthetic.params import copy_identity, resolve  # light: no renderer

    params = resolve(layout, synthetic_params(cfg)) if layout in SYNTHETIC_LAYOUTS else {}
    key = copy_identity(layout, params)
    digest = hashlib.sha1(key.encode()).hexdigest()[:12]
    return Path(str(cfg.cache_dir)).expanduser() / "synthetic" / f"{layout}-{digest}"


def generate_synthetic(cfg: DictConfig, layout: str, root: Path) -> Path:
    if layout not in SYNTHETIC_LAYOUTS:
        raise AnomalyzooError(f"no synthetic generator for data={cfg.get('name')}; "
                              f"choose one of {', '.join(SYNTHETIC_LAYOUTS)}", key="data.name")
    from anomalyzoo.data.synthetic import generate  # heavy; only needed without real data

    return Path(generate(layout, Path(root), **synthetic_params(cfg)))


def resolve_root(cfg: DictConfig, layout: str) -> Path:
    root = cfg.get("root")
    if root is not None:
        root = Path(str(root)).expanduser()
        if not root.is_dir():
            raise AnomalyzooError(f"data root does not exist: {root}", path=root,
                                  key="data.root")
        return root
    root = synthetic_root(cfg, layout)
    if not root.is_dir():  # the generator writes atomically: a present dir is complete
        generate_synthetic(cfg, layout, root)
    log.warning("data=%s: no data.root set -> using SYNTHETIC data generated at %s",
                cfg.get("name", layout), root)
    return root

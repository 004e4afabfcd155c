"""What a command line's overrides say: the keys they add, the settings they name, their values.

Parsed with Hydra's own override grammar, so a quoted value may hold '=' or ','.
``run`` refuses added keys no part reads; ``task=test`` keeps a run's own score and
threshold unless the command line names them; a sweep's table reads each job's
overrides back.
"""
from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from anomalyzoo.errors import AnomalyzooError


def parse_overrides(lines: list[str], path: Path | None = None) -> dict[str, str]:
    """``key -> value`` of Hydra override lines, parsed by Hydra's own grammar (so a quoted
    value may hold '=' or ','); deletions (``~key``) name no value and are left out."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import OverrideParseException

    try:
        overrides = OverridesParser.create().parse_overrides([str(line) for line in lines])
    except OverrideParseException as exc:
        raise AnomalyzooError(f"cannot parse the overrides: {str(exc).splitlines()[0]}",
                              path=path) from None
    out = {}
    for o in overrides:
        if o.is_delete():
            continue
        key = o.key_or_group + (f"@{o.package}" if o.package else "")
        value = o.value()
        out[key] = value if isinstance(value, str) else o.get_value_element_as_str()
    return out


# groups whose components read only the keys their config declares: an added key is a typo
# (``+model.widht=3``) or a setting no code reads (``+ckpt_path=...``), never a new option
STRICT_GROUPS = ("model", "data", "threshold", "score")


def check_added_keys(overrides: list[str]) -> None:
    """Refuse ``+key=`` / ``++key=`` overrides at the top level or under STRICT_GROUPS."""
    for override in overrides:
        if not override.startswith("+"):
            continue
        key = override.lstrip("+").split("=", 1)[0]
        if key.startswith("data.synthetic."):
            continue  # generator sizes (width, normal_videos, ...): params.resolve names unknown ones
        if "." not in key or key.split(".", 1)[0] in STRICT_GROUPS:
            raise AnomalyzooError(f"'{override}' adds a key that no part of anomalyzoo reads "
                                  f"(a typo?); override an existing key without '+'", key=key)


WHOLE = None  # named_settings' mark for a group chosen as a whole (``score=ssim``)


def named_settings(overrides: list[str]) -> dict[str, set[str] | None]:
    """What a command line sets, per top-level key: ``score=ssim`` -> {score: WHOLE};
    ``threshold.percentile=99.5`` -> {threshold: {"percentile"}}. Deletions (``~key``) and
    package-retargeted choices (``key@pkg=``) set nothing at ``key`` and are left out."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    named: dict[str, set[str] | None] = {}
    for override in OverridesParser.create().parse_overrides(overrides):
        if override.is_delete() or override.package is not None:
            continue
        top, _, rest = override.key_or_group.partition(".")
        if not rest:
            named[top] = WHOLE
        elif named.get(top, set()) is not WHOLE:
            named.setdefault(top, set()).add(rest)
    return named


def command_line_settings() -> dict[str, set[str] | None] | None:
    """What the real command line named (None when composed in code, e.g. by tests: then
    every setting counts as named)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return None
    return named_settings(list(HydraConfig.get().overrides.task))


def evaluation_group(group: str, cfg: DictConfig, run_cfg: DictConfig, named) -> DictConfig:
    """task=test's ``score``/``threshold``: the command's when it chose the group
    (``threshold=single``), the run's own when it said nothing, and the run's own with the
    named keys changed when it set only keys (``threshold.high_percentile=99.5``)."""
    if named is None or named.get(group, set()) is WHOLE:
        return cfg[group]
    out = run_cfg[group].copy()
    for key in sorted(named.get(group) or ()):
        OmegaConf.update(out, key, OmegaConf.select(cfg[group], key), force_add=True)
    return out


def evaluation_config(cfg: DictConfig, run_cfg: DictConfig, named) -> DictConfig:
    """What ``task=test`` evaluates a run with: the run's config, with this command's score and
    threshold (``evaluation_group``), event hysteresis and bootstrap, and frames cached where
    this command caches them (never where a shared run's file says). ``named``: what the
    command line named (None: everything, as for a config composed in code)."""
    eval_cfg = run_cfg.copy()
    for group in ("score", "threshold"):
        eval_cfg[group] = evaluation_group(group, cfg, run_cfg, named)
    eval_cfg.stream, eval_cfg.bootstrap = cfg.stream, cfg.bootstrap
    eval_cfg.data.cache_dir = cfg.data.cache_dir
    return eval_cfg

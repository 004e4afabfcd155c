"""One small Registry class (timm/fvcore style) and plugin discovery.

Every swappable part of anomalyzoo -- encoders, decoders, skip styles, losses,
scores, threshold policies, datasets, models, tasks -- lives in a Registry.
Registries that back a Hydra config group (``model=``, ``loss=`` ...) can also
publish a default config node, so a plugin's component becomes a command-line
choice with no YAML file inside anomalyzoo (the fairseq habit).
"""
from __future__ import annotations

import fnmatch
import importlib
import importlib.util
import logging
import os
import stat
import sys
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Callable

from anomalyzoo.errors import AnomalyzooError

log = logging.getLogger(__name__)

PLUGIN_GROUP = "anomalyzoo.plugins"


class Registry:
    """Name -> object map with a decorator to register and a helpful ``get``."""

    def __init__(self, kind: str, group: str | None = None):
        self.kind = kind          # used in error messages: "unknown <kind> 'x'"
        self.group = group        # Hydra config group this registry backs, if any
        self._items: dict[str, Any] = {}

    def register(self, name: str, *, config: dict | None = None) -> Callable[[Any], Any]:
        """Decorator. ``config`` (optional) is published as ``<group>=<name>``."""

        def deco(obj: Any) -> Any:
            if name in self._items and self._items[name] is not obj:
                raise AnomalyzooError(f"{self.kind} '{name}' is already registered "
                                      f"by {self._items[name]!r}")
            self._items[name] = obj
            if config is not None:
                self._publish_config(name, config)
            return obj

        return deco

    def _publish_config(self, name: str, config: dict) -> None:
        if self.group is None:
            raise AnomalyzooError(f"registry '{self.kind}' backs no config group; "
                                  f"cannot publish a config for '{name}'")
        from hydra.core.config_store import ConfigStore

        ConfigStore.instance().store(group=self.group, name=name,
                                     node={"name": name, **config})

    def get(self, name: str, *, key: str | None = None, path=None) -> Any:
        """The item registered as ``name``; unknown: one line listing the names that exist,
        naming ``key`` (and the file ``path``) where the name was read, when the caller knows."""
        try:
            return self._items[name]
        except (KeyError, TypeError):  # TypeError: a crafted name that is a list, unhashable
            raise AnomalyzooError(f"unknown {self.kind} '{name}'; available: "
                                  f"{', '.join(self.list())}", key=key, path=path) from None

    def list(self, pattern: str = "*") -> list[str]:
        return sorted(n for n in self._items if fnmatch.fnmatch(n, pattern))

    def __contains__(self, name: str) -> bool:
        return name in self._items

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {self.list()})"


ENCODERS = Registry("encoder")
DECODERS = Registry("decoder")
SKIPS = Registry("skip style")
LOSSES = Registry("loss", group="loss")
SCORES = Registry("score", group="score")
THRESHOLDS = Registry("threshold policy", group="threshold")
DATASETS = Registry("dataset", group="data")
MODELS = Registry("model", group="model")
BACKBONES = Registry("backbone")  # pretrained feature extractors (models/backbones.py)
FUSION_RULES = Registry("fusion rule")  # how model=fused combines its members (models/fused.py)
TASKS = Registry("task")

_BUILTIN_MODULES = (
    "anomalyzoo.models",
    "anomalyzoo.losses",
    "anomalyzoo.scores",
    "anomalyzoo.decision.thresholds",
    "anomalyzoo.data",
    "anomalyzoo.engine",
    "anomalyzoo.deploy",
    "anomalyzoo.stream.task",
    "anomalyzoo.dashboard.replay",  # task=dashboard; the web server is imported only when it runs
)
_loaded = False


def _import_file(path: Path) -> None:
    mod_name = f"anomalyzoo_plugins.{path.stem}"
    if mod_name in sys.modules:
        return
    spec = importlib.util.spec_from_file_location(mod_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # a broken plugin must name itself
        del sys.modules[mod_name]
        raise AnomalyzooError(f"plugin failed to import: {exc!r}", path=path) from exc


def plugin_dirs() -> list[Path]:
    """``plugins/`` beside the project plus any in $ANOMALYZOO_PLUGINS (':'-separated)."""
    dirs = [Path(__file__).resolve().parent.parent / "plugins"]
    dirs += [Path(p) for p in os.environ.get("ANOMALYZOO_PLUGINS", "").split(os.pathsep) if p]
    return [d for d in dirs if d.is_dir()]


def _require_plain_file(path: Path) -> None:
    """Importing a FIFO named ``x.py`` blocks until some writer appears (a device never ends),
    and discovery runs before every command, ``--help`` included: anything but a regular file
    (or a link to one) is refused from its stat. (runs/reading.py holds the general check;
    the registry sits below runs/ and repeats the few lines it needs.)"""
    try:
        regular = stat.S_ISREG(os.stat(path).st_mode)
    except OSError as exc:  # a dangling link, a loop, no permission
        raise AnomalyzooError(f"cannot read plugin file: {exc.strerror}", path=path) from None
    if not regular:
        raise AnomalyzooError("plugin file is not a regular file (a FIFO, a device, a socket "
                              "or a directory); refused, as importing it could block or never "
                              "end", path=path)


def plugin_files() -> list[Path]:
    """Every ``*.py`` (not ``_*``) in :func:`plugin_dirs`, once each, in load order.

    A plugin is imported as ``anomalyzoo_plugins.<stem>``, so two different files
    with one stem cannot both run. That is an error naming both files: keeping
    only the first would silently run code other than what the user pointed at
    (which file wins is an accident of directory order). The same file reached
    twice (a directory listed twice, or $ANOMALYZOO_PLUGINS naming plugins/) is
    one plugin, not a clash.
    """
    by_stem: dict[str, Path] = {}
    for d in plugin_dirs():
        for path in sorted(d.glob("*.py")):
            if path.name.startswith("_"):
                continue
            _require_plain_file(path)
            first = by_stem.setdefault(path.stem, path)
            if first.resolve() != path.resolve():
                raise AnomalyzooError(f"plugin module name '{path.stem}' is already taken by "
                                      f"{first}; rename one of the two files", path=path)
    return list(by_stem.values())


def load_all() -> None:
    """Import built-ins, ``plugins/*.py`` and ``anomalyzoo.plugins`` entry points once."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    for mod in _BUILTIN_MODULES:
        importlib.import_module(mod)
    for path in plugin_files():
        _import_file(path)
    for ep in entry_points(group=PLUGIN_GROUP):
        try:
            ep.load()
        except Exception as exc:
            raise AnomalyzooError(f"entry point '{ep.name}' ({ep.value}) failed to "
                                  f"load: {exc!r}") from exc
        log.debug("loaded plugin entry point %s", ep.name)

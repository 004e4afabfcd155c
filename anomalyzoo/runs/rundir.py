"""RunDir: the one owner of a run directory's files.

A run directory is data that researchers share, so everything read from it is
treated as untrusted: every unreadable file is one line naming it, and its
checkpoints are loaded by ``models/weights.py`` with ``weights_only=True`` (a
crafted pickle is refused, never executed). No torch here: the dashboard and the
report scripts read runs without a deep-learning stack. Layout::

    config.yaml          the resolved config (written once the task's checks passed)
    metrics.json         metrics, the fitted threshold, params (best_checkpoint)
    errors.npz           every per-frame error of calib and test (training runs only)
    checkpoints/         best.ckpt, last.ckpt of the last epoch (training runs only)
    .anomalyzoo.lock     flock of the task writing here (anomalyzoo/runs/owner.py)

Before writing, a task claims the directory (``runs.owner.claim_run_dir``): one task at a
time, and never into a directory that holds another run.

A ``task=test`` directory re-evaluates another run: its ``config.yaml`` names
that run in ``from_run``, which holds the network (``trained_from``).
"""
from __future__ import annotations

import logging
import traceback
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.ranges import check_ranges
from anomalyzoo.runs.errors_store import ErrorStore
from anomalyzoo.runs.layout import BEST, CHECKPOINTS, CONFIG, ERRORS, FAILED, LAST, METRICS
from anomalyzoo.runs.reading import optional_file, read_json_object, read_yaml
from anomalyzoo.runs.writing import atomic_write_text, make_dir, write_json

log = logging.getLogger(__name__)

# What the readers of a stored config (task=test, export, stream, the dashboard) take from it,
# each a mapping: a run saves its whole composed config, so a missing one is a damaged file.
# The registry groups also name their part.
CONFIG_GROUPS = ("model", "data", "loss", "score", "threshold", "trainer", "fast")
NAMED_GROUPS = ("model", "data", "loss", "score", "threshold")


def require_from_run(cfg: DictConfig, task: str, what: str = "run directory") -> Path:
    """``from_run`` of a task that reads another run, or one line saying it is missing."""
    if cfg.get("from_run") is None:
        raise AnomalyzooError(f"task={task} needs from_run=<{what}>", key="from_run")
    return Path(cfg.from_run)


class RunDir:
    def __init__(self, path: str | Path):
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    # -- creating ---------------------------------------------------------------------------
    @classmethod
    def create(cls, cfg: DictConfig) -> "RunDir":
        """``cfg.run_dir``, claimed by the task, with the resolved config saved for later
        re-evaluation (and for ``resume=true`` to check against)."""
        run = cls(cfg.run_dir)
        make_dir(run.path)
        atomic_write_text(run.path / CONFIG, OmegaConf.to_yaml(cfg, resolve=True))
        return run

    @classmethod
    def open(cls, path: str | Path) -> "RunDir":
        run = cls(path)
        if not run.path.is_dir():
            raise AnomalyzooError("run directory does not exist", path=run.path, key="from_run")
        if optional_file(run.path / CONFIG, CONFIG) is None:  # a FIFO is refused, not "missing"
            raise AnomalyzooError(f"not an anomalyzoo run directory (no {CONFIG})", path=run.path)
        return run

    # -- files ------------------------------------------------------------------------------
    @property
    def checkpoint_dir(self) -> Path:
        return self.path / CHECKPOINTS

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS

    def config(self) -> DictConfig:
        """The run's saved config, checked as far as its readers go: every group of
        CONFIG_GROUPS a mapping, no interpolation, every number in its range (ranges.py);
        one line naming config.yaml and the key, never an omegaconf traceback later."""
        path = self.path / CONFIG
        if optional_file(path, CONFIG) is None:
            raise AnomalyzooError(f"not an anomalyzoo run directory (no {CONFIG})", path=self.path)
        # aliases bounded before OmegaConf copies them out (a 2 KB alias bomb would hang it)
        tree = read_yaml(path, "the run's config")
        tree = {} if tree is None else tree  # an empty file: check_stored_config says so
        if not isinstance(tree, dict):
            raise AnomalyzooError(f"cannot parse the run's config: it holds a "
                                  f"{type(tree).__name__}, not a mapping", path=path)
        try:
            cfg = OmegaConf.create(tree)
        except (OmegaConfBaseException, ValueError) as exc:  # a key or value OmegaConf refuses
            raise AnomalyzooError(f"cannot parse the run's config: {str(exc).splitlines()[0]}",
                                  path=path) from None
        check_stored_config(OmegaConf.to_container(cfg, resolve=False), path)
        return cfg

    def has_metrics(self) -> bool:
        return optional_file(self.metrics_path, METRICS) is not None

    def metrics(self) -> dict:
        path = self.metrics_path
        if not self.has_metrics():
            raise AnomalyzooError(f"run has no {METRICS} (did its test stage finish?)", path=path)
        return read_json_object(path)

    def write_metrics(self, metrics: dict) -> Path:
        return write_json(self.metrics_path, metrics)

    def write_failure(self, exc: BaseException) -> Path:
        """Record a failed run so the sweep table shows it with its error."""
        return write_json(self.path / FAILED, {
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": "".join(traceback.format_exception(exc)),
        })

    def errors(self) -> ErrorStore:
        """This run's errors.npz; a ``task=test`` directory that recomputed nothing keeps none,
        and reads those of the run it re-evaluated."""
        source = self
        if optional_file(self.path / ERRORS, ERRORS) is None:
            # one hop, never the source's own from_run: a run naming itself, or two naming each
            # other, would recurse forever
            source = self.trained_from()
        return ErrorStore.load(source.path)

    def save_errors(self, store: ErrorStore) -> Path:
        return store.save(self.path)

    # -- the trained network ----------------------------------------------------------------
    def trained_from(self) -> "RunDir":
        """The run that holds the network: ``from_run`` for a ``task=test`` directory (one hop:
        task=test reads errors.npz, which only training runs have), else this run."""
        cfg = self.config()
        if cfg.get("task") == "test" and cfg.get("from_run") and not self.checkpoint_dir.is_dir():
            return RunDir.open(cfg.from_run)
        return self

    def checkpoints(self) -> list[Path]:
        """Candidates, best first: the checkpoint metrics.json names, then best, then last."""
        names = []
        if self.has_metrics():
            named = (self.metrics().get("params") or {}).get("best_checkpoint")
            if isinstance(named, str) and Path(named).name == named:  # a bare file name only
                names.append(named)
        names += [BEST, LAST]
        paths = [self.checkpoint_dir / n for n in dict.fromkeys(names)]
        found = [p for p in paths if optional_file(p, p.name) is not None]
        if not found:
            raise AnomalyzooError(f"run has no {CHECKPOINTS}/{BEST} or {LAST}", path=self.path)
        return found


def interpolations(node, key: str = ""):
    """Keys of a plain config tree whose string holds an OmegaConf interpolation (``${...}``)."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from interpolations(v, f"{key}.{k}" if key else str(k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from interpolations(v, f"{key}.{i}")
    elif isinstance(node, str) and "${" in node:
        yield key


def check_stored_config(tree: dict, path: Path) -> None:
    """A saved config, as a plain tree (unresolved): what RunDir.config promises its readers."""
    if not tree:
        raise AnomalyzooError("the run's config is empty", path=path)
    # saved resolved: an interpolation is crafted or hand-edited, and resolving it would read
    # the environment (oc.env) into the readers' values and their errors
    interpolated = next(interpolations(tree), None)
    if interpolated is not None:
        raise AnomalyzooError("holds an interpolation ('${'); a run's config is saved resolved",
                              path=path, key=interpolated)
    for group in CONFIG_GROUPS:
        if not isinstance(tree.get(group), dict):
            raise AnomalyzooError(f"the run's config has no '{group}' group (a mapping); a run "
                                  f"saves its whole config, so the file is damaged", path=path,
                                  key=group)
    for group in NAMED_GROUPS:
        name = tree[group].get("name")
        if not isinstance(name, str) or not name:
            raise AnomalyzooError(f"'{group}' names no {group} (its 'name' must be text, got "
                                  f"{name!r})", path=path, key=f"{group}.name")
    try:
        check_ranges(tree)
    except AnomalyzooError as exc:
        raise AnomalyzooError(exc.message, path=path, key=exc.key) from None

"""One owner per run directory: a task writes only into a directory it has claimed.

``claim_run_dir`` is the one way in, called by every task that writes into
``run_dir`` (fit, test, export, stream) before its first write. It refuses

- a directory that holds another run (``layout.RUN_ENTRIES``), unless the task is a
  fit with ``resume=true`` whose config matches the saved one (``check_same_run``);
- a directory another process is writing into: the claim holds an ``flock`` on
  ``.anomalyzoo.lock`` until the task returns.

Every refusal (``RunDirRefused``) happens before anything is written, so the refused
directory is left byte for byte as it was; ``may_record_failure`` keeps a failed sweep
job's ``failed.json`` out of it too. The lock file stays behind when the task ends, and
after a ``kill -9``: the kernel drops an flock with its process, so a lock file that
nobody holds is no lock, and ``resume=true`` of a killed run goes ahead.
"""
from __future__ import annotations

import fcntl
import functools
import os
import stat
from contextlib import ExitStack
from contextvars import ContextVar
from pathlib import Path
from typing import Any, Callable, Iterator

from omegaconf import DictConfig, OmegaConf

from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.runs.layout import CONFIG, LOCK, RUN_ENTRIES
from anomalyzoo.runs.reading import optional_file, read_yaml
from anomalyzoo.runs.writing import writing


class RunDirRefused(AnomalyzooError):
    """run_dir is not this task's to write: it holds another run, another process writes
    into it, or resume=true met another config. Nothing was written there."""


# The claims of the task now running; released when it returns (see owns_run_dir).
_claims: ContextVar[ExitStack | None] = ContextVar("anomalyzoo_run_dir_claims", default=None)
# Every directory this process has claimed (resolved): a task that failed after its claim
# failed in its own directory (may_record_failure).
_claimed: set[Path] = set()


def owns_run_dir(task: Callable[[DictConfig], Any]) -> Callable[[DictConfig], Any]:
    """Decorate a task that writes into ``run_dir``: what it claims is held until it returns.

    A task claims at its first write, after its own checks (a config mistake must not
    leave a new directory behind), so the claim cannot be a ``with`` around the task.
    """
    @functools.wraps(task)
    def run_owning(cfg: DictConfig) -> Any:
        with ExitStack() as held:
            token = _claims.set(held)
            try:
                return task(cfg)
            finally:
                _claims.reset(token)

    return run_owning


def claim_run_dir(path: str | Path, task: str, *, resuming: DictConfig | None = None) -> Path:
    """Make ``path`` (created if missing) this task's directory until the task returns.

    ``resuming``: the new config of a ``fit`` with ``resume=true``; the directory must then
    hold the run of that same config. Without it, the directory must hold no run.
    """
    held = _claims.get()
    if held is None:
        raise RuntimeError(f"task={task}: claim_run_dir outside an @owns_run_dir task")
    path = Path(path)
    if not_rank_zero():
        # `ddp` and SLURM with tasks_per_node > 1 run the whole command once per rank: rank 0
        # claimed the directory, and would refuse this rank's claim as another process's
        return path
    if path.exists() and not path.is_dir():
        raise RunDirRefused("run_dir is not a directory", path=path, key="run_dir")
    fd = _hold(path / LOCK, create=False)  # None: no lock file yet
    try:
        _check_owner(path, task, resuming)
        if fd is None:
            try:
                path.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RunDirRefused(f"cannot create run_dir: {exc.strerror}", path=path,
                                    key="run_dir") from None
            fd = _hold(path / LOCK, create=True)
            _check_owner(path, task, resuming)  # a run that ended between the check and the lock
        with writing(path / LOCK, key="run_dir"):  # a full disk or quota: one line
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()} task={task}\n".encode(), 0)  # names us to a refused process
    except BaseException:
        if fd is not None:
            os.close(fd)
        raise
    held.callback(os.close, fd)  # closing the descriptor releases the flock
    _claimed.add(path.resolve())
    return path


# What launchers set in each rank's environment: torchrun (RANK), Lightning's `ddp` for the
# processes it starts (LOCAL_RANK, NODE_RANK), SLURM for each task (SLURM_PROCID)
_RANK_VARIABLES = ("RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID")


def not_rank_zero() -> bool:
    """Whether this process is a rank other than 0 of a multi-process run."""
    for name in _RANK_VARIABLES:
        value = os.environ.get(name, "")
        if value.isdigit() and int(value) > 0:
            return True
    return False


def may_record_failure(path: str | Path) -> bool:
    """Whether a task that failed may write its failure (failed.json) into ``path``: a
    directory this process claimed, or one that holds no run and no other process writes
    into. Never another run's directory, whatever the error was."""
    path = Path(path)
    if path.resolve() in _claimed:
        return True
    try:
        if run_entries(path):
            return False
        fd = _hold(path / LOCK, create=False)  # refused while another process holds it
    except AnomalyzooError:  # unlistable, in use, or a lock that is no file: not ours to write
        return False
    if fd is not None:
        os.close(fd)
    return True


def _hold(lock: Path, *, create: bool) -> int | None:
    """An flock held on ``lock``, or None when it does not exist and ``create`` is false."""
    # O_NOFOLLOW: a shared run directory could hold a lock "file" linked to one of the
    # user's files, which the holder note below would truncate
    flags = os.O_RDWR | os.O_NOFOLLOW | (os.O_CREAT if create else 0)
    try:
        fd = os.open(lock, flags, 0o644)
    except FileNotFoundError:
        if create:
            raise
        return None
    except OSError as exc:
        raise RunDirRefused(f"cannot open the run directory's lock file: {exc.strerror}",
                            path=lock, key="run_dir") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise RunDirRefused("the run directory's lock file is not a regular file",
                                path=lock, key="run_dir")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunDirRefused(f"run_dir is in use by another anomalyzoo process "
                                f"({_holder(fd)}); wait for it to end or choose another run_dir",
                                path=lock.parent, key="run_dir") from None
    except BaseException:
        os.close(fd)
        raise
    return fd


def _holder(fd: int) -> str:
    """The holder's own note (``pid 123 task=fit``), as one short line."""
    note = os.pread(fd, 200, 0).decode(errors="replace").strip().splitlines()
    return note[0][:80] if note else "starting"


def run_entries(path: Path) -> list[str]:
    """What in ``path`` says it holds a run, sorted; [] for a missing or empty directory."""
    try:
        return sorted(name for name in os.listdir(path) if name in RUN_ENTRIES)
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise RunDirRefused(f"cannot list run_dir: {exc.strerror}", path=path,
                            key="run_dir") from None


def _check_owner(path: Path, task: str, resuming: DictConfig | None) -> None:
    if resuming is not None:
        check_same_run(path / CONFIG, resuming)
        return
    found = run_entries(path)
    if found:
        hint = "pass resume=true to continue it, or " if task == "fit" else ""
        raise RunDirRefused(f"holds another run ({', '.join(found)}), so task={task} writes "
                            f"nothing here; {hint}choose a new or empty run_dir", path=path,
                            key="run_dir")


# What a resumed run may change (check_same_run says why)
RESUME_MAY_DIFFER = ("run_dir", "resume", "threads", "model.epochs", "trainer.max_epochs",
                     "trainer.enable_progress_bar", "data.cache_dir", "data.num_workers",
                     "stream.allow_degenerate_threshold")
# Keys added after runs were saved whose null is the behaviour those runs had: absent from the
# saved config and null now is the same run.
NULL_WHEN_ABSENT = ("threshold.adapt_reference_s",)
# Compared first, so a different model is named as ``model.name`` rather than through a
# key it interpolates (``data.image_size: ${model.input_size}``).
_DEFINING = ("task", "model", "data", "loss", "score", "threshold", "seed")


def check_same_run(saved_path: Path, cfg: DictConfig) -> None:
    """Refuse ``resume=true`` unless ``cfg`` is the config saved at ``saved_path``; the one
    line names the first key that differs, model, data, loss, score, threshold and seed first.

    Only ``RESUME_MAY_DIFFER`` may differ, as none changes what is trained or how it is
    scored: where the run is (``run_dir``: a moved or copied run), ``resume`` itself, the
    thread count, the epoch count (``model.epochs``, which ``trainer.max_epochs``
    interpolates: a finished run may train on; fit refuses fewer epochs than last.ckpt has
    done), the progress bar, where and how frames are cached and loaded
    (``data.cache_dir``, ``data.num_workers``), and whether a stream may deploy a degenerate
    threshold (a stream setting, absent from runs saved before it). A key only one side has
    differs too, except a ``NULL_WHEN_ABSENT`` key that is null now.
    """
    if optional_file(saved_path, CONFIG, key="resume") is None:  # a FIFO is refused, not "missing"
        raise RunDirRefused(f"resume=true but run_dir holds no run to continue (no {CONFIG})",
                            path=saved_path.parent, key="resume")
    try:
        # the plain data as saved (resolved when written): an interpolation planted in a shared
        # run's file is compared as text, never resolved; its aliases are bounded (a 2 KB
        # alias bomb would hang OmegaConf.load)
        saved = read_yaml(saved_path, "the run's config", key="resume")
    except AnomalyzooError as exc:
        raise RunDirRefused(exc.message, path=exc.path, line=exc.line, key=exc.key) from None
    if not isinstance(saved, dict):
        raise RunDirRefused(f"the run's config holds a {type(saved).__name__}, not a mapping",
                            path=saved_path, key="resume")
    old, new = dict(_flat(saved)), dict(_flat(OmegaConf.to_container(cfg, resolve=True)))
    keys = sorted(old.keys() | new.keys(), key=_order(list(old) + list(new)))
    for key in keys:
        if any(key == k or key.startswith(k + ".") for k in RESUME_MAY_DIFFER):
            continue
        before = old.get(key, _ABSENT)
        if before is _ABSENT and key in NULL_WHEN_ABSENT and new.get(key, _ABSENT) is None:
            continue
        if before != new.get(key, _ABSENT):
            raise RunDirRefused(f"resume=true with a config that differs from the run's: "
                                f"saved {_show(old.get(key, _ABSENT))}, now "
                                f"{_show(new.get(key, _ABSENT))}; resume with the run's "
                                f"settings, or start a new run_dir", path=saved_path, key=key)


_ABSENT = object()


def _flat(node: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(node, dict) and node:
        for k, v in node.items():
            yield from _flat(v, f"{prefix}{k}.")
    else:
        yield prefix[:-1], node


def _order(keys: list[str]) -> Callable[[str], tuple]:
    first = {k: i for i, k in reversed(list(enumerate(keys)))}

    def rank(key: str) -> tuple:
        top = key.split(".", 1)[0]
        return (_DEFINING.index(top) if top in _DEFINING else len(_DEFINING), first[key])

    return rank


def _show(value: Any) -> str:
    text = "(absent)" if value is _ABSENT else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."

"""``python -m anomalyzoo [overrides]``: a thin Hydra entry that dispatches on ``task``."""
from __future__ import annotations

import os

# Before anything imports torch: libgomp reads these when it loads. Idle OpenMP threads
# sleep instead of spinning, so on a shared machine (or beside the stream's decode thread)
# they do not burn the cores other work needs; a user's own setting wins (docs/benchmarks.md).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import difflib
import itertools
import logging
import signal
import sys
import tempfile
import threading
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from anomalyzoo.config import CONFIG_NAME, CONF_DIR, VERSION_BASE, composing
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import load_all

log = logging.getLogger("anomalyzoo")


@hydra.main(config_path=CONF_DIR, config_name=CONFIG_NAME, version_base=VERSION_BASE)
def main(cfg: DictConfig):
    from anomalyzoo.tasks import run

    try:
        load_all()  # launcher workers (joblib, submitit) are fresh processes
        return run(cfg)
    except KeyboardInterrupt as exc:  # Ctrl-C; a task that stopped cleanly says how (stream)
        # the task has stopped: a second Ctrl-C would only cut the exit short (an exit code
        # of -2, or a traceback from an atexit handler) instead of the one line and 130
        if threading.current_thread() is threading.main_thread():  # only there may it be set
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        text = str(exc) or "Ctrl-C"
        log.warning("interrupted: %s", text)
        print(f"interrupted: {text}", file=sys.stderr)
        sys.exit(130)
    except Exception as exc:
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            return sweep_job_failed(exc, Path(HydraConfig.get().runtime.output_dir))
        if isinstance(exc, AnomalyzooError):
            log.error("error: %s", exc)  # into the run's log file
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)
        raise


def sweep_job_failed(exc: Exception, job_dir: Path) -> dict:
    """One failed sweep job must not abort the sweep: logged, and recorded in ``job_dir``'s
    failed.json for the summary table, unless ``job_dir`` is not this job's to write (its
    claim was refused, or it holds another run: a sweep rerun into the same sweep dir), where
    failed.json would mark another run as failed; the log line then says why."""
    from anomalyzoo.runs.rundir import RunDir
    from anomalyzoo.runs.owner import RunDirRefused, may_record_failure

    trace = not isinstance(exc, AnomalyzooError)  # user mistakes: one line
    if isinstance(exc, RunDirRefused) or not may_record_failure(job_dir):
        log.error("run failed (not recorded: %s is not this job's directory; the sweep goes on): "
                  "%s", job_dir, exc, exc_info=trace)
    else:
        log.error("run failed (recorded in failed.json; the sweep goes on): %s", exc,
                  exc_info=trace)
        RunDir(job_dir).write_failure(exc)
    return {"status": "failed", "error": str(exc)}


def drop_cwd_from_sys_path() -> None:
    """Take the current directory off ``sys.path`` before Hydra scans for its plugins.

    ``python -m`` (and an empty ``$PYTHONPATH`` entry) put the current directory
    on ``sys.path``, and Hydra imports every module of the ``hydra_plugins``
    namespace package it can find there: a ``hydra_plugins/`` folder in whatever
    directory a run starts from would execute. anomalyzoo is already imported by
    now, and the code that runs by design (``plugins/``, $ANOMALYZOO_PLUGINS,
    entry points, installed Hydra plugins) is found without the current directory.
    """
    try:
        cwd = os.path.realpath(os.getcwd())
    except FileNotFoundError:  # run from a deleted directory: nothing there to import
        return
    sys.path[:] = [p for p in sys.path if os.path.realpath(p or os.curdir) != cwd]


def composition_error(exc: Exception) -> AnomalyzooError:
    """Hydra's several-line composition error as one line naming the key (and, for a bad
    choice of a config group, the valid options; for a typo'd key, the closest one)."""
    from hydra.errors import MissingConfigException
    from omegaconf import errors as oc

    if isinstance(exc, MissingConfigException) and exc.options is not None and exc.missing_cfg_file:
        group, _, name = exc.missing_cfg_file.rpartition("/")
        return AnomalyzooError(f"no option {name!r}; available: {', '.join(exc.options)}",
                               key=group)
    cause = exc.__cause__
    if isinstance(cause, (oc.ConfigAttributeError, oc.ConfigKeyError)) and cause.full_key:
        parent, _, leaf = cause.full_key.rpartition(".")
        node = cause.parent_node
        known = [str(k) for k in node.keys() if k != "hydra"] if isinstance(node, DictConfig) else []
        close = difflib.get_close_matches(leaf, known, n=1)
        where = f"'{parent}'" if parent else "the config"
        hint = (f"did you mean '{'.'.join(filter(None, (parent, close[0])))}'?" if close
                else f"the settings of {where} are: {', '.join(known)}")
        return AnomalyzooError(f"{where} has no setting {leaf!r} (a typo?); {hint}",
                               key=cause.full_key)
    text = " ".join(str(exc).split())  # Hydra's text, joined onto one line
    if cause is not None and str(cause).strip():
        text += ": " + str(cause).strip().splitlines()[0]
    return AnomalyzooError(text)


def check_command_line(argv: list[str]) -> None:
    """Compose this command line's config once, as Hydra is about to, so a mistake in it
    (``model=nope``, ``trainer.max_epoch=3``, an unparsable override) is one line and exit 2
    rather than Hydra's several lines and exit 1, which its ``run_and_report`` prints and exits
    with itself before any hook of ours runs. Help, --info and shell completion compose nothing
    here; under -m each value of a choice sweep (``model=resae,nope``) and the first of a range
    is composed alone with the fixed overrides; a custom --config-path/-name/-dir and
    HYDRA_FULL_ERROR=1 leave Hydra's own reporting."""
    from hydra._internal.utils import get_args_parser
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import ValueType
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        args = get_args_parser().parse_args(argv)
    except SystemExit:  # argparse's own usage error: Hydra reports it the same way
        return
    if (os.environ.get("HYDRA_FULL_ERROR") == "1" or args.help or args.hydra_help
            or args.info is not None or args.shell_completion or args.experimental_rerun
            or args.config_path or args.config_name or args.config_dir):
        return
    if sum((args.run, args.multirun, args.cfg is not None)) > 1:
        raise AnomalyzooError("give at most one of --run, --multirun (-m) and --cfg")
    multirun = args.multirun or "hydra.mode=MULTIRUN" in args.overrides
    parser = OverridesParser.create()
    fixed, sweeps = [], []
    for text in args.overrides:
        try:
            (override,) = parser.parse_overrides([text])
        except HydraException as exc:
            raise AnomalyzooError(f"cannot parse the override {text!r}: "
                                  f"{str(exc).splitlines()[0]}") from None
        if not (multirun and override.is_sweep_override()):
            fixed.append(text)
        elif override.is_range_sweep():  # numbers: one value shows whether the key exists
            sweeps += [f"{override.get_key_element()}={v}"
                       for v in itertools.islice(override.sweep_string_iterator(), 1)]
        elif override.is_choice_sweep() and override.value_type != ValueType.GLOB_CHOICE_SWEEP:
            # each value alone: a group choice (model=resae,nope) can fail for one value only
            sweeps += [f"{override.get_key_element()}={v}" for v in override.sweep_string_iterator()]
    try:
        with composing(hydra_config=True) as compose:
            cfg = compose(fixed)
            for one in sweeps:
                compose([*fixed, one])
    except (HydraException, OmegaConfBaseException) as exc:
        raise composition_error(exc) from None
    key = "hydra.sweep.dir" if multirun else "hydra.run.dir"
    try:
        out = OmegaConf.select(cfg, key, throw_on_resolution_failure=True)
    except OmegaConfBaseException:  # it names Hydra's runtime (${hydra:job.name}): Hydra's to check
        return
    check_output_dir(Path(str(out)), key)


def check_output_dir(path: Path, key: str) -> None:
    """Hydra writes its own files (.hydra/, the job's log) into ``path`` before any hook of ours
    runs, so a full disk or a read-only directory there would be its traceback: a small file is
    written and removed first, in the nearest directory of ``path`` that exists (``path`` itself
    is Hydra's to create, a moment later: named by the clock, it may be another name then)."""
    where = path.absolute()
    while not where.exists() and where != where.parent:
        where = where.parent
    try:
        with tempfile.NamedTemporaryFile(dir=where, prefix=".anomalyzoo-probe-") as probe:
            probe.write(bytes(4096))  # about what Hydra's config files take
            probe.flush()
    except OSError as exc:
        raise AnomalyzooError(f"Hydra cannot write its output directory there: "
                              f"{exc.strerror or exc}", path=where, key=key) from None


# Hydra's default console format, for the one line said before Hydra sets logging up
EARLY_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"


def announce_generation(argv: list[str]) -> None:
    """A fit on a fresh cache first generates its synthetic data, a minute or more: say so
    seconds in, before load_all's imports and Hydra's logging, from this command's config
    composed without the plugins. A command that composes only with them, or that has a Hydra
    flag (-m, --cfg, ...), is announced by the generator itself when it starts. Best effort:
    whatever goes wrong here says nothing, and the command, composed again with the plugins,
    reports its own mistakes with their keys."""
    if any(arg.startswith("-") for arg in argv):
        return
    try:
        _announce_generation(argv)
    except Exception:  # noqa: BLE001 - the real run says it, if it is a mistake at all
        return


def _announce_generation(argv: list[str]) -> None:
    from hydra import compose, initialize_config_dir

    from anomalyzoo.ranges import check_ranges

    with initialize_config_dir(config_dir=CONF_DIR, version_base=VERSION_BASE):
        cfg = compose(config_name=CONFIG_NAME, overrides=list(argv))
    if cfg.get("task") != "fit":
        return
    check_ranges(cfg)  # as tasks.run does first: a command it refuses announces nothing
    from anomalyzoo.data.synthetic import announce

    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter(EARLY_FORMAT))
    announce.log.addHandler(handler)
    announce.log.setLevel(logging.INFO)
    try:
        announce.announce_first_use(cfg.data)
    finally:
        announce.log.removeHandler(handler)
        announce.log.setLevel(logging.NOTSET)


def cli() -> None:
    drop_cwd_from_sys_path()
    announce_generation(sys.argv[1:])
    # Plugins register before Hydra composes, so their components are config choices.
    try:
        load_all()
        check_command_line(sys.argv[1:])
    except AnomalyzooError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    main()


if __name__ == "__main__":
    cli()

"""The command line's entry point, called in this process."""
import logging
import sys
from pathlib import Path


def _logging_state() -> dict:
    loggers = [logging.getLogger()] + [logging.getLogger(name)
                                       for name in list(logging.root.manager.loggerDict)]
    return {lg: (list(lg.handlers), lg.level, lg.propagate, lg.disabled) for lg in loggers}


def anomalyzoo_in_process(monkeypatch, cwd: Path, *args: str) -> None:
    """``python -m anomalyzoo *args`` in ``cwd``, in this process: the same entry point
    (``cli()``, Hydra and all) without a subprocess's ~5 s of imports and plugin loading.

    Hydra configures logging for its job (handlers on the test's captured stdout and a log
    file in the run); the loggers are put back as they were, so a later test's logging never
    writes to a stream this test's capture has closed."""
    from anomalyzoo.__main__ import cli

    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", ["anomalyzoo", *args])
    before = _logging_state()
    try:
        cli()
    finally:
        for lg in set(_logging_state()) - set(before):
            lg.handlers.clear()
        for lg, (handlers, level, propagate, disabled) in before.items():
            lg.handlers[:] = handlers
            lg.level, lg.propagate, lg.disabled = level, propagate, disabled

"""A sweep's job results, read from its run directories for sweep/summary.py to render.

A sweep directory holds one job directory per run (``<sweep>/<n>/`` with Hydra's
``.hydra/overrides.yaml``), each ending with ``metrics.json`` (read through RunDir) or
``failed.json``. Rebuild the table of any sweep, also a partial or interrupted one, with
``python -m anomalyzoo.sweep.results SWEEP_DIR``.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path


from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.overrides import parse_overrides
from anomalyzoo.runs.layout import FAILED, METRICS
from anomalyzoo.runs.reading import read_json_object, read_yaml
from anomalyzoo.runs.rundir import RunDir
from anomalyzoo.report.common_frames import evaluate_on_common, run_warmup
from anomalyzoo.sweep.summary import COST, NOT_A_CELL, Run, write_summary

OVERRIDES = Path(".hydra") / "overrides.yaml"
log = logging.getLogger(__name__)


def _read_overrides(job_dir: Path) -> dict[str, str]:
    path = job_dir / OVERRIDES
    lines = read_yaml(path, "the job's overrides")  # aliases bounded, a FIFO refused
    if lines is None:
        return {}
    if not isinstance(lines, list):
        raise AnomalyzooError(f"the job's overrides hold a {type(lines).__name__}, not a list "
                              f"of overrides", path=path)
    return parse_overrides(lines, path)


def job_overrides(job_dir: Path) -> dict[str, str]:
    """The job's overrides; a ``task=test`` re-evaluation also inherits those of the run it
    re-evaluates (model, seed, ...), so a threshold comparison groups over seeds like the
    training sweep did."""
    own = _read_overrides(job_dir)
    source = Path(own.get("from_run", ""))
    if "from_run" in own and (source / OVERRIDES).is_file():
        return {**_read_overrides(source), **{k: v for k, v in own.items() if k not in NOT_A_CELL}}
    return own


def read_run(job_dir: Path) -> Run:
    job_dir = Path(job_dir)
    run, overrides = RunDir(job_dir), job_overrides(job_dir)
    if run.has_metrics():
        try:
            return Run(job_dir.name, overrides, "ok", "", run.metrics())
        except AnomalyzooError as exc:  # one corrupt file must not hide the sweep's other runs
            return Run(job_dir.name, overrides, "incomplete", str(exc), {})
    if (job_dir / FAILED).is_file():
        try:
            error = read_json_object(job_dir / FAILED)["error"]
        except (AnomalyzooError, KeyError) as exc:
            error = f"unreadable {FAILED}: {exc}"
        return Run(job_dir.name, overrides, "failed", error, {})
    return Run(job_dir.name, overrides, "incomplete", f"no {METRICS} or {FAILED}", {})


def find_runs(sweep_dir: Path) -> list[Run]:
    """Every job of the sweep, in Hydra's job-number order; with temporal models among them,
    every finished run's metrics are those of the common frames (``on_common_frames``)."""
    jobs = [p.parent.parent for p in Path(sweep_dir).glob(f"*/{OVERRIDES.as_posix()}")]
    jobs.sort(key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name))
    return on_common_frames([read_run(j) for j in jobs], Path(sweep_dir))


def on_common_frames(runs: list[Run], sweep_dir: Path) -> list[Run]:
    """Runs whose warm-ups differ (temporal models, data/clips.py) re-evaluated from their
    stored errors on the frames the longest warm-up leaves (report/common_frames.py), so the
    table compares every run on the same frames; the cost columns stay the run's."""
    ok = [r for r in runs if r.status == "ok"]
    try:
        dirs = [RunDir(sweep_dir / r.name) for r in ok]
        if len({run_warmup(d) for d in dirs}) <= 1:
            return runs
        evaluations, common = evaluate_on_common(dirs)
    except AnomalyzooError as exc:  # a job without its stored errors: the table says why
        log.warning("sweep table: runs differ in warm-up frames, but %s; each run's own "
                    "metrics are shown, on different frames", exc)
        return runs
    log.info("sweep table: every run on the test frames after the longest clip's warm-up "
             "(%d native frames of each test video left out)", common)
    aligned = {r.name: {**e.metrics, "params": r.metrics.get("params"),
                        **{k: r.metrics[k] for k in COST if k in r.metrics},
                        "common_warmup_native_frames": common}
               for r, e in zip(ok, evaluations)}
    return [Run(r.name, r.overrides, r.status, r.error, aligned.get(r.name, r.metrics))
            for r in runs]


def summarize(sweep_dir: str | Path) -> dict[str, Path]:
    """Write summary.csv, summary.md and summary.png into ``sweep_dir``; returns their paths."""
    return write_summary(sweep_dir, find_runs(Path(sweep_dir)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m anomalyzoo.sweep.results",
                                     description="Rebuild the results table of a sweep directory.")
    parser.add_argument("sweep_dir", type=Path)
    args = parser.parse_args(argv)
    if not args.sweep_dir.is_dir():
        print(f"error: {args.sweep_dir}: not a directory", file=sys.stderr)
        return 2
    try:
        paths = summarize(args.sweep_dir)
    except AnomalyzooError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(paths["md"].read_text())
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

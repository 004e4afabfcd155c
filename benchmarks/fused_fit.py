"""How long does `model=fused_best` take to fit beside `model=best`, and where does its time go?

    python benchmarks/fused_fit.py [--overrides "trainer.max_epochs=1 data.stride=8"] [--keep DIR]

Two fresh processes, one after the other, each the real command line on the default
synthetic data (its frame cache warm once a run has decoded it):

    python -m anomalyzoo model=best run_dir=<tmp>/best [overrides]
    python -m anomalyzoo model=fused_best run_dir=<tmp>/fused [overrides]

(``hydra.run.dir`` points into <tmp> too, so Hydra's log file lands there, not in ./outputs).
One markdown table: the total wall of each process, the fused run's wall split into
  * before member 0: start-up, the one decode of every size the members need, and any pass
    the closed-form members share (engine/members.py fits those before the members' loop);
  * each member's fit, from the arrival of its log line "model=fused: training member i"
    (the child's output, read line by line and timed here as it arrives; where that line is
    missing, from the previous member's end) to the modification time of the member's
    ``members/i_<model>/metrics.json`` (written atomically, last, by its test stage), beside
    the member's own ``train_time_s`` from that file (a pass shared by several members is
    recorded as each one's);
  * the fused stage: from the last member's metrics.json to the process's exit (its
    calibration fit, test stage, report and exit);
and the ratio fused / best. Only log lines and run files are read: nothing of how members
train. Above the table: the date, the CPU with its fp32/bf16 matmul rates
(benchmarks/inference_paths.py), and the load average before and after.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as `python -m anomalyzoo` does, before torch

import argparse
import json
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from anomalyzoo.hardware import cores, cpu_has_bf16
from common.measure import cpu_name, loadavg, matmul_rates

RUNS = (("best", "best"), ("fused", "fused_best"))  # (run_dir name, model=)
MEMBER_LINE = re.compile(r"model=fused: training member (\d+)")
MEMBER_DIR = re.compile(r"(\d+)_(.+)")


def timed_run(model: str, run_dir: Path, overrides: list[str], log_file: Path) -> dict:
    """``python -m anomalyzoo model=<model> run_dir=<run_dir> overrides`` in a fresh process:
    its wall (s), start and end (epoch s), and when each member's log line arrived."""
    cmd = [sys.executable, "-m", "anomalyzoo", f"model={model}", f"run_dir={run_dir}",
           f"hydra.run.dir={run_dir.parent / (run_dir.name + '_hydra')}", *overrides]
    print(f"# {' '.join(cmd)}", file=sys.stderr, flush=True)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    members: dict[int, float] = {}
    start, t0 = time.time(), time.perf_counter()
    with open(log_file, "w") as log:
        # one pipe for both streams, read as lines arrive (Hydra logs to stdout, each record flushed)
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env=env)
        for line in proc.stdout:
            log.write(line)
            found = MEMBER_LINE.search(line)
            if found:
                members.setdefault(int(found.group(1)), time.time())
                print(f"# {model}: {line.strip()[-160:]}", file=sys.stderr, flush=True)
        code = proc.wait()
    wall = time.perf_counter() - t0
    if code != 0:
        sys.exit(f"error: model={model} exited with {code}; its output: {log_file}\n"
                 + "".join(log_file.read_text().splitlines(True)[-15:]))
    print(f"# model={model}: {wall:.1f} s", file=sys.stderr, flush=True)
    return {"wall": wall, "start": start, "end": start + wall, "member_lines": members,
            "metrics": read_metrics(run_dir)}


def read_metrics(run: Path) -> dict:
    path = run / "metrics.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def member_walls(run_dir: Path, timing: dict) -> list[dict]:
    """Each member of the fused run in ``run_dir``: its wall (log line -> metrics.json) and
    its own train_time_s, in member order."""
    found = sorted((int(m.group(1)), m.group(2), d) for d in (run_dir / "members").iterdir()
                   if d.is_dir() and (m := MEMBER_DIR.fullmatch(d.name)))
    rows, previous_end = [], None
    for i, name, d in found:
        metrics_file = d / "metrics.json"
        if not metrics_file.is_file():
            sys.exit(f"error: member {i} ({d}) wrote no metrics.json")
        end = metrics_file.stat().st_mtime
        start = timing["member_lines"].get(i, previous_end if previous_end is not None
                                           else timing["start"])
        rows.append({"member": i, "model": name, "start": start, "end": end, "wall": end - start,
                     "train_time_s": read_metrics(d).get("train_time_s"),
                     "from_line": i in timing["member_lines"]})
        previous_end = end
    return rows


def fmt(value, spec: str = ".1f") -> str:
    return "–" if value is None else format(value, spec)


def print_table(runs: dict, members: list[dict], rates: dict, load_before: str, overrides: list[str]):
    best, fused = runs["best"], runs["fused"]
    native = cpu_has_bf16()
    print(f"Fused fit: {time.strftime('%Y-%m-%d %H:%M %Z')}; {cpu_name()}, {cores()} cores, torch "
          f"{torch.__version__}, native bf16: {native}; matmul fp32 2048^3 {rates['fp32']:.1f} "
          f"GFLOP/s, bf16 {rates['bf16_n']}^3 {rates['bf16']:.1f} GFLOP/s; load average before "
          f"{load_before}, after {loadavg()}. Overrides (both runs): "
          f"{' '.join(overrides) or 'none'}.\n")
    print("| run / stage | wall s | share of the fused wall | fit s (metrics.json train_time_s) |")
    print("|---|---|---|---|")

    def row(name, wall, fit=None):
        print(f"| {name} | {fmt(wall)} | {fmt(100 * wall / fused['wall'], '.0f')} % | {fmt(fit, '.1f')} |")

    row("model=best", best["wall"], best["metrics"].get("train_time_s"))
    row("model=fused_best", fused["wall"])
    first = members[0]["start"] if members else fused["end"]
    row("· before member 0 (start-up, decoding every size, passes shared by members)",
        first - fused["start"])
    for m in members:
        mark = "" if m["from_line"] else " (from the previous member's end: no log line)"
        row(f"· member {m['member']} {m['model']}{mark}", m["wall"], m["train_time_s"])
    last = members[-1]["end"] if members else fused["start"]
    row("· fused stage (its calibration fit, test stage, report, exit)", fused["end"] - last,
        fused["metrics"].get("train_time_s"))
    print(f"\nRatio fused / best: {fused['wall'] / best['wall']:.2f}× wall "
          f"({fused['wall']:.1f} s / {best['wall']:.1f} s). Members' walls: from the "
          f"\"model=fused: training member i\" log line's arrival to the member's metrics.json; "
          f"members sharing one pass record its seconds each.")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--overrides", default="", help="extra overrides for both runs, one string "
                    "(e.g. \"data.root=/tmp/tiny trainer.max_epochs=1\")")
    ap.add_argument("--keep", type=Path, default=None,
                    help="write the two runs (and their logs) here instead of a temporary directory")
    args = ap.parse_args()
    overrides = shlex.split(args.overrides)
    load_before = loadavg()
    rates = matmul_rates(0.5, cpu_has_bf16())
    work = args.keep or Path(tempfile.mkdtemp(prefix="anomalyzoo-fused-fit-"))
    work.mkdir(parents=True, exist_ok=True)
    runs = {name: timed_run(model, work / name, overrides, work / f"{name}.log")
            for name, model in RUNS}
    members = member_walls(work / "fused", runs["fused"])
    print_table(runs, members, rates, load_before, overrides)
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"# runs and logs kept in {work}", file=sys.stderr)


if __name__ == "__main__":
    main()

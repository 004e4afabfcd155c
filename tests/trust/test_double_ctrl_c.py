"""Two Ctrl-C in quick succession on a realtime stream: the one line and exit 130, never an
exit by the signal itself or a traceback from an exit handler (the second press used to land
while the process was exiting)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import deadline, wait_for_first_frame


@pytest.mark.slow
@pytest.mark.parametrize("gap_s", [0.05, 0.2])
def test_a_second_ctrl_c_while_the_stream_stops_changes_nothing(trained_run, tiny_saras, tmp_path,
                                                                 gap_s):
    out = tmp_path / "stream"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "anomalyzoo", "task=stream", f"from_run={trained_run}",
         f"source={tiny_saras / 'test' / 'test_1.mp4'}", f"run_dir={out}",
         "stream.mode=realtime", "stream.pace_fps=10", "stream.stride=1", "infer.path=eager",
         "threads=1"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_first_frame(proc, out)
        proc.send_signal(signal.SIGINT)
        time.sleep(gap_s)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=deadline(60))
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr and "Exception ignored" not in stderr, stderr[-2000:]
    said = [line for line in stderr.splitlines() if line.startswith(("interrupted:", "error:"))]
    assert len(said) == 1 and said[0].startswith("interrupted: stream stopped by Ctrl-C"), stderr
    summary = json.loads((out / "stream_summary.json").read_text())
    assert summary["stopped_by"] == "interrupt" and summary["frames_scored"] >= 1

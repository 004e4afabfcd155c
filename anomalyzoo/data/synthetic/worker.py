"""Child process entry: render a batch of video jobs sent as JSON on stdin.

A fresh interpreter per batch (not multiprocessing) so that the caller's
``__main__`` is never re-imported and its threads (torch, OpenMP) are never
forked. Results go, as JSON, to the file named in the payload (in the parent's
private temporary directory), not stdout, so stray library output cannot corrupt them;
stdout carries the frames written so far, for the parent's progress bar.
"""
from __future__ import annotations

import json
import sys

import cv2

from .writer import PROGRESS_PREFIX, VideoJob, render_job


def report(frames: int) -> None:
    if frames:
        print(f"{PROGRESS_PREFIX}{frames}", flush=True)


def main() -> None:
    payload = json.load(sys.stdin)
    cv2.setNumThreads(1)  # one process per core already
    results = [render_job(VideoJob.from_json(job), payload["root"], report).to_json()
               for job in payload["jobs"]]
    with open(payload["results"], "w") as f:
        json.dump(results, f)


if __name__ == "__main__":
    main()

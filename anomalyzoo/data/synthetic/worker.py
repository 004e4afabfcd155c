"""Child process entry: render a batch of video jobs sent pickled on stdin.

A fresh interpreter per batch (not multiprocessing) so that the caller's
``__main__`` is never re-imported and its threads (torch, OpenMP) are never
forked. Results go to the file named in the payload, not stdout, so stray
library output cannot corrupt them.
"""
from __future__ import annotations

import pickle
import sys

import cv2

from .writer import render_job


def main() -> None:
    jobs, root, result_path = pickle.load(sys.stdin.buffer)
    cv2.setNumThreads(1)  # one process per core already
    results = [render_job(job, root) for job in jobs]
    with open(result_path, "wb") as f:
        pickle.dump(results, f)


if __name__ == "__main__":
    main()

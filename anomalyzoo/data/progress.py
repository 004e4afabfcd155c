"""One progress bar for a long step (a synthetic copy's rendering, the frame cache's decode).

The bar is tqdm's, on stderr, and only where stderr is a terminal (tqdm's ``disable=None``):
a log file, CI or a test's captured output gets no bar. The step logs its own one summary
line when done, whatever the terminal; ``seconds`` is how long it ran.
"""
from __future__ import annotations

import sys
import threading
import time

from tqdm import tqdm


class Progress:
    """A count towards ``total`` that any thread may advance."""

    def __init__(self, total: int, unit: str, desc: str, initial: int = 0):
        self.count = initial
        self._lock = threading.Lock()
        self._start = time.perf_counter()
        # leave=False: the step's summary line takes the bar's place
        self._bar = tqdm(total=total, initial=initial, unit=unit, desc=desc, file=sys.stderr,
                         disable=None, leave=False, dynamic_ncols=True)

    def advance(self, n: int = 1) -> None:
        with self._lock:
            self.count += n
            self._bar.update(n)

    @property
    def seconds(self) -> float:
        return time.perf_counter() - self._start

    def close(self) -> None:
        self._bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""One progress bar for a long step (a synthetic copy's rendering, the frame cache's decode).

The bar is tqdm's, on stderr, and only where stderr is a terminal (tqdm's ``disable=None``):
a log file, CI or a test's captured output gets no bar. The step logs its own one summary
line when done, whatever the terminal; ``seconds`` is how long it ran.

While a bar is shown, the root logger's console handler (Hydra's, on stdout) writes through
``tqdm.write``, which takes the bar away for the line and draws it again below, so a line
logged meanwhile, from any thread, does not cut the bar in two; the log file's handler is left
as it is. Bars shown at once (two loads in threads) share one redirect, undone by the last.
"""
from __future__ import annotations

import sys
import threading
import time
from contextlib import ExitStack

from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

_shown_lock = threading.Lock()
_shown: set[int] = set()  # id() of each bar on screen now
_redirect = ExitStack()


class Progress:
    """A count towards ``total`` that any thread may advance."""

    def __init__(self, total: int, unit: str, desc: str, initial: int = 0):
        self.count = initial
        self._lock = threading.Lock()
        self._start = time.perf_counter()
        # leave=False: the step's summary line takes the bar's place
        self._bar = tqdm(total=total, initial=initial, unit=unit, desc=desc, file=sys.stderr,
                         disable=None, leave=False, dynamic_ncols=True)
        if not self._bar.disable:
            with _shown_lock:
                if not _shown:
                    _redirect.enter_context(logging_redirect_tqdm())
                _shown.add(id(self))

    def advance(self, n: int = 1) -> None:
        with self._lock:
            self.count += n
            self._bar.update(n)

    @property
    def seconds(self) -> float:
        return time.perf_counter() - self._start

    def close(self) -> None:
        self._bar.close()
        with _shown_lock:
            if id(self) in _shown:
                _shown.discard(id(self))
                if not _shown:
                    _redirect.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

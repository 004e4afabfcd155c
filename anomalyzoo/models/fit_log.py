"""The one line a closed-form fit (feature_gauss, colorhist, padim, patchcore) logs when done.

Its pass over the training frames is a Lightning epoch, whose bar shows the progress; this line
says what was fitted, on how much, and how long the pass took, from its first batch to the fit.
"""
from __future__ import annotations

import logging
import time

import torch

log = logging.getLogger(__name__)


class FitClock:
    """When the first batch of a fit in progress was observed."""

    def __init__(self) -> None:
        self.since: float | None = None

    def observed(self) -> None:
        if self.since is None:
            self.since = time.perf_counter()

    def done(self, model: str, fitted: str) -> None:
        """Log ``model=<model>: fitted <fitted> in N s`` (once, on DDP rank 0) and restart."""
        since, self.since = self.since, None
        if torch.distributed.is_available() and torch.distributed.is_initialized() \
                and torch.distributed.get_rank() != 0:
            return
        took = "" if since is None else f" in {time.perf_counter() - since:.1f} s"
        log.info("model=%s: fitted %s%s", model, fitted, took)

"""Wall time per part of the fleet step, and the terminal progress bar of a run.

Shared by the fleet engine (`workers.pack`) and its benchmarks: `Timer.totals` is what a
job's summary.json records under `timing_s` (seconds per part, summed over the run).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any


class Timer:
    """Accumulates wall time (s) per part of the fleet step: `lap(part)` charges the time
    since the last lap to `part` (`fleetpipe bench fleet` reads the totals)."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, part: str) -> None:
        now = time.perf_counter()
        self.totals[part] = self.totals.get(part, 0.0) + now - self._last
        self._last = now


def progress_bar(enabled: bool | None, total: int, label: str
                 ) -> tuple[Any | None, Callable[[], None]]:
    """(bar, advance): a rich progress bar of `total` steps on a terminal (`enabled` None:
    only when stderr is one) and the function that advances it by one step; (None, a no-op)
    otherwise. The caller stops a bar it got."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return None, lambda: None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    bar = Progress("[bold]{task.description}", BarColumn(), MofNCompleteColumn(),
                   TimeRemainingColumn(), transient=True)
    handle = bar.add_task(label, total=total)
    bar.start()
    return bar, lambda: bar.advance(handle)

"""Wall time per part of the fleet step, and the terminal progress bar of a run.

Shared by the fleet engine (`workers.pack`) and its benchmarks: `Timer.totals` is what a
job's summary.json records under `timing_s` (seconds per part, summed over the run).
"""

from __future__ import annotations

import json
import os
import pathlib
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


PROGRESS_FILE = "progress.json"


class ProgressFiles:
    """Each running job's `progress.json` in its folder: {"step": steps done, "steps": T,
    "robots": N, "loop_started": unix s, "updated": unix s}, rewritten (atomically) at most
    every `every_s` seconds and at the last step, so that another process (`fleetpipe
    status`) can tell how far a job is and how fast it goes. `folders`: the jobs' folders
    (None: write nothing)."""

    def __init__(self, folders: list[str | None], steps: int, robots: int,
                 every_s: float = 10.0) -> None:
        self.paths = [pathlib.Path(f) / PROGRESS_FILE for f in folders if f]
        self.steps, self.robots, self.every_s = int(steps), int(robots), float(every_s)
        self.started = time.time()
        self._last = -float("inf")
        self.write(0)

    def write(self, done: int) -> None:
        now = time.time()
        text = json.dumps({"step": int(done), "steps": self.steps, "robots": self.robots,
                           "loop_started": self.started, "updated": now})
        for path in self.paths:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.name}.{os.getpid()}")
                tmp.write_text(text)
                os.replace(tmp, path)
            except OSError:  # progress is a courtesy: never fail a job over it
                pass
        self._last = now

    def step(self, t: int) -> None:
        """Fleet step t (0-based) finished."""
        if t + 1 >= self.steps or time.time() - self._last >= self.every_s:
            self.write(t + 1)

"""Fault hooks: where a test makes a sweep fail on purpose, in the driver and in a job.

Job faults: a job's `fault` setting (`{raise_error: str|null, crash_process: k, delay_s}`)
is applied by the worker wrapper (`pipeline.run.worker.execute_unit`) before the job runs:
crash the worker process on the job's first k starts (`os._exit(CRASH_EXIT_CODE)`), sleep
`delay_s`, raise `InjectedFault(raise_error)`.

Fault points: named places in the driver where a test can make it die on purpose.

`FLEETPIPE_FAULT=<point>[@<k>][,<point>[@<k>]...]` in the driver's environment makes the
driver `os._exit(FAULT_EXIT_CODE)` the k-th time (default the first) it reaches `<point>`:
no cleanup, no exception, no flush, the same as a SIGKILL at exactly that moment. Each one
sits in a window that a kill at a random time would hit only now and then:

- `die_after_job_outputs`: a job's outputs are on disk and in the manifest as done; its
  MLflow run is not logged yet.
- `die_mid_job_log`: the job's MLflow run is created (RUNNING, params and metrics logged),
  its artifacts and final status are not.

Unset (the normal case) the check is one dictionary lookup.
"""

from __future__ import annotations

import os
import time
import traceback
from collections import Counter
from collections.abc import Sequence
from typing import Any

FAULT_ENV = "FLEETPIPE_FAULT"
FAULT_EXIT_CODE = 86
POINTS = ("die_after_job_outputs", "die_mid_job_log")
CRASH_EXIT_CODE = 77  # what an injected worker crash exits with

_hits: Counter[str] = Counter()


def parse_faults(text: str) -> dict[str, int]:
    """`point[@k],...` -> {point: k}; raises ValueError naming a bad entry."""
    faults: dict[str, int] = {}
    for entry in filter(None, (part.strip() for part in text.split(","))):
        point, _, count = entry.partition("@")
        if point not in POINTS:
            raise ValueError(f"{FAULT_ENV}: unknown fault point {point!r} "
                             f"(valid: {', '.join(POINTS)})")
        try:
            faults[point] = int(count) if count else 1
        except ValueError:
            raise ValueError(f"{FAULT_ENV}: {entry!r}: the count after @ is not an integer") \
                from None
        if faults[point] < 1:
            raise ValueError(f"{FAULT_ENV}: {entry!r}: the count after @ must be >= 1")
    return faults


def fault_point(point: str) -> None:
    """Die here if FLEETPIPE_FAULT asks for this point and this is its k-th visit."""
    text = os.environ.get(FAULT_ENV)
    if not text:
        return
    wanted = parse_faults(text).get(point)
    if wanted is None:
        return
    _hits[point] += 1
    if _hits[point] == wanted:
        os._exit(FAULT_EXIT_CODE)


class InjectedFault(RuntimeError):
    """Raised on purpose by a job whose spec has fault.raise_error (tests)."""


def apply_job_faults(specs: Sequence[dict[str, Any]], attempts: Sequence[int]) -> dict[int, str]:
    """Apply the `fault` of each spec (its job started for the `attempts[i]`-th time): crash
    this process if any job asks for it on this start (a crash kills every job in the
    process, like a segfault would), sleep the longest `delay_s`, and fail each job with a
    `raise_error`. Returns {index of a failed job: its traceback}."""
    faults = [s.get("fault") or {} for s in specs]
    if any(a <= f.get("crash_process", 0) for a, f in zip(attempts, faults, strict=True)):
        os._exit(CRASH_EXIT_CODE)  # a hard crash: no cleanup, no exception
    delay = max((f.get("delay_s") or 0.0) for f in faults)
    if delay:
        time.sleep(delay)
    errors: dict[int, str] = {}
    for i, fault in enumerate(faults):
        if fault.get("raise_error"):
            try:
                raise InjectedFault(fault["raise_error"])
            except InjectedFault:
                errors[i] = traceback.format_exc()
    return errors

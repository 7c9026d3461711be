"""One job of the paper: N robots learn from H humans through an allocation policy.

`run_job(spec) -> summary` is the fleet engine (`workers.pack.run_pack`) on a pack of one:
it reads a plain dict (fields and defaults in `workers.job_spec`), runs the fleet step
(rules.md#fleet-step) T times (the steps are listed in `workers.pack`) and writes
`timeseries.parquet` and `summary.json` into `spec["out_dir"]` atomically
(`workers.job.JobParts`).
"""

from __future__ import annotations

from typing import Any

from workers.job_spec import resolve_spec


def run_job(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one (task, network, policy, seed) job; returns the summary written to disk.

    A bad spec raises ValueError before any work; a failure during the run raises what the
    engine caught (RuntimeError with the engine's report where it raised nothing itself,
    e.g. non-finite observations)."""
    from workers.pack import run_pack

    (outcome,) = run_pack([resolve_spec(spec)])
    if not outcome["ok"]:
        if outcome["exception"] is not None:
            raise outcome["exception"]
        raise RuntimeError(outcome["traceback"])
    return outcome["summary"]

"""A stand-in for workers.fleet.run_job for the sweep tests: same files, same schema
(workers.metrics), numbers drawn from the spec's seed and id, so identical specs give
identical Parquet bit for bit. Takes milliseconds; tests slow jobs down with fault.delay_s.
Loaded by path (`--job-fn tests/sweep_fake_job.py:run_job`), so Ray workers need no
PYTHONPATH."""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any

import numpy as np

from tasks.atomic import write_json_atomic, write_parquet_atomic
from workers.metrics import MetricsRecorder, final_metrics


def run_job(spec: dict[str, Any]) -> dict[str, Any]:
    started = time.perf_counter()
    out = Path(spec["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256(spec["job_id"].encode()).digest()
    rng = np.random.default_rng([spec["seed"], int.from_bytes(digest[:8], "little")])
    steps, n, h = spec["steps"], spec["n_robots"], spec["n_humans"]
    recorder = MetricsRecorder(steps, n_humans=h, n_robots=n)
    counts = rng.integers(0, [3, 2, 2, n, h + 1, h + 1, 2, 2], size=(steps, 8))
    rewards = rng.random(steps)
    for t in range(steps):
        s, v, r, idle, effort, att, fail, sw = (int(x) for x in counts[t])
        recorder.record(t, successes=s, violations=v, hard_resets=r, idle=idle,
                        human_effort=effort, attempts=att, failed_attempts=min(fail, att),
                        reward=float(rewards[t]), switches=sw)
    frame = recorder.to_frame()
    write_parquet_atomic(frame, out / "timeseries.parquet")
    summary = {"job_id": spec["job_id"], "spec": spec, "final": final_metrics(frame),
               "versions": {"fake_job": "1"}, "wall_time_s": time.perf_counter() - started}
    write_json_atomic(summary, out / "summary.json")
    return summary

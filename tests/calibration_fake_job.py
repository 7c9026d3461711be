"""A stand-in job for the calibration tests: human effort is a known, monotone function of
the policy's thresholds (the spec's policy overrides), so the calibrated values are known.
Loaded by path (`tests/calibration_fake_job.py:run_job`). Busy fraction of the humans:
0.5 - 0.05 * log2(u_thresh / 0.0003) for the threshold policies (0.5 at u_thresh 0.0003),
0.5 - 0.1 * thresh for ft, budget / (T x H) for random (its busy humans are budget / T), and
always 0.9 for n_fd (whose effort no threshold moves)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from tasks.atomic import write_json_atomic, write_parquet_atomic
from workers.metrics import MetricsRecorder, final_metrics


def busy_fraction(policy: str, params: dict[str, Any], steps: int = 1, humans: int = 1
                  ) -> float:
    if policy == "n_fd":
        return 0.9
    if policy == "random":  # busy humans = budget / T, as the real policy
        return min(params["budget"] / (steps * humans), 1.0)
    if policy == "ft":
        level = 0.5 - 0.1 * params["thresh"]
    else:
        level = 0.5 - 0.05 * math.log2(params["u_thresh"] / 0.0003)
    return min(max(level, 0.0), 1.0)


def run_job(spec: dict[str, Any]) -> dict[str, Any]:
    out = Path(spec["out_dir"])
    steps, h = spec["steps"], spec["n_humans"]
    params = {"budget": 0.0, **(spec.get("overrides") or {}).get("policy_params", {})}
    level = busy_fraction(spec["policy"], params, steps, h)
    cum = np.floor(np.arange(steps + 1) * level * h)
    recorder = MetricsRecorder(steps, n_humans=h, n_robots=spec["n_robots"])
    for t in range(steps):
        recorder.record(t, successes=1, violations=0, hard_resets=0, idle=0,
                        human_effort=int(cum[t + 1] - cum[t]), attempts=0, failed_attempts=0,
                        reward=1.0, switches=0)
    frame = recorder.to_frame()
    write_parquet_atomic(frame, out / "timeseries.parquet")
    summary = {"job_id": spec["job_id"], "spec": spec, "final": final_metrics(frame),
               "versions": {"fake_job": "1"}, "wall_time_s": 0.0}
    write_json_atomic(summary, out / "summary.json")
    return summary

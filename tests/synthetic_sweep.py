"""Synthetic sweep folders with the real job-output layout (docs/DESIGN.md "Job output"),
for testing tracking and aggregation without running the fleet.

Each job's counters are drawn from a generator seeded by its cell, with rates that depend
on the policy and network so that tables and figures have something to tell apart. The
timeseries goes through `workers.metrics.MetricsRecorder`, the same code real jobs use.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from tasks.atomic import write_json_atomic, write_parquet_atomic
from workers.metrics import MetricsRecorder, final_metrics

POLICY_SKILL = {"random": 0.2, "ft": 0.35, "fe": 0.3, "fd": 0.4, "n_fd": 0.45, "n_asa": 0.55,
                "asa": 0.6}
NETWORK_QUALITY = {"always": 1.0, "mixed_scarce": 0.7, "ookla": 0.8, "5g": 0.6,
                   "changing_scarce": 0.5}


def job_id(spec: dict[str, Any]) -> str:
    canon = json.dumps({k: v for k, v in spec.items() if k != "out_dir"}, sort_keys=True)
    digest = hashlib.sha256(canon.encode()).hexdigest()[:8]
    return f"{spec['task']}-{spec['network']}-{spec['policy']}-s{spec['seed']}-{digest}"


def make_spec(task: str, network: str, policy: str, seed: int, **fields: Any) -> dict[str, Any]:
    spec = {"task": task, "network": network, "policy": policy, "seed": seed, "n_robots": 20,
            "n_humans": 2, "steps": 40, "t_T": 5, "t_R": 5, "t_B": 5, "backend": "cpu",
            "overrides": {}}
    spec.update(fields)
    spec["job_id"] = job_id(spec)
    return spec


def write_job(sweep_dir: Path, spec: dict[str, Any]) -> Path:
    """Write jobs/<job_id>/timeseries.parquet and summary.json; returns the job folder."""
    out = Path(sweep_dir) / "jobs" / spec["job_id"]
    cell = f"{spec['task']}|{spec['network']}|{spec['policy']}|{spec['seed']}|{spec['n_humans']}"
    cell += f"|{spec['t_T']}|{spec['t_R']}"
    rng = np.random.default_rng(int(hashlib.sha256(cell.encode()).hexdigest()[:12], 16))
    skill = POLICY_SKILL.get(spec["policy"], 0.3) * NETWORK_QUALITY.get(spec["network"], 0.7)
    n, h, steps = spec["n_robots"], spec["n_humans"], spec["steps"]
    recorder = MetricsRecorder(steps, n_humans=h, n_robots=n)
    for t in range(steps):
        attempts = int(rng.integers(0, h + 1))
        failed = int(rng.binomial(attempts, 1.0 - NETWORK_QUALITY.get(spec["network"], 0.7)))
        recorder.record(
            t, successes=int(rng.binomial(n, 0.05 * skill + 0.01)),
            violations=int(rng.binomial(n, 0.02)), hard_resets=int(rng.integers(0, 2)),
            idle=int(rng.integers(0, 4)), human_effort=int(rng.integers(0, h + 1)) + failed,
            attempts=attempts, failed_attempts=failed, reward=float(rng.normal(n * skill, 1.0)),
            switches=int(rng.integers(0, 2)))
    frame = recorder.to_frame()
    write_parquet_atomic(frame, out / "timeseries.parquet")
    summary = {"job_id": spec["job_id"], "spec": {**spec, "out_dir": str(out)},
               "final": final_metrics(frame),
               "versions": {"git_commit": "0" * 40, "numpy": np.__version__},
               "wall_time_s": 1.5}
    write_json_atomic(summary, out / "summary.json")
    return out


def make_sweep(sweep_dir: Path, tasks: tuple[str, ...] = ("ball_balance", "allegro_hand"),
               networks: tuple[str, ...] = ("always", "mixed_scarce"),
               policies: tuple[str, ...] = ("random", "fd", "asa"), seeds: tuple[int, ...] = (0, 1),
               skip: frozenset[tuple[str, str, str, int]] = frozenset(),
               **fields: Any) -> list[dict[str, Any]]:
    """A full grid of synthetic jobs minus the (task, network, policy, seed) cells in `skip`;
    returns the specs of every job of the grid (written or not), in grid order."""
    specs = []
    for task in tasks:
        for network in networks:
            for policy in policies:
                for seed in seeds:
                    spec = make_spec(task, network, policy, seed, **fields)
                    specs.append(spec)
                    if (task, network, policy, seed) not in skip:
                        write_job(sweep_dir, spec)
    return specs

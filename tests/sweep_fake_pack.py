"""A stand-in for workers.pack.run_pack for the sweep tests: each job of the pack is the
fake job (tests/sweep_fake_job.py), and the pack appends one line {jobs, start, end, gpus,
pid} to packs.log in the sweep folder, so tests can see which packs ran when and where.
Loaded by path (`--pack-fn tests/sweep_fake_pack.py:run_pack`)."""

from __future__ import annotations

import fcntl
import json
import os
import time
from pathlib import Path
from typing import Any

import ray

from pipeline.run.worker import load_job_fn

fake_run_job = load_job_fn(f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job")

PACK_SECONDS = 1.0  # long enough for packs on different GPUs to overlap


def run_pack(specs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    start = time.time()
    time.sleep(PACK_SECONDS)
    results = [{"job_id": s["job_id"], "ok": True, "traceback": None,
                "summary": fake_run_job(s)} for s in specs]
    line = {"jobs": [s["job_id"] for s in specs], "start": start, "end": time.time(),
            "gpus": [str(g) for g in ray.get_gpu_ids()], "pid": os.getpid(),
            "threads": specs[0]["threads"]}
    log = Path(specs[0]["out_dir"]).parents[1] / "packs.log"
    with open(log, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        f.write(json.dumps(line) + "\n")
    return results

"""A stand-in for workers.pack.run_pack for the sweep tests: each job of the pack is the
fake job (tests/sweep_fake_job.py), and the pack appends one line {jobs, start, end, gpus,
pid} to packs.log in the sweep folder, so tests can see which packs ran when and where.
Loaded by path (`--pack-fn tests/sweep_fake_pack.py:run_pack`).

Packs that fail, set by `fake_pack.json` in the sweep folder (a file, so that Ray's
workers read what the test wrote): `run_pack_that_fits` runs out of memory (raises
torch.cuda.OutOfMemoryError, or MemoryError with {"error": "MemoryError"}) when it holds
more than {"fits": K} jobs; `run_pack_that_dies` finishes {"die_after": M} jobs, then kills
its own process (os._exit) the first time (a marker file `died` remembers it; created
exclusively, so that of two packs that get there at once only one dies)."""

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
            "threads": specs[0]["threads"],
            "allocation_workers": specs[0].get("allocation_workers")}
    log = Path(specs[0]["out_dir"]).parents[1] / "packs.log"
    with open(log, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        f.write(json.dumps(line) + "\n")
    return results


def _log(specs: list[dict[str, Any]], start: float, **extra: Any) -> None:
    line = {"jobs": [s["job_id"] for s in specs], "start": start, "end": time.time(),
            "gpus": [str(g) for g in ray.get_gpu_ids()], "pid": os.getpid(),
            "threads": specs[0]["threads"],
            "allocation_workers": specs[0].get("allocation_workers"), **extra}
    with open(_sweep_dir(specs) / "packs.log", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        f.write(json.dumps(line) + "\n")


def _sweep_dir(specs: list[dict[str, Any]]) -> Path:
    return Path(specs[0]["out_dir"]).parents[1]


def _settings(specs: list[dict[str, Any]]) -> dict[str, Any]:
    path = _sweep_dir(specs) / "fake_pack.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def run_pack_that_fits(specs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    start = time.time()
    settings = _settings(specs)
    if len(specs) > settings.get("fits", len(specs)):
        _log(specs, start, oom=True)
        if settings.get("error") == "MemoryError":
            raise MemoryError(f"a pack of {len(specs)} jobs does not fit")
        import torch

        raise torch.cuda.OutOfMemoryError(
            f"CUDA out of memory. Tried to allocate 2.00 GiB for a pack of {len(specs)} jobs")
    results = [{"job_id": s["job_id"], "ok": True, "traceback": None,
                "summary": fake_run_job(s)} for s in specs]
    _log(specs, start)
    return results


def _first_to_create(path: Path) -> bool:
    """Create `path` if no process has: True for exactly one caller (O_EXCL)."""
    try:
        os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


def run_pack_that_dies(specs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    start = time.time()
    settings = _settings(specs)
    marker = _sweep_dir(specs) / "died"
    results = []
    for i, spec in enumerate(specs):
        if i == settings.get("die_after") and _first_to_create(marker):
            marker.write_text(json.dumps({"pid": os.getpid(), "after": i}))
            _log(specs, start, died_after=i)
            os._exit(1)
        results.append({"job_id": spec["job_id"], "ok": True, "traceback": None,
                        "summary": fake_run_job(spec)})
    _log(specs, start)
    return results

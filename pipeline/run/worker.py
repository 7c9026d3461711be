"""The worker side of a sweep: one Ray task runs one unit, a pack of jobs in one process.
An unpacked job is a pack of one: `workers.pack.run_pack([spec])` writes the files
`fleetpipe job` writes for the same spec.

`execute_unit` records each job's start in its `runs.log`, applies the jobs' `fault`
settings (pipeline/run/faults.py), runs the rest through the pack function and reports
each job's outcome; it never raises for a job's failure.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import platform
import socket
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import ray

from pipeline.run.faults import apply_job_faults
from pipeline.run.manifest import record_start, storage_error

DEFAULT_PACK_FN = "workers.pack:run_pack"  # specs -> [{job_id, ok, traceback, exception}]


def load_job_fn(ref: str) -> Callable[[dict], dict]:
    """`package.module:function` or `/path/to/file.py:function`."""
    module, _, attr = ref.rpartition(":")
    if not module or not attr:
        raise ValueError(f"job function {ref!r} is not 'module:function' or 'file.py:function'")
    if module.endswith(".py"):
        name = f"_fleetpipe_job_{abs(hash(module))}"
        if name not in sys.modules:
            spec = importlib.util.spec_from_file_location(name, module)
            if spec is None or spec.loader is None:
                raise ImportError(f"cannot load job module from {module}")
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
            sys.modules[name] = mod
        return getattr(sys.modules[name], attr)
    return getattr(importlib.import_module(module), attr)



def one_at_a_time(job_fn: str) -> Callable[[list[dict]], list[dict[str, Any]]]:
    """A pack function that runs a one-job function (`module:function` or
    `file.py:function`, spec -> summary, raising on failure) on each spec in turn."""
    run_job = load_job_fn(job_fn)

    def run(specs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        outcomes = []
        for spec in specs:
            try:
                run_job(spec)
                outcomes.append({"job_id": spec["job_id"], "ok": True, "traceback": None,
                                 "exception": None})
            except Exception as e:  # noqa: BLE001 - any job error is a failed job
                outcomes.append({"job_id": spec["job_id"], "ok": False,
                                 "traceback": traceback.format_exc(), "exception": e})
        return outcomes

    return run


def execute_unit(specs: list[dict[str, Any]], pack_id: str | None = None,
                 pack_fn: str = DEFAULT_PACK_FN,
                 job_fn: str | None = None) -> list[dict[str, Any]]:
    """Run one unit (a pack, or with `pack_id` None one job) in this (worker) process;
    never raises. Records the start in each job's `runs.log` (a pack's with the pack and
    the GPUs), applies each job's `fault` (a crash kills the whole unit; an injected error
    fails that job only), then runs the rest through `pack_fn`, or with `job_fn` (tests) one
    after another through that one-job function. Returns one {job_id, ok, traceback, job_s,
    attempt, node, pid, gpus, storage_error} per spec, in order: job_s is the unit's wall
    time (seconds), storage_error what said the job's folder cannot be written (disk full,
    read-only), else None."""
    node = ray.util.get_node_ip_address() if ray.is_initialized() else socket.gethostname()
    gpus = [str(g) for g in ray.get_gpu_ids()] if ray.is_initialized() else []
    pid = os.getpid()
    start = {"time": time.time(), "pid": pid, "node": node, "host": platform.node()}
    if pack_id is not None:
        start.update(pack=pack_id, gpus=gpus)
    try:
        attempts = [record_start(Path(s["out_dir"]), start) for s in specs]
    except OSError as e:
        storage = storage_error(e, Path(specs[0]["out_dir"]).parent)
        if storage is None:
            raise
        error = traceback.format_exc()
        return [{"job_id": s["job_id"], "ok": False, "traceback": error, "job_s": None,
                 "attempt": None, "node": node, "pid": pid, "gpus": gpus,
                 "storage_error": storage} for s in specs]
    started = time.perf_counter()
    errors = apply_job_faults(specs, attempts)
    storage: dict[int, str | None] = {}  # what said a job's folder cannot be written
    run = [i for i in range(len(specs)) if i not in errors]
    if run:
        try:
            run_pack = one_at_a_time(job_fn) if job_fn else load_job_fn(pack_fn)
            outcomes = run_pack([specs[i] for i in run])
            for i, outcome in zip(run, outcomes, strict=True):
                if not outcome["ok"]:
                    errors[i] = outcome["traceback"]
                    storage[i] = storage_error(outcome.get("exception"),
                                               Path(specs[i]["out_dir"]))
        except Exception as e:  # noqa: BLE001 - the pack failed: each of its jobs failed
            error = traceback.format_exc()
            for i in run:
                errors[i] = error
                storage[i] = storage_error(e, Path(specs[i]["out_dir"]))
    job_s = time.perf_counter() - started
    return [{"job_id": s["job_id"], "ok": i not in errors, "traceback": errors.get(i),
             "job_s": job_s, "attempt": attempts[i], "node": node, "pid": pid, "gpus": gpus,
             "storage_error": storage.get(i)} for i, s in enumerate(specs)]

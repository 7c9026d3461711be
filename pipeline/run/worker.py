"""The worker side of a sweep: one Ray task runs one unit, a pack of jobs in one process.
An unpacked job is a pack of one: `workers.pack.run_pack([spec])` writes the files
`fleetpipe job` writes for the same spec.

`execute_unit` records each job's start in its `runs.log`, applies the jobs' `fault`
settings (pipeline/run/faults.py), runs the rest through the pack function and reports
each job's outcome; it never raises for a job's failure. Two outcomes are the unit's, not
its jobs': a job whose outputs are already a finished result when the unit starts (Ray
retries a unit whose process died: the jobs it finished before it died are not rerun) is
reported done without running, and a pack that runs out of memory (`is_out_of_memory`)
reports `oom` for its jobs, so that the driver splits it (pipeline/run/scheduler.py).
"""

from __future__ import annotations

import gc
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
from pipeline.run.manifest import check_job_outputs, read_starts, record_start, storage_error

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



def is_out_of_memory(exc: BaseException | None) -> bool:
    """Whether `exc` (or an exception it was raised from) says that memory ran out: a
    MemoryError, torch.cuda.OutOfMemoryError (any `OutOfMemoryError`, Ray's too), or a
    RuntimeError of CUDA / cuBLAS saying "out of memory"."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, MemoryError) or type(exc).__name__ == "OutOfMemoryError":
            return True
        if isinstance(exc, RuntimeError) and "out of memory" in str(exc).lower():
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _release_memory() -> None:
    """After an out-of-memory error: give back what the failed pack held (this worker
    process runs the next unit)."""
    gc.collect()
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            if torch.cuda.is_available():
                torch.cuda.empty_cache()
        except Exception:  # noqa: BLE001 - nothing more to free
            pass


def _finished(spec: dict[str, Any]) -> bool:
    """The job's outputs are a finished result already (an earlier attempt of this unit
    wrote them: the driver clears a job's outputs before it submits the job)."""
    steps = spec.get("steps")
    return isinstance(steps, int) and check_job_outputs(
        Path(spec["out_dir"]), spec["job_id"], steps) is None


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
    never raises. Jobs whose outputs are already a finished result (an earlier attempt of
    this unit wrote them before its process died) are not run again. Of the others:
    records the start in each job's `runs.log` (a pack's with the pack and the GPUs),
    applies each job's `fault` (a crash kills the whole unit; an injected error fails that
    job only), then runs them through `pack_fn`, or with `job_fn` (tests) one after another
    through that one-job function. Returns one {job_id, ok, traceback, job_s, attempt,
    node, pid, gpus, storage_error, oom, reused} per spec, in order: job_s is the unit's
    wall time (seconds; None for a job not run again), storage_error what said the job's
    folder cannot be written (disk full, read-only), else None; oom whether the job failed
    because memory ran out (`is_out_of_memory`); reused whether its outputs were there
    already."""
    finished = {i for i, spec in enumerate(specs) if _finished(spec)}
    todo = [spec for i, spec in enumerate(specs) if i not in finished]
    ran = iter(_run_unit(todo, pack_id, pack_fn, job_fn) if todo else [])
    node = ray.util.get_node_ip_address() if ray.is_initialized() else socket.gethostname()
    gpus = [str(g) for g in ray.get_gpu_ids()] if ray.is_initialized() else []
    return [{"job_id": spec["job_id"], "ok": True, "traceback": None, "job_s": None,
             "attempt": len(read_starts(Path(spec["out_dir"]))), "node": node,
             "pid": os.getpid(), "gpus": gpus, "storage_error": None, "oom": False,
             "reused": True} if i in finished else next(ran)
            for i, spec in enumerate(specs)]


def _run_unit(specs: list[dict[str, Any]], pack_id: str | None, pack_fn: str,
              job_fn: str | None) -> list[dict[str, Any]]:
    """`execute_unit` for the jobs that are not finished yet."""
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
                 "storage_error": storage, "oom": False, "reused": False} for s in specs]
    started = time.perf_counter()
    errors = apply_job_faults(specs, attempts)
    storage: dict[int, str | None] = {}  # what said a job's folder cannot be written
    oom: set[int] = set()  # jobs that failed because memory ran out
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
                    if is_out_of_memory(outcome.get("exception")):
                        oom.add(i)
        except Exception as e:  # noqa: BLE001 - the pack failed: each of its jobs failed
            error = traceback.format_exc()
            for i in run:
                errors[i] = error
                storage[i] = storage_error(e, Path(specs[i]["out_dir"]))
            if is_out_of_memory(e):
                oom.update(run)
    if oom:
        _release_memory()
    job_s = time.perf_counter() - started
    return [{"job_id": s["job_id"], "ok": i not in errors, "traceback": errors.get(i),
             "job_s": job_s, "attempt": attempts[i], "node": node, "pid": pid, "gpus": gpus,
             "storage_error": storage.get(i), "oom": i in oom, "reused": False}
            for i, s in enumerate(specs)]

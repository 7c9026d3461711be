"""The scheduling loop: submit units (one job, or a pack) as Ray tasks, at most
`max_parallel` in flight, each with its CPU/GPU share and Ray's retries for a crashed
worker or a lost node; wait; record every job's result in its folder and the manifest as
it comes, and call the tracking hook. Ctrl-C (or SIGTERM) cancels the running units and
leaves their jobs pending; a folder that cannot be written stops the loop
(SweepFolderUnwritable).

Packs fail safely. A pack that runs out of memory (the worker reports `oom`: a MemoryError,
torch.cuda.OutOfMemoryError, or Ray's memory monitor killing it) is not failed: its jobs
that did not finish are cut in two halves, each a new pack (`<pack>.1`, `<pack>.2`, on
the same resources), run next, and so on down to packs of one; only a job that runs out of
memory alone fails, with an error that says so. A pack whose process dies is retried by Ray
with the jobs it had not finished (the worker skips those with finished outputs); past the
retries, its jobs with finished outputs are done and the rest failed (rerun on resume).
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray

from pipeline.config import Job
from pipeline.run.faults import fault_point
from pipeline.run.hooks import Hooks
from pipeline.run.manifest import (
    Manifest,
    SweepFolderUnwritable,
    check_job_outputs,
    clear_job_outputs,
    now_iso,
    read_starts,
    storage_error,
)
from pipeline.run.planning import SweepPlan, Unit
from pipeline.run.progress import Progress
from pipeline.run.worker import DEFAULT_PACK_FN, execute_unit, is_out_of_memory
from tasks.atomic import remove_temp_files, write_text_atomic


@dataclass
class SweepReport:
    sweep_dir: Path
    selected: int
    skipped: int
    done: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # job id -> error text
    wall_s: float = 0.0
    job_s: list[float] = field(default_factory=list)
    overhead_s: list[float] = field(default_factory=list)
    interrupted: bool = False
    aggregate: dict | None = None
    tracking_run_id: str | None = None  # the sweep's MLflow parent run, if logged

    @property
    def ok(self) -> bool:
        return not self.failed and not self.interrupted

    @property
    def overhead_fraction(self) -> float:
        """Driver-observed time per job beyond the job's own wall time, over all jobs."""
        return sum(self.overhead_s) / sum(self.job_s) if sum(self.job_s) > 0 else 0.0


def _last_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1][:300] if lines else text[:300]


def out_of_memory_alone(job_id: str, error: str | None) -> str:
    """The error of a job that ran out of memory in a unit of its own."""
    return (f"out of memory: job {job_id} does not fit in memory even alone (a pack that "
            "did not fit was split down to this one job); run it on a device with more free "
            "memory, or make it smaller (n_robots, steps, learner sizes)\n\n"
            + (error or ""))


def split_in_halves(jobs: list[Job]) -> list[list[Job]]:
    """A pack's jobs in two near-equal halves, in order (one job: itself)."""
    half = (len(jobs) + 1) // 2
    return [part for part in (jobs[:half], jobs[half:]) if part]


def drive(plan: SweepPlan, units: list[Unit], specs: dict[str, dict], manifest: Manifest,
          report: SweepReport, hooks: Hooks, console: Any, live: bool | None,
          max_parallel: int, cpus_per_job: float, gpus_per_job: float, max_retries: int,
          job_fn: str | None = None, pack_fn: str | None = None) -> None:
    """Submit, wait, record: the scheduling loop (a unit is one job or one pack; both run
    through `pipeline.run.worker.execute_unit`). `job_fn`: a one-job function that runs the
    unpacked jobs instead of the pack engine (tests); `pack_fn`: the pack function."""
    pack_fn = pack_fn or DEFAULT_PACK_FN
    folder = plan.folder
    queue = deque(units)
    in_flight: dict[ray.ObjectRef, tuple[Unit, float]] = {}
    task = ray.remote(execute_unit)
    packs = manifest.header.get("packs", {})
    progress = Progress(console, sum(len(u.jobs) for u in units), plan.loaded.name + (
        f" [{plan.stage}]" if plan.stage else ""), live)

    def record(job: Job, result: dict[str, Any], latency: float) -> None:
        job_dir = folder.job_dir(job.job_id)
        remove_temp_files(job_dir)  # a worker killed mid-write left them; none writes now
        if result.get("storage_error"):  # not the job's fault: stop, rerun it on resume
            manifest.jobs[job.job_id]["state"] = "pending"
            raise SweepFolderUnwritable(folder.root, f"{result['storage_error']}, while "
                                        f"job {job.job_id} wrote its outputs")
        error = result["traceback"]
        if result["ok"]:
            reason = check_job_outputs(job_dir, job.job_id, job.settings["steps"])
            if reason is not None:
                error = f"the job returned but its outputs are not a result: {reason}\n"
        summary = None
        if error is None:
            summary = json.loads((job_dir / "summary.json").read_text())
            report.done.append(job.job_id)
            if result["job_s"] is not None:
                report.job_s.append(result["job_s"])
                report.overhead_s.append(latency - result["job_s"])
        else:
            write_text_atomic(job_dir / "error.txt", error)
            report.failed[job.job_id] = error
        manifest.update(job.job_id, state="done" if error is None else "failed",
                        error=None if error is None else _last_line(error),
                        finished_at=now_iso(), job_s=result["job_s"],
                        overhead_s=(latency - result["job_s"]) if result["job_s"] else None,
                        node=result["node"], attempts=len(read_starts(job_dir)))
        message = (f"[green]done[/] {job.job_id} ({latency:.1f} s)" if error is None
                   else f"[red]failed[/] {job.job_id}: {_last_line(error)}")
        progress.update(len(report.done), len(report.failed), running(), message)
        fault_point("die_after_job_outputs")  # the window: on disk, done, not logged yet
        hooks.job_finished(job.job_id, specs[job.job_id], summary, None if summary else error)

    def running() -> int:
        return sum(len(unit.jobs) for unit, _ in in_flight.values())

    def finish(ref: ray.ObjectRef) -> None:
        unit, submitted = in_flight.pop(ref)
        latency = time.perf_counter() - submitted
        try:
            results = ray.get(ref)
        except ray.exceptions.RayError as e:  # the worker or its node died past the retries
            # (or Ray's memory monitor killed it: out of memory). Jobs it finished first
            # are done; the others failed, rerun on resume.
            results = [{"ok": check_job_outputs(folder.job_dir(job.job_id), job.job_id,
                                                job.settings["steps"]) is None,
                        "traceback": f"{type(e).__name__}: {e}", "job_s": None,
                        "node": None, "attempt": None, "gpus": None,
                        "oom": is_out_of_memory(e)} for job in unit.jobs]
            for result in results:
                if result["ok"]:
                    result.update(traceback=None, oom=False)
        oom = [job for job, result in zip(unit.jobs, results, strict=True)
               if not result["ok"] and result.get("oom") and not result.get("storage_error")]
        if len(unit.jobs) == 1 and oom:
            results[0] = {**results[0], "traceback": out_of_memory_alone(
                unit.jobs[0].job_id, results[0]["traceback"])}
            oom = []
        if unit.pack_id is None:
            record(unit.jobs[0], results[0], latency)
            return
        unwritable = [(job, result) for job, result in zip(unit.jobs, results, strict=True)
                      if result.get("storage_error")]
        ran = next((r for r in results if not r.get("reused")), results[0])
        packs[unit.pack_id].update(
            state="split" if oom else "done" if all(r["ok"] for r in results) else
            "pending" if unwritable else "failed",
            node=ran["node"], gpus=ran["gpus"], finished_at=now_iso(), pack_s=ran["job_s"])
        if oom:
            split(unit, oom)
        for job, result in zip(unit.jobs, results, strict=True):
            if not result.get("storage_error") and job.job_id not in {j.job_id for j in oom}:
                record(job, result, latency)
        for job, _ in unwritable:  # rerun on resume; the first of them stops the sweep
            manifest.jobs[job.job_id]["state"] = "pending"
        if unwritable:
            record(*unwritable[0], latency)

    def split(unit: Unit, jobs: list[Job]) -> None:
        """A pack that ran out of memory: its unfinished `jobs` as two new packs (halves),
        run next on the same resources."""
        assert unit.pack_id is not None
        parts = []
        for i, part in enumerate(split_in_halves(jobs), start=1):
            pack_id = f"{unit.pack_id}.{i}"
            parts.append(Unit(part, pack_id, unit.cpus, unit.gpus))
            packs[pack_id] = {"jobs": [j.job_id for j in part], "state": "pending",
                              "node": None, "gpus": None, "started_at": None,
                              "finished_at": None, "pack_s": None, "split_from": unit.pack_id}
            for job in part:
                manifest.jobs[job.job_id].update(pack=pack_id, state="pending")
        packs[unit.pack_id]["split_into"] = [u.pack_id for u in parts]
        manifest.write()
        queue.extendleft(reversed(parts))
        progress.update(len(report.done), len(report.failed), running(),
                        f"[yellow]out of memory[/] {unit.pack_id} ({len(unit.jobs)} jobs): "
                        f"{len(jobs)} rerun as " + " + ".join(
                            f"{u.pack_id} ({len(u.jobs)})" for u in parts))

    def submit(unit: Unit) -> None:
        for job in unit.jobs:
            clear_job_outputs(folder.job_dir(job.job_id))
            folder.job_dir(job.job_id).mkdir(parents=True, exist_ok=True)
        packed = unit.pack_id is not None
        ref = task.options(num_cpus=unit.cpus if packed else cpus_per_job,
                           num_gpus=unit.gpus if packed else gpus_per_job,
                           max_retries=max_retries, retry_exceptions=False).remote(
            [specs[j.job_id] for j in unit.jobs], unit.pack_id, pack_fn,
            None if packed else job_fn)
        if packed:
            packs[unit.pack_id].update(state="running", started_at=now_iso(),
                                       finished_at=None)
        in_flight[ref] = (unit, time.perf_counter())
        for job in unit.jobs:
            manifest.update(job.job_id, state="running", started_at=now_iso(),
                            finished_at=None, error=None)

    try:
        while queue or in_flight:
            while queue and len(in_flight) < max_parallel:
                submit(queue.popleft())
            progress.update(len(report.done), len(report.failed), running())
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=0.5)
            if ready:  # take everything that is ready, not one per wake-up
                ready, _ = ray.wait(list(in_flight), num_returns=len(in_flight), timeout=0)
            for ref in ready:
                finish(ref)
    except KeyboardInterrupt:  # Ctrl-C: stop the running jobs, keep what is done
        report.interrupted = True
        for ref, (unit, _) in list(in_flight.items()):
            ray.cancel(ref, force=True)
            for job in unit.jobs:
                manifest.update(job.job_id, state="pending")
            if unit.pack_id is not None:
                packs[unit.pack_id].update(state="pending")
        console.print("interrupted: rerun the same command to resume", highlight=False)
    except (OSError, SweepFolderUnwritable) as e:  # the folder may be full: no more writes
        if not isinstance(e, SweepFolderUnwritable) and storage_error(e, folder.root) is None:
            raise
        for ref, (unit, _) in list(in_flight.items()):
            ray.cancel(ref, force=True)
            for job in unit.jobs:
                manifest.jobs[job.job_id]["state"] = "pending"  # the caller's last write tries
            if unit.pack_id is not None:
                packs[unit.pack_id]["state"] = "pending"
        raise
    finally:
        progress.stop()

"""`fleetpipe sweep`: run a config's jobs as Ray tasks, resumable, with a progress bar.

The driver, in order: plan the config's jobs (pipeline/run/planning.py), take the driver
lock, read each job's state from its folder (done = valid outputs, pipeline/run/manifest.py),
join or start Ray (pipeline/run/ray_cluster.py), cut the jobs that are not done into units
(single jobs or packs), run them in the scheduling loop (pipeline/run/scheduler.py: each
unit one Ray task, `pipeline.run.worker.execute_unit`, with the jobs' fault settings
applied, pipeline/run/faults.py) and record every result as it comes, with a progress
display (pipeline/run/progress.py). A job that raises is failed with its traceback; the
others go on. Tracking reconciles the store with the folder before the first job and after
the last (a killed driver's unlogged jobs), then `finish_sweep`, then `aggregate_sweep`
(pipeline/run/hooks.py). A folder that cannot be written (disk full, read-only) stops the
sweep: SweepFolderUnwritable.
"""

from __future__ import annotations

import os
import signal
import socket
import statistics
import threading
import time
from pathlib import Path
from typing import Any

import ray

from pipeline.config import Job, LoadedConfig
from pipeline.run.gpu_sharing import GpuSharing, check_gpu_sharing
from pipeline.run.hooks import Hooks
from pipeline.run.manifest import (
    MANIFEST_FORMAT,
    DriverLock,
    Manifest,
    StopWhenUnwritable,
    now_iso,
    state_on_disk,
    storage_error,
)
from pipeline.run.packing import uses_cuda
from pipeline.run.planning import plan_sweep, plan_units, units_in_parallel
from pipeline.run.progress import print_header
from pipeline.run.ray_cluster import check_ray_address, connect_ray, default_parallelism
from pipeline.run.scheduler import SweepReport, drive
from tasks.atomic import remove_temp_files
from tasks.paths import data_dir as resolve_data_dir

DEFAULT_MAX_RETRIES = 3


def _manifest_entry(job: Job, spec: dict, state: str) -> dict[str, Any]:
    return {"task": job.task, "network": job.network, "policy": job.policy, "seed": job.seed,
            "stages": dict(job.stages), "state": state, "attempts": 0, "error": None,
            "started_at": None, "finished_at": None, "job_s": None, "overhead_s": None,
            "node": None, "pack": None, "spec": spec}




def run_sweep(config: str | Path | LoadedConfig, *, out: str | Path | None = None,
              address: str | None = None, stage: str | None = None,
              max_parallel: int | None = None, cpus_per_job: float = 1.0,
              gpus_per_job: float = 0.0, force: bool = False,
              tracking_uri: str | None = None, tracking: bool = True, aggregate: bool = True,
              max_retries: int = DEFAULT_MAX_RETRIES, job_fn: str | None = None,
              console: Any = None, live: bool | None = None, pack: int | str = "auto",
              cpus_per_pack: float | None = None, gpus_per_pack: float | None = None,
              pack_fn: str | None = None, only: list[str] | None = None,
              allocation_workers: int | str = "auto",
              gpu_sharing: str = "auto") -> SweepReport:
    """Run the sweep (or resume it); returns what happened. Jobs already done are skipped
    unless `force`. `only`: `--only` filters (pipeline/run/planning.py `parse_only`): run
    only the jobs they match, into the same folder (the manifest still lists every job of
    the config; jobs done there, by this run, another run or copied in from another
    machine's folder of the same config, count as done). Raises ConfigError before anything runs if the config is invalid,
    SweepBusyError if another driver holds the folder, and SweepFolderUnwritable when the
    folder cannot be written (running jobs and packs are cancelled, finished ones kept).

    `pack`: "auto" (CUDA jobs in packs as large as the GPU's memory allows, the rest as
    single jobs), "off" / 0 / 1 (single jobs), or K (packs of at most K jobs, on any device;
    pipeline/run/packing.py). A pack holds `gpus_per_pack` GPUs (default: 1 if its jobs learn
    on CUDA) and `cpus_per_pack` CPUs (default: the cluster's CPUs per GPU), and its jobs run
    on that many threads, its allocation on `allocation_workers` forked processes (a count,
    or "auto": pipeline/run/packing.py `pack_allocation_workers`). An unpacked job runs as a pack of one through `pack_fn` (default
    `workers.pack:run_pack`), or with `job_fn` (a one-job function, tests) through that.
    `gpu_sharing`: how packs on one GPU share it, "turns", "mps" (CUDA's Multi-Process
    Service for the local Ray's workers) or "auto" (MPS for CUDA work on GPUs that run
    nothing else; pipeline/run/gpu_sharing.py): recorded in the manifest's header, with why
    the packs take turns where they do."""
    from rich.console import Console

    console = console or Console(stderr=True)
    plan = plan_sweep(config, out, stage, only)
    check_gpu_sharing(gpu_sharing)
    if address is not None:
        check_ray_address(address)  # before any work: a dead address is an error at once
    folder, loaded = plan.folder, plan.loaded
    threads = max(1, int(cpus_per_job)) if cpus_per_job >= 1 else 1
    data_dir = str(resolve_data_dir())
    specs = {j.job_id: j.spec(folder.job_dir(j.job_id), data_dir, threads) for j in plan.all_jobs}
    started = time.perf_counter()

    def warn(message: str) -> None:
        console.print(f"[yellow]warning:[/] {message}", highlight=False)

    def note(message: str) -> None:
        console.print(message, highlight=False)

    # Disk full or read-only: stop at the first failed write with a message naming the
    # folder (the CLI prints it); what is finished stays, a rerun resumes.
    with StopWhenUnwritable(folder), DriverLock(folder):
        folder.create()
        remove_temp_files(folder.root)  # of writers killed mid-write; none runs now
        entries = {j.job_id: _manifest_entry(
            j, specs[j.job_id],
            state_on_disk(folder.job_dir(j.job_id), j.job_id, j.settings["steps"]))
            for j in plan.all_jobs}
        header = {
            "format": MANIFEST_FORMAT, "name": loaded.name,
            "config_path": str(loaded.path) if loaded.path else None, "config": loaded.raw,
            "config_extends": list(loaded.extends),
            "stages": {k: list(v) for k, v in loaded.config.stages.items()},
            "selection": {"stage": stage, "only": list(plan.only),
                          "job_ids": [j.job_id for j in plan.selected]},
            "driver": {"pid": os.getpid(), "host": socket.gethostname(),
                       "started_at": now_iso(), "finished_at": None, "address": address},
            "timing": {},
        }
        manifest = Manifest(folder, header, entries)
        start_params = {"config": str(loaded.path or loaded.name), "stage": stage,
                        "jobs": len(plan.selected)}
        # The latest command's selection, on the sweep's run (a grid run in parts changes it).
        selection_tags = {"selection.stage": stage or "", "selection.jobs": str(len(plan.selected)),
                          "selection.only": " ; ".join(plan.only)}
        to_run = [j for j in plan.selected if force or entries[j.job_id]["state"] != "done"]
        report = SweepReport(folder.root, selected=len(plan.selected),
                             skipped=len(plan.selected) - len(to_run))
        for job in to_run:
            entries[job.job_id].update(state="pending")
        manifest.write()
        print_header(console, plan, report.selected, report.skipped, len(to_run), address,
                     tracking_uri, tracking)
        if not to_run:  # a resume of a finished sweep still completes the store
            hooks = Hooks(folder, loaded.name, tracking_uri, tracking, aggregate, warn, note)
            hooks.start(start_params, selection_tags)
            hooks.reconcile()
            report.tracking_run_id = hooks.run_id
            report.wall_s = time.perf_counter() - started
            header["driver"]["finished_at"] = now_iso()
            manifest.write()
            report.aggregate = hooks.aggregate()  # before finish: the parent run gets its outputs
            hooks.finish("FINISHED", {"jobs_done": 0, "jobs_failed": 0,
                                      "jobs_skipped": report.skipped, "wall_s": report.wall_s})
            return report

        # Ray's GPUs are not known yet: a job whose device is "auto" may learn on CUDA.
        sharing = GpuSharing(gpu_sharing, cuda_work=any(
            uses_cuda(specs[j.job_id], cluster_gpus=1) for j in to_run))
        if gpu_sharing != "turns" and address is not None:
            sharing.why = ("MPS is started only for a local Ray: start a daemon on each node "
                           "of the cluster (pipeline/run/gpu_sharing.py)")
        else:
            sharing.start()  # before Ray starts: its workers inherit the daemon's pipes
        if sharing.declined:
            warn(f"packs on one GPU take turns on it: {sharing.why}")
        elif sharing.used == "mps":
            note("packs on one GPU run side by side under CUDA's Multi-Process Service")
        header["gpu_sharing"] = sharing.record()
        console.print("starting Ray ..." if address is None else f"joining Ray at {address} ...",
                      highlight=False)
        try:
            started_ray = connect_ray(address)
        except BaseException:
            sharing.stop()
            raise
        parallel = max_parallel or default_parallelism(cpus_per_job, gpus_per_job)
        console.print(f"Ray ready ({ray.cluster_resources().get('CPU', 0):g} CPUs); running "
                      f"{min(parallel, len(to_run))} job(s) at a time", highlight=False)
        stop_on_sigterm = threading.current_thread() is threading.main_thread()
        previous_handler = signal.signal(signal.SIGTERM, _interrupt) if stop_on_sigterm else None
        last_write: OSError | None = None
        try:
            hooks = Hooks(folder, loaded.name, tracking_uri, tracking, aggregate, warn, note)
            hooks.start(start_params, selection_tags)
            if hooks.run_id is not None:
                hooks.reconcile()  # jobs an earlier, killed driver finished but never logged
            report.tracking_run_id = hooks.run_id
            units = plan_units(to_run, specs, pack, cpus_per_pack, gpus_per_pack, header,
                               entries, console, allocation_workers)
            drive(plan, units, specs, manifest, report, hooks, console, live,
                  max_parallel or units_in_parallel(units, cpus_per_job, gpus_per_job),
                  cpus_per_job, gpus_per_job, max_retries, job_fn, pack_fn)
        finally:
            report.wall_s = time.perf_counter() - started
            header["driver"]["finished_at"] = now_iso()
            header["timing"] = _timing(report)
            try:
                manifest.write()
            except OSError as e:  # kept for below: the error on its way (if any) goes first
                if storage_error(e, folder.root) is None:
                    raise
                last_write = e
            if stop_on_sigterm:
                signal.signal(signal.SIGTERM, previous_handler)
            if started_ray:
                ray.shutdown()
            sharing.stop()  # after Ray: no client left on the daemon
        if last_write is not None:
            raise last_write
        status = "KILLED" if report.interrupted else "FAILED" if report.failed else "FINISHED"
        hooks.reconcile(retry=True)  # what a locked or down store missed during the run
        report.tracking_run_id = hooks.run_id
        report.aggregate = hooks.aggregate()  # before finish: the parent run gets its outputs
        hooks.finish(status, {"jobs_done": len(report.done), "jobs_failed": len(report.failed),
                              "jobs_skipped": report.skipped, "wall_s": report.wall_s})
    return report


def _interrupt(signum: int, frame: Any) -> None:
    """SIGTERM stops the sweep like Ctrl-C: running jobs are cancelled, the manifest kept."""
    raise KeyboardInterrupt


def _timing(report: SweepReport) -> dict[str, Any]:
    if not report.job_s:
        return {}
    return {"jobs": len(report.job_s), "job_s_total": sum(report.job_s),
            "job_s_median": statistics.median(report.job_s),
            "overhead_s_median": statistics.median(report.overhead_s),
            "overhead_s_total": sum(report.overhead_s),
            "overhead_fraction": report.overhead_fraction, "sweep_wall_s": report.wall_s}


"""`fleetpipe sweep`: run a config's jobs as Ray tasks, resumable, with a progress bar.

Read top to bottom: the worker side (one job in a Ray worker, with fault injection for
tests), Ray connection, hooks into tracking and aggregation, then the driver loop.

Driver loop: expand the config, take the driver lock, read each job's state from its
folder (done = valid outputs, pipeline/run/manifest.py), submit the jobs that are not done as
Ray tasks (at most `max_parallel` in flight, each with its CPU/GPU share and Ray's retries
for a crashed worker or a lost node), and record every result in the manifest as it comes.
A job that raises is failed with its traceback; the others go on. Tracking reconciles
the store with the folder before the first job and after the last (a killed driver's
unlogged jobs), then `finish_sweep`, then `aggregate_sweep`. A folder that cannot be
written (disk full, read-only) stops the sweep: SweepFolderUnwritable.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import platform
import signal
import socket
import statistics
import sys
import threading
import time
import traceback
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import ray

from pipeline.config import Job, LoadedConfig, expand, load_config
from pipeline.read import report as report_hooks
from pipeline.run import tracking as tracking_hooks
from pipeline.run.faults import fault_point
from pipeline.run.manifest import (
    MANIFEST_FORMAT,
    DriverLock,
    Manifest,
    StopWhenUnwritable,
    SweepFolder,
    SweepFolderUnwritable,
    check_job_outputs,
    clear_job_outputs,
    now_iso,
    read_starts,
    record_start,
    state_on_disk,
    storage_error,
)
from tasks.atomic import remove_temp_files, write_text_atomic
from tasks.paths import ARTIFACTS
from tasks.paths import data_dir as resolve_data_dir

DEFAULT_JOB_FN = "workers.fleet:run_job"
DEFAULT_MAX_RETRIES = 3
CRASH_EXIT_CODE = 77  # what an injected worker crash exits with


# ----------------------------------------------------------------------------- worker side


class InjectedFault(RuntimeError):
    """Raised on purpose by a job whose spec has fault.raise_error (tests)."""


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


def execute_job(spec: dict[str, Any], job_fn: str = DEFAULT_JOB_FN) -> dict[str, Any]:
    """Run one job in this (worker) process and report how it went; never raises.

    Records the start in `runs.log`, applies `spec["fault"]` (crash this process on the
    first k starts, sleep, raise), then calls the job. Returns {ok, traceback, job_s,
    attempt, node, pid, storage_error}; job_s is the wall time of the job itself (seconds),
    storage_error what said the job's folder cannot be written (disk full, read-only), else
    None."""
    out_dir = Path(spec["out_dir"])
    node = ray.util.get_node_ip_address() if ray.is_initialized() else socket.gethostname()
    try:
        attempt = record_start(out_dir, {"time": time.time(), "pid": os.getpid(),
                                         "node": node, "host": platform.node()})
    except OSError as e:
        if storage_error(e, out_dir) is None:
            raise
        return {"ok": False, "traceback": traceback.format_exc(), "job_s": None,
                "attempt": None, "node": node, "pid": os.getpid(),
                "storage_error": storage_error(e, out_dir)}
    fault = spec.get("fault") or {}
    if attempt <= fault.get("crash_process", 0):
        os._exit(CRASH_EXIT_CODE)  # a hard crash: no cleanup, no exception, like a segfault
    started = time.perf_counter()
    error = storage = None
    try:
        if fault.get("delay_s"):
            time.sleep(fault["delay_s"])
        if fault.get("raise_error"):
            raise InjectedFault(fault["raise_error"])
        load_job_fn(job_fn)(spec)
    except Exception as e:  # noqa: BLE001 - any job error is a failed job, not a dead sweep
        error, storage = traceback.format_exc(), storage_error(e, out_dir)
    return {"ok": error is None, "traceback": error, "job_s": time.perf_counter() - started,
            "attempt": attempt, "node": node, "pid": os.getpid(), "storage_error": storage}


_execute_remote = ray.remote(execute_job)


def execute_pack(specs: list[dict[str, Any]], pack_id: str,
                 pack_fn: str = "workers.pack:run_pack") -> list[dict[str, Any]]:
    """Run one pack in this (worker) process; never raises. Records the start in each job's
    `runs.log` (with the pack and the GPU), applies each job's `fault` as
    `pipeline.run.sweep.execute_job` does (a crash kills the whole pack, like a segfault would;
    an injected error fails that job only), then runs the rest as one pack. Returns one
    {job_id, ok, traceback, job_s, attempt, node, pid, gpus, storage_error} per spec, in
    order (storage_error: as `execute_job`'s)."""
    node = ray.util.get_node_ip_address() if ray.is_initialized() else socket.gethostname()
    gpus = [str(g) for g in ray.get_gpu_ids()] if ray.is_initialized() else []
    pid = os.getpid()
    try:
        attempts = [record_start(Path(s["out_dir"]), {"time": time.time(), "pid": pid,
                                                      "node": node, "host": platform.node(),
                                                      "pack": pack_id, "gpus": gpus})
                    for s in specs]
    except OSError as e:
        storage = storage_error(e, Path(specs[0]["out_dir"]).parent)
        if storage is None:
            raise
        error = traceback.format_exc()
        return [{"job_id": s["job_id"], "ok": False, "traceback": error, "job_s": None,
                 "attempt": None, "node": node, "pid": pid, "gpus": gpus,
                 "storage_error": storage} for s in specs]
    faults = [s.get("fault") or {} for s in specs]
    if any(a <= f.get("crash_process", 0) for a, f in zip(attempts, faults, strict=True)):
        os._exit(CRASH_EXIT_CODE)
    started = time.perf_counter()
    delay = max((f.get("delay_s") or 0.0) for f in faults)
    if delay:
        time.sleep(delay)
    errors: dict[int, str] = {}
    storage: dict[int, str | None] = {}  # what said a job's folder cannot be written
    for i, fault in enumerate(faults):
        if fault.get("raise_error"):
            try:
                raise InjectedFault(fault["raise_error"])
            except InjectedFault:
                errors[i] = traceback.format_exc()
    run = [i for i in range(len(specs)) if i not in errors]
    if run:
        try:
            outcomes = load_job_fn(pack_fn)([specs[i] for i in run])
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


# ----------------------------------------------------------------------------- Ray


RAY_TCP_TIMEOUT_S = 3.0  # the TCP probe of --address before Ray is asked to join
RAY_CONNECT_TIMEOUT_S = 60.0  # the most ray.init may take to join a cluster


class RayConnectError(RuntimeError):
    """--address is malformed, unreachable, or not a Ray cluster that answers in time."""


def parse_ray_address(address: str) -> tuple[str, int] | None:
    """(host, port) of a `HOST:PORT` (or `ray://HOST:PORT`) address; None for Ray's own
    `auto` and `local`. Raises RayConnectError naming the address and what is wrong."""
    if address in ("auto", "local"):
        return None
    text = address.removeprefix("ray://")
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")  # [::1]:6379
    example = "e.g. 127.0.0.1:6379 (the head's `ray start --head --port`)"
    if not sep or not host:
        raise RayConnectError(f"--address {address!r} is not HOST:PORT; {example}")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise RayConnectError(f"--address {address!r}: port {port!r} is not a number in "
                              f"1-65535; expected HOST:PORT, {example}")
    return host, int(port)


def check_ray_address(address: str, timeout_s: float = RAY_TCP_TIMEOUT_S) -> None:
    """A short TCP connect to the cluster's address before Ray is asked to join it (Ray
    itself retries a dead address for minutes). Raises RayConnectError naming it."""
    parsed = parse_ray_address(address)
    if parsed is None:
        return
    host, port = parsed
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise RayConnectError(
            f"cannot reach the Ray cluster at {address}: {reason} (TCP connect to {host} "
            f"port {port}, {timeout_s:g} s); start it with `ray start --head --port={port}` "
            f"on that host, or leave out --address for a local Ray") from None


def _init_bounded(address: str, timeout_s: float) -> None:
    """ray.init(address) in a helper thread, waited for in this one: Ray's connection
    retries block in C++ for tens of seconds, during which neither Ctrl-C nor a timeout
    would reach a ray.init running here. A KeyboardInterrupt stops the wait at once."""
    outcome: dict[str, BaseException | None] = {}

    def join() -> None:
        try:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
            outcome["error"] = None
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread
            outcome["error"] = exc

    thread = threading.Thread(target=join, name="ray-init", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise RayConnectError(f"the Ray cluster at {address} did not answer within "
                              f"{timeout_s:g} s (something listens there, but it is not "
                              f"a Ray head that lets this driver join)")
    if outcome["error"] is not None:
        exc = outcome["error"]
        raise RayConnectError(f"cannot join the Ray cluster at {address}: "
                              f"{type(exc).__name__}: {exc}") from None


def connect_ray(address: str | None = None, num_cpus: int | None = None,
                num_gpus: int | None = None,
                timeout_s: float = RAY_CONNECT_TIMEOUT_S) -> bool:
    """Join the cluster at `address`, or start a local Ray kept wholly on 127.0.0.1
    (`num_gpus`: GPUs it declares, default: those it finds; tests declare fake ones).
    Returns True when this call started Ray (the caller shuts it down); does nothing when
    Ray is already initialised in this process. A cluster that is unreachable or does not
    answer within `timeout_s` seconds raises RayConnectError."""
    if ray.is_initialized():
        return False
    from ray._private import ray_constants

    local = address is None
    if not local:
        check_ray_address(address)
    # RAY.md: on Linux Ray swaps 127.0.0.1 for the interface address and binds it (even
    # with _node_ip_address="127.0.0.1"); RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 keeps a
    # single-node Ray on loopback but refuses other nodes, so it is for local mode only.
    # Ray reads it once at import: set the env var for the processes Ray spawns and the
    # constant for this already-imported one.
    if local:
        os.environ[ray_constants.ENABLE_RAY_CLUSTERS_ENV_VAR] = "0"
    else:
        os.environ.pop(ray_constants.ENABLE_RAY_CLUSTERS_ENV_VAR, None)
    ray_constants.ENABLE_RAY_CLUSTER = not local and sys.platform not in ("darwin", "win32")
    if local:
        try:
            ray.init(num_cpus=num_cpus or os.cpu_count(), num_gpus=num_gpus,
                     include_dashboard=False,
                     log_to_driver=False, logging_level="WARNING")
        except Exception as exc:  # noqa: BLE001 - Ray's own error, said plainly
            raise RayConnectError(f"could not start a local Ray: {type(exc).__name__}: "
                                  f"{str(exc).strip()[:500]} (an overloaded machine can "
                                  "make Ray's start time out; try again, or run one job "
                                  "with `fleetpipe job`)") from None
        addresses = {n["NodeManagerAddress"] for n in ray.nodes()}
        if addresses != {"127.0.0.1"}:
            ray.shutdown()
            raise RuntimeError(f"local Ray is not on loopback (nodes at {sorted(addresses)})")
    else:
        _init_bounded(address, timeout_s)
    return True


def default_parallelism(cpus_per_job: float, gpus_per_job: float) -> int:
    """How many jobs the cluster's CPUs (and GPUs, if asked for) hold at once."""
    resources = ray.cluster_resources()
    slots = int(resources.get("CPU", 1) // cpus_per_job) if cpus_per_job > 0 else 10**6
    if gpus_per_job > 0:
        slots = min(slots, int(resources.get("GPU", 0) // gpus_per_job))
    return max(1, slots)


# ----------------------------------------------------------------------------- hooks


class Hooks:
    """Calls into pipeline.run.tracking and pipeline.read.aggregate (docs/DESIGN.md, "Sweep folder
    and hooks"); each call is guarded: tracking or aggregation never fails a job."""

    def __init__(self, folder: SweepFolder, name: str, tracking_uri: str | None,
                 tracking: bool, aggregate: bool, warn: Callable[[str], None],
                 note: Callable[[str], None] = print) -> None:
        self.folder, self.uri, self.warn, self.note = folder, tracking_uri, warn, note
        self._start, self._log, self._finish = ((tracking_hooks.start_sweep, tracking_hooks.log_job,
                                                 tracking_hooks.finish_sweep) if tracking
                                                else (None, None, None))
        self._reconcile = tracking_hooks.reconcile_sweep if tracking else None
        self._outputs = tracking_hooks.log_sweep_outputs if tracking else None
        self._aggregate = report_hooks.aggregate_with_report if aggregate else None
        self.run_id: str | None = None
        self.name = name

    def _call(self, fn: Callable | None, *args: Any, **kwargs: Any) -> Any:
        if fn is None:
            return None
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                result = fn(*args, **kwargs)
            for w in caught:
                self.warn(f"{fn.__module__}.{fn.__name__}: {w.message}")
            return result
        except Exception as e:  # noqa: BLE001
            self.warn(f"{fn.__module__}.{fn.__name__} failed: {type(e).__name__}: {e}")
            return None

    def start(self, params: dict[str, Any]) -> None:
        self.run_id = self._call(self._start, self.uri, self.folder.root, self.name, params)

    def reconcile(self, retry: bool = False) -> None:
        """Log what the store lacks of the jobs on disk (a driver killed before logging
        them); adopts the parent run when start() could not reach the store."""
        report = self._call(self._reconcile, self.uri, self.run_id, self.folder.root,
                            self.name, retry=retry)
        if report:
            self.run_id = report["parent_run_id"]
            if report["logged"]:
                self.note(f"tracking: logged {len(report['logged'])} job(s) that "
                          f"{report['tracking_uri']} lacked")

    def job_finished(self, job_id: str, spec: dict, summary: dict | None,
                     error: str | None) -> None:
        parquet = self.folder.job_dir(job_id) / "timeseries.parquet"
        self._call(self._log, self.uri, self.run_id, job_id, spec, summary, parquet, error=error)

    def finish(self, status: str, metrics: dict[str, float]) -> None:
        """Attach the tables, figures and report page to the parent run, then close it."""
        self._call(self._outputs, self.uri, self.run_id, self.folder.root)
        self._call(self._finish, self.uri, self.run_id, status, metrics)

    def aggregate(self) -> dict | None:
        return self._call(self._aggregate, self.folder.root)


# ----------------------------------------------------------------------------- driver


@dataclass
class SweepPlan:
    loaded: LoadedConfig
    folder: SweepFolder
    all_jobs: list[Job]  # every job of the config (all stages)
    selected: list[Job]  # what this run is about (one stage, or all)
    stage: str | None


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


def default_out_dir(name: str) -> Path:
    return ARTIFACTS / "sweeps" / name


def plan_sweep(config: str | Path | LoadedConfig, out: str | Path | None = None,
               stage: str | None = None) -> SweepPlan:
    """Validate the config and list its jobs; touches nothing on disk."""
    loaded = config if isinstance(config, LoadedConfig) else load_config(config)
    all_jobs = expand(loaded)
    selected = expand(loaded, stage) if stage is not None else all_jobs
    folder = SweepFolder(Path(out) if out is not None else default_out_dir(loaded.name))
    return SweepPlan(loaded, folder, all_jobs, selected, stage)


class _Progress:
    """A rich bar with done/failed/running counts and ETA on a terminal; else one line per
    finished job (logs, CI)."""

    def __init__(self, console: Any, total: int, label: str, live: bool | None) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.console, self.total, self.finished = console, total, 0
        self.started = time.perf_counter()
        self.live = console.is_terminal if live is None else live
        self.bar = None
        if self.live:
            self.bar = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("[green]done {task.fields[done]}[/] [red]failed {task.fields[failed]}"
                           "[/] [cyan]running {task.fields[running]}[/]"),
                TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                console=console)
            self.task = self.bar.add_task(label, total=total, done=0, failed=0, running=0)
            self.bar.start()

    def update(self, done: int, failed: int, running: int, message: str | None = None) -> None:
        finished = done + failed
        if self.bar is not None:
            self.bar.update(self.task, completed=finished, done=done, failed=failed,
                            running=running)
            if message:
                self.bar.console.print(message)
        elif message:
            elapsed = time.perf_counter() - self.started
            eta = elapsed / finished * (self.total - finished) if finished else float("nan")
            self.console.print(f"[{finished}/{self.total}] {message} (done {done}, failed "
                               f"{failed}, running {running}, eta {eta:.0f} s)",
                               highlight=False, soft_wrap=True)

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _manifest_entry(job: Job, spec: dict, state: str) -> dict[str, Any]:
    return {"task": job.task, "network": job.network, "policy": job.policy, "seed": job.seed,
            "stages": dict(job.stages), "state": state, "attempts": 0, "error": None,
            "started_at": None, "finished_at": None, "job_s": None, "overhead_s": None,
            "node": None, "pack": None, "spec": spec}


def _last_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1][:300] if lines else text[:300]


def run_sweep(config: str | Path | LoadedConfig, *, out: str | Path | None = None,
              address: str | None = None, stage: str | None = None,
              max_parallel: int | None = None, cpus_per_job: float = 1.0,
              gpus_per_job: float = 0.0, force: bool = False,
              tracking_uri: str | None = None, tracking: bool = True, aggregate: bool = True,
              max_retries: int = DEFAULT_MAX_RETRIES, job_fn: str = DEFAULT_JOB_FN,
              console: Any = None, live: bool | None = None, pack: int | str = "auto",
              cpus_per_pack: float | None = None, gpus_per_pack: float | None = None,
              pack_fn: str | None = None) -> SweepReport:
    """Run the sweep (or resume it); returns what happened. Jobs already done are skipped
    unless `force`. Raises ConfigError before anything runs if the config is invalid,
    SweepBusyError if another driver holds the folder, and SweepFolderUnwritable when the
    folder cannot be written (running jobs and packs are cancelled, finished ones kept).

    `pack`: "auto" (CUDA jobs in packs as large as the GPU's memory allows, the rest as
    single jobs), "off" / 0 / 1 (single jobs), or K (packs of at most K jobs, on any device;
    pipeline/run/packing.py). A pack holds `gpus_per_pack` GPUs (default: 1 if its jobs learn on
    CUDA) and `cpus_per_pack` CPUs (default: the cluster's CPUs per GPU), and its jobs run
    on that many threads."""
    from rich.console import Console

    console = console or Console(stderr=True)
    plan = plan_sweep(config, out, stage)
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
            "selection": {"stage": stage, "job_ids": [j.job_id for j in plan.selected]},
            "driver": {"pid": os.getpid(), "host": socket.gethostname(),
                       "started_at": now_iso(), "finished_at": None, "address": address},
            "timing": {},
        }
        manifest = Manifest(folder, header, entries)
        to_run = [j for j in plan.selected if force or entries[j.job_id]["state"] != "done"]
        report = SweepReport(folder.root, selected=len(plan.selected),
                             skipped=len(plan.selected) - len(to_run))
        for job in to_run:
            entries[job.job_id].update(state="pending")
        manifest.write()
        _print_header(console, plan, report, to_run, address, tracking_uri, tracking)
        if not to_run:  # a resume of a finished sweep still completes the store
            hooks = Hooks(folder, loaded.name, tracking_uri, tracking, aggregate, warn, note)
            hooks.start({"config": str(loaded.path or loaded.name), "stage": stage,
                         "jobs": len(plan.selected)})
            hooks.reconcile()
            report.tracking_run_id = hooks.run_id
            report.wall_s = time.perf_counter() - started
            header["driver"]["finished_at"] = now_iso()
            manifest.write()
            report.aggregate = hooks.aggregate()  # before finish: the parent run gets its outputs
            hooks.finish("FINISHED", {"jobs_done": 0, "jobs_failed": 0,
                                      "jobs_skipped": report.skipped, "wall_s": report.wall_s})
            return report

        console.print("starting Ray ..." if address is None else f"joining Ray at {address} ...",
                      highlight=False)
        started_ray = connect_ray(address)
        parallel = max_parallel or default_parallelism(cpus_per_job, gpus_per_job)
        console.print(f"Ray ready ({ray.cluster_resources().get('CPU', 0):g} CPUs); running "
                      f"{min(parallel, len(to_run))} job(s) at a time", highlight=False)
        stop_on_sigterm = threading.current_thread() is threading.main_thread()
        previous_handler = signal.signal(signal.SIGTERM, _interrupt) if stop_on_sigterm else None
        last_write: OSError | None = None
        try:
            hooks = Hooks(folder, loaded.name, tracking_uri, tracking, aggregate, warn, note)
            hooks.start({"config": str(loaded.path or loaded.name), "stage": stage,
                         "jobs": len(plan.selected)})
            if hooks.run_id is not None:
                hooks.reconcile()  # jobs an earlier, killed driver finished but never logged
            report.tracking_run_id = hooks.run_id
            units = _plan_packs(to_run, specs, pack, cpus_per_pack, gpus_per_pack, header,
                                entries, console)
            _drive(plan, units, specs, manifest, report, hooks, console, live,
                   max_parallel or _default_parallel(units, cpus_per_job, gpus_per_job),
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
        if last_write is not None:
            raise last_write
        status = "KILLED" if report.interrupted else "FAILED" if report.failed else "FINISHED"
        hooks.reconcile(retry=True)  # what a locked or down store missed during the run
        report.tracking_run_id = hooks.run_id
        report.aggregate = hooks.aggregate()  # before finish: the parent run gets its outputs
        hooks.finish(status, {"jobs_done": len(report.done), "jobs_failed": len(report.failed),
                              "jobs_skipped": report.skipped, "wall_s": report.wall_s})
    return report


@dataclass
class Unit:
    """What one Ray task runs: one job, or a pack of jobs (`pack_id` set) with its Ray
    resources."""

    jobs: list[Job]
    pack_id: str | None = None
    cpus: float = 0.0
    gpus: float = 0.0


def _plan_packs(to_run: list[Job], specs: dict[str, dict], pack: int | str,
                cpus_per_pack: float | None, gpus_per_pack: float | None,
                header: dict[str, Any], entries: dict[str, dict], console: Any) -> list[Unit]:
    """Cut the jobs to run into packs (pipeline/run/packing.py) or leave them single; records
    each pack in the manifest (`header["packs"]`, each job's `pack`)."""
    from pipeline.run.packing import auto_pack_size, gpu_free_bytes, split_packs, uses_cuda
    from workers.pack import pack_group

    singles = [Unit([job]) for job in to_run]
    if pack in (None, "off", 0, 1, "0", "1"):
        return singles
    resources = ray.cluster_resources()
    cluster_gpus, cluster_cpus = resources.get("GPU", 0.0), resources.get("CPU", 1.0)
    if pack == "auto":
        packable = [j for j in to_run if uses_cuda(specs[j.job_id], cluster_gpus)]
        free = gpu_free_bytes() if packable and cluster_gpus >= 1 else None
        if free is None:
            return singles  # no GPU: independent jobs use the cores as well as a pack
        size = auto_pack_size([specs[j.job_id] for j in packable], free)
    else:
        packable, size = list(to_run), int(pack)
    if not packable or size < 2:
        return singles
    cpus = cpus_per_pack or max(1.0, float(int(cluster_cpus // max(cluster_gpus, 1.0))))
    by_id = {j.job_id: j for j in packable}
    groups = {}
    for job in packable:
        specs[job.job_id]["threads"] = max(1, int(cpus))
        groups[job.job_id] = pack_group(specs[job.job_id])
    units = [Unit([job]) for job in to_run if job.job_id not in by_id]
    packs = header.setdefault("packs", {})
    first = len(packs)
    gpus_each = gpus_per_pack if gpus_per_pack is not None else (
        1.0 if uses_cuda(specs[packable[0].job_id], cluster_gpus) else 0.0)
    slots = int(cluster_gpus // gpus_each) if gpus_each > 0 else 1
    for i, ids in enumerate(split_packs(list(by_id), groups, size, max(slots, 1))):
        pack_id = f"pack-{first + i:03d}"
        jobs = [by_id[job_id] for job_id in ids]
        gpus = gpus_per_pack if gpus_per_pack is not None else (
            1.0 if uses_cuda(specs[ids[0]], cluster_gpus) else 0.0)
        units.append(Unit(jobs, pack_id, cpus, gpus))
        packs[pack_id] = {"jobs": ids, "state": "pending", "node": None, "gpus": None,
                          "started_at": None, "finished_at": None, "pack_s": None}
        for job_id in ids:
            entries[job_id]["pack"] = pack_id
    console.print(f"{len(packable)} jobs in {len(units) - (len(to_run) - len(packable))} "
                  f"packs of <= {size} ({cpus:g} CPUs, "
                  f"{units[-1].gpus:g} GPUs each)", highlight=False)
    return units


def _default_parallel(units: list[Unit], cpus_per_job: float, gpus_per_job: float) -> int:
    """Units in flight at once: what the cluster's CPUs (and GPUs) hold."""
    resources = ray.cluster_resources()
    slots = 0
    for unit in units:
        cpus = unit.cpus if unit.pack_id else cpus_per_job
        gpus = unit.gpus if unit.pack_id else gpus_per_job
        fit = int(resources.get("CPU", 1) // cpus) if cpus > 0 else 10**6
        if gpus > 0:
            fit = min(fit, int(resources.get("GPU", 0) // gpus))
        slots = max(slots, fit)
    return max(1, slots)


def _print_header(console: Any, plan: SweepPlan, report: SweepReport, to_run: list[Job],
                  address: str | None, tracking_uri: str | None, tracking: bool) -> None:
    """What the sweep is about to do, where its outputs go and where it logs."""
    from pipeline.run.tracking import redact, resolve_tracking_uri

    name = plan.loaded.name + (f" stage {plan.stage}" if plan.stage else "")
    store = redact(resolve_tracking_uri(tracking_uri)) if tracking else "off (--no-tracking)"
    where = "a local Ray on 127.0.0.1" if address is None else f"the Ray cluster at {address}"
    console.print(f"[bold]sweep {name}[/]: {report.selected} jobs, {report.skipped} already "
                  f"done, {len(to_run)} to run", highlight=False, soft_wrap=True)
    for label, value in (("folder", plan.folder.root.resolve()), ("MLflow", store),
                         ("runs on", where)):
        console.print(f"  {label:8} {value}", highlight=False, soft_wrap=True)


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


def _drive(plan: SweepPlan, units: list[Unit], specs: dict[str, dict], manifest: Manifest,
           report: SweepReport, hooks: Hooks, console: Any, live: bool | None,
           max_parallel: int, cpus_per_job: float, gpus_per_job: float, max_retries: int,
           job_fn: str, pack_fn: str | None) -> None:
    """Submit, wait, record: the scheduling loop (a unit is one job or one pack)."""
    from pipeline.run.packing import DEFAULT_PACK_FN

    pack_fn = pack_fn or DEFAULT_PACK_FN
    folder = plan.folder
    queue = deque(units)
    in_flight: dict[ray.ObjectRef, tuple[Unit, float]] = {}
    task = _execute_remote.options(num_cpus=cpus_per_job, num_gpus=gpus_per_job,
                                   max_retries=max_retries, retry_exceptions=False)
    pack_task = ray.remote(execute_pack)
    packs = manifest.header.get("packs", {})
    progress = _Progress(console, sum(len(u.jobs) for u in units), plan.loaded.name + (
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
            lost = {"ok": False, "traceback": f"{type(e).__name__}: {e}", "job_s": None,
                    "node": None, "attempt": None, "gpus": None}
            results = [lost] * len(unit.jobs) if unit.pack_id else lost
        if unit.pack_id is None:
            record(unit.jobs[0], results, latency)
            return
        unwritable = [(job, result) for job, result in zip(unit.jobs, results, strict=True)
                      if result.get("storage_error")]
        packs[unit.pack_id].update(
            state="done" if all(r["ok"] for r in results) else
            "pending" if unwritable else "failed",
            node=results[0]["node"], gpus=results[0]["gpus"], finished_at=now_iso(),
            pack_s=results[0]["job_s"])
        for job, result in zip(unit.jobs, results, strict=True):
            if not result.get("storage_error"):
                record(job, result, latency)
        for job, _ in unwritable:  # rerun on resume; the first of them stops the sweep
            manifest.jobs[job.job_id]["state"] = "pending"
        if unwritable:
            record(*unwritable[0], latency)

    def submit(unit: Unit) -> None:
        for job in unit.jobs:
            clear_job_outputs(folder.job_dir(job.job_id))
            folder.job_dir(job.job_id).mkdir(parents=True, exist_ok=True)
        if unit.pack_id is None:
            ref = task.remote(specs[unit.jobs[0].job_id], job_fn)
        else:
            ref = pack_task.options(num_cpus=unit.cpus, num_gpus=unit.gpus,
                                    max_retries=max_retries, retry_exceptions=False).remote(
                [specs[j.job_id] for j in unit.jobs], unit.pack_id, pack_fn)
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

"""The sweep folder on disk: manifest, job outputs, resume state, the driver lock.

What survives a SIGKILL of the driver at any moment:
- A job's results are its own files, `jobs/<id>/summary.json` and `timeseries.parquet`,
  each written by the job to a temp name and renamed, so a file under its final name is
  whole. A job counts as done only if its summary parses, names the job and has `final`,
  and its Parquet footer reads with one row per step (`check_job_outputs`). This, not the
  manifest, is what resume trusts.
- `manifest.json` is rewritten (temp file + os.replace) after every state change, so it is
  always the old or the new version, never half of one. It is a view for people and for
  the aggregation; a `running` entry whose driver is gone reads as interrupted.
- `jobs/<id>/error.txt` (the traceback of the last failed attempt) is written atomically.
- `jobs/<id>/runs.log`: one JSON line per start of the job in a worker (O_APPEND, one
  write per line), which counts attempts and shows that a finished job was never rerun.
- `.driver.lock`: an flock held by the running driver; the kernel drops it when the
  driver dies, however it dies, so a second driver on the same folder is refused while
  the first lives and allowed at once after. It is held on a read-only descriptor, so the
  driver keeps no file in the folder open for writing.
- A temp file of a writer killed mid-write (`.<name>.<random>.tmp`) is deleted by the next
  driver at its start, and in a job's folder when the job ends.

When the folder cannot be written (disk full, quota, read-only, permission denied) the
driver stops at the first failed write (`SweepFolderUnwritable`, a clear message, no
traceback): running jobs are cancelled and left to rerun, finished jobs stay as they are,
and rerunning the command once space is back resumes.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.run.processes import pid_exists
from tasks.atomic import write_json_atomic

MANIFEST_FORMAT = 1
STATES = ("pending", "running", "done", "failed")


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


@dataclass(frozen=True)
class SweepFolder:
    """Paths inside a sweep folder."""

    root: Path

    @property
    def manifest(self) -> Path:
        return self.root / "manifest.json"

    @property
    def jobs(self) -> Path:
        return self.root / "jobs"

    @property
    def tables(self) -> Path:
        return self.root / "tables"

    @property
    def figures(self) -> Path:
        return self.root / "figures"

    @property
    def lock(self) -> Path:
        return self.root / ".driver.lock"

    def job_dir(self, job_id: str) -> Path:
        return self.jobs / job_id

    def create(self) -> None:
        for folder in (self.jobs, self.tables, self.figures):
            folder.mkdir(parents=True, exist_ok=True)


class NotASweepFolder(ValueError):
    """A path given as a sweep folder that holds no sweep."""


def sweep_folder_of(arg: str | os.PathLike) -> Path:
    """The sweep folder a command argument names: a folder that holds a sweep (its
    manifest.json, or jobs/<id>/ folders with a job's files), or a sweep name, read as
    artifacts/sweeps/<name>. Raises NotASweepFolder saying what was there instead, so that
    no command writes tables into, or logs runs for, an arbitrary folder."""
    from tasks.paths import ARTIFACTS

    path = Path(arg)
    if _holds_sweep(path):
        return path
    named = ARTIFACTS / "sweeps" / str(arg)
    if not path.exists() and "/" not in str(arg) and _holds_sweep(named):
        return named
    what = ("does not exist" if not path.exists() else "is a file" if not path.is_dir()
            else "holds no sweep (no manifest.json, no jobs/<id>/ with a job's files)")
    raise NotASweepFolder(f"{arg} {what}; give a folder that `fleetpipe sweep` wrote "
                          f"(--out, default artifacts/sweeps/<config name>) or a sweep name")


JOB_FILES = ("summary.json", "timeseries.parquet", "error.txt", "runs.log")


def _holds_sweep(path: Path) -> bool:
    if not path.is_dir():
        return False
    if (path / "manifest.json").is_file():
        return True
    jobs = path / "jobs"
    return jobs.is_dir() and any(
        (job / name).is_file() for job in jobs.iterdir() if job.is_dir() for name in JOB_FILES)


# ----------------------------------------------------------------------------- job state


def check_job_outputs(job_dir: Path, job_id: str, steps: int) -> str | None:
    """None if the job's outputs are a finished result, else why not."""
    summary_path, parquet_path = job_dir / "summary.json", job_dir / "timeseries.parquet"
    if not summary_path.is_file():
        return "no summary.json"
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError) as e:
        return f"summary.json unreadable: {e}"
    if not isinstance(summary, dict) or summary.get("job_id") != job_id:
        return f"summary.json is not this job's (job_id {summary.get('job_id')!r})" \
            if isinstance(summary, dict) else "summary.json is not a mapping"
    if not isinstance(summary.get("final"), dict):
        return "summary.json has no 'final' metrics"
    if not parquet_path.is_file():
        return "no timeseries.parquet"
    import pyarrow.parquet as pq

    try:
        rows = pq.read_metadata(parquet_path).num_rows
    except Exception as e:  # noqa: BLE001 - any unreadable Parquet is "not done"
        return f"timeseries.parquet unreadable: {e}"
    if rows != steps:
        return f"timeseries.parquet has {rows} rows, expected {steps} (one per step)"
    return None


def state_on_disk(job_dir: Path, job_id: str, steps: int) -> str:
    """done (valid outputs), failed (error.txt of the last attempt) or pending."""
    if check_job_outputs(job_dir, job_id, steps) is None:
        return "done"
    if (job_dir / "error.txt").is_file():
        return "failed"
    return "pending"


def clear_job_outputs(job_dir: Path) -> None:
    """Before a rerun: a killed rerun must not leave the old result or error looking current."""
    for name in ("summary.json", "timeseries.parquet", "error.txt", "signals.json"):
        (job_dir / name).unlink(missing_ok=True)


def record_start(job_dir: Path, info: dict[str, Any]) -> int:
    """Append one line for this start of the job; returns the attempt number (1-based, over
    every start ever). One O_APPEND write per line, so concurrent or killed writers never
    interleave within a line."""
    job_dir.mkdir(parents=True, exist_ok=True)
    line = (json.dumps(info, sort_keys=True) + "\n").encode()
    fd = os.open(job_dir / "runs.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, line)
    finally:
        os.close(fd)
    return len(read_starts(job_dir))


def read_starts(job_dir: Path) -> list[dict[str, Any]]:
    """Every recorded start of the job (a torn last line, from a kill mid-write, is skipped)."""
    try:
        text = (job_dir / "runs.log").read_text()
    except FileNotFoundError:
        return []
    starts = []
    for line in text.splitlines():
        try:
            starts.append(json.loads(line))
        except ValueError:
            continue
    return starts


# ----------------------------------------------------------------------------- manifest


class Manifest:
    """manifest.json: the sweep's jobs and their states, rewritten atomically on each change.

    Layout: `{format, name, config_path, config, stages, selection: {stage, job_ids},
    driver: {pid, host, started_at, finished_at, address}, gpu_sharing: {asked, used, why},
    counts, timing, updated_at,
    jobs: {job_id: {task, network, policy, seed, stages, state, attempts, error,
    started_at, finished_at, job_s, overhead_s, node, spec}}}`.
    """

    def __init__(self, folder: SweepFolder, header: dict[str, Any],
                 jobs: dict[str, dict[str, Any]]) -> None:
        self.folder = folder
        self.header = header
        self.jobs = jobs

    def update(self, job_id: str, **fields: Any) -> None:
        self.jobs[job_id].update(fields)
        self.write()

    def counts(self) -> dict[str, int]:
        found = Counter(entry["state"] for entry in self.jobs.values())
        return {state: found.get(state, 0) for state in STATES}

    def write(self) -> None:
        body = {**self.header, "counts": self.counts(), "updated_at": now_iso(),
                "jobs": self.jobs}
        write_json_atomic(body, self.folder.manifest, indent=1)


def read_manifest(sweep_dir: Path) -> dict[str, Any]:
    path = SweepFolder(Path(sweep_dir)).manifest
    if not path.is_file():
        raise FileNotFoundError(f"{sweep_dir} is not a sweep folder (no manifest.json)")
    return json.loads(path.read_text())


def driver_alive(driver: dict[str, Any]) -> bool:
    """Whether the driver recorded in a manifest still runs (same host only)."""
    if not driver or driver.get("finished_at") or driver.get("host") != socket.gethostname():
        return False
    return pid_exists(int(driver["pid"]))


# Manifest words for a job whose last attempt failed (older manifests used the others).
FAILED_STATES = ("failed", "error", "crashed")


@dataclass(frozen=True)
class JobRecord:
    """What a sweep folder holds about one job.

    state: `done` (its outputs are a finished result: `check_job_outputs`, the one
    definition), `failed` (error.txt of the last attempt, or the manifest says so),
    `invalid` (a summary.json that is not a finished result), `running` / `interrupted`
    (the manifest says running and its driver lives / is gone), else `pending`.
    spec: the manifest's spec of the job, else the one in its summary ({} if neither).
    summary: the parsed summary.json when done. error: the error text when failed, why
    the outputs are not a result when invalid, else None."""

    job_id: str
    state: str
    spec: dict[str, Any]
    summary: dict[str, Any] | None
    error: str | None
    path: Path
    in_manifest: bool


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def read_jobs(sweep_dir: str | os.PathLike) -> list[JobRecord]:
    """Every job of a sweep folder, sorted by id: those manifest.json lists and every
    folder under jobs/ (a folder without a manifest entry is read from its own files).
    The one reader of a sweep folder: status, aggregation, tracking and sync use it."""
    folder = SweepFolder(Path(sweep_dir))
    manifest = _read_json(folder.manifest) if folder.manifest.is_file() else None
    manifest = manifest if isinstance(manifest, dict) else {}
    entries = manifest.get("jobs") or {}
    if isinstance(entries, list):  # an older layout: a list of entries with job_id
        entries = {str(e.get("job_id")): e for e in entries if isinstance(e, dict)}
    alive = driver_alive(manifest.get("driver") or {})
    on_disk = {p.name for p in folder.jobs.iterdir() if p.is_dir()} if folder.jobs.is_dir() \
        else set()
    records = []
    for job_id in sorted(set(map(str, entries)) | on_disk):
        entry = entries.get(job_id)
        entry = entry if isinstance(entry, dict) else {"state": entry} if entry else {}
        job_dir = folder.job_dir(job_id)
        summary = _read_json(job_dir / "summary.json") if (job_dir / "summary.json").is_file() \
            else None
        spec = entry.get("spec") or (summary.get("spec") if isinstance(summary, dict) else None)
        spec = spec if isinstance(spec, dict) else {}
        steps = spec.get("steps")
        why = (check_job_outputs(job_dir, job_id, steps) if isinstance(steps, int)
               else "no step count in the job's spec")
        listed_state = str(entry.get("state") or entry.get("status") or "").lower()
        error: str | None = None
        if why is None:
            state = "done"
        elif (job_dir / "error.txt").is_file():
            state = "failed"
            try:
                error = (job_dir / "error.txt").read_text()
            except OSError as e:
                error = f"(error.txt unreadable: {e})"
        elif listed_state in FAILED_STATES:
            state = "failed"
            error = str(entry.get("error") or entry.get("traceback") or "") \
                or "(no error recorded)"
        elif (job_dir / "summary.json").is_file():
            state, error = "invalid", why
        elif listed_state == "running":
            state = "running" if alive else "interrupted"
        else:
            state = "pending"
        records.append(JobRecord(job_id, state, spec, summary if state == "done" else None,
                                 error, job_dir, job_id in entries))
    return records


def downsample_indices(n_rows: int, points: int) -> np.ndarray:
    """Up to `points` row indices spread evenly over 0 .. n_rows-1, always including the
    last row (so a curve ends on the final value). Shape (k,), k <= points, increasing."""
    if n_rows <= 0:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.linspace(0, n_rows - 1, min(points, n_rows)).round().astype(np.int64))


def sweep_status(sweep_dir: Path) -> dict[str, Any]:
    """States of the manifest's jobs from the job folders (the truth), with a dead driver's
    `running` jobs shown as `interrupted`. Returns {name, counts, jobs: {id: state},
    failed: {id: error text}, driver_alive, timing, manifest}."""
    manifest = read_manifest(sweep_dir)
    states: dict[str, str] = {}
    failed: dict[str, str] = {}
    unreadable: dict[str, str] = {}
    for record in read_jobs(sweep_dir):
        if not record.in_manifest:
            continue
        state = record.state
        if state == "invalid":  # a summary.json (a job's last write) but no result
            state = "unreadable"
            unreadable[record.job_id] = record.error or ""
        if state == "failed":
            failed[record.job_id] = record.error or ""
        states[record.job_id] = state
    states = {job_id: states[job_id] for job_id in manifest["jobs"]}  # the manifest's order
    order = ("done", "failed", "running", "interrupted", "unreadable", "pending")
    found = Counter(states.values())
    return {"name": manifest.get("name"), "counts": {s: found.get(s, 0) for s in order},
            "jobs": states, "failed": failed, "unreadable": unreadable,
            "driver_alive": driver_alive(manifest.get("driver", {})),
            "timing": manifest.get("timing", {}), "manifest": manifest,
            "progress": running_progress(sweep_dir, manifest, states)}


def running_progress(sweep_dir: Path, manifest: dict[str, Any], states: dict[str, str],
                     now: float | None = None, fresh_s: float = 120.0) -> dict[str, Any]:
    """How far the running jobs are, from the `progress.json` each one rewrites
    (`workers.timing.ProgressFiles`): per job its step and rate; in all, robot-steps done
    and left (running jobs, and the pending jobs of the last run's selection: a run with
    `--only` or `--stage` leaves the others pending without running them), the pending jobs
    outside it, the running jobs' robot-steps/s (those whose file was rewritten within
    `fresh_s` seconds) and the time left at that rate (None without a rate). The estimate
    assumes the pending jobs run at the current rate and leaves out their setup."""
    from workers.timing import PROGRESS_FILE

    now = time.time() if now is None else now
    folder = SweepFolder(Path(sweep_dir))
    jobs: dict[str, dict[str, Any]] = {}
    left = done = rate = 0.0
    selected = (manifest.get("selection") or {}).get("job_ids")
    in_run = set(selected) if selected is not None else None
    outside = 0
    for job_id, state in states.items():
        spec = (manifest["jobs"].get(job_id) or {}).get("spec") or {}
        steps, robots = int(spec.get("steps") or 0), int(spec.get("n_robots") or 0)
        if state == "pending":
            if in_run is not None and job_id not in in_run:
                outside += 1
            else:
                left += steps * robots
            continue
        if state != "running":
            continue
        info = _read_json(folder.job_dir(job_id) / PROGRESS_FILE)
        if not isinstance(info, dict) or "step" not in info:
            left += steps * robots
            continue
        step, steps = int(info["step"]), int(info.get("steps") or steps)
        robots = int(info.get("robots") or robots)
        elapsed = float(info.get("updated", now)) - float(info.get("loop_started", now))
        job_rate = step / elapsed if elapsed > 0 and step > 0 else None
        jobs[job_id] = {"step": step, "steps": steps, "steps_per_s": job_rate,
                        "age_s": now - float(info.get("updated", now))}
        done += step * robots
        left += (steps - step) * robots
        if job_rate is not None and jobs[job_id]["age_s"] <= fresh_s:
            rate += job_rate * robots
    return {"jobs": jobs, "robot_steps_done": done, "robot_steps_left": left,
            "pending_outside_run": outside,
            "robot_steps_per_s": rate or None, "eta_s": left / rate if rate else None}


# ----------------------------------------------------------------------------- driver lock


class SweepBusyError(RuntimeError):
    """Another driver holds this sweep folder."""


class DriverLock:
    """An exclusive flock on SWEEP/.driver.lock for the driver's lifetime.

    The flock is taken on a read-only descriptor (flock needs no write access) and the
    holder's pid written through a second, short-lived one: a driver waiting on its jobs
    holds no file open for writing, so the folder's file system can be remounted
    read-only under it. The file is removed when the driver exits normally (a killed
    driver leaves it, harmlessly: the kernel dropped its lock). A driver that locked a file
    another one was removing finds its inode no longer at the path and locks the new file
    instead."""

    def __init__(self, folder: SweepFolder) -> None:
        self.path = folder.lock
        self.fd: int | None = None

    def __enter__(self) -> DriverLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            if not self.path.exists():
                os.close(os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o644))
            try:
                fd = os.open(self.path, os.O_RDONLY)
            except FileNotFoundError:  # removed by a driver finishing just now
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
                os.close(fd)
                if e.errno in (errno.EAGAIN, errno.EACCES):
                    raise SweepBusyError(f"another sweep driver ({holder or 'unknown pid'}) "
                                         f"is running on {self.path.parent}") from None
                raise
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # unlinked by the driver that just finished: lock the new file
        try:
            writer = os.open(self.path, os.O_WRONLY | os.O_TRUNC)
            try:
                os.write(writer, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())
            finally:
                os.close(writer)
        except BaseException:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
            raise
        self.fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            try:  # while still locked: no one holds a stale copy
                self.path.unlink(missing_ok=True)
            except OSError:  # a folder remounted read-only: the stale file is harmless
                pass
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


# ----------------------------------------------------------------------------- unwritable folder

# Errors that mean "this folder cannot take more writes" whatever the path; a permission
# error counts only for a path inside the sweep folder (a job may fail to read elsewhere).
_NO_ROOM = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)
_NOT_PERMITTED = (errno.EACCES, errno.EPERM)


class SweepFolderUnwritable(RuntimeError):
    """The sweep folder cannot be written (disk full, quota, read-only, no permission);
    `folder` is the sweep folder, `reason` what failed where."""

    def __init__(self, folder: Path, reason: str) -> None:
        self.folder, self.reason = Path(folder), reason
        super().__init__(f"cannot write the sweep folder {folder}: {reason}")


def _describe(exc: OSError) -> str:
    text = exc.strerror or str(exc)
    return f"{text} ({exc.filename})" if exc.filename else text


def storage_error(exc: BaseException | None, folder: Path) -> str | None:
    """What says `folder` cannot be written in `exc` or its causes: "No space left on
    device (<path>)"; None when the error is something else."""
    folder = Path(folder).resolve()
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError):
            if exc.errno in _NO_ROOM:
                return _describe(exc)
            if exc.errno in _NOT_PERMITTED and exc.filename:
                path = Path(os.fsdecode(exc.filename)).resolve()
                if path == folder or folder in path.parents:
                    return _describe(exc)
        exc = exc.__cause__ or exc.__context__
    return None


class StopWhenUnwritable:
    """Context manager: a storage error from writing `folder` leaves as
    SweepFolderUnwritable (message, no traceback), any other error as it is."""

    def __init__(self, folder: SweepFolder) -> None:
        self.folder = folder

    def __enter__(self) -> StopWhenUnwritable:
        return self

    def __exit__(self, kind: type | None, exc: BaseException | None, tb: object) -> bool:
        if exc is None or isinstance(exc, SweepFolderUnwritable):
            return False
        reason = storage_error(exc, self.folder.root) if isinstance(exc, Exception) else None
        if reason is None:
            return False
        raise SweepFolderUnwritable(self.folder.root, reason) from None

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
  the first lives and allowed at once after.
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

from pipeline.atomic import write_json_atomic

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
    from pipeline.paths import ARTIFACTS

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
    driver: {pid, host, started_at, finished_at, address}, counts, timing, updated_at,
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
    try:
        os.kill(int(driver["pid"]), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_status(sweep_dir: Path) -> dict[str, Any]:
    """States from the job folders (the truth), with a dead driver's `running` jobs shown as
    `interrupted`, and a job whose summary.json (a job's last write) is there but whose
    outputs do not read as a result as `unreadable` (the next run reruns it). Returns {name, counts, jobs: {id: state},
    failed: {id: error text}, unreadable: {id: why}, driver_alive, timing, manifest}."""
    manifest = read_manifest(sweep_dir)
    folder = SweepFolder(Path(sweep_dir))
    alive = driver_alive(manifest.get("driver", {}))
    states: dict[str, str] = {}
    failed: dict[str, str] = {}
    unreadable: dict[str, str] = {}
    for job_id, entry in manifest["jobs"].items():
        job_dir = folder.job_dir(job_id)
        state = state_on_disk(job_dir, job_id, entry["spec"]["steps"])
        if state == "pending" and entry.get("state") == "running":
            state = "running" if alive else "interrupted"
        elif state == "pending" and (job_dir / "summary.json").exists():  # written last
            state = "unreadable"
            unreadable[job_id] = check_job_outputs(job_dir, job_id, entry["spec"]["steps"]) or ""
        if state == "failed":
            try:
                failed[job_id] = (job_dir / "error.txt").read_text()
            except OSError as e:
                failed[job_id] = f"(error.txt unreadable: {e})"
        states[job_id] = state
    order = ("done", "failed", "running", "interrupted", "unreadable", "pending")
    found = Counter(states.values())
    return {"name": manifest.get("name"), "counts": {s: found.get(s, 0) for s in order},
            "jobs": states, "failed": failed, "unreadable": unreadable, "driver_alive": alive,
            "timing": manifest.get("timing", {}), "manifest": manifest}


# ----------------------------------------------------------------------------- driver lock


class SweepBusyError(RuntimeError):
    """Another driver holds this sweep folder."""


class DriverLock:
    """An exclusive flock on SWEEP/.driver.lock for the driver's lifetime; the file is
    removed when the driver exits normally (a killed driver leaves it, harmlessly: the
    kernel dropped its lock). A driver that locked a file another one was removing finds
    its inode no longer at the path and locks the new file instead."""

    def __init__(self, folder: SweepFolder) -> None:
        self.path = folder.lock
        self.fd: int | None = None

    def __enter__(self) -> DriverLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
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
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        self.fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            self.path.unlink(missing_ok=True)  # while still locked: no one holds a stale copy
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None

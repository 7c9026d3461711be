"""A sweep whose folder fills up or turns read-only: the driver stops with a message naming
the folder (exit 3, no traceback), every finished job stays readable, no temp file is
left, and rerunning the command once space is back resumes (finished jobs are not rerun).

The folder is a small tmpfs the test mounts (root only; skipped otherwise). A job of
tests/sweep_storage_job.py fills it, or remounts it read-only, just before writing its
outputs; jobs run one at a time so that it is always the third job.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import uuid
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import expand, load_config
from pipeline.run.manifest import (
    StopWhenUnwritable,
    SweepFolder,
    SweepFolderUnwritable,
    check_job_outputs,
    read_manifest,
    read_starts,
    storage_error,
)
from tasks.atomic import is_temp_name, remove_temp_files, write_atomic

STORAGE_JOB = f"{Path(__file__).with_name('sweep_storage_job.py')}:run_job"


def _tmpfs_unavailable() -> str | None:
    if os.geteuid() != 0:
        return "mounting a small tmpfs as the sweep folder needs root"
    probe = Path(f"/tmp/fp-mount-probe-{uuid.uuid4().hex[:8]}")
    probe.mkdir()
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs",
                                  str(probe)], capture_output=True, text=True)
        if mounted.returncode != 0:
            return f"cannot mount a tmpfs here: {mounted.stderr.strip()}"
        subprocess.run(["umount", str(probe)], check=True)
        return None
    finally:
        probe.rmdir()


# ----------------------------------------------------------------------------- no mount needed


def test_storage_errors_are_told_apart(tmp_path: Path) -> None:
    folder = tmp_path / "sweep"
    full = OSError(errno.ENOSPC, "No space left on device", str(folder / "x"))
    assert storage_error(full, folder) == f"No space left on device ({folder / 'x'})"
    assert storage_error(OSError(errno.EROFS, "Read-only file system"), folder) \
        == "Read-only file system"
    # A permission error counts only inside the sweep folder; chained causes are found.
    inside = PermissionError(errno.EACCES, "Permission denied", str(folder / "jobs" / "a"))
    outside = PermissionError(errno.EACCES, "Permission denied", "/etc/shadow")
    assert storage_error(inside, folder) is not None
    assert storage_error(outside, folder) is None
    try:
        try:
            raise full
        except OSError as e:
            raise RuntimeError("the job failed") from e
    except RuntimeError as wrapped:
        assert storage_error(wrapped, folder) is not None
    assert storage_error(ValueError("x"), folder) is None
    with pytest.raises(SweepFolderUnwritable, match=f"cannot write the sweep folder {folder}"):
        with StopWhenUnwritable(SweepFolder(folder)):
            raise full
    with pytest.raises(FileNotFoundError):
        with StopWhenUnwritable(SweepFolder(folder)):
            raise FileNotFoundError(errno.ENOENT, "No such file or directory", "x")


def test_stale_temp_files_are_removed_and_only_they(tmp_path: Path) -> None:
    (tmp_path / "jobs" / "a").mkdir(parents=True)
    stale = [tmp_path / ".manifest.json.k2j4h5s8.tmp",
             tmp_path / "jobs" / "a" / ".timeseries.parquet.abcd1234.tmp"]
    kept = [tmp_path / "manifest.json", tmp_path / ".driver.lock", tmp_path / "notes.tmp",
            tmp_path / "jobs" / "a" / "summary.json"]
    for path in stale + kept:
        path.write_text("x")
    assert all(is_temp_name(p.name) for p in stale)
    assert sorted(remove_temp_files(tmp_path)) == sorted(stale)
    assert all(p.exists() for p in kept) and not any(p.exists() for p in stale)
    # A failed write names its target (an fd write error names no file by itself) and
    # leaves no temp file.
    def no_room(f):
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError) as caught:
        write_atomic(tmp_path / "jobs" / "a" / "big.bin", no_room)
    assert caught.value.filename == str(tmp_path / "jobs" / "a" / "big.bin")
    assert caught.value.errno == errno.ENOSPC and _temp_files(tmp_path) == []


# ----------------------------------------------------------------------------- a real small disk


@pytest.fixture
def small_disk(tmp_path: Path):
    reason = _tmpfs_unavailable()
    if reason:
        pytest.skip(reason)
    mount = tmp_path / "disk"
    mount.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], check=True)
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)
        if mount.is_mount():
            subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def _config(tmp_path: Path) -> tuple[Path, list[str]]:
    raw = {"name": "disk", "defaults": {"n_robots": 8, "n_humans": 2, "steps": 40},
           "grid": {"tasks": ["ball_balance"], "networks": ["always"],
                    "policies": ["random", "fd", "asa", "n_asa"], "seeds": [0]}}
    cfg = tmp_path / "disk.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    return cfg, [j.job_id for j in expand(load_config(cfg))]


def _sweep(cfg: Path, out: Path):
    return CliRunner().invoke(app, ["sweep", str(cfg), "--out", str(out), "--max-parallel", "1",
                                    "--no-tracking", "--no-aggregate", "--job-fn", STORAGE_JOB])


def _temp_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob(".*.tmp") if is_temp_name(p.name)]


def _stopped_cleanly(result, out: Path, order: list[str], reason: str) -> None:
    """Exit 3 with a message naming the folder; jobs 1-2 done and readable, 3-4 not."""
    assert result.exit_code == 3, result.output
    assert f"cannot write the sweep folder {out}" in " ".join(result.output.split())
    assert reason in result.output and "2 of 4 jobs are finished" in result.output
    assert "Traceback" not in result.output
    for job_id in order[:2]:
        assert check_job_outputs(out / "jobs" / job_id, job_id, 40) is None
        json.loads((out / "jobs" / job_id / "summary.json").read_text())
    for job_id in order[2:]:
        assert check_job_outputs(out / "jobs" / job_id, job_id, 40) is not None
    assert not (out / "jobs" / order[2] / "error.txt").exists()  # not the job's failure
    assert len(read_manifest(out)["jobs"]) == 4  # the manifest is whole
    assert _temp_files(out) == []
    status = CliRunner().invoke(app, ["status", str(out)])
    assert "done 2" in status.output, status.output


def _resumed(result, out: Path, order: list[str]) -> None:
    assert result.exit_code == 0, result.output
    assert "4 jobs, 2 already done" in result.output
    for job_id in order:
        assert check_job_outputs(out / "jobs" / job_id, job_id, 40) is None
    starts = [len(read_starts(out / "jobs" / j)) for j in order]
    assert starts[:2] == [1, 1] and starts[3] == 1  # finished jobs were not rerun
    assert _temp_files(out) == []


@pytest.mark.slow
def test_disk_full_stops_cleanly_then_resumes(tmp_path: Path, small_disk: Path,
                                             local_ray) -> None:
    cfg, order = _config(tmp_path)
    out = small_disk / "out"
    (small_disk / "storage_fault.json").write_text(
        json.dumps({"job_id": order[2], "action": "fill"}))
    _stopped_cleanly(_sweep(cfg, out), out, order, "No space left on device")
    # It really was full (the temp file the failed write left, removed, may free a block).
    assert os.statvfs(small_disk).f_bavail <= 1
    # Still full: a rerun stops again, at once, and changes nothing.
    _stopped_cleanly(_sweep(cfg, out), out, order, "No space left on device")

    (small_disk / "filler").unlink()
    (small_disk / "storage_fault.json").unlink()
    _resumed(_sweep(cfg, out), out, order)


def test_read_only_folder_stops_cleanly_then_resumes(tmp_path: Path, small_disk: Path,
                                                    local_ray) -> None:
    cfg, order = _config(tmp_path)
    out = small_disk / "out"
    (small_disk / "storage_fault.json").write_text(
        json.dumps({"job_id": order[2], "action": "readonly"}))
    try:
        _stopped_cleanly(_sweep(cfg, out), out, order, "Read-only file system")
        # Still read-only: refused before any job runs, with the same message.
        _stopped_cleanly(_sweep(cfg, out), out, order, "Read-only file system")
        assert [len(read_starts(out / "jobs" / j)) for j in order] == [1, 1, 1, 0]
    finally:
        subprocess.run(["mount", "-o", "remount,rw", str(small_disk)], check=True)
    (small_disk / "storage_fault.json").unlink()
    _resumed(_sweep(cfg, out), out, order)

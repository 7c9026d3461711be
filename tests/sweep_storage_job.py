"""tests/sweep_fake_job.py's job, except that the job named in `<mount>/storage_fault.json`
(`{"job_id": ..., "action": "fill" | "readonly"}`, where the sweep folder is `<mount>/out`)
first fills the file system it writes to, or remounts it read-only, then writes its
outputs as usual (and fails). Loaded by path like the fake job."""

from __future__ import annotations

import errno
import json
import subprocess
from pathlib import Path
from typing import Any

from pipeline.run.worker import load_job_fn

FAKE_JOB = f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job"


def fill(folder: Path) -> None:
    """Write folder/filler until the file system has not one byte left."""
    with open(folder / "filler", "ab", buffering=0) as f:
        for size in (65536, 4096, 1):
            chunk = b"\0" * size
            try:
                while f.write(chunk):
                    pass
            except OSError as e:
                if e.errno != errno.ENOSPC:
                    raise


def run_job(spec: dict[str, Any]) -> dict[str, Any]:
    mount = Path(spec["out_dir"]).parents[2]
    plan = mount / "storage_fault.json"
    if plan.is_file():
        fault = json.loads(plan.read_text())
        if fault["job_id"] == spec["job_id"]:
            if fault["action"] == "fill":
                fill(mount)
            else:
                subprocess.run(["mount", "-o", "remount,ro", str(mount)], check=True,
                               capture_output=True)
    return load_job_fn(FAKE_JOB)(spec)

"""sweep_fake_job's stand-in job, which also writes the CUDA MPS pipe directory its worker
process sees (mps_pipe.txt; empty when none): the sweep's GPU sharing reaches its workers.
Loaded by path (`--job-fn tests/sweep_env_job.py:run_job`)."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Any

_spec = importlib.util.spec_from_file_location("sweep_fake_job",
                                               Path(__file__).with_name("sweep_fake_job.py"))
_fake = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_fake)


def run_job(spec: dict[str, Any]) -> dict[str, Any]:
    summary = _fake.run_job(spec)
    pipe = os.environ.get("CUDA_MPS_PIPE_DIRECTORY", "")
    (Path(spec["out_dir"]) / "mps_pipe.txt").write_text(pipe)
    return summary

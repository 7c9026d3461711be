"""A resumed sweep completes the MLflow store, whatever moment the driver died at.

The driver is killed on purpose inside each window (pipeline/run/faults.py fault points, not a
timed kill): after a job's outputs are on disk but before its run is logged, half way
through logging a run, and after the last job (so the resume has nothing left to run).
After the last resume the store holds one FINISHED run per job and one parent, and no job
ran twice. Jobs are tests/sweep_fake_job.py (milliseconds), one at a time so that "the
k-th job" is a fixed job.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.run.faults import FAULT_ENV, FAULT_EXIT_CODE, parse_faults
from pipeline.run.manifest import read_starts, state_on_disk

REPO = Path(__file__).resolve().parents[1]
FAKE_JOB = f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job"


def _runs(uri: str, deleted: bool = False) -> list:
    from mlflow.entities import ViewType
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("fleetpipe")
    view = ViewType.ALL if deleted else ViewType.ACTIVE_ONLY
    return list(client.search_runs([experiment.experiment_id], run_view_type=view))


def _sweep(cfg: Path, out: Path, uri: str, fault: str | None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != FAULT_ENV}
    if fault:
        env[FAULT_ENV] = fault
    return subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "sweep", str(cfg), "--out", str(out),
         "--max-parallel", "1", "--no-aggregate", "--tracking-uri", uri, "--job-fn", FAKE_JOB],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def _logged(uri: str) -> dict[str, list[str]]:
    """job id -> statuses of its active runs."""
    found: dict[str, list[str]] = {}
    for run in _runs(uri):
        if run.data.tags.get("kind") == "job":
            found.setdefault(run.data.tags["job_id"], []).append(run.info.status)
    return found


def test_parse_faults() -> None:
    assert parse_faults("die_after_job_outputs@3, die_mid_job_log") == {
        "die_after_job_outputs": 3, "die_mid_job_log": 1}
    with pytest.raises(ValueError, match="unknown fault point 'nope'"):
        parse_faults("nope")
    with pytest.raises(ValueError, match="must be >= 1"):
        parse_faults("die_mid_job_log@0")


@pytest.mark.slow
def test_driver_killed_in_each_tracking_window_then_resumed(tmp_path: Path) -> None:
    raw = {"name": "window", "defaults": {"n_robots": 8, "n_humans": 2, "steps": 40},
           "grid": {"tasks": ["ball_balance"], "networks": ["always"],
                    "policies": ["random", "fd", "asa", "n_asa", "fe"], "seeds": [0]}}
    cfg = tmp_path / "window.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    out, uri = tmp_path / "out", f"sqlite:///{tmp_path / 'mlflow.db'}"
    from pipeline.config import expand, load_config

    order = [j.job_id for j in expand(load_config(cfg))]  # the order one-at-a-time runs them

    def done_on_disk() -> list[str]:
        return [j for j in order if state_on_disk(out / "jobs" / j, j, 40) == "done"]

    # 1. Dies after job 2's outputs are on disk, before its run is logged: the gap.
    first = _sweep(cfg, out, uri, "die_after_job_outputs@2")
    assert first.returncode == FAULT_EXIT_CODE, first.stderr
    assert done_on_disk() == order[:2]
    assert _logged(uri) == {order[0]: ["FINISHED"]}

    # 2. The resume logs job 2 at its start, runs job 3 and dies half way through logging
    # it (run created, RUNNING).
    second = _sweep(cfg, out, uri, "die_mid_job_log@2")
    assert second.returncode == FAULT_EXIT_CODE, second.stderr
    assert "5 jobs, 2 already done" in second.stderr
    assert done_on_disk() == order[:3]
    assert _logged(uri) == {order[0]: ["FINISHED"], order[1]: ["FINISHED"],
                            order[2]: ["RUNNING"]}

    # 3. The half run of job 3 is replaced; jobs 4 and 5 run; dies after job 5's outputs.
    third = _sweep(cfg, out, uri, "die_after_job_outputs@2")
    assert third.returncode == FAULT_EXIT_CODE, third.stderr
    assert done_on_disk() == order
    assert _logged(uri) == {j: ["FINISHED"] for j in order[:4]}

    # 4. Nothing is left to run, and the resume still logs job 5.
    last = _sweep(cfg, out, uri, None)
    assert last.returncode == 0, last.stderr
    assert "5 jobs, 5 already done" in last.stderr
    assert "tracking: logged 1 job(s)" in last.stderr
    assert _logged(uri) == {j: ["FINISHED"] for j in order}  # runs == jobs, each once
    parents = [r for r in _runs(uri) if r.data.tags.get("kind") == "sweep"]
    assert len(parents) == 1 and parents[0].info.status == "FINISHED"
    assert {r.data.tags["mlflow.parentRunId"] for r in _runs(uri)
            if r.data.tags.get("kind") == "job"} == {parents[0].info.run_id}
    # The half run is gone (deleted, not left beside the new one); nothing else was deleted.
    deleted = [r.data.tags.get("job_id") for r in _runs(uri, deleted=True)
               if r.info.lifecycle_stage == "deleted"]
    assert deleted == [order[2]]
    # No job ran twice: killing the driver never cost a finished job.
    assert all(len(read_starts(out / "jobs" / j)) == 1 for j in order)
    # A further resume is a no-op for the store too.
    again = _sweep(cfg, out, uri, None)
    assert again.returncode == 0 and "tracking: logged" not in again.stderr
    assert len(_runs(uri, deleted=True)) == len(order) + 2

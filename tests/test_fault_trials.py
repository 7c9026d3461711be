"""The fault-trial harness (`fleetpipe bench faults`, pipeline/bench/faults.py) at CI size:
one trial per fault kind (driver SIGKILL, worker SIGKILL, Ray head SIGKILL, MLflow store
locked) on 8 stand-in jobs (tests/sweep_fake_job.py, padded to 0.5 s), each resumed and
checked against an uninterrupted sweep: tables, one run per job and one parent in the
store, executions <= recorded attempts, no temp files. The 10-trial run on real jobs is in
docs/reliability.md. Then the checks are shown to fail on a spoiled copy."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pipeline.bench.faults import FAULTS, Sweep, _table_files, check, run_trials, table_rows

FAKE_JOB = f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job"


@pytest.mark.slow
def test_one_trial_per_fault_kind_then_checks_catch_damage(tmp_path: Path) -> None:
    result = run_trials(trials=4, seed=0, workdir=tmp_path, job_fn=FAKE_JOB, policies=4,
                        seeds=2, delay_s=0.5, log=print)
    trials = result["trials"]
    assert result["jobs"] == 8
    for row in table_rows(trials):
        print(" | ".join(row))
    assert [t.fault for t in trials] == list(FAULTS)
    for trial in trials:
        assert trial.moment_s is not None, f"{trial.fault}: {trial.target}"  # it hit
        assert trial.ok, (trial.fault, trial.target, trial.problems)
    by_fault = {t.fault: t for t in trials}
    assert by_fault["worker"].jobs_rerun >= 1  # the job it cut off ran again, in a retry
    assert by_fault["mlflow_lock"].jobs_rerun == 0  # a locked store never costs a job
    assert len(by_fault["driver"].runs) >= 2  # the driver died: the command was rerun

    # The checks fail where they should: spoil a finished trial in four ways.
    config = tmp_path / "faults.yaml"
    reference = Sweep(tmp_path / "reference", config, FAKE_JOB, 2)
    sweep = Sweep(tmp_path / "trial2", config, FAKE_JOB, 2)
    tables = _table_files(reference.out)
    assert check(sweep, reference, tables, {})[0] == []
    job_id = sorted(p.name for p in (sweep.out / "jobs").iterdir())[0]
    (sweep.out / "jobs" / job_id / ".summary.json.x1y2z3w4.tmp").write_text("{")
    with open(sweep.ledger, "a") as f:
        f.write(json.dumps({"job_id": job_id, "pid": os.getpid(), "time": 0}) + "\n")
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=sweep.uri)
    (run,) = client.search_runs([client.get_experiment_by_name("fleetpipe").experiment_id],
                                filter_string=f"tags.job_id = '{job_id}'")
    client.delete_run(run.info.run_id)
    finished = {job_id: (sweep.out / "jobs" / job_id / "summary.json").stat().st_mtime_ns}
    problems, rerun = check(sweep, reference, tables, finished)
    text = "\n".join(problems)
    assert "temp files left" in text
    assert f"{job_id} ran " in text and "runs.log records" in text
    assert f"0 runs of {job_id}" in text
    assert f"{job_id} was finished before the fault and ran again" in text
    # `rerun` counts jobs whose runs.log has several starts; the spoiling above wrote only
    # to the harness's ledger, so the rerun shows up as a problem, not in that count.
    assert rerun == 0

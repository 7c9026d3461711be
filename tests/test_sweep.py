"""The sweep driver on a local Ray: loopback only, failures recorded, crashed workers
retried, resume after SIGKILL equal to an uninterrupted sweep, status, hooks.

Jobs are tests/sweep_fake_job.py (same files and schema as workers.fleet.run_job, in
milliseconds); `fault.delay_s` makes them last long enough to catch a sweep mid-run. One
local Ray serves the whole module; the SIGKILL test runs its driver in a subprocess.
"""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import ray
import yaml
from rich.console import Console
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import expand, load_config
from pipeline.run.manifest import (
    DriverLock,
    SweepBusyError,
    SweepFolder,
    check_job_outputs,
    read_manifest,
    read_starts,
    state_on_disk,
)
from pipeline.run.processes import descendants, end, listening_addresses
from pipeline.run.sweep import run_sweep

REPO = Path(__file__).resolve().parents[1]
FAKE_JOB = f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job"
QUIET = ["--no-tracking", "--no-aggregate", "--job-fn", FAKE_JOB]
LOOPBACK = {"127.0.0.1", "::1"}


def write_config(folder: Path, name: str = "t", policies=("random", "fd", "asa"),
                 networks=("always",), seeds=(0, 1), delay_s: float = 0.0,
                 overrides: list | None = None) -> Path:
    raw = {"name": name, "defaults": {"n_robots": 8, "n_humans": 2, "steps": 40},
           "grid": {"tasks": ["ball_balance"], "networks": list(networks),
                    "policies": list(policies), "seeds": list(seeds)},
           "overrides": ([{"set": {"fault": {"delay_s": delay_s}}}] if delay_s else [])
           + (overrides or [])}
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def sweep_cli(*args: str):
    return CliRunner().invoke(app, ["sweep", *map(str, args), *QUIET])


def job_dirs(out: Path) -> dict[str, Path]:
    return {p.name: p for p in sorted((out / "jobs").iterdir())}


def quiet_console() -> Console:
    return Console(file=io.StringIO(), width=200)


# ----------------------------------------------------------------------------- no Ray needed


def test_partial_or_foreign_outputs_are_not_results(tmp_path: Path) -> None:
    from pipeline.run.worker import load_job_fn

    job_dir = tmp_path / "j"
    spec = expand(load_config(write_config(tmp_path)))[0].spec(job_dir)
    assert state_on_disk(job_dir, spec["job_id"], 40) == "pending"
    load_job_fn(FAKE_JOB)(spec)
    assert check_job_outputs(job_dir, spec["job_id"], 40) is None
    assert "expected 41" in check_job_outputs(job_dir, spec["job_id"], 41)
    assert "not this job's" in check_job_outputs(job_dir, "another-id", 40)
    parquet, summary = job_dir / "timeseries.parquet", job_dir / "summary.json"
    whole_parquet, whole_summary = parquet.read_bytes(), summary.read_bytes()
    parquet.write_bytes(whole_parquet[: len(whole_parquet) // 2])  # a torn write
    assert "timeseries.parquet unreadable" in check_job_outputs(job_dir, spec["job_id"], 40)
    parquet.unlink()
    assert check_job_outputs(job_dir, spec["job_id"], 40) == "no timeseries.parquet"
    parquet.write_bytes(whole_parquet)
    summary.write_bytes(whole_summary[:-20])
    assert "summary.json unreadable" in check_job_outputs(job_dir, spec["job_id"], 40)
    summary.write_text(json.dumps({"job_id": spec["job_id"]}))
    assert "no 'final'" in check_job_outputs(job_dir, spec["job_id"], 40)
    (job_dir / "error.txt").write_text("Traceback ...")
    assert state_on_disk(job_dir, spec["job_id"], 40) == "failed"
    summary.write_bytes(whole_summary)  # a valid result wins over an old error
    assert state_on_disk(job_dir, spec["job_id"], 40) == "done"


def test_lock_refuses_a_second_driver(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    with DriverLock(SweepFolder(tmp_path / "out")):
        with pytest.raises(SweepBusyError, match=f"pid {os.getpid()}"):
            run_sweep(cfg, out=tmp_path / "out", tracking=False, aggregate=False)
        assert sweep_cli(cfg, "--out", tmp_path / "out").exit_code == 2
    with DriverLock(SweepFolder(tmp_path / "out")):  # released: free again
        pass


def test_dry_run_lists_ids_and_runs_nothing(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, policies=("random", "fd", "ft", "asa"))
    result = sweep_cli(cfg, "--out", tmp_path / "out", "--dry-run")
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert lines[0].startswith("8 jobs in t (0 already done")
    assert lines[1:] == [j.job_id for j in expand(load_config(cfg))]
    assert not (tmp_path / "out").exists()
    result = CliRunner().invoke(app, ["sweep", "ablations", "--stage", "t_T", "--dry-run",
                                      "--out", str(tmp_path / "abl")])
    assert result.exit_code == 0 and result.output.startswith("60 jobs in ablations stage t_T")
    result = CliRunner().invoke(app, ["sweep", "paper", "--dry-run", "--out", str(tmp_path / "p")])
    assert result.exit_code == 0 and result.output.startswith("390 jobs in paper")


# ----------------------------------------------------------------------------- local Ray


@pytest.mark.slow
def test_local_ray_stays_on_loopback(local_ray) -> None:
    assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
    assert ray.get_runtime_context().gcs_address.startswith("127.0.0.1:")
    listening = listening_addresses(descendants(os.getpid()))
    assert listening and listening <= LOOPBACK, listening


@pytest.mark.slow
def test_failed_job_recorded_crashed_worker_retried(tmp_path: Path, local_ray,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """One job raises (recorded with its traceback, the rest complete, exit 1); one job's
    worker process dies on its first start (Ray retries it); tracking and aggregation
    hooks see every finished job; fixing the config and rerunning reruns only the failed
    job; --force reruns all."""
    import pipeline.read.aggregate
    import pipeline.run.tracking

    monkeypatch.chdir(tmp_path)  # the relative store below (probed at the start) lands here
    calls: dict[str, list] = {"start": [], "log": [], "finish": [], "aggregate": [],
                              "reconcile": []}
    monkeypatch.setattr(pipeline.run.tracking, "start_sweep",
                        lambda uri, sweep_dir, name, params=None, tags=None: calls["start"].append(
                            (uri, Path(sweep_dir), name)) or "parent-1")
    monkeypatch.setattr(pipeline.run.tracking, "reconcile_sweep",
                        lambda uri, run_id, sweep_dir, name=None, retry=False:
                        calls["reconcile"].append((run_id, len(calls["log"]), retry)))
    monkeypatch.setattr(pipeline.run.tracking, "log_job",
                        lambda uri, run_id, job_id, spec, summary, parquet, error=None:
                        calls["log"].append((run_id, job_id, spec["job_id"], summary, error,
                                             Path(parquet))))
    monkeypatch.setattr(pipeline.run.tracking, "finish_sweep",
                        lambda uri, run_id, status="FINISHED", metrics=None:
                        calls["finish"].append((run_id, status, metrics)))

    def broken_aggregate(sweep_dir, figures=True):
        calls["aggregate"].append(Path(sweep_dir))
        raise RuntimeError("aggregation broke")

    monkeypatch.setattr(pipeline.read.aggregate, "aggregate_sweep", broken_aggregate)

    faults = [{"match": {"policy": "fd", "seed": 1}, "set": {"fault": {"raise_error": "on purpose"}}},
              {"match": {"policy": "random", "seed": 1}, "set": {"fault": {"crash_process": 1}}}]
    cfg = write_config(tmp_path, overrides=faults)
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["sweep", str(cfg), "--out", str(out), "--job-fn", FAKE_JOB,
                                      "--tracking-uri", "sqlite:///x.db"])
    assert result.exit_code == 1, result.output
    jobs = job_dirs(out)
    failed = [i for i in jobs if "-fd-s1-" in i]
    crashed = [i for i in jobs if "-random-s1-" in i]
    assert len(jobs) == 6 and len(failed) == 1 and len(crashed) == 1
    error = (jobs[failed[0]] / "error.txt").read_text()
    assert "Traceback (most recent call last)" in error
    assert "pipeline.run.faults.InjectedFault: on purpose" in error
    for job_id, folder in jobs.items():
        state = "failed" if job_id in failed else "done"
        assert state_on_disk(folder, job_id, 40) == state
    starts = read_starts(jobs[crashed[0]])
    assert len(starts) == 2 and starts[0]["pid"] != starts[1]["pid"]  # a new worker process
    assert all(s["node"] == "127.0.0.1" for f in jobs.values() for s in read_starts(f))
    manifest = read_manifest(out)
    assert manifest["counts"] == {"pending": 0, "running": 0, "done": 5, "failed": 1}
    assert manifest["jobs"][failed[0]]["error"] == "pipeline.run.faults.InjectedFault: on purpose"
    assert manifest["jobs"][crashed[0]]["attempts"] == 2
    # Hooks: one parent run, one log per finished job (failed ones with the error), closed
    # as FAILED, aggregation called once (its error only warned).
    assert calls["start"] == [("sqlite:///x.db", out, "t")]
    logged = {c[1]: c for c in calls["log"]}
    assert set(logged) == set(jobs) and len(calls["log"]) == 6
    assert all(c[0] == "parent-1" and c[1] == c[2] and c[5] == jobs[c[1]] / "timeseries.parquet"
               for c in calls["log"])
    assert logged[failed[0]][3] is None and "InjectedFault" in logged[failed[0]][4]
    ok_id = next(i for i in jobs if i not in failed)
    assert logged[ok_id][3] == json.loads((jobs[ok_id] / "summary.json").read_text())
    assert [c[:2] for c in calls["finish"]] == [("parent-1", "FAILED")]
    # The store is reconciled with the folder before the first job and after the last.
    assert calls["reconcile"] == [("parent-1", 0, False), ("parent-1", 6, True)]
    assert calls["finish"][0][2]["jobs_done"] == 5 and calls["finish"][0][2]["jobs_failed"] == 1
    assert calls["aggregate"] == [out]
    assert "aggregation broke" in " ".join(result.output.split()), result.output  # rich wraps

    status = CliRunner().invoke(app, ["status", str(out)])
    assert status.exit_code == 1
    assert "done 5, failed 1, running 0, interrupted 0, unreadable 0, pending 0" in status.output
    assert failed[0] in status.output and "InjectedFault: on purpose" in status.output

    # Fixed config (same ids: fault is not part of a job's identity): only the failed job reruns.
    before = {i: len(read_starts(f)) for i, f in jobs.items()}
    cfg = write_config(tmp_path, overrides=faults[1:])
    result = sweep_cli(cfg, "--out", out)
    assert result.exit_code == 0, result.output
    assert "6 jobs, 5 already done" in result.output
    after = {i: len(read_starts(f)) for i, f in jobs.items()}
    assert after == {i: n + (i in failed) for i, n in before.items()}
    assert not (jobs[failed[0]] / "error.txt").exists()
    assert "done 6, failed 0" in CliRunner().invoke(app, ["status", str(out)]).output

    result = sweep_cli(cfg, "--out", out, "--force")
    assert result.exit_code == 0, result.output
    assert {i: len(read_starts(f)) for i, f in jobs.items()} == {i: n + 1 for i, n in after.items()}


def test_worker_crashing_past_its_retries_is_a_failed_job(tmp_path: Path, local_ray) -> None:
    cfg = write_config(tmp_path, policies=("asa",), seeds=(0,),
                       overrides=[{"set": {"fault": {"crash_process": 5}}}])
    terminal = Console(file=io.StringIO(), force_terminal=True, width=160)
    report = run_sweep(cfg, out=tmp_path / "out", max_retries=1, tracking=False,
                       aggregate=False, job_fn=FAKE_JOB, console=terminal, live=None)
    # The rich progress bar, drawn on a (forced) terminal, without its colour codes.
    bar = re.sub(r"\x1b\[[0-9;?]*[a-zA-Z]", "", terminal.file.getvalue())
    assert "done 0 failed 1 running 0" in bar and "1/1" in bar and "eta" in bar
    (job_id, error), = report.failed.items()
    assert "died" in error.lower() or "crash" in error.lower(), error
    folder = tmp_path / "out" / "jobs" / job_id
    assert len(read_starts(folder)) == 2  # the first try and one retry
    assert (folder / "error.txt").read_text() == error
    assert not report.ok


def _caught_mid_run(out: Path, min_done: int) -> bool:
    """At least `min_done` jobs finished, and one that the manifest shows running is far
    from its end (not started in a worker yet, or started < 0.1 s ago of its 0.3 s)."""
    if len(list(out.glob("jobs/*/summary.json"))) < min_done:
        return False
    try:
        entries = read_manifest(out)["jobs"]
    except (FileNotFoundError, ValueError):
        return False
    for job_id, entry in entries.items():
        folder = out / "jobs" / job_id
        if entry["state"] == "running" and not (folder / "summary.json").exists():
            starts = read_starts(folder)
            if not starts or time.time() - starts[-1]["time"] < 0.1:
                return True
    return False


@pytest.mark.slow
def test_sigkill_mid_sweep_then_resume_equals_uninterrupted(tmp_path: Path, local_ray) -> None:
    cfg = write_config(tmp_path, policies=("random", "fd", "n_asa", "asa"),
                       networks=("always", "mixed_scarce"), delay_s=0.3)
    n_jobs = 16
    reference = run_sweep(cfg, out=tmp_path / "reference", tracking=False, aggregate=False,
                          job_fn=FAKE_JOB, console=quiet_console(), live=False)
    assert reference.ok and len(reference.done) == n_jobs

    out = tmp_path / "killed"
    log = open(tmp_path / "driver.log", "w")
    driver = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "sweep", str(cfg), "--out", str(out),
         "--max-parallel", "2", *QUIET], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
        start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if _caught_mid_run(out, min_done=4):
                break
            assert driver.poll() is None, (tmp_path / "driver.log").read_text()
            time.sleep(0.05)
        else:
            pytest.fail("the sweep did not get going: " + (tmp_path / "driver.log").read_text())
        # SIGKILL the driver; the local Ray it started goes down with it (the raylet
        # watches its driver); whatever lingers is ended by pid.
        ray_pids = descendants(driver.pid)
        os.kill(driver.pid, signal.SIGKILL)
        end(ray_pids, wait_s=2)
    finally:
        if driver.poll() is None:
            driver.kill()
        driver.wait()
        log.close()
    assert driver.returncode == -signal.SIGKILL

    # What the kill left: a whole manifest, some finished jobs, no half result.
    manifest = read_manifest(out)
    assert len(manifest["jobs"]) == n_jobs
    finished = {i: f for i, f in job_dirs(out).items() if state_on_disk(f, i, 40) == "done"}
    assert 4 <= len(finished) < n_jobs
    stamps = {i: ((f / "summary.json").stat().st_mtime_ns,
                  (f / "timeseries.parquet").stat().st_mtime_ns, len(read_starts(f)))
              for i, f in finished.items()}
    status = CliRunner().invoke(app, ["status", str(out)])
    assert "no driver running" in status.output
    counts = dict((state, int(n)) for n, state in ((m.group(2), m.group(1)) for m in re.finditer(
        r"(done|failed|running|interrupted|pending) (\d+)", status.output)))
    assert counts["done"] == len(finished) and counts["failed"] == counts["running"] == 0
    # In flight when the driver died (a worker may still have finished its job after it).
    in_flight = [i for i, e in manifest["jobs"].items() if e["state"] == "running"]
    assert in_flight
    assert counts["interrupted"] == len([i for i in in_flight if i not in finished])
    assert counts["done"] + counts["interrupted"] + counts["pending"] == n_jobs

    time.sleep(0.02)  # a rerun would leave a newer mtime
    result = sweep_cli(cfg, "--out", out)
    assert result.exit_code == 0, result.output
    assert f"{n_jobs} jobs, {len(finished)} already done" in result.output

    jobs, ref_jobs = job_dirs(out), job_dirs(tmp_path / "reference")
    assert set(jobs) == set(ref_jobs)
    for job_id, folder in jobs.items():
        assert check_job_outputs(folder, job_id, 40) is None
        pd.testing.assert_frame_equal(pd.read_parquet(folder / "timeseries.parquet"),
                                      pd.read_parquet(ref_jobs[job_id] / "timeseries.parquet"))
        final = json.loads((folder / "summary.json").read_text())["final"]
        assert final == json.loads((ref_jobs[job_id] / "summary.json").read_text())["final"]
    for job_id, stamp in stamps.items():  # no finished job was rerun
        folder = jobs[job_id]
        assert stamp == ((folder / "summary.json").stat().st_mtime_ns,
                         (folder / "timeseries.parquet").stat().st_mtime_ns,
                         len(read_starts(folder)))
    assert read_manifest(out)["counts"]["done"] == n_jobs
    # The CLI's default local Ray ran every job on loopback too.
    assert {s["node"] for f in jobs.values() for s in read_starts(f)} == {"127.0.0.1"}


@pytest.mark.slow
def test_real_jobs_run_through_the_sweep(tmp_path: Path, local_ray) -> None:
    """workers.fleet.run_job (the default job) on tiny ball_balance jobs: the spec reaches
    the job, its outputs count as done, and a rerun skips them."""
    small_learner = {"members": 2, "hidden": 32, "critic_hidden": 32, "batch": 32,
                     "pretrain_steps": 20, "critic_pretrain_steps": 0}
    raw = {"name": "real", "defaults": {"n_robots": 8, "n_humans": 2, "steps": 40,
                                        "learner": small_learner},
           "grid": {"tasks": ["ball_balance"], "networks": ["mixed_scarce"],
                    "policies": ["random", "asa"], "seeds": [0]}}
    cfg = tmp_path / "real.yaml"
    cfg.write_text(yaml.safe_dump(raw))
    out = tmp_path / "out"
    report = run_sweep(cfg, out=out, tracking=False, aggregate=False, console=quiet_console(),
                       live=False)
    assert report.ok, report.failed
    assert len(report.done) == 2
    for job_id, folder in job_dirs(out).items():
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["job_id"] == job_id
        assert summary["spec"]["n_robots"] == 8 and summary["spec"]["n_humans"] == 2
        assert summary["spec"]["overrides"]["learner"] == small_learner
        frame = pd.read_parquet(folder / "timeseries.parquet")
        assert len(frame) == 40 and list(frame["step"]) == list(range(40))
        assert frame["cum_human_effort"].iloc[-1] == summary["final"]["cumulative_human_effort"]
        progress = json.loads((folder / "progress.json").read_text())
        assert (progress["step"], progress["steps"], progress["robots"]) == (40, 40, 8)
    frames = {j: pd.read_parquet(f / "timeseries.parquet") for j, f in job_dirs(out).items()}
    again = run_sweep(cfg, out=out, tracking=False, aggregate=False, console=quiet_console(),
                      live=False)
    assert again.skipped == 2 and not again.done and again.ok
    # Resume compares results across runs: a rerun in another worker gives the same numbers.
    forced = run_sweep(cfg, out=out, force=True, tracking=False, aggregate=False,
                       console=quiet_console(), live=False)
    assert forced.ok and len(forced.done) == 2
    for job_id, folder in job_dirs(out).items():
        pd.testing.assert_frame_equal(pd.read_parquet(folder / "timeseries.parquet"),
                                      frames[job_id])

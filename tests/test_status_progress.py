"""`fleetpipe status` on a sweep that runs in another process: the running jobs' steps,
rate and the time left, read from the progress files the jobs rewrite."""

from __future__ import annotations

import json
import time
from pathlib import Path

from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.run.manifest import running_progress
from workers.timing import PROGRESS_FILE, ProgressFiles


def _manifest(n_jobs: int, steps: int = 1000, robots: int = 10) -> dict:
    return {"jobs": {f"j{i}": {"spec": {"steps": steps, "n_robots": robots}}
                     for i in range(n_jobs)}}


def _write_progress(folder: Path, step: int, steps: int, robots: int, started: float,
                    updated: float) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / PROGRESS_FILE).write_text(json.dumps(
        {"step": step, "steps": steps, "robots": robots, "loop_started": started,
         "updated": updated}))


def test_progress_files_are_rewritten_at_most_every_interval_and_at_the_end(tmp_path):
    folders = [tmp_path / "a", tmp_path / "b"]
    progress = ProgressFiles([str(f) for f in folders], steps=5, robots=3, every_s=3600)
    first = [json.loads((f / PROGRESS_FILE).read_text()) for f in folders]
    assert [p["step"] for p in first] == [0, 0] and first[0]["robots"] == 3
    progress.step(0)  # within the interval: not rewritten
    assert json.loads((folders[0] / PROGRESS_FILE).read_text())["step"] == 0
    progress.step(4)  # the last step is always written
    assert [json.loads((f / PROGRESS_FILE).read_text())["step"] for f in folders] == [5, 5]
    eager = ProgressFiles([str(folders[0])], steps=5, robots=3, every_s=0.0)
    eager.step(1)
    assert json.loads((folders[0] / PROGRESS_FILE).read_text())["step"] == 2


def test_running_progress_sums_rates_and_projects_the_rest(tmp_path):
    now = 10_000.0
    manifest = _manifest(4)
    states = {"j0": "done", "j1": "running", "j2": "running", "j3": "pending"}
    jobs = tmp_path / "jobs"
    # j1: 400 of 1000 steps in 100 s (4 steps/s); j2: 200 in 100 s (2 steps/s)
    _write_progress(jobs / "j1", 400, 1000, 10, now - 100, now)
    _write_progress(jobs / "j2", 200, 1000, 10, now - 100, now)
    got = running_progress(tmp_path, manifest, states, now=now)
    assert got["jobs"]["j1"]["steps_per_s"] == 4.0 and got["jobs"]["j2"]["step"] == 200
    assert got["robot_steps_done"] == 6000
    assert got["robot_steps_left"] == 6000 + 8000 + 10_000  # j1, j2 and the pending j3
    assert got["robot_steps_per_s"] == 60.0
    assert got["eta_s"] == 24_000 / 60.0
    # A job whose file went stale (not rewritten for 10 min) adds no rate.
    _write_progress(jobs / "j2", 200, 1000, 10, now - 700, now - 600)
    stale = running_progress(tmp_path, manifest, states, now=now)
    assert stale["robot_steps_per_s"] == 40.0


def test_running_progress_counts_only_the_pending_jobs_of_the_last_runs_selection(tmp_path):
    """A run with --only leaves the other jobs pending: they are not in its time left."""
    now = 10_000.0
    manifest = {**_manifest(4), "selection": {"only": ["task=x"], "job_ids": ["j0", "j1", "j2"]}}
    states = {"j0": "running", "j1": "pending", "j2": "done", "j3": "pending"}
    _write_progress(tmp_path / "jobs" / "j0", 500, 1000, 10, now - 100, now)
    got = running_progress(tmp_path, manifest, states, now=now)
    assert got["robot_steps_left"] == 5000 + 10_000  # j0's rest and j1, not j3
    assert got["pending_outside_run"] == 1
    assert got["eta_s"] == 15_000 / 50.0
    everything = running_progress(tmp_path, _manifest(4), states, now=now)  # no selection
    assert everything["robot_steps_left"] == 25_000 and everything["pending_outside_run"] == 0


def test_running_progress_without_files_has_no_rate(tmp_path):
    got = running_progress(tmp_path, _manifest(2), {"j0": "running", "j1": "pending"},
                           now=time.time())
    assert got["jobs"] == {} and got["robot_steps_per_s"] is None and got["eta_s"] is None
    assert got["robot_steps_left"] == 20_000


def test_status_prints_rate_and_time_left_of_a_sweep_running_elsewhere(tmp_path, monkeypatch):
    import pipeline.run.manifest as manifest_module

    sweep = tmp_path / "sweep"
    now = time.time()
    _write_progress(sweep / "jobs" / "j1", 500, 1000, 10, now - 50, now)
    fake = {"name": "fake", "counts": {"done": 1, "failed": 0, "running": 1,
                                        "interrupted": 0, "unreadable": 0, "pending": 0},
            "jobs": {"j0": "done", "j1": "running"}, "failed": {}, "unreadable": {},
            "driver_alive": True, "timing": {}, "manifest": _manifest(2)}
    fake["progress"] = running_progress(sweep, fake["manifest"], fake["jobs"], now=now)
    monkeypatch.setattr(manifest_module, "sweep_folder_of", lambda p: Path(p))
    monkeypatch.setattr(manifest_module, "sweep_status", lambda folder: fake)
    result = CliRunner().invoke(app, ["status", str(sweep)])
    assert result.exit_code == 0, result.output
    assert "running: 500/1,000 steps of 1 jobs (50%)" in result.output
    assert "100 robot-steps/s (each job's mean since its start)" in result.output
    assert "about 0.8 min at this rate" in result.output  # 5,000 robot-steps at 100/s

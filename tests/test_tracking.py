"""MLflow tracking: runs are queryable through MLflow's own client, a broken store never
raises and is recorded, and `sync_sweep` fills the gaps without duplicates."""

from __future__ import annotations

import json
import socket
import time
import warnings
from pathlib import Path

import pandas as pd
import pytest
from synthetic_sweep import make_sweep, write_job

from pipeline.run import tracking


@pytest.fixture(autouse=True)
def _fresh_tracking_state():
    tracking._reset_for_tests()
    yield
    tracking._reset_for_tests()


def _client(uri: str):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


def _runs(uri: str, filter_string: str = "") -> list:
    client = _client(uri)
    experiment = client.get_experiment_by_name(tracking.EXPERIMENT_NAME)
    return list(client.search_runs([experiment.experiment_id], filter_string=filter_string))


def _log_sweep(sweep: Path, uri: str, jobs) -> str | None:
    parent = tracking.start_sweep(uri, sweep, "tiny", params={"config": "tiny.yaml", "n": 4})
    for job_id, parquet, summary in jobs:
        tracking.log_job(uri, parent, job_id, summary["spec"], summary, parquet)
    tracking.finish_sweep(uri, parent, metrics={"jobs_done": len(jobs)})
    return parent


def test_the_sweep_run_carries_the_latest_selection(tmp_path):
    # A grid run in parts (--only) starts the same parent run once per part: its params
    # keep the first start's values, its selection tags follow the latest command.
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking._reset_for_tests()
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    first = tracking.start_sweep(uri, sweep, "parts", params={"jobs": 2},
                                 tags={"selection.only": "task=humanoid"})
    again = tracking.start_sweep(uri, sweep, "parts", params={"jobs": 5},
                                 tags={"selection.only": "task=anymal"})
    assert first is not None and again == first
    run = _client(uri).get_run(first)
    assert run.data.tags["selection.only"] == "task=anymal"
    assert run.data.params["jobs"] == "2"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 4-job sweep logged once into a sqlite store (store creation costs ~2 s)."""
    root = tmp_path_factory.mktemp("tracked")
    sweep = root / "sweep"
    make_sweep(sweep, tasks=("ball_balance",), networks=("always", "5g"),
               policies=("asa", "fd"), seeds=(0,), overrides={"policy_params": {"threshold": 0.5}})
    uri = f"sqlite:///{root / 'mlflow.db'}"
    tracking._reset_for_tests()
    jobs = tracking.finished_jobs(sweep)
    parent = _log_sweep(sweep, uri, jobs)
    return sweep, uri, parent, jobs


@pytest.mark.slow
def test_runs_params_metrics_queryable_with_parent_child(tiny):
    sweep, uri, parent, jobs = tiny
    assert parent is not None
    parents = _runs(uri, "tags.kind = 'sweep'")
    assert [r.info.run_id for r in parents] == [parent]
    assert parents[0].info.status == "FINISHED"
    assert parents[0].data.params == {"config": "tiny.yaml", "n": "4"}
    assert parents[0].data.metrics["jobs_done"] == 4
    children = _runs(uri, f"tags.`mlflow.parentRunId` = '{parent}'")
    assert len(children) == len(jobs) == 4
    by_job = {r.data.tags["job_id"]: r for r in children}
    client = _client(uri)
    for job_id, parquet, summary in jobs:
        run = by_job[job_id]
        spec = summary["spec"]
        assert run.info.status == "FINISHED"
        assert run.data.tags["status"] == "finished"
        assert run.data.tags["sweep"] == "tiny"
        assert run.data.tags["mlflow.runName"] == job_id
        for key in ("task", "network", "policy", "seed", "n_robots", "n_humans", "steps",
                    "t_T", "t_R"):
            assert run.data.params[key] == str(spec[key])
        assert run.data.params["overrides.policy_params.threshold"] == "0.5"
        assert "out_dir" not in run.data.params
        assert run.data.metrics["rohe"] == pytest.approx(summary["final"]["rohe"], rel=1e-12)
        assert run.data.metrics["cumulative_success"] == summary["final"]["cumulative_success"]
        # The curves: <= 100 points logged with their step, ending at the final value.
        frame = pd.read_parquet(parquet)
        history = client.get_metric_history(run.info.run_id, "curve/rohe")
        steps = sorted(m.step for m in history)
        assert len(history) == len(frame) == 40  # 40 steps < 100 points: every step
        assert steps == frame["step"].tolist()
        last = max(history, key=lambda m: m.step)
        assert last.value == pytest.approx(frame["rohe"].iloc[-1], rel=1e-12)
        success_curve = client.get_metric_history(run.info.run_id, "curve/cum_successes")
        assert {m.step: m.value for m in success_curve} == dict(
            zip(frame["step"].tolist(), frame["cum_successes"].astype(float).tolist(),
                strict=True))
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"timeseries.parquet", "summary.json"} <= artifacts
        marker = json.loads((parquet.parent / tracking.DONE_MARKER).read_text())
        assert marker["run_id"] == run.info.run_id and marker["parent_run_id"] == parent
        assert not (parquet.parent / tracking.PENDING_MARKER).exists()


def test_sync_after_logging_is_a_no_op(tiny):
    sweep, uri, parent, jobs = tiny
    report = tracking.sync_sweep(sweep, uri)
    assert report["parent_run_id"] == parent
    assert report["logged"] == [] and sorted(report["already"]) == sorted(j[0] for j in jobs)
    assert len(_runs(uri, f"tags.`mlflow.parentRunId` = '{parent}'")) == 4


@pytest.mark.slow
def test_downsampled_curve_has_100_points_and_the_last_step(tmp_path):
    sweep = tmp_path / "sweep"
    make_sweep(sweep, tasks=("ball_balance",), networks=("always",), policies=("asa",),
               seeds=(0,), steps=1234)
    uri = f"sqlite:///{tmp_path / 'm.db'}"
    (job_id, parquet, summary), = tracking.finished_jobs(sweep)
    run_id = tracking.log_job(uri, None, job_id, summary["spec"], summary, parquet)
    history = _client(uri).get_metric_history(run_id, "curve/cum_successes")
    steps = sorted(m.step for m in history)
    assert len(steps) == 100 and steps[0] == 0 and steps[-1] == 1233
    assert max(history, key=lambda m: m.step).value == summary["final"]["cumulative_success"]
    # parent found or created from the sweep folder when no run id is given
    (parent,) = _runs(uri, "tags.kind = 'sweep'")
    assert parent.data.tags["sweep_dir"] == str(sweep.resolve())
    # logging the same job again replaces its run instead of duplicating it
    again = tracking.log_job(uri, None, job_id, summary["spec"], summary, parquet)
    children = _runs(uri, f"tags.job_id = '{job_id}'")
    assert [r.info.run_id for r in children] == [again] and again != run_id


def test_downsample_indices_exact():
    from pipeline.run.manifest import downsample_indices

    points = tracking.CURVE_POINTS
    assert downsample_indices(0, points).tolist() == []
    assert downsample_indices(1, points).tolist() == [0]
    assert downsample_indices(5, points=100).tolist() == [0, 1, 2, 3, 4]
    assert downsample_indices(10_000, points=3).tolist() == [0, 5000, 9999]
    idx = downsample_indices(10_000, points)
    assert len(idx) == 100 and idx[0] == 0 and idx[-1] == 9999


def test_params_flatten_overrides_and_skip_placement():
    spec = {"task": "ball_balance", "network": "always", "policy": "asa", "seed": 3,
            "n_robots": 100, "n_humans": 5, "steps": 10, "t_T": 5, "t_R": 5, "t_B": 5,
            "out_dir": "/tmp/x", "device": "cuda",
            "overrides": {"network_options": {"ramp": [0.2, 0.8]},
                          "policy_params": {"p_hat": "outcomes"}}}
    params = tracking.job_params(spec)
    assert params["seed"] == "3" and params["task"] == "ball_balance"
    assert params["overrides.network_options.ramp"] == "[0.2, 0.8]"
    assert params["overrides.policy_params.p_hat"] == "outcomes"
    assert "out_dir" not in params and "device" not in params


def test_redact_hides_password():
    assert tracking.redact("http://u:secret@host:5000/x") == "http://u:***@host:5000/x"
    assert tracking.redact("sqlite:////a/b.db") == "sqlite:////a/b.db"


def _broken_then_synced(tmp_path: Path, broken_uri: str) -> None:
    """log_job against `broken_uri` neither raises nor logs, warns once and leaves pending
    markers; sync_sweep into a working store then logs every job exactly once."""
    sweep = tmp_path / "sweep"
    make_sweep(sweep, tasks=("ball_balance",), networks=("always",), policies=("asa", "fd"),
               seeds=(0, 1))
    jobs = tracking.finished_jobs(sweep)
    started = time.monotonic()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parent = tracking.start_sweep(broken_uri, sweep, "broken")
        results = [tracking.log_job(broken_uri, parent, j, s["spec"], s, p) for j, p, s in jobs]
        tracking.finish_sweep(broken_uri, parent)
    assert time.monotonic() - started < 20
    assert parent is None and results == [None] * 4
    ours = [w for w in caught if issubclass(w.category, tracking.TrackingWarning)]
    assert len(ours) == 1, [str(w.message) for w in ours]
    assert tracking.pending_jobs(sweep) == sorted(j for j, _, _ in jobs)
    marker = json.loads((jobs[0][1].parent / tracking.PENDING_MARKER).read_text())
    assert marker["job_id"] == jobs[0][0] and marker["error"]

    good = f"sqlite:///{tmp_path / 'good.db'}"
    report = tracking.sync_sweep(sweep, good)
    assert sorted(report["logged"]) == sorted(j for j, _, _ in jobs) and report["already"] == []
    assert tracking.pending_jobs(sweep) == []
    again = tracking.sync_sweep(sweep, good)
    assert again["logged"] == [] and len(again["already"]) == 4
    children = _runs(good, f"tags.`mlflow.parentRunId` = '{report['parent_run_id']}'")
    assert sorted(r.data.tags["job_id"] for r in children) == sorted(j for j, _, _ in jobs)
    assert all(r.info.status == "FINISHED" for r in children)


@pytest.mark.slow
def test_sqlite_in_missing_folder_is_recorded_then_synced(tmp_path):
    _broken_then_synced(tmp_path, f"sqlite:///{tmp_path / 'no' / 'such' / 'dir' / 'm.db'}")


@pytest.mark.slow
def test_http_store_on_closed_port_is_recorded_then_synced(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_TIMEOUT", "2")
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    _broken_then_synced(tmp_path, f"http://127.0.0.1:{port}")


@pytest.mark.slow
def test_store_failing_mid_log_leaves_no_finished_run_and_sync_replaces_it(tmp_path,
                                                                          monkeypatch):
    sweep = tmp_path / "sweep"
    make_sweep(sweep, tasks=("ball_balance",), networks=("always",), policies=("asa",),
               seeds=(0, 1))
    uri = f"sqlite:///{tmp_path / 'm.db'}"
    jobs = tracking.finished_jobs(sweep)
    parent = tracking.start_sweep(uri, sweep, "midway")
    client = tracking._client(uri)

    def broken_artifact(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(client, "log_artifact", broken_artifact)
    with pytest.warns(tracking.TrackingWarning):
        assert tracking.log_job(uri, parent, jobs[0][0], jobs[0][2]["spec"], jobs[0][2],
                                jobs[0][1]) is None
    monkeypatch.undo()
    half = _runs(uri, f"tags.job_id = '{jobs[0][0]}'")
    assert len(half) == 1 and half[0].info.status == "RUNNING"  # created, never finished
    tracking._reset_for_tests()
    report = tracking.sync_sweep(sweep, uri)
    assert sorted(report["logged"]) == sorted(j for j, _, _ in jobs)
    for job_id, _, _ in jobs:
        (run,) = _runs(uri, f"tags.job_id = '{job_id}'")  # the half run was replaced
        assert run.info.status == "FINISHED"
    (sweep_run,) = _runs(uri, "tags.kind = 'sweep'")
    assert sweep_run.info.run_id == parent


def test_ui_command_defaults_to_loopback(tmp_path):
    uri = f"sqlite:///{tmp_path / 'm.db'}"
    cmd = tracking.ui_command(uri)
    assert cmd[1:4] == ["-m", "mlflow", "ui"]
    assert cmd[cmd.index("--backend-store-uri") + 1] == uri
    assert cmd[cmd.index("--host") + 1] == "127.0.0.1"
    assert cmd[cmd.index("--port") + 1] == "5000"
    assert tracking.ui_command(None)[5] == tracking.default_tracking_uri()


@pytest.mark.slow
def test_failed_jobs_are_logged_as_failed_runs_once(tmp_path):
    sweep = tmp_path / "sweep"
    specs = make_sweep(sweep, tasks=("ball_balance",), networks=("always",),
                       policies=("asa", "fd"), seeds=(0,),
                       skip=frozenset({("ball_balance", "always", "fd", 0)}))
    bad = next(s for s in specs if s["policy"] == "fd")
    (sweep / "jobs" / bad["job_id"]).mkdir(parents=True)
    (sweep / "jobs" / bad["job_id"] / "error.txt").write_text(
        "Traceback (most recent call last):\nValueError: task 'x' is not built yet\n")
    (sweep / "manifest.json").write_text(json.dumps(
        {"jobs": {s["job_id"]: {"spec": s, "state": "failed" if s is bad else "done"}
                  for s in specs}}))
    uri = f"sqlite:///{tmp_path / 'm.db'}"
    report = tracking.sync_sweep(sweep, uri)
    assert sorted(report["logged"]) == sorted(s["job_id"] for s in specs)
    (failed,) = _runs(uri, f"tags.job_id = '{bad['job_id']}'")
    assert failed.info.status == "FAILED" and failed.data.tags["status"] == "failed"
    assert failed.data.tags["error"].endswith("is not built yet\n")
    assert failed.data.params["policy"] == "fd" and failed.data.metrics == {}
    again = tracking.sync_sweep(sweep, uri)
    assert again["logged"] == [] and sorted(again["already"]) == sorted(report["logged"])
    # The job is rerun and finishes: the next sync replaces the failed run.
    (sweep / "jobs" / bad["job_id"] / "error.txt").unlink()
    write_job(sweep, bad)
    third = tracking.sync_sweep(sweep, uri)
    assert third["logged"] == [bad["job_id"]]
    (run,) = _runs(uri, f"tags.job_id = '{bad['job_id']}'")
    assert run.info.status == "FINISHED" and run.data.tags["status"] == "finished"


@pytest.mark.slow
def test_real_sweep_logs_to_mlflow_and_survives_a_broken_store(tmp_path):
    """The driver (pipeline.run.sweep.run_sweep on a local Ray, fake millisecond jobs) calls the
    hooks: with a working store every job is a nested run queryable through MlflowClient;
    with a broken one the sweep still succeeds, leaves pending markers, and sync fills in."""
    import io

    import ray
    import yaml
    from rich.console import Console

    from pipeline.run.ray_cluster import connect_ray
    from pipeline.run.sweep import run_sweep

    raw = {"name": "e2e", "defaults": {"n_robots": 8, "n_humans": 2, "steps": 30},
           "grid": {"tasks": ["ball_balance"], "networks": ["always"],
                    "policies": ["fd", "asa"], "seeds": [0, 1]}}
    config = tmp_path / "e2e.yaml"
    config.write_text(yaml.safe_dump(raw))
    fake_job = f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job"
    good = f"sqlite:///{tmp_path / 'good.db'}"
    broken = f"sqlite:///{tmp_path / 'missing' / 'dir' / 'm.db'}"
    started = connect_ray(None, num_cpus=2)
    try:
        quiet = {"console": Console(file=io.StringIO()), "live": False, "job_fn": fake_job}
        ok = run_sweep(config, out=tmp_path / "ok", tracking_uri=good, **quiet)
        assert ok.ok and len(ok.done) == 4
        down = run_sweep(config, out=tmp_path / "down", tracking_uri=broken, aggregate=False,
                         **quiet)
        assert down.ok and len(down.done) == 4
    finally:
        if started:
            ray.shutdown()

    (parent,) = _runs(good, "tags.kind = 'sweep'")
    assert parent.info.status == "FINISHED" and parent.data.tags["sweep"] == "e2e"
    assert parent.data.params["jobs"] == "4" and parent.data.metrics["jobs_done"] == 4
    children = _runs(good, f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'")
    assert sorted(r.data.tags["job_id"] for r in children) == sorted(ok.done)
    for run in children:
        summary = json.loads((tmp_path / "ok" / "jobs" / run.data.tags["job_id"]
                              / "summary.json").read_text())
        assert run.data.params["policy"] == summary["spec"]["policy"]
        assert run.data.params["steps"] == "30"
        assert run.data.metrics["rohe"] == pytest.approx(summary["final"]["rohe"], rel=1e-12)
    assert (tmp_path / "ok" / "tables" / "table3.csv").is_file()  # the driver aggregated

    assert tracking.pending_jobs(tmp_path / "down") == sorted(down.done)
    report = tracking.sync_sweep(tmp_path / "down", good)
    assert sorted(report["logged"]) == sorted(down.done)
    assert len(_runs(good, "tags.kind = 'sweep'")) == 2  # one parent per sweep folder


@pytest.mark.slow
def test_a_store_creator_killed_mid_migration_leaves_no_half_made_store(tmp_path):
    """MLflow creates a sqlite store by migrating it step by step (seconds); a driver
    SIGKILLed part way once left a half-migrated file on which every later open failed
    ("duplicate column name: step"). The store is now built in a temp file and linked
    into place: the kill leaves no store, and the next opener builds a whole one and
    removes the dead creator's temp file."""
    import signal
    import subprocess
    import sys

    db = tmp_path / "mlflow.db"
    uri = f"sqlite:///{db}"
    creator = subprocess.Popen(
        [sys.executable, "-c",
         f"from pipeline.run import tracking; tracking._client({uri!r}).search_experiments()"],
        cwd=Path(__file__).resolve().parents[1], stderr=subprocess.DEVNULL)
    temp = tmp_path / f".mlflow.db.{creator.pid}.tmp"
    deadline = time.monotonic() + 120
    while not temp.exists() and creator.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)  # into the migrations, which take seconds
    assert creator.poll() is None, "the creator finished before it could be killed"
    creator.send_signal(signal.SIGKILL)
    creator.wait()
    assert temp.exists() and not db.exists()  # killed mid-way: no store under its name
    # sqlite's rollback journal of the killed transaction, where the kill did not leave one
    temp.with_name(temp.name + "-journal").touch()

    client = tracking._client(uri)
    assert [e.name for e in client.search_experiments()] == ["Default"]
    run = client.create_run(client.search_experiments()[0].experiment_id)
    client.log_metric(run.info.run_id, "rohe", 1.5, step=3)
    assert client.get_metric_history(run.info.run_id, "rohe")[0].step == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mlflow.db"]

"""What a new user meets in the first hour: every refusal is one clear message with the
right exit code (no traceback), a dead Ray address fails fast naming it, a sweep says what it
does at the start and where its outputs went at the end, dry runs show what differs."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from pipeline.cli import app

REPO = Path(__file__).resolve().parents[1]
FAKE_JOB = f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job"
DEAD_ADDRESS_LIMIT_S = 20.0  # CLI start (imports Ray, ~5 s here) + the 3 s TCP probe


def cli(*args: str):
    # Wide enough that rich's help panels and error boxes do not wrap inside a phrase.
    return CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "250"})


def assert_message(result, code: int, *fragments: str) -> None:
    """Exit `code`, each fragment in the output, and no traceback."""
    assert result.exit_code == code, (result.exit_code, result.output, result.exception)
    text = " ".join(result.output.split())  # rich may wrap lines
    for fragment in fragments:
        assert fragment in text, (fragment, result.output)
    assert "Traceback" not in result.output
    if result.exception is not None:
        assert isinstance(result.exception, SystemExit), repr(result.exception)


def tiny_config(folder: Path, name: str = "t", **grid) -> Path:
    raw = {"name": name, "defaults": {"n_robots": 8, "n_humans": 2, "steps": 40},
           "grid": {"tasks": ["ball_balance"], "networks": ["always"],
                    "policies": ["random", "asa"], "seeds": [0], **grid}}
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------- item 2: Ray


def test_dead_address_fails_fast_naming_it(tmp_path):
    port = _closed_port()
    cfg = tiny_config(tmp_path)
    started = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "sweep", str(cfg), "--out", str(tmp_path / "o"),
         "--address", f"127.0.0.1:{port}", "--no-tracking", "--job-fn", FAKE_JOB],
        cwd=REPO, capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - started
    assert elapsed < DEAD_ADDRESS_LIMIT_S, elapsed
    assert proc.returncode == 2, proc.stderr
    err = " ".join(proc.stderr.split())
    assert f"cannot reach the Ray cluster at 127.0.0.1:{port}" in err
    assert "Connection refused" in err and "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()  # refused before any work


@pytest.mark.parametrize("address, fragment", [
    ("foo:bar", "--address 'foo:bar': port 'bar' is not a number"),
    ("foo", "--address 'foo' is not HOST:PORT"),
    ("10.0.0.1:99999", "port '99999' is not a number in 1-65535"),
])
def test_malformed_address_is_refused(tmp_path, address, fragment):
    result = cli("sweep", tiny_config(tmp_path), "--out", tmp_path / "o", "--address", address,
                 "--no-tracking")
    assert_message(result, 2, fragment, "HOST:PORT")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_listener_that_is_not_ray_times_out_naming_the_address():
    """TCP answers but Ray never does: bounded by the connect timeout, not Ray's minutes.
    In a subprocess: the abandoned ray.init thread must not stay in the test process."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(8)
        address = f"127.0.0.1:{server.getsockname()[1]}"
        code = ("import sys\nfrom pipeline.run.ray_cluster import RayConnectError, connect_ray\n"
                f"try:\n    connect_ray({address!r}, timeout_s=4)\n"
                "except RayConnectError as e:\n    print(e)\n    sys.exit(3)\n")
        started = time.monotonic()
        proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                              text=True, timeout=120)
        elapsed = time.monotonic() - started
    assert proc.returncode == 3, proc.stderr
    assert f"the Ray cluster at {address} did not answer within 4 s" in proc.stdout
    assert elapsed < 4 + DEAD_ADDRESS_LIMIT_S


def test_ctrl_c_while_joining_ray_stops_at_once(tmp_path):
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(8)
        address = f"127.0.0.1:{server.getsockname()[1]}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "pipeline.cli", "sweep", str(tiny_config(tmp_path)),
             "--out", str(tmp_path / "o"), "--address", address, "--no-tracking",
             "--job-fn", FAKE_JOB], cwd=REPO, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True,
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:  # wait until the driver is joining Ray
                manifest = tmp_path / "o" / "manifest.json"
                if manifest.is_file():
                    break
                time.sleep(0.2)
            time.sleep(1.0)
            sent = time.monotonic()
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=30)
            assert time.monotonic() - sent < 5, err
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert os.path.exists(tmp_path / "o" / "manifest.json")
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["jobs"]


# ----------------------------------------------------------------------------- helpers


def finished_sweep(tmp_path: Path, name: str = "t") -> tuple[Path, Path]:
    """A config and its sweep folder with every job already done (the fake job run in this
    process), so that `fleetpipe sweep` resumes it without starting Ray."""
    from sweep_fake_job import run_job

    from pipeline.config import expand, load_config

    cfg = tiny_config(tmp_path, name, networks=["always", "mixed_scarce"])
    out = tmp_path / "out"
    for job in expand(load_config(cfg)):
        run_job(job.spec(out / "jobs" / job.job_id))
    return cfg, out


# ----------------------------------------------------------------------------- item 3: MLflow


@pytest.fixture()
def store(tmp_path):
    from pipeline.run import tracking

    tracking._reset_for_tests()
    yield f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking._reset_for_tests()


def _client(uri):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


@pytest.mark.slow
def test_experiment_is_a_machine_learning_one_and_the_ui_link_opens_its_runs(tmp_path, store):
    from synthetic_sweep import make_sweep

    from pipeline.run import tracking

    make_sweep(tmp_path / "s", tasks=("ball_balance",), networks=("always",),
               policies=("fd", "asa"), seeds=(0,))
    tracking.sync_sweep(tmp_path / "s", store)
    experiment = _client(store).get_experiment_by_name(tracking.EXPERIMENT_NAME)
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    url = tracking.ui_url(store, port=5123)
    assert url == (f"http://127.0.0.1:5123/#/experiments/{experiment.experiment_id}/runs"
                   "?workflowType=machine_learning")
    # An experiment made before the tag existed gets it.
    _client(store).delete_experiment_tag(experiment.experiment_id, "mlflow.experimentKind")
    tracking._reset_for_tests()
    tracking.ui_url(store)
    again = _client(store).get_experiment(experiment.experiment_id)
    assert again.tags["mlflow.experimentKind"] == "custom_model_development"


def test_a_job_runs_duration_is_the_jobs_wall_time(tmp_path, store):
    from synthetic_sweep import make_spec, write_job

    from pipeline.run import tracking
    from pipeline.run.manifest import record_start

    job_dir = write_job(tmp_path / "s", make_spec("ball_balance", "always", "asa", 0))
    started = 1_790_000_000.25
    record_start(job_dir, {"time": started, "pid": 1, "node": "n", "host": "h"})
    os.utime(job_dir / "summary.json", (started + 75.5, started + 75.5))
    summary = json.loads((job_dir / "summary.json").read_text())
    run_id = tracking.log_job(store, None, summary["job_id"], summary["spec"], summary,
                              job_dir / "timeseries.parquet")
    run = _client(store).get_run(run_id)
    assert run.info.start_time == 1_790_000_000_250
    assert run.info.end_time == 1_790_000_075_750  # 75.5 s, not the ms the logging took
    # Without runs.log (a `fleetpipe job` folder): the end minus the job's wall time.
    (job_dir / "runs.log").unlink()
    assert tracking.job_times_ms(job_dir, {"wall_time_s": 1.5}) == (
        1_790_000_074_250, 1_790_000_075_750)


@pytest.mark.slow
def test_the_sweeps_run_holds_its_tables_figures_and_report(tmp_path, store):
    from synthetic_sweep import make_sweep

    from pipeline.read.report import aggregate_with_report
    from pipeline.run import tracking

    sweep = tmp_path / "s"
    make_sweep(sweep, tasks=("ball_balance",), networks=("always", "mixed_scarce"),
               policies=("fd", "n_asa", "asa"), seeds=(0, 1))
    aggregate_with_report(sweep)
    run_id = tracking.start_sweep(store, sweep, "s")
    assert tracking.log_sweep_outputs(store, run_id, sweep) == ["tables", "figures",
                                                                "report.html"]
    tracking.finish_sweep(store, run_id)
    client = _client(store)
    top = {a.path for a in client.list_artifacts(run_id)}
    assert top == {"tables", "figures", "report.html"}
    tables = {Path(a.path).name for a in client.list_artifacts(run_id, "tables")}
    figures = {Path(a.path).name for a in client.list_artifacts(run_id, "figures")}
    assert tables == {p.name for p in (sweep / "tables").iterdir()}
    assert figures == {p.name for p in (sweep / "figures").iterdir()}
    assert {"table1.md", "paper_comparison.md", "report.html"} <= tables
    assert {"fig03_rohe.png", "fig03_rohe.pdf"} <= figures
    # `fleetpipe sync` attaches them too (a sweep run with --no-tracking, synced later).
    other = tmp_path / "other.db"
    result = cli("sync", sweep, "--tracking-uri", f"sqlite:///{other}")
    assert_message(result, 0, "with tables, figures, report.html")
    parent = json.loads(result.output.split("sweep run ")[1].split(",")[0].join('""'))
    assert {a.path for a in _client(f"sqlite:///{other}").list_artifacts(parent)} == top


# ----------------------------------------------------------------------------- item 4: messages


def test_a_png_or_a_folder_as_config_is_refused(tmp_path):
    png = tmp_path / "some.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4)
    assert_message(cli("sweep", png, "--dry-run"), 2, f"{png} is not a text file",
                   "configs/quick.yaml")
    assert_message(cli("sweep", tmp_path, "--dry-run"), 2,
                   f"{tmp_path} is a folder, not a sweep config")


def _tasks_by_build() -> tuple[list[str], list[str]]:
    """(built, declared but not built) task names, from the one registry."""
    from tasks.base import TASKS, task_info

    built = [t for t in TASKS if task_info(t).module is not None]
    return built, [t for t in TASKS if t not in built]


@pytest.fixture
def unbuilt_task(monkeypatch) -> str:
    """A task declared but not built: the registry's first, or (all built) one declared
    for the test."""
    from tasks import base

    unbuilt = _tasks_by_build()[1]
    if unbuilt:
        return unbuilt[0]
    monkeypatch.setitem(base._REGISTRY, "planned_task",
                        base.TaskInfo("planned_task", 10, 2, 100, False, None))
    return "planned_task"


def test_job_on_a_task_not_built_is_refused_before_any_work(tmp_path, unbuilt_task):
    task, built = unbuilt_task, _tasks_by_build()[0]
    result = cli("job", "--task", task, "--network", "always", "--policy", "asa",
                 "--out", tmp_path / "j")
    assert_message(result, 2, f"--task: task '{task}' is not built yet",
                   f"built tasks: {built}")
    assert not (tmp_path / "j").exists()
    assert_message(cli("job", "--task", "nosuch", "--network", "always", "--policy", "asa",
                       "--out", tmp_path / "j"), 2, "unknown task 'nosuch'")


def test_expert_commands_refuse_an_unknown_task(unbuilt_task):
    for command in (["expert", "eval", "nosuchtask"], ["expert", "train", "nosuchtask"],
                    ["expert", "study", "nosuchtask"]):
        assert_message(cli(*command), 2, "unknown task 'nosuchtask'; valid tasks:")
    task = unbuilt_task
    assert_message(cli("expert", "eval", task), 2, f"task '{task}' is not built yet")


@pytest.mark.parametrize("flag, value, fragment", [
    ("--steps", "0", "Invalid value for '--steps': got 0; must be >= 1"),
    ("--robots", "0", "Invalid value for '--robots': got 0; must be >= 1"),
    ("--t-T", "-1", "Invalid value for '--t-T': got -1; must be >= 0"),
])
def test_job_bad_numbers_name_the_flag_and_value(tmp_path, flag, value, fragment):
    result = cli("job", "--task", "ball_balance", "--network", "always", "--policy", "asa",
                 "--out", tmp_path / "j", flag, value)
    assert_message(result, 2, fragment)


def test_job_spec_errors_name_the_field_and_value():
    from workers.job_spec import resolve_spec

    spec = {"task": "ball_balance", "network": "always", "policy": "asa", "seed": 0,
            "out_dir": "/tmp/x"}
    with pytest.raises(ValueError, match=r"field 'steps': Input should be greater than 0 \(got 0\)"):
        resolve_spec({**spec, "steps": 0})
    with pytest.raises(ValueError, match=r"field 'n_robots': Input should be greater than 0 \(got -2\)"):
        resolve_spec({**spec, "n_robots": -2})


@pytest.mark.slow
def test_job_overrides_use_the_sweep_files_keys(tmp_path):
    base = ["job", "--task", "ball_balance", "--network", "always", "--policy", "asa",
            "--out", tmp_path / "j", "--steps", "5", "--robots", "4", "--humans", "1"]
    assert_message(cli(*base, "--overrides", '{"network": {"p": 1}}'), 2,
                   "--overrides: unknown key 'network'",
                   "learner, network_options, policy_params")
    assert_message(cli(*base, "--overrides", "[1]"), 2, "must be a JSON object")
    assert_message(cli(*base, "--overrides", "{"), 2, "--overrides is not valid JSON")
    assert_message(cli(*base, "--overrides", '{"policy_params": {"nosuch": 1}}'), 2,
                   "policy_params", "nosuch")
    # The id is the one a sweep file with the same keys gives the job.
    from pipeline.config import expand, parse_config

    loaded = parse_config({"defaults": {"n_robots": 4, "n_humans": 1, "steps": 5,
                                        "policy_params": {"threshold": 0.3}},
                           "grid": {"tasks": ["ball_balance"], "networks": ["always"],
                                    "policies": ["asa"], "seeds": [0]}})
    result = cli(*base, "--overrides", '{"policy_params": {"threshold": 0.3}}')
    assert result.exit_code == 0, result.output
    assert json.loads(result.output[:result.output.rindex("}") + 1])["job_id"] == \
        expand(loaded)[0].job_id


# ----------------------------------------------------------------------------- item 5: folders


def test_aggregate_and_sync_refuse_a_folder_without_a_sweep(tmp_path, store):
    empty = tmp_path / "anydir"
    empty.mkdir()
    (empty / "notes.txt").write_text("not a sweep")
    for command in (["aggregate", empty], ["sync", empty, "--tracking-uri", store],
                    ["report", empty], ["status", empty]):
        assert_message(cli(*command), 2, f"{empty} holds no sweep")
    assert sorted(p.name for p in empty.iterdir()) == ["notes.txt"]  # nothing written
    assert not (tmp_path / "mlflow.db").exists()  # no stray parent run (no store at all)
    assert_message(cli("aggregate", tmp_path / "nosuch"), 2, "nosuch does not exist")


def test_a_sweep_name_still_finds_its_folder(tmp_path, monkeypatch):
    from pipeline.run import manifest

    monkeypatch.chdir(tmp_path)
    with pytest.raises(manifest.NotASweepFolder, match="no_such_sweep_name does not exist"):
        manifest.sweep_folder_of("no_such_sweep_name")


# ----------------------------------------------------------------------------- item 6: start, end


@pytest.mark.slow
def test_a_sweep_says_what_it_does_and_where_its_outputs_went(tmp_path):
    cfg, out = finished_sweep(tmp_path)
    result = cli("sweep", cfg, "--out", out, "--no-tracking", "--job-fn", FAKE_JOB)
    assert_message(result, 0, "sweep t: 4 jobs, 4 already done, 0 to run",
                   f"folder {out.resolve()}", "MLflow off (--no-tracking)",
                   "runs on a local Ray on 127.0.0.1",
                   f"tables {out.resolve() / 'tables'}", f"figures {out.resolve() / 'figures'}",
                   f"report {out.resolve() / 'tables' / 'report.html'}",
                   f"`fleetpipe report {out} --open`")
    assert (out / "tables" / "report.html").is_file()
    assert not (out / ".driver.lock").exists()
    lines = result.output.splitlines()
    assert lines[0].startswith("sweep t:")  # the header comes first


def test_the_header_names_the_tracking_store(tmp_path):
    from rich.console import Console

    from pipeline.run.sweep import run_sweep

    cfg, out = finished_sweep(tmp_path)
    buffer = __import__("io").StringIO()
    run_sweep(cfg, out=out, tracking_uri="sqlite:////nowhere/m.db", aggregate=False,
              console=Console(file=buffer, width=300))
    assert "MLflow   sqlite:////nowhere/m.db" in buffer.getvalue()


def test_driver_lock_file_is_removed_and_relocked(tmp_path):
    from pipeline.run.manifest import DriverLock, SweepBusyError, SweepFolder

    folder = SweepFolder(tmp_path)
    with DriverLock(folder):
        assert folder.lock.is_file()
        with pytest.raises(SweepBusyError):
            DriverLock(folder).__enter__()
    assert not folder.lock.exists()
    with DriverLock(folder):  # free again at once
        assert folder.lock.read_text().startswith(f"pid {os.getpid()}")
    assert not folder.lock.exists()


# ----------------------------------------------------------------------------- item 7: dry runs


def test_dry_run_shows_the_varied_value_and_what_cannot_run(tmp_path):
    result = cli("sweep", "ablations", "--stage", "n_human", "--dry-run", "--out",
                 tmp_path / "a")
    assert result.exit_code == 0, result.output
    ids = [line for line in result.output.splitlines()[1:] if line.startswith("ball_balance")]
    assert len(ids) == 15
    values = sorted({line.split("n_humans=")[1].split(",")[0] for line in ids}, key=int)
    assert values == ["1", "5", "10", "25", "50"]
    assert len(set(ids)) == len(ids)  # every line tells its job apart
    result = cli("sweep", "paper", "--dry-run", "--out", tmp_path / "p")
    assert result.exit_code == 0 and result.output.startswith("390 jobs in paper")
    text = " ".join(result.output.split())
    from tasks.base import task_info

    unbuilt = _tasks_by_build()[1]
    # paper.yaml: 5 networks x 3 seeds x 6 policies, 7 on goal-conditioned tasks (FT)
    jobs = {t: 15 * (7 if task_info(t).goal_conditioned else 6) for t in unbuilt}
    for task, n in jobs.items():
        assert f"note: {n} of 390 jobs cannot run here: task '{task}' is not built yet" in text
    blocked = [line for line in result.output.splitlines() if "cannot run: task not built" in line]
    assert len(blocked) == sum(jobs.values())
    assert all(line.startswith(tuple(unbuilt)) for line in blocked)


# ----------------------------------------------------------------------------- item 8: store


def test_an_unwritable_store_is_found_at_once_and_said(tmp_path, store):
    from synthetic_sweep import make_spec, write_job

    from pipeline.run import tracking

    uri = "sqlite:////sys/mlflow.db"
    if tracking.probe_store(uri) is None:
        pytest.skip("/sys is writable here")
    job_dir = write_job(tmp_path / "s", make_spec("ball_balance", "always", "asa", 0))
    summary = json.loads((job_dir / "summary.json").read_text())
    started = time.monotonic()
    with pytest.warns(tracking.TrackingWarning, match="cannot be written .*this sweep logs "
                                                       "nothing to MLflow"):
        assert tracking.start_sweep(uri, tmp_path / "s", "s") is None
    for _ in range(3):
        assert tracking.log_job(uri, None, summary["job_id"], summary["spec"], summary,
                                job_dir / "timeseries.parquet") is None
    tracking.finish_sweep(uri, None)
    assert time.monotonic() - started < 5  # MLflow's own retries take about 2 minutes
    assert (job_dir / tracking.PENDING_MARKER).is_file()
    result = cli("sync", tmp_path / "s", "--tracking-uri", uri)
    assert result.exit_code == 1 and "sync failed: StoreUnavailable: cannot create" in \
        " ".join(result.output.split())


def test_probe_store_reasons(tmp_path):
    from pipeline.run.tracking import probe_store

    assert probe_store(f"sqlite:///{tmp_path / 'ok.db'}") is None
    assert not list(tmp_path.iterdir())  # the probe leaves nothing behind
    assert "does not exist" in probe_store(f"sqlite:///{tmp_path / 'no' / 'm.db'}")
    assert "is a folder" in probe_store(f"sqlite:///{tmp_path}")
    port = _closed_port()
    assert f"no MLflow server answers at http://127.0.0.1:{port}" in probe_store(
        f"http://127.0.0.1:{port}")


# ----------------------------------------------------------------------------- item 9: status


def test_status_names_unreadable_outputs(tmp_path):
    cfg, out = finished_sweep(tmp_path)
    assert cli("sweep", cfg, "--out", out, "--no-tracking", "--no-aggregate").exit_code == 0
    job = sorted((out / "jobs").iterdir())[0]
    parquet = job / "timeseries.parquet"
    parquet.write_bytes(parquet.read_bytes()[:100])
    result = cli("status", out)
    assert_message(result, 0, "unreadable 1", "done 3",
                   f"outputs unreadable, will rerun {job.name}: timeseries.parquet unreadable",
                   str(job))
    assert "pending 0" in result.output


# ----------------------------------------------------------------------------- item 10: help


def test_help_shows_defaults_and_no_bool_placeholders():
    text = " ".join(cli("sweep", "--help").output.split())
    assert "Sweep folder (default: artifacts/sweeps/<config name>)" in text
    assert "MLflow store (default: sqlite:///<repo>/artifacts/mlflow.db)" in text
    assert "Sweep folder ." not in text and "<bool>" not in text
    job = " ".join(cli("job", "--help").output.split())
    assert "gilbert_elliott" in job and "<bool>" not in job
    assert "learner, network_options, policy_params" in job
    for command in (["aggregate"], ["sync"], ["ui"], ["report"], ["status"]):
        assert "<bool>" not in cli(*command, "--help").output


def test_readme_job_count_of_the_paper_grid_is_the_configs():
    from pipeline.config import expand, load_config

    readme = (REPO / "README.md").read_text()
    n = len(expand(load_config("paper")))
    assert f"(420 - 30 = {n} jobs)" in readme
    assert "FT only on the goal-conditioned tasks" in readme


@pytest.mark.slow
def test_a_job_runs_where_ray_is_not_installed(tmp_path):
    """`fleetpipe job` is one job in this process: it runs with `ray` unimportable (as on
    a machine given only the job's own packages)."""
    script = (
        "import sys; sys.modules['ray'] = None\n"
        "from pipeline.cli import app\n"
        "app(['job', '--task', 'ball_balance', '--network', 'always', '--policy', 'random',"
        " '--robots', '2', '--humans', '1', '--steps', '2', '--out', sys.argv[1],"
        " '--overrides', '{\"learner\": {\"pretrain_steps\": 2, \"critic_pretrain_steps\": 2}}'])\n")
    result = subprocess.run([sys.executable, "-c", script, str(tmp_path / "job")], cwd=REPO,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((tmp_path / "job" / "summary.json").read_text())["final"]["attempts"] >= 1

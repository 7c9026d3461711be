"""GPU sharing (pipeline/run/gpu_sharing.py): CUDA's Multi-Process Service started, joined or
declined, with a stand-in control program (no GPU here), and its pipes passed to a sweep's
Ray workers; the CUDA client check itself, which fails here for want of a device."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import ray
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.run import gpu_sharing
from pipeline.run.gpu_sharing import LOG_ENV, PIPE_ENV, GpuSharing, check_gpu_sharing
from pipeline.run.sweep import run_sweep

ENV_JOB = f"{Path(__file__).with_name('sweep_env_job.py')}:run_job"
# The control program's stand-in: logs each call's arguments, stdin and pipe directory.
CONTROL = """#!/bin/sh
input=$(cat)
echo "[$*] stdin=[$input] pipe=$CUDA_MPS_PIPE_DIRECTORY" >> {log}
[ "$1" = "-d" ] && exit {start_rc}
exit 0
"""


@pytest.fixture
def control(tmp_path, monkeypatch):
    """Put a stand-in nvidia-cuda-mps-control on PATH; returns (log file, set_start_rc)."""
    bin_dir, log = tmp_path / "bin", tmp_path / "control.log"
    bin_dir.mkdir()

    def install(start_rc: int = 0) -> None:
        script = bin_dir / "nvidia-cuda-mps-control"
        script.write_text(CONTROL.format(log=log, start_rc=start_rc))
        script.chmod(0o755)

    install()
    monkeypatch.setenv("PATH", f"{bin_dir}:{os.environ['PATH']}")
    monkeypatch.delenv(PIPE_ENV, raising=False)
    monkeypatch.delenv(LOG_ENV, raising=False)
    return log, install


def calls(log: Path) -> list[str]:
    return log.read_text().splitlines() if log.exists() else []


def test_a_bad_setting_names_the_valid_ones():
    with pytest.raises(ValueError, match="'slices' is not one of: auto, turns, mps"):
        check_gpu_sharing("slices")
    with pytest.raises(ValueError):
        GpuSharing("slices")


def test_turns_touch_nothing(control):
    log, _ = control
    with GpuSharing("turns") as sharing:
        assert PIPE_ENV not in os.environ
    assert sharing.record() == {"asked": "turns", "used": "turns", "why": ""}
    assert calls(log) == []


def test_mps_starts_a_daemon_for_what_starts_inside_and_stops_it(control, monkeypatch):
    log, _ = control
    monkeypatch.setattr(gpu_sharing, "_client_fails", lambda env: "")
    with GpuSharing("mps") as sharing:
        pipe = os.environ[PIPE_ENV]
        assert Path(pipe).is_dir() and Path(os.environ[LOG_ENV]).is_dir()
        assert len(pipe) < 100  # a Unix socket's path must fit 107 bytes
        assert sharing.used == "mps" and sharing.started_daemon
    assert PIPE_ENV not in os.environ and LOG_ENV not in os.environ
    assert not Path(pipe).exists()
    assert calls(log) == [f"[-d] stdin=[] pipe={pipe}", f"[] stdin=[quit] pipe={pipe}"]


def test_mps_declined_where_it_cannot_start(control, monkeypatch):
    log, install = control
    # a daemon that does not start
    install(start_rc=3)
    with GpuSharing("mps") as sharing:
        assert PIPE_ENV not in os.environ
    assert sharing.used == "turns" and "did not start (exit 3" in sharing.why
    # a daemon that starts but serves no client: stopped again
    install(start_rc=0)
    log.unlink()
    monkeypatch.setattr(gpu_sharing, "_client_fails", lambda env: "failed a CUDA client: X")
    with GpuSharing("mps") as sharing:
        assert PIPE_ENV not in os.environ
    assert sharing.used == "turns" and "failed a CUDA client: X" in sharing.why
    assert [c.split(" pipe=")[0] for c in calls(log)] == ["[-d] stdin=[]", "[] stdin=[quit]"]
    # no control program at all
    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    with GpuSharing("mps") as sharing:
        pass
    assert sharing.used == "turns" and "nvidia-cuda-mps-control is not on PATH" in sharing.why


def _gpu_processes(tmp_path, listing: str, rc: int = 0) -> None:
    """A stand-in nvidia-smi on PATH that lists `listing` as the GPUs' processes."""
    smi = tmp_path / "bin" / "nvidia-smi"
    smi.write_text(f"#!/bin/sh\nprintf '{listing}'\nexit {rc}\n")
    smi.chmod(0o755)


def test_auto_starts_mps_for_cuda_work_on_gpus_that_run_nothing_else(control, monkeypatch,
                                                                       tmp_path):
    log, _ = control
    monkeypatch.setattr(gpu_sharing, "_client_fails", lambda env: "")
    _gpu_processes(tmp_path, "")
    with GpuSharing("auto") as sharing:
        pipe = os.environ[PIPE_ENV]
    assert (sharing.used, sharing.why, sharing.declined) == ("mps", "", False)
    assert calls(log) == [f"[-d] stdin=[] pipe={pipe}", f"[] stdin=[quit] pipe={pipe}"]


def test_auto_takes_turns_without_a_warning_where_mps_would_not_serve(control, monkeypatch,
                                                                       tmp_path):
    """Work on the CPU, GPUs that run another process (whose work the daemon would hold up),
    GPUs whose processes cannot be listed, no control program: turns, each with its reason,
    none of them a warning (`declined` is for MPS asked by name), and no daemon started."""
    log, _ = control
    monkeypatch.setattr(gpu_sharing, "_client_fails", lambda env: "")
    _gpu_processes(tmp_path, "")
    with GpuSharing("auto", cuda_work=False) as sharing:
        pass
    assert sharing.used == "turns" and sharing.why == "no job learns on CUDA"
    _gpu_processes(tmp_path, "4242\n777\n")
    with GpuSharing("auto") as sharing:
        assert PIPE_ENV not in os.environ
    assert sharing.used == "turns" and "other processes (4242, 777)" in sharing.why
    _gpu_processes(tmp_path, "", rc=9)
    with GpuSharing("auto") as sharing:
        pass
    assert sharing.used == "turns" and "not listed: nvidia-smi exit 9" in sharing.why
    assert not sharing.declined and calls(log) == []
    # asked by name, MPS starts beside the other process
    _gpu_processes(tmp_path, "4242\n")
    with GpuSharing("mps") as sharing:
        pass
    assert sharing.used == "mps" and len(calls(log)) == 2
    monkeypatch.setenv("PATH", "/usr/bin:/bin")
    with GpuSharing("auto") as sharing:
        pass
    assert sharing.used == "turns" and "is not on PATH" in sharing.why and not sharing.declined


def test_a_running_daemon_is_joined_and_left_running(control, monkeypatch, tmp_path):
    log, _ = control
    monkeypatch.setenv(PIPE_ENV, str(tmp_path))
    monkeypatch.setattr(gpu_sharing, "_client_fails", lambda env: "")
    with GpuSharing("mps") as sharing:
        assert os.environ[PIPE_ENV] == str(tmp_path)
    assert sharing.used == "mps" and not sharing.started_daemon
    assert os.environ[PIPE_ENV] == str(tmp_path) and calls(log) == []


def test_the_client_check_fails_without_a_cuda_device():
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    why = gpu_sharing._client_fails(dict(os.environ))
    assert "failed a CUDA client" in why and "no CUDA device" in why


def _config(tmp_path: Path) -> Path:
    raw = {"name": "mps", "defaults": {"n_robots": 4, "n_humans": 1, "steps": 20},
           "grid": {"tasks": ["ball_balance"], "networks": ["always"],
                    "policies": ["random"], "seeds": [0]}}
    path = tmp_path / "mps.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_a_sweep_under_mps_passes_the_daemon_to_its_workers(control, monkeypatch, tmp_path):
    """The daemon starts before the local Ray, so the job's worker process sees its pipes;
    the manifest records what was asked and used; the daemon is stopped at the end."""
    log, _ = control
    monkeypatch.setattr(gpu_sharing, "_client_fails", lambda env: "")
    if ray.is_initialized():
        ray.shutdown()  # the sweep must start its own Ray, after the daemon
    report = run_sweep(_config(tmp_path), out=tmp_path / "out", tracking=False,
                       aggregate=False, job_fn=ENV_JOB, gpu_sharing="mps")
    assert len(report.done) == 1 and not report.failed
    (job_dir,) = (tmp_path / "out" / "jobs").iterdir()
    pipe = (job_dir / "mps_pipe.txt").read_text()
    assert "fp-mps-" in Path(pipe).name
    assert calls(log) == [f"[-d] stdin=[] pipe={pipe}", f"[] stdin=[quit] pipe={pipe}"]
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["gpu_sharing"] == {"asked": "mps", "used": "mps", "why": ""}
    assert PIPE_ENV not in os.environ


def test_a_cpu_sweep_under_auto_starts_no_daemon(control, monkeypatch, tmp_path):
    """The default: a sweep of CPU jobs asks nothing of MPS and records why."""
    log, _ = control
    if ray.is_initialized():
        ray.shutdown()
    run_sweep(_config(tmp_path), out=tmp_path / "out", tracking=False, aggregate=False,
              job_fn=ENV_JOB)
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["gpu_sharing"] == {"asked": "auto", "used": "turns",
                                       "why": "no job learns on CUDA"}
    assert calls(log) == []


def test_the_cli_rejects_a_bad_gpu_sharing_before_any_work(tmp_path):
    for command in (["sweep", str(_config(tmp_path)), "--out", str(tmp_path / "out")],
                    ["bench", "sweep", "--steps", "2"]):
        result = CliRunner().invoke(app, [*command, "--gpu-sharing", "slices"])
        assert result.exit_code == 2, result.output
        assert "'slices' is not one of auto, turns, mps" in result.output
    assert not (tmp_path / "out").exists()

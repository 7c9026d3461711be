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
    return CliRunner().invoke(app, [str(a) for a in args])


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


def test_a_listener_that_is_not_ray_times_out_naming_the_address():
    """TCP answers but Ray never does: bounded by the connect timeout, not Ray's minutes."""
    from pipeline.sweep import RayConnectError, connect_ray

    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(8)
        address = f"127.0.0.1:{server.getsockname()[1]}"
        started = time.monotonic()
        with pytest.raises(RayConnectError, match=f"cluster at {address} did not answer "
                                                  "within 4 s"):
            connect_ray(address, timeout_s=4)
        assert time.monotonic() - started < 8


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

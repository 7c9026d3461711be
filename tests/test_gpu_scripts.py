"""The GPU machine's shell scripts (pipeline/bench/*.sh): they parse, and their preflight
replaces a `fleetpipe` launcher that would re-run the command in every spawned process."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "pipeline" / "bench"
SCRIPTS = sorted(BENCH.glob("*.sh"))


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.name for s in SCRIPTS])
def test_script_parses(script):
    result = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def _launcher_after_preflight(tmp_path: Path, launcher_text: str | None) -> str:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    if launcher_text is not None:
        (bin_dir / "fleetpipe").write_text(launcher_text)
        (bin_dir / "fleetpipe").chmod(0o755)
    script = (f'export PATH="{bin_dir}:/usr/bin:/bin"; log() {{ :; }}; '
              f'. "{BENCH / "gpu_preflight.sh"}"; cat "$(command -v fleetpipe)"')
    result = subprocess.run(["bash", "-c", script], capture_output=True, text=True,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_preflight_replaces_a_launcher_without_a_main_guard(tmp_path):
    unguarded = "#!/usr/bin/env python3\nfrom pipeline.cli import app\napp()\n"
    assert "python3 -m pipeline.cli" in _launcher_after_preflight(tmp_path, unguarded)


def test_preflight_keeps_a_guarded_launcher(tmp_path):
    guarded = ("#!/usr/bin/env python3\nfrom pipeline.cli import app\n"
               "if __name__ == '__main__':\n    app()\n")
    assert _launcher_after_preflight(tmp_path, guarded) == guarded


def test_preflight_supplies_a_launcher_where_there_is_none(tmp_path):
    assert "python3 -m pipeline.cli" in _launcher_after_preflight(tmp_path, None)


def _mps_session(tmp_path: Path, control: str | None, client_ok: bool) -> tuple[int, str, str]:
    """start_mps then stop_mps with a fake `nvidia-cuda-mps-control` (None: none on PATH)
    and a fake python3 whose CUDA client check passes or fails; (start's status, the log,
    what the control program was called with)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    calls = tmp_path / "calls"
    if control is not None:
        (bin_dir / "nvidia-cuda-mps-control").write_text(
            f'#!/bin/sh\necho "$@ $(cat 2>/dev/null | tr -d \'\\n\')" >> "{calls}"\n{control}\n')
        (bin_dir / "nvidia-cuda-mps-control").chmod(0o755)
    (bin_dir / "python3").write_text(f"#!/bin/sh\nexit {0 if client_ok else 1}\n")
    (bin_dir / "python3").chmod(0o755)
    (bin_dir / "fleetpipe").write_text("#!/bin/sh\n# __main__\n")
    (bin_dir / "fleetpipe").chmod(0o755)
    script = (f'export PATH="{bin_dir}:/usr/bin:/bin"; log() {{ echo "$*" >> "{tmp_path}/log"; }}; '
              f'. "{BENCH / "gpu_preflight.sh"}"; start_mps < /dev/null; rc=$?; '
              'echo "pipe=${CUDA_MPS_PIPE_DIRECTORY:-}" >> ' + f'"{tmp_path}/log"; '
              'stop_mps; exit $rc')
    result = subprocess.run(["bash", "-c", script], capture_output=True, text=True,
                            cwd=tmp_path)
    log = (tmp_path / "log").read_text()
    return result.returncode, log, calls.read_text() if calls.exists() else ""


def test_mps_starts_and_stops(tmp_path):
    rc, log, calls = _mps_session(tmp_path, "exit 0", client_ok=True)
    assert rc == 0 and "mps: on" in log and "mps: off" in log
    assert "pipe=/" in log  # the clients started after it find the daemon
    assert calls.splitlines() == ["-d ", " quit"]


@pytest.mark.parametrize("control, client_ok, says", [
    (None, True, "nvidia-cuda-mps-control not found"),
    ("exit 1", True, "the daemon did not start"),
    ("exit 0", False, "a CUDA client failed under it"),
])
def test_mps_that_cannot_serve_is_skipped_with_a_reason(tmp_path, control, client_ok, says):
    rc, log, calls = _mps_session(tmp_path, control, client_ok)
    assert rc == 1 and f"mps: {says}" in log
    assert "pipe=\n" in log  # nothing left set for the next steps
    if control == "exit 0":  # a daemon that started is stopped again
        assert calls.splitlines()[-1] == " quit"

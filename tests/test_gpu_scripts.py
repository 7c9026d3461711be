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

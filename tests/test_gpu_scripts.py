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


def _wheel(folder: Path, name: str, body: str) -> None:
    """A minimal pure-Python wheel of module `name` whose __init__ is `body`."""
    import zipfile

    info = f"{name}-1.0.dist-info"
    with zipfile.ZipFile(folder / f"{name}-1.0-py3-none-any.whl", "w") as z:
        z.writestr(f"{name}/__init__.py", body)
        z.writestr(f"{info}/METADATA", f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
        z.writestr(f"{info}/WHEEL",
                   "Wheel-Version: 1.0\nRoot-Is-Purelib: true\nTag: py3-none-any\n")
        z.writestr(f"{info}/RECORD", "")


def _tar_parts(folder: Path, name: str, body: str, parts: int) -> None:
    """Module `name` (its __init__ `body`) as an xz tarball split into `parts` files, and
    the count, as offline_carry.sh leaves them."""
    import io
    import lzma
    import tarfile

    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w") as tar:
        data = body.encode()
        member = tarfile.TarInfo(f"./{name}/__init__.py")
        member.size = len(data)
        tar.addfile(member, io.BytesIO(data))
    blob = lzma.compress(raw.getvalue())
    step = -(-len(blob) // parts)
    for i in range(parts):
        (folder / f"{name}.part.a{'abcdefgh'[i]}").write_bytes(blob[i * step:(i + 1) * step])
    (folder / f"{name}.nparts").write_text(f"{parts}\n")


def test_offline_install_waits_for_every_part_then_installs(tmp_path):
    """offline_install.sh stages folders as they come, says which parts are missing (exit
    3), and once all are there installs the wheels and the unpacked trees into the site,
    writes env.sh and checks the imports (stub warp, ray and mujoco_warp here)."""
    first, second = tmp_path / "c1", tmp_path / "c2"
    first.mkdir(), second.mkdir()
    _tar_parts(first, "warp", "class config:\n    version = 'stub'\n", 1)
    _tar_parts(second, "ray", "__version__ = 'stub'\n", 2)
    (second / "ray.part.ab").rename(tmp_path / "late.ab")  # the second part comes later
    _wheel(second, "mujoco_warp", "")
    for d in (first, second):
        (d / "warp.nparts").write_text("1\n"), (d / "ray.nparts").write_text("2\n")
    env = {"OFFLINE_STAGE": str(tmp_path / "stage"), "OFFLINE_SITE": str(tmp_path / "site"),
           "PATH": "/usr/bin:/bin"}
    import os
    import sys

    env["PATH"] = f"{Path(sys.executable).parent}:{env['PATH']}"
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p.endswith("site-packages"))
    script = str(BENCH / "offline_install.sh")

    def install(*folders: Path) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", script, *map(str, folders)], capture_output=True,
                              text=True, cwd=tmp_path, env=env)

    waiting = install(first, second)
    assert waiting.returncode == 3 and "ray: 1 of 2 parts here" in waiting.stdout
    third = tmp_path / "c3"
    third.mkdir()
    (tmp_path / "late.ab").rename(third / "ray.part.ab")
    done = install(third)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "ray stub" in done.stdout and "ready" in done.stdout
    site = tmp_path / "site"
    assert (site / "warp" / "__init__.py").is_file() and (site / "mujoco_warp").is_dir()
    assert f"PYTHONPATH={site}:{tmp_path}" in (site / "env.sh").read_text()
    assert "python3 -m pipeline.cli" in (site / "bin" / "fleetpipe").read_text()


def test_old_code_is_the_commit_with_this_checkouts_learner_bench(tmp_path):
    """old_code.sh REV DIR: REV's code (here the parent commit), with this checkout's
    learner bench files copied over it."""
    root = BENCH.parents[1]
    parent = subprocess.run(["git", "rev-parse", "--verify", "-q", "HEAD~1"],
                            capture_output=True, text=True, cwd=root)
    if parent.returncode != 0:
        pytest.skip("needs the repository's history")
    first = parent.stdout.strip()
    out = tmp_path / "old"
    result = subprocess.run(["bash", str(BENCH / "old_code.sh"), first, str(out)],
                            capture_output=True, text=True, cwd=root)
    assert result.returncode == 0, result.stderr
    for name in ("pipeline/bench/learner.py", "pipeline/commands/bench_learner.py"):
        assert (out / name).read_text() == (root / name).read_text()
    listed = subprocess.run(["git", "ls-tree", "-r", "--name-only", first, "workers"],
                            capture_output=True, text=True, cwd=root).stdout.split()
    assert listed and all((out / f).is_file() for f in listed)


FAKE_FLEETPIPE = '''#!{python}
# __main__: a launcher with a main guard, which the preflight keeps.
# Parses the command line with the real CLI and records it, without running it (a sweep's
# --dry-run runs for real: the task script reads its job count from it).
import json, os, subprocess, sys

import click
import typer.main

from pipeline.cli import app

args = sys.argv[1:]
log = open(os.environ["FAKE_FLEETPIPE_LOG"], "a")
if args[:1] == ["sweep"] and "--dry-run" in args:
    log.write("RAN " + json.dumps(args) + "\\n")
    sys.exit(subprocess.call([sys.executable, "-m", "pipeline.cli", *args]))
command, context, rest, name = typer.main.get_command(app), None, list(args), "fleetpipe"
try:
    while isinstance(command, click.Group):
        context = click.Context(command, info_name=name, parent=context)
        name, rest = rest[0], rest[1:]
        command = command.get_command(context, name)
        if command is None:
            raise click.UsageError(f"no command {{name!r}}")
    command.make_context(name, rest, parent=context)
    log.write("OK " + json.dumps(args) + "\\n")
except click.ClickException as e:
    log.write("BAD " + json.dumps(args) + " " + e.format_message() + "\\n")
    sys.exit(2)
'''


def _run_with_parse_only_fleetpipe(tmp_path: Path, script: str, *args: str,
                                   **env_extra: str) -> str:
    """Run a GPU script with a `fleetpipe` that only parses its arguments with the real CLI
    (and a stand-in nvidia-smi); the calls it saw, one line each (OK, BAD or RAN).
    `env_extra`: more environment; its EXTRA_PATH goes ahead of PATH."""
    import os
    import sys

    root = BENCH.parents[1]
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "fleetpipe").write_text(FAKE_FLEETPIPE.format(python=sys.executable))
    (bin_dir / "nvidia-smi").write_text("#!/bin/sh\necho 'stand-in GPU'\n")
    for f in ("fleetpipe", "nvidia-smi"):
        (bin_dir / f).chmod(0o755)
    log = tmp_path / "calls.log"
    env = {**os.environ, "FAKE_FLEETPIPE_LOG": str(log), "PYTHONPATH": str(root),
           "PATH": f"{bin_dir}:{Path(sys.executable).parent}:/usr/bin:/bin",
           "OLD_CODE": "", "STEPS": "10", **env_extra}
    if "EXTRA_PATH" in env:  # more stand-in programs, ahead of the rest
        env["PATH"] = f"{env.pop('EXTRA_PATH')}:{env['PATH']}"
    result = subprocess.run(["bash", str(BENCH / script), *args], capture_output=True,
                            text=True, cwd=root, env=env, timeout=600)
    assert result.returncode == 0, result.stderr
    calls = log.read_text().splitlines()
    bad = [c for c in calls if c.startswith("BAD")]
    assert not bad, bad
    return "\n".join(calls)


def test_every_fleetpipe_call_of_the_grid_check_parses(tmp_path):
    """gpu_grid_check.sh: every command line it would run on the GPU machine is one the CLI
    takes, so a lease is not lost to a misspelt option."""
    text = _run_with_parse_only_fleetpipe(tmp_path, "gpu_grid_check.sh", str(tmp_path / "R"))
    calls = text.splitlines()
    for expected in ('"bench", "learner"', '"--graphs", "on,off"', '"bench", "precision"',
                     '"--packs", "auto"', '"--open-gate"', '"--job-steps", "10000"',
                     '"sweep", "paper_gpu", "--only", "task=ball_balance"'):
        assert expected in text, expected
    assert len(calls) >= 20


def test_every_fleetpipe_call_of_the_other_gpu_steps_parses(tmp_path):
    """The steps of gpu_measurements.sh that the grid check does not run (but W, which
    steps physics itself), and gpu_large_fleet.sh: their command lines parse too."""
    for sub in ("m", "l"):
        (tmp_path / sub).mkdir()
    text = _run_with_parse_only_fleetpipe(tmp_path / "m", "gpu_measurements.sh",
                                          str(tmp_path / "M"), ONLY="A F C D P B T")
    for expected in ('"--precision", "float32,tf32"', '"--allocation-workers", "8"',
                     '"--task", "all"', '"--backend", "cpu,gpu"', '"--profile"'):
        assert expected in text, expected
    text = _run_with_parse_only_fleetpipe(tmp_path / "l", "gpu_large_fleet.sh",
                                          str(tmp_path / "L"))
    assert '"job"' in text and '"--batch", "51200"' in text


def test_every_fleetpipe_call_of_the_precision_check_parses(tmp_path):
    """gpu_precision_check.sh: its command lines parse, and its packs run in bfloat16 unless
    PRECISION says otherwise."""
    text = _run_with_parse_only_fleetpipe(tmp_path, "gpu_precision_check.sh",
                                          str(tmp_path / "R"))
    for expected in ('"--precision", "float32,tf32,bfloat16"', '"--graphs", "on"',
                     '"--packs", "auto"', '"--open-gate"', '"--precision", "bfloat16"',
                     '"bench", "precision"', '"--task", "allegro_hand"'):
        assert expected in text, expected
    assert len(text.splitlines()) == 8


def _mps_that_starts(root: Path) -> dict[str, str]:
    """The environment in which a GPU script's MPS starts here: a stand-in control program
    and the real package with a CUDA client check that passes (there is no CUDA here)."""
    shim, control = root / "shim", root / "control"
    shim.mkdir()
    control.mkdir()
    (shim / "sitecustomize.py").write_text(
        "import pipeline.run.gpu_sharing as g\ng._client_fails = lambda env: ''\n")
    (control / "nvidia-cuda-mps-control").write_text("#!/bin/sh\ncat > /dev/null\n")
    (control / "nvidia-cuda-mps-control").chmod(0o755)
    return {"PYTHONPATH": f"{shim}:{BENCH.parents[1]}", "EXTRA_PATH": str(control)}


def test_every_fleetpipe_call_of_the_sharing_check_parses(tmp_path):
    """gpu_sharing_check.sh: its command lines parse (its physics step, which steps physics
    itself, left out): every task's packs in turns, under MPS where it starts (here, with
    a stand-in daemon and no CUDA, it does not: its benches are skipped and the reason
    logged; with `_client_fails` passing, they run) and in one pack, each in its faster
    precision, and the grid projected from each way."""
    for mps_starts in (False, True):
        root = tmp_path / str(mps_starts)
        root.mkdir()
        extra = _mps_that_starts(root) if mps_starts else {}
        text = _run_with_parse_only_fleetpipe(root, "gpu_sharing_check.sh", str(root / "R"),
                                              PHYSICS="0", **extra)
        calls = text.splitlines()
        mps = 4 if mps_starts else 0
        assert len(calls) == 8 + mps, calls
        assert sum('"--packs", "auto"' in c for c in calls) == 4 + mps
        assert sum('"--gpu-sharing", "mps"' in c for c in calls) == mps
        for task, jobs, precision in (("ball_balance", 105, "tf32"),
                                      ("humanoid", 90, "bfloat16"),
                                      ("anymal", 90, "bfloat16"),
                                      ("allegro_hand", 105, "bfloat16")):
            one = [c for c in calls if f'"--packs", "{jobs}"' in c and f'"{task}"' in c]
            assert len(one) == 1 and f'"--precision", "{precision}"' in one[0], (task, calls)
        progress = (root / "R" / "progress.log").read_text()
        assert ("mps: mps" in progress) == mps_starts, progress
        assert "grid one rc=0" in progress


def test_every_fleetpipe_call_of_the_concurrency_check_parses(tmp_path):
    """gpu_concurrency_check.sh: its command lines parse: each task's `--pack auto` packs
    under MPS where it starts (a stand-in daemon and a passing client check here), and its
    jobs in 8 and 16 packs at once under MPS, each K enough for all its jobs; the two
    heaviest tasks' packs also in turns, and before all that, their physics alone by part
    at all their jobs' worlds, and its kernels' device times."""
    for mps_starts in (False, True):
        root = tmp_path / str(mps_starts)
        root.mkdir()
        extra = _mps_that_starts(root) if mps_starts else {}
        calls = _run_with_parse_only_fleetpipe(root, "gpu_concurrency_check.sh",
                                               str(root / "R"), **extra).splitlines()
        parts = [c for c in calls if '"bench", "physics"' in c]
        assert len(parts) == 4 and all('"--backend", "gpu"' in c for c in parts)
        assert sum('"--reset-worlds", "0"' in c for c in parts) == 2
        # the default resets' run also times each kernel; the other is its comparison
        assert [('"--kernels", "10"' in c) for c in parts] == [True, False] * 2
        assert '"--robots", "10500"' in parts[0]  # allegro_hand's 105 jobs' worlds
        assert '"--robots", "9000"' in parts[2]  # humanoid's 90
        calls = [c for c in calls if c not in parts]
        assert len(calls) == (14 if mps_starts else 2), calls
        turns = [c for c in calls if '"--gpu-sharing", "turns"' in c]
        assert len(turns) == 2 and '"allegro_hand"' in turns[0] and '"humanoid"' in turns[1]
        assert sum('"--gpu-sharing", "mps"' in c for c in calls) == (12 if mps_starts else 0)
        for task, jobs in (("allegro_hand", 105), ("humanoid", 90), ("anymal", 90),
                           ("ball_balance", 105)):
            mine = [c for c in calls if f'"{task}"' in c]
            for m in (8, 16) if mps_starts else ():
                (call,) = [c for c in mine if f'"--at-once", "{m}"' in c]
                k = int(call.split('"--packs", "')[1].split('"')[0])
                assert k * m >= jobs > (k - 1) * m, (task, m, k)
        progress = (root / "R" / "progress.log").read_text()
        assert ("mps: mps" in progress) == mps_starts, progress
        assert progress.endswith("done\n")  # (the stand-in writes no bench files to project)


def test_the_measurements_take_turns_but_step_m_under_mps(tmp_path):
    """gpu_measurements.sh: its benches' packs take turns on the GPU (the sweep's default is
    now MPS where it can), and step M runs its two tasks' packs under `--gpu-sharing mps`
    where MPS starts, and not at all where it does not."""
    for mps_starts in (False, True):
        root = tmp_path / str(mps_starts)
        root.mkdir()
        extra = _mps_that_starts(root) if mps_starts else {}
        calls = _run_with_parse_only_fleetpipe(root, "gpu_measurements.sh", str(root / "M"),
                                               ONLY="A M", **extra).splitlines()
        sweeps = [c for c in calls if '"bench", "sweep"' in c]
        mps = [c for c in sweeps if '"--gpu-sharing", "mps"' in c]
        assert len(mps) == (2 if mps_starts else 0), calls
        assert all('"--gpu-sharing", "turns"' in c for c in sweeps if c not in mps)
        assert any('"ball_balance"' in c and '"--packs", "105"' in c for c in sweeps)
        progress = (root / "M" / "progress.log").read_text()
        assert ("mps: mps" in progress) == mps_starts, progress

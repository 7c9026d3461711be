"""A grid run in parts: `fleetpipe sweep CONFIG --only FIELD=VALUE[|VALUE...][,...]` runs
the matching jobs into the sweep folder; parts run into other folders (other machines) and
copied in count as done; the full config then runs only what is missing, and the merged
folder's tables equal an uninterrupted run's. Jobs are tests/sweep_fake_job.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.config import ConfigError, load_config
from pipeline.run.manifest import read_manifest, read_starts
from pipeline.run.planning import plan_sweep

FAKE_JOB = f"{Path(__file__).with_name('sweep_fake_job.py')}:run_job"
QUIET = ["--no-tracking", "--no-aggregate", "--job-fn", FAKE_JOB]


def write_config(folder: Path) -> Path:
    raw = {"name": "parts", "defaults": {"n_robots": 8, "n_humans": 2, "steps": 40},
           "grid": {"tasks": ["ball_balance", "humanoid"],
                    "networks": ["always", "mixed_scarce"], "policies": ["random", "asa"],
                    "seeds": [0, 1]}}
    path = folder / "parts.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def cli(*args: str):
    return CliRunner().invoke(app, [*map(str, args)])


def stamps(out: Path) -> dict[str, tuple]:
    """Per finished job: its files' mtimes and its number of starts."""
    return {p.name: ((p / "summary.json").stat().st_mtime_ns,
                     (p / "timeseries.parquet").stat().st_mtime_ns, len(read_starts(p)))
            for p in sorted((out / "jobs").iterdir()) if (p / "summary.json").is_file()}


def test_only_selects_and_refuses_bad_filters(tmp_path: Path) -> None:
    cfg = write_config(tmp_path)
    ids = lambda *only: [j.job_id for j in plan_sweep(cfg, tmp_path, None, only).selected]  # noqa: E731
    assert len(ids()) == 16
    humanoid = ids("task=humanoid")
    assert len(humanoid) == 8 and all(i.startswith("humanoid-") for i in humanoid)
    assert ids("task=humanoid,network=always|mixed_scarce") == humanoid
    two = ids("task=humanoid,network=always,seed=1")
    assert len(two) == 2 and all("-always-" in i and "-s1-" in i for i in two)
    # A repeated --only adds its jobs (in the config's order).
    both = ids("task=humanoid,network=always,seed=1", "policy=asa,task=ball_balance")
    assert len(both) == 6 and both == [i for i in ids() if i in set(both)]
    for only, words in [
            ("tsk=humanoid", ["unknown field 'tsk'", "task, network, policy, seed"]),
            ("task=anymal", ["task 'anymal' is not in this config's grid",
                             "ball_balance, humanoid"]),
            ("task=humanoidd", ["not a known task", "ball_balance, humanoid"]),
            ("seed=3", ["seed '3' is not in this config's grid", "0, 1"]),
            ("seed=one", ["seed 'one' is not an integer"]),
            ("humanoid", ["is not FIELD=VALUE", "FIELD=VALUE[|VALUE...][,FIELD=VALUE...]"]),
            ("network=", ["network has an empty value", "always, mixed_scarce"]),
            ("task=humanoid,task=ball_balance", ["given twice", "task=A|B"]),
            ("n_human=1", ["unknown field 'n_human'"])]:
        with pytest.raises(ConfigError) as caught:
            ids(only)
        assert all(w in str(caught.value) for w in words), (only, str(caught.value))
    result = cli("sweep", cfg, "--out", tmp_path / "out", "--only", "policy=ft", *QUIET)
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "error: --only 'policy=ft': policy 'ft' is not in this config's grid; valid " \
           "values: random, asa" in result.output
    assert not (tmp_path / "out").exists()  # refused before any work


def test_only_on_stage_fields(tmp_path: Path) -> None:
    loaded = load_config("quick_ablations")
    stage = plan_sweep(loaded, tmp_path, "t_T", ["t_T=1|100", "seed=0,t_T=5"])
    assert {(j.stages["t_T"], j.seed) for j in stage.selected} == {
        (1, 0), (1, 1), (1, 2), (100, 0), (100, 1), (100, 2), (5, 0)}
    with pytest.raises(ConfigError, match="not one of stage t_T's values; valid values: 1, 5"):
        plan_sweep(loaded, tmp_path, "t_T", ["t_T=2"])
    with pytest.raises(ConfigError, match="no job of this config matches"):
        plan_sweep(loaded, tmp_path, "t_T", ["n_human=8"])  # a job of another stage


@pytest.mark.slow
def test_parts_run_elsewhere_and_copied_in_equal_a_whole_run(tmp_path: Path, local_ray) -> None:
    cfg = write_config(tmp_path)
    whole, part_a, part_b = tmp_path / "whole", tmp_path / "a", tmp_path / "b"
    assert cli("sweep", cfg, "--out", whole, *QUIET).exit_code == 0

    dry = cli("sweep", cfg, "--out", part_a, "--only", "task=ball_balance", "--dry-run")
    assert dry.exit_code == 0, dry.output
    lines = dry.output.strip().splitlines()
    assert lines[0].startswith("8 jobs in parts matching --only task=ball_balance (of 16) "
                               "(0 already done")
    assert len(lines) == 9 and all(i.startswith("ball_balance-") for i in lines[1:])

    # Part A here, part B "on another machine"; the manifest lists every job of the config.
    result = cli("sweep", cfg, "--out", part_a, "--only", "task=ball_balance", *QUIET)
    assert result.exit_code == 0, result.output
    assert "8 done, 0 failed, 0 skipped (already done) of 8" in " ".join(result.output.split())
    manifest = read_manifest(part_a)
    assert len(manifest["jobs"]) == 16 and manifest["counts"]["done"] == 8
    assert manifest["selection"]["only"] == ["task=ball_balance"]
    status = cli("status", part_a)
    assert status.exit_code == 0, status.output
    assert "16 jobs" in status.output and "done 8," in status.output
    assert "pending 8" in status.output
    assert "last run: --only task=ball_balance, 8/8 of its jobs done" in status.output
    result = cli("sweep", cfg, "--out", part_b, "--only", "task=humanoid,network=always", *QUIET)
    assert result.exit_code == 0, result.output

    for job in (part_b / "jobs").iterdir():  # copy part B's job folders into A's
        shutil.copytree(job, part_a / "jobs" / job.name)
    status = cli("status", part_a)
    assert "done 12," in status.output and "pending 4" in status.output
    before = stamps(part_a)
    assert len(before) == 12
    dry = cli("sweep", cfg, "--out", part_a, "--dry-run")
    assert dry.output.startswith("16 jobs in parts (12 already done")

    result = cli("sweep", cfg, "--out", part_a, *QUIET)  # the whole config: the rest runs
    assert result.exit_code == 0, result.output
    assert "4 done, 0 failed, 12 skipped (already done) of 16" in " ".join(result.output.split())
    after = stamps(part_a)
    assert {k: after[k] for k in before} == before  # nothing done was rerun
    assert sorted(set(after) - set(before)) == sorted(
        i for i in after if i.startswith("humanoid-mixed_scarce-"))
    assert read_manifest(part_a)["counts"]["done"] == 16
    assert cli("sweep", cfg, "--out", part_a, *QUIET).exit_code == 0
    assert stamps(part_a) == after

    for folder in (whole, part_a):
        result = cli("aggregate", folder, "--no-figures")
        assert result.exit_code == 0, result.output
    tables = sorted(p.relative_to(whole) for p in (whole / "tables").rglob("*") if p.is_file())
    assert tables and tables == sorted(
        p.relative_to(part_a) for p in (part_a / "tables").rglob("*") if p.is_file())
    for name in tables:
        assert (whole / name).read_bytes() == (part_a / name).read_bytes(), name

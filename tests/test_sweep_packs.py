"""`fleetpipe sweep --pack` on Ray with fake GPUs (a local node declaring num_gpus=2):
pending jobs are cut into packs, one pack holds one GPU at a time, each job of a pack is
recorded as a job, a pack killed mid-run is rerun (only its jobs) by the next sweep, and
`fleetpipe status` shows the packs. Packs are tests/sweep_fake_pack.py (fake jobs)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
import ray
import yaml
from rich.console import Console
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.run.manifest import read_manifest, read_starts
from pipeline.run.ray_cluster import connect_ray
from pipeline.run.sweep import run_sweep

HERE = Path(__file__).resolve().parent
FAKE_JOB = f"{HERE / 'sweep_fake_job.py'}:run_job"
FAKE_PACK = f"{HERE / 'sweep_fake_pack.py'}:run_pack"


@pytest.fixture(scope="module")
def fake_gpu_ray():
    if ray.is_initialized():
        ray.shutdown()
    assert connect_ray(None, num_cpus=4, num_gpus=2)
    yield
    ray.shutdown()


def write_config(folder: Path, overrides: list | None = None) -> Path:
    raw = {"name": "packs", "defaults": {"n_robots": 8, "n_humans": 2, "steps": 30},
           "grid": {"tasks": ["ball_balance"], "networks": ["always", "mixed_scarce"],
                    "policies": ["random", "fd", "asa"], "seeds": [0, 1]},
           "overrides": overrides or []}
    path = folder / "packs.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def sweep(cfg: Path, out: Path, **kwargs):
    options = {"gpus_per_pack": 1, "cpus_per_pack": 2, "pack_fn": FAKE_PACK, **kwargs}
    return run_sweep(cfg, out=out, tracking=False, aggregate=False, job_fn=FAKE_JOB,
                     console=Console(file=io.StringIO()), **options)


def pack_lines(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "packs.log").read_text().splitlines()]


@pytest.mark.slow
def test_packs_split_run_one_per_gpu_and_show_in_status(fake_gpu_ray, tmp_path):
    out = tmp_path / "out"
    report = sweep(write_config(tmp_path), out, pack=3)
    assert report.ok and len(report.done) == 12
    manifest = read_manifest(out)
    packs = manifest["packs"]
    assert len(packs) == 4 and all(len(p["jobs"]) == 3 for p in packs.values())
    assert sorted(j for p in packs.values() for j in p["jobs"]) == sorted(manifest["jobs"])
    for pack_id, pack in packs.items():
        assert pack["state"] == "done" and len(pack["gpus"]) == 1
        for job_id in pack["jobs"]:
            assert manifest["jobs"][job_id]["pack"] == pack_id
            (start,) = read_starts(out / "jobs" / job_id)
            assert start["pack"] == pack_id and start["gpus"] == pack["gpus"]
    lines = pack_lines(out)
    assert len(lines) == 4 and all(line["threads"] == 2 for line in lines)
    # `auto` allocation workers: none (pipeline/run/packing.py AUTO_ALLOCATION_WORKERS).
    assert all(line["allocation_workers"] == 0 for line in lines)
    # Never more packs at once than GPUs, never two on one GPU at once; both GPUs used.
    at_once = [sum(b["start"] <= a["start"] < b["end"] for b in lines) for a in lines]
    assert max(at_once) == 2
    for a in lines:
        for b in lines:
            if a is not b and a["gpus"] == b["gpus"]:
                assert a["end"] <= b["start"] or b["end"] <= a["start"]
    result = CliRunner().invoke(app, ["status", str(out)])
    assert result.exit_code == 0, result.output
    assert "packs (last run): 4" in result.output
    assert all(f"{p}: 3 jobs" in result.output for p in packs)


@pytest.mark.slow
def test_killed_pack_is_rerun_alone_and_failed_job_alone(fake_gpu_ray, tmp_path):
    """A job whose process crashes takes its pack down (no Ray retry here): the pack's jobs
    are failed, the other packs done; the next sweep reruns only that pack's jobs. A job
    that raises fails alone: its pack-mates are done."""
    out = tmp_path / "out"
    cfg = write_config(tmp_path, [
        {"match": {"policy": "random", "network": "always", "seed": 0},
         "set": {"fault": {"crash_process": 1}}},
        {"match": {"policy": "asa", "network": "mixed_scarce", "seed": 1},
         "set": {"fault": {"raise_error": "boom"}}}])
    first = sweep(cfg, out, pack=3, max_retries=0)
    manifest = read_manifest(out)
    crashed = next(p for p in manifest["packs"].values()
                   if any("random" in j and "always" in j and "-s0-" in j for j in p["jobs"]))
    raising = next(j for j in manifest["jobs"] if "mixed_scarce-asa-s1" in j)
    assert set(first.failed) == set(crashed["jobs"]) | {raising}
    assert len(first.done) == 12 - 3 - 1
    raising_pack = manifest["packs"][manifest["jobs"][raising]["pack"]]
    assert all(manifest["jobs"][j]["state"] == "done" for j in raising_pack["jobs"]
               if j != raising)
    second = sweep(cfg, out, pack=3, max_retries=0)
    rerun = set(crashed["jobs"]) | {raising}
    assert second.skipped == 12 - len(rerun)
    assert set(second.done) == set(crashed["jobs"]) and set(second.failed) == {raising}
    for job_id in manifest["jobs"]:
        starts = len(read_starts(out / "jobs" / job_id))
        assert starts == (2 if job_id in rerun else 1), job_id


def test_a_big_pack_size_still_uses_every_gpu(fake_gpu_ray, tmp_path):
    """... and a pack's allocation workers, when asked for, reach its jobs' specs."""
    out = tmp_path / "out"
    assert sweep(write_config(tmp_path), out, pack=100, allocation_workers=3).ok
    packs = read_manifest(out)["packs"]
    assert sorted(len(p["jobs"]) for p in packs.values()) == [6, 6]
    assert {tuple(p["gpus"]) for p in packs.values()} == {("0",), ("1",)}
    assert all(p["allocation_workers"] == 3 for p in packs.values())
    assert [line["allocation_workers"] for line in pack_lines(out)] == [3, 3]


def test_sweep_refuses_a_bad_allocation_worker_count(tmp_path):
    result = CliRunner().invoke(app, ["sweep", str(write_config(tmp_path)),
                                      "--allocation-workers", "two"])
    assert result.exit_code == 2 and "--allocation-workers" in result.output
    assert "Traceback" not in result.output


@pytest.mark.slow
def test_auto_does_not_pack_cpu_jobs(fake_gpu_ray, tmp_path):
    out = tmp_path / "out"
    report = sweep(write_config(tmp_path), out, pack="auto", gpus_per_pack=None)
    assert report.ok and "packs" not in read_manifest(out)


@pytest.mark.slow
def test_packs_never_mix_precisions(fake_gpu_ray, tmp_path):
    # CUDA jobs: auto (tf32 there) but asa's in float32; TF32 is a switch of the process.
    from pipeline.config import expand, load_config
    from workers.job_spec import precision_on_device

    cfg = write_config(tmp_path, [{"set": {"device": "cuda"}},
                                  {"match": {"policy": "asa"}, "set": {"precision": "float32"}}])
    precision = {j.job_id: precision_on_device(j.settings["precision"], j.settings["device"])
                 for j in expand(load_config(cfg))}
    assert sorted(precision.values()) == ["float32"] * 4 + ["tf32"] * 8
    out = tmp_path / "out"
    report = sweep(cfg, out, pack=8)
    assert report.ok and len(report.done) == 12
    packs = read_manifest(out)["packs"]
    assert sorted(j for p in packs.values() for j in p["jobs"]) == sorted(precision)
    assert all(len({precision[j] for j in p["jobs"]}) == 1 for p in packs.values())
    # 8 tf32 jobs and 4 float32 jobs, each group on both GPUs: 4 + 4 and 2 + 2.
    assert sorted(len(p["jobs"]) for p in packs.values()) == [2, 2, 4, 4]


def test_split_packs_are_near_equal_and_never_mix_groups():
    from pipeline.run.packing import split_packs

    ids = [f"j{i}" for i in range(11)]
    groups = {j: ("a" if i < 8 else "b") for i, j in enumerate(ids)}
    packs = split_packs(ids, groups, 3)
    assert [len(p) for p in packs] == [3, 3, 2, 3]  # 8 -> 3+3+2, not 3+3+... +2 stragglers
    assert sum(packs, []) == ids
    assert all(len({groups[j] for j in p}) == 1 for p in packs)
    assert split_packs(ids[:8], groups, 100) == [ids[:8]]
    # Two GPUs: never one pack for one of them and nothing for the other.
    assert [len(p) for p in split_packs(ids[:8], groups, 100, slots=2)] == [4, 4]
    assert [len(p) for p in split_packs(ids[:8], groups, 3, slots=2)] == [2, 2, 2, 2]


def test_auto_pack_size_follows_gpu_memory():
    from pipeline.run.packing import MAX_AUTO_PACK, auto_pack_size, job_device_bytes

    paper = {"task": "ball_balance", "n_robots": 100, "steps": 10_000, "n_humans": 5}
    short = {**paper, "steps": 1000}
    assert job_device_bytes(short) < job_device_bytes(paper)
    assert auto_pack_size([paper], 10 * 2**30) == int(0.8 * 10 * 2**30
                                                        // job_device_bytes(paper))
    assert auto_pack_size([paper], 1) == 1
    assert auto_pack_size([short], 10**15) == MAX_AUTO_PACK


def test_pack_job_that_finds_the_disk_full_says_so(tmp_path):
    """A job of a pack whose outputs hit a full disk is reported as a storage error (the
    driver stops and reruns it on resume), its pack mates as they ended."""
    from pipeline.run.worker import execute_unit

    (tmp_path / "full_pack.py").write_text(
        "import errno\n"
        "def run_pack(specs):\n"
        "    full = OSError(errno.ENOSPC, 'No space left on device', specs[1]['out_dir'])\n"
        "    return [{'job_id': specs[0]['job_id'], 'ok': True, 'traceback': None},\n"
        "            {'job_id': specs[1]['job_id'], 'ok': False, 'traceback': 'full',\n"
        "             'exception': full}]\n")
    specs = [{"job_id": name, "out_dir": str(tmp_path / "jobs" / name)} for name in "ab"]
    for spec in specs:
        Path(spec["out_dir"]).mkdir(parents=True)
    ok, full = execute_unit(specs, "pack-0", f"{tmp_path / 'full_pack.py'}:run_pack")
    assert ok["ok"] and ok["storage_error"] is None
    assert not full["ok"] and "No space left on device" in full["storage_error"]
    assert [len(read_starts(Path(s["out_dir"]))) for s in specs] == [1, 1]


FITS_PACK = f"{HERE / 'sweep_fake_pack.py'}:run_pack_that_fits"
DYING_PACK = f"{HERE / 'sweep_fake_pack.py'}:run_pack_that_dies"


def fake_pack_settings(out: Path, **settings) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "fake_pack.json").write_text(json.dumps(settings))


def outputs(out: Path) -> dict[str, tuple[bytes, dict]]:
    """Per job: its Parquet bytes and its summary's final metrics."""
    return {p.name: ((p / "timeseries.parquet").read_bytes(),
                     json.loads((p / "summary.json").read_text())["final"])
            for p in sorted((out / "jobs").iterdir()) if (p / "summary.json").is_file()}


@pytest.mark.slow
@pytest.mark.parametrize("error", ["cuda", "MemoryError"])
def test_pack_out_of_memory_is_split_in_halves_not_failed(fake_gpu_ray, tmp_path, error):
    """Packs of 6 that fit only 2 jobs: each is split into 3 + 3, then 2 + 1 and 2 + 1;
    every job ends done, with the outputs of an unpacked run."""
    reference = tmp_path / "reference"
    assert sweep(write_config(tmp_path), reference, pack="off").ok
    out = tmp_path / "out"
    fake_pack_settings(out, fits=2, error=error)
    report = sweep(write_config(tmp_path), out, pack=6, pack_fn=FITS_PACK)
    assert report.ok and len(report.done) == 12 and not report.failed
    assert outputs(out) == outputs(reference)
    manifest = read_manifest(out)
    packs = manifest["packs"]
    assert packs["pack-000"]["state"] == "split"
    assert packs["pack-000"]["split_into"] == ["pack-000.1", "pack-000.2"]
    assert packs["pack-000.1"]["split_into"] == ["pack-000.1.1", "pack-000.1.2"]
    assert packs["pack-000.1.1"]["split_from"] == "pack-000.1"
    ran = {p: pack for p, pack in packs.items() if pack["state"] == "done"}
    assert sorted(len(p["jobs"]) for p in ran.values()) == [1, 1, 1, 1, 2, 2, 2, 2]
    assert sorted(j for p in ran.values() for j in p["jobs"]) == sorted(manifest["jobs"])
    for job_id, entry in manifest["jobs"].items():
        assert entry["state"] == "done" and packs[entry["pack"]]["state"] == "done"
        # One start per pack it was in (a runs.log line each), outputs from the last.
        parts = entry["pack"].split(".")
        assert [s["pack"] for s in read_starts(out / "jobs" / job_id)] == [
            ".".join(parts[:k]) for k in range(1, len(parts) + 1)]
    lines = pack_lines(out)
    assert sorted(len(line["jobs"]) for line in lines if line.get("oom")) == [3, 3, 3, 3, 6, 6]
    status = CliRunner().invoke(app, ["status", str(out)])
    assert status.exit_code == 0, status.output
    assert "pack-000: 6 jobs" in status.output
    assert "out of memory: split into pack-000.1 + pack-000.2" in status.output


@pytest.mark.slow
def test_job_out_of_memory_alone_fails_with_a_clear_error(fake_gpu_ray, tmp_path):
    out = tmp_path / "out"
    fake_pack_settings(out, fits=0)
    cfg = tmp_path / "one.yaml"
    cfg.write_text(yaml.safe_dump({
        "name": "one", "defaults": {"n_robots": 8, "n_humans": 2, "steps": 30},
        "grid": {"tasks": ["ball_balance"], "networks": ["always"], "policies": ["asa"],
                 "seeds": [0, 1, 2, 3]}}))
    report = sweep(cfg, out, pack=4, pack_fn=FITS_PACK)  # 2 packs of 2 (one per GPU)
    assert not report.done and len(report.failed) == 4
    for job_id, error in report.failed.items():
        assert error.startswith(f"out of memory: job {job_id} does not fit in memory even "
                                "alone")
        assert "torch.OutOfMemoryError: CUDA out of memory" in error
        assert (out / "jobs" / job_id / "error.txt").read_text() == error
    packs = read_manifest(out)["packs"]
    assert packs["pack-000"]["state"] == "split"
    assert {packs[p]["state"] for p in packs["pack-000"]["split_into"]} == {"failed"}


@pytest.mark.slow
def test_dead_pack_reruns_only_its_unfinished_jobs(fake_gpu_ray, tmp_path):
    """A pack's process dies (os._exit) after 2 of its 6 jobs wrote their outputs: Ray
    retries it with the other 4 only; the 2 are not rerun (one start, same files)."""
    reference = tmp_path / "reference"
    assert sweep(write_config(tmp_path), reference, pack="off").ok
    out = tmp_path / "out"
    fake_pack_settings(out, die_after=2)
    report = sweep(write_config(tmp_path), out, pack=6, pack_fn=DYING_PACK, max_retries=1)
    assert report.ok and len(report.done) == 12
    assert outputs(out) == outputs(reference)
    lines = pack_lines(out)
    (died,) = [line for line in lines if "died_after" in line]
    (retry,) = [line for line in lines if line["pid"] != died["pid"]
                and set(line["jobs"]) <= set(died["jobs"])]
    assert retry["jobs"] == died["jobs"][2:]
    for job_id in read_manifest(out)["jobs"]:
        starts = read_starts(out / "jobs" / job_id)
        assert len(starts) == (2 if job_id in died["jobs"][2:] else 1), job_id


@pytest.mark.slow
def test_dead_pack_past_its_retries_keeps_its_finished_jobs(fake_gpu_ray, tmp_path):
    """No retries: the finished jobs of the dead pack are done, the rest failed; the
    next sweep reruns only those, and the finished ones keep their files."""
    out = tmp_path / "out"
    fake_pack_settings(out, die_after=2)
    first = sweep(write_config(tmp_path), out, pack=6, pack_fn=DYING_PACK, max_retries=0)
    (died,) = [line for line in pack_lines(out) if "died_after" in line]
    assert set(first.failed) == set(died["jobs"][2:])
    assert len(first.done) == 12 - 4
    kept = {j: (out / "jobs" / j / "timeseries.parquet").stat().st_mtime_ns
            for j in died["jobs"][:2]}
    second = sweep(write_config(tmp_path), out, pack=6, pack_fn=DYING_PACK, max_retries=0)
    assert second.ok and set(second.done) == set(died["jobs"][2:])
    assert second.skipped == 8
    assert {j: (out / "jobs" / j / "timeseries.parquet").stat().st_mtime_ns
            for j in kept} == kept
    assert all(len(read_starts(out / "jobs" / j)) == 1 for j in kept)


def test_what_counts_as_out_of_memory():
    import ray.exceptions
    import torch

    from pipeline.run.worker import is_out_of_memory

    assert is_out_of_memory(MemoryError())
    assert is_out_of_memory(torch.cuda.OutOfMemoryError("CUDA out of memory."))
    assert is_out_of_memory(RuntimeError("CUDA error: out of memory"))
    assert is_out_of_memory(ray.exceptions.OutOfMemoryError("killed by the memory monitor"))
    try:
        try:
            raise MemoryError
        except MemoryError as inner:
            raise ValueError("a shared part failed") from inner
    except ValueError as e:
        assert is_out_of_memory(e)  # raised from one
    assert not is_out_of_memory(RuntimeError("shapes do not match"))
    assert not is_out_of_memory(ValueError("out of range")) and not is_out_of_memory(None)


def test_auto_runs_two_packs_on_each_gpu_with_half_its_memory_and_cpus(fake_gpu_ray, tmp_path,
                                                                    monkeypatch):
    """CUDA jobs under --pack auto: packs sized for half the free GPU memory, two at a time on
    each GPU, each with half the CPUs per GPU; --gpus-per-pack 1 gives one pack a GPU."""
    from pipeline.config import expand, load_config
    from pipeline.run import packing

    cfg = write_config(tmp_path, [{"set": {"device": "cuda", "precision": "float32"}}])
    specs = [j.settings | {"task": j.task} for j in expand(load_config(cfg))]
    need = packing.job_device_bytes(specs[0])
    free = int(2 * 5 * need / packing.GPU_MEMORY_SHARE)  # 10 jobs a GPU, 5 in half of it
    monkeypatch.setattr(packing, "gpu_free_bytes", lambda: free)
    assert packing.auto_pack_size(specs, free // 2) == 5
    out = tmp_path / "auto"
    report = sweep(cfg, out, pack="auto", gpus_per_pack=None, cpus_per_pack=None)
    assert report.ok and len(report.done) == 12
    packs = read_manifest(out)["packs"]
    # 12 jobs in packs of <= 5, their count a multiple of the 4 slots (2 GPUs x 2): 4 x 3.
    assert sorted(len(p["jobs"]) for p in packs.values()) == [3, 3, 3, 3]
    lines = pack_lines(out)
    assert all(line["threads"] == 1 for line in lines)  # 4 CPUs / 2 GPUs / 2 packs
    at_once = [sum(b["start"] <= a["start"] < b["end"] for b in lines) for a in lines]
    assert max(at_once) <= 4
    whole = tmp_path / "whole"
    assert sweep(cfg, whole, pack="auto", gpus_per_pack=1, cpus_per_pack=None).ok
    packs = read_manifest(whole)["packs"]
    assert sorted(len(p["jobs"]) for p in packs.values()) == [6, 6]  # <= 10 a pack, 2 GPUs
    assert all(line["threads"] == 2 for line in pack_lines(whole))


def test_auto_packs_per_gpu_follow_the_physics_engine():
    """Four packs share a GPU when their physics is MuJoCo Warp, two on MuJoCo C; jobs of
    both engines take the fewer."""
    from pipeline.run.packing import AUTO_PACKS_PER_GPU, auto_packs_per_gpu

    assert auto_packs_per_gpu([{"backend": "gpu"}] * 3) == AUTO_PACKS_PER_GPU["gpu"] == 4
    assert auto_packs_per_gpu([{"backend": "cpu"}, {}]) == AUTO_PACKS_PER_GPU["cpu"] == 2
    assert auto_packs_per_gpu([{"backend": "gpu"}, {"backend": "cpu"}]) == 2


def test_status_says_a_running_pack_is_running():
    """A pack whose worker has not reported its node yet is running, not 'not started'."""
    from pipeline.commands.sweep import _print_packs

    manifest = {"packs": {
        "pack-000": {"jobs": ["a", "b"], "state": "running", "node": None,
                     "started_at": "2026-12-24T23:40:20.123456+00:00"},
        "pack-001": {"jobs": ["c"], "state": "pending", "node": None, "started_at": None},
        "pack-002": {"jobs": ["d"], "state": "done", "node": "127.0.0.1", "gpus": ["0"],
                     "pack_s": 711.0}}}
    buffer = io.StringIO()
    _print_packs(Console(file=buffer, width=200), {"manifest": manifest, "jobs": {
        "a": "running", "b": "running", "c": "pending", "d": "done"}}, Path("."))
    text = buffer.getvalue()
    assert "pack-000: 2 jobs (running since 2026-12-24T23:40:20): running 2" in text
    assert "pack-001: 1 jobs (not started): pending 1" in text
    assert "pack-002: 1 jobs (node 127.0.0.1, GPU 0, 711 s): done 1" in text
    assert "    a  running" not in text  # running jobs are counted, not listed
    manifest["packs"]["pack-000"]["state"] = "done"
    buffer = io.StringIO()
    _print_packs(Console(file=buffer, width=200), {"manifest": manifest, "jobs": {
        "a": "failed", "b": "done", "c": "pending", "d": "done"}}, Path("."))
    assert "    a  failed" in buffer.getvalue() and "    b  done" not in buffer.getvalue()


def test_auto_sizes_each_task_for_its_own_jobs_memory(fake_gpu_ray, tmp_path, monkeypatch):
    """A grid of two tasks under --pack auto: each task's packs as large as its own jobs
    fit (a humanoid job needs several times a ball_balance job's memory), not all of them
    as small as the hungriest task's."""
    from pipeline.config import expand, load_config
    from pipeline.run import packing

    raw = {"name": "two_tasks", "defaults": {"n_robots": 8, "n_humans": 2, "steps": 30,
                                             "device": "cuda", "precision": "float32"},
           "grid": {"tasks": ["ball_balance", "humanoid"], "networks": ["always"],
                    "policies": ["random", "fd", "asa"], "seeds": [0, 1, 2, 3]}}
    cfg = tmp_path / "two_tasks.yaml"
    cfg.write_text(yaml.safe_dump(raw, sort_keys=False))
    specs = {j.task: j.settings | {"task": j.task} for j in expand(load_config(cfg))}
    small, big = (packing.job_device_bytes(specs[t]) for t in ("ball_balance", "humanoid"))
    assert big > 2 * small
    # Half a GPU (two packs share one) holds 6 ball_balance jobs and 2 humanoid jobs.
    free = int(2 * 6.5 * small / packing.GPU_MEMORY_SHARE)
    assert packing.auto_pack_size([specs["humanoid"]], free // 2) < 6
    monkeypatch.setattr(packing, "gpu_free_bytes", lambda: free)
    out = tmp_path / "out"
    assert sweep(cfg, out, pack="auto", gpus_per_pack=None, cpus_per_pack=None).ok
    manifest = read_manifest(out)
    by_task: dict[str, list[int]] = {}
    for pack in manifest["packs"].values():
        tasks = {manifest["jobs"][j]["spec"]["task"] for j in pack["jobs"]}
        assert len(tasks) == 1
        by_task.setdefault(tasks.pop(), []).append(len(pack["jobs"]))
    # 12 jobs a task; 4 slots (2 GPUs x 2): ball_balance in 4 packs of 3 (<= 6 fit),
    # humanoid in packs of at most what fits (its own size), a multiple of 4 of them.
    fits = packing.auto_pack_size([specs["humanoid"]], free // 2)
    assert sorted(by_task["ball_balance"]) == [3, 3, 3, 3]
    assert max(by_task["humanoid"]) <= fits and len(by_task["humanoid"]) % 4 == 0


@pytest.mark.parametrize("gib", [79.0, 139.0])
def test_dry_run_shows_the_packs_and_rounds_for_a_gpu_of_that_memory(gib):
    """`sweep --dry-run --gpu-memory GIB` prints each task's packs as --pack auto would cut
    them there, and the rounds they take: ceil(jobs / what fits a quarter of the card),
    rounded up to a multiple of the four packs at once, over four."""
    import math

    from pipeline.config import expand, load_config
    from pipeline.run import packing

    result = CliRunner().invoke(app, ["sweep", "paper_gpu", "--dry-run", "--gpu-memory",
                                      str(gib), "--cpus", "16"])
    assert result.exit_code == 0, result.output
    assert "4 at once (4 CPUs, 0.25 GPUs each)" in result.output
    jobs = expand(load_config("paper_gpu"))
    for task in ("ball_balance", "humanoid", "anymal", "allegro_hand"):
        specs = [j.spec(Path("jobs") / j.job_id, "", 1) for j in jobs if j.task == task]
        fits = packing.auto_pack_size(specs, int(gib * 2**30 / 4))
        packs = math.ceil(math.ceil(len(specs) / fits) / 4) * 4
        line = next(x for x in result.output.splitlines() if x.startswith(f"  {task}:"))
        assert f"{len(specs)} jobs in {packs} packs" in line, line
        assert f"at most {fits} fit" in line and f"{packs // 4} round(s)" in line, line


def test_dry_run_gpu_memory_of_cpu_jobs_says_they_are_not_packed():
    result = CliRunner().invoke(app, ["sweep", "quick", "--dry-run", "--gpu-memory", "80"])
    assert result.exit_code == 0, result.output
    assert "no packs (jobs run one to a process)" in result.output

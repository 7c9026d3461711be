"""`fleetpipe bench sweep` (the projection's arithmetic, the options' validation) and
`fleetpipe bench allocation --pack`."""

from __future__ import annotations

import math
import time

import pytest
from typer.testing import CliRunner

from pipeline.bench.options import OptionError, graph_list, precision_list
from pipeline.bench.sweep import project, projections
from pipeline.cli import app


def _pack(jobs: int, ms: float, rate: float, setup: float = 10.0) -> dict:
    return {"jobs": jobs, "steady_ms_per_step": ms, "steady_robot_steps_per_s": rate,
            "setup_s": setup}


def test_projection_uses_each_tasks_own_measurements():
    # paper.yaml: 105 ball_balance, 105 allegro_hand, 90 humanoid, 90 anymal jobs, 10,000 steps.
    measured = {
        "ball_balance": [_pack(32, 40.0, 80e3, setup=5.0), _pack(128, 100.0, 128e3, setup=12.0)],
        "allegro_hand": [_pack(8, 50.0, 16e3, setup=30.0), _pack(64, 200.0, 32e3, setup=60.0)],
    }
    proj = project("paper", measured)
    by_task = {p["task"]: p for p in proj["packs"]}
    # ball_balance: best K = 128 >= 105, so one pack of 105; ms/step interpolated 32..128.
    bb = by_task["ball_balance"]
    ms = 40.0 + (100.0 - 40.0) * (105 - 32) / (128 - 32)
    assert (bb["packs"], bb["pack_size"], bb["best_pack"]) == (1, 105, 128)
    assert bb["seconds"] == pytest.approx(12.0 + 10_000 * ms / 1e3)
    # allegro_hand: best K = 64, so two equal packs of 53; beyond 64 the time per job scales.
    ah = by_task["allegro_hand"]
    ms = 50.0 + (200.0 - 50.0) * (53 - 8) / (64 - 8)
    assert (ah["packs"], ah["pack_size"], ah["best_pack"]) == (2, 53, 64)
    assert ah["seconds"] == pytest.approx(2 * (60.0 + 10_000 * ms / 1e3))
    assert proj["wall_s"] == pytest.approx(bb["seconds"] + ah["seconds"])
    # Unmeasured tasks are listed with their job counts, never projected at another's rate.
    assert proj["jobs_total"] == 390 and proj["jobs_projected"] == 210
    assert proj["unmeasured_tasks"] == {"anymal": 90, "humanoid": 90}


def test_projection_below_the_smallest_pack_takes_its_time():
    """90 jobs in packs of at most 16: six of 15, each as slow a step as the 16 measured (a
    smaller pack's step is not faster in proportion)."""
    proj = project("paper", {"humanoid": [_pack(16, 80.0, 20e3, setup=7.0)]})
    (hu,) = proj["packs"]
    assert (hu["packs"], hu["pack_size"]) == (math.ceil(90 / 16), 15)
    assert hu["seconds"] == pytest.approx(6 * (7.0 + 10_000 * 80.0 / 1e3))


@pytest.mark.parametrize("tasks, wrong", [("ball_balance,cartpole", "'cartpole'"),
                                          ("", "no task")])
def test_bench_sweep_refuses_a_task_without_jobs_before_any_work(tasks, wrong):
    result = CliRunner().invoke(app, ["bench", "sweep", "--task", tasks, "--packs", "1"])
    assert result.exit_code == 2, result.output
    assert wrong in result.output and "valid: ball_balance" in result.output
    assert "Traceback" not in result.output


def test_projection_takes_each_pack_sizes_fastest_allocation_setting():
    # The same K timed with its allocation in the pack's process and on 8 workers.
    slow, fast = _pack(128, 120.0, 107e3, setup=12.0), _pack(128, 100.0, 128e3, setup=12.0)
    fast["allocation_workers"] = 8
    (bb,) = project("paper", {"ball_balance": [slow, fast]})["packs"]
    assert bb["allocation_workers"] == 8
    assert bb["seconds"] == pytest.approx(12.0 + 10_000 * 100.0 / 1e3)  # 105 <= 128: its time


@pytest.mark.parametrize("workers", ["1", "0,1", "-2", "x"])
def test_bench_sweep_refuses_allocation_workers_of_one_or_less(workers):
    result = CliRunner().invoke(app, ["bench", "sweep", "--allocation-workers", workers,
                                      "--packs", "1"])
    assert result.exit_code == 2, result.output
    assert "--allocation-workers" in result.output and "Traceback" not in result.output


def test_bench_allocation_times_a_packs_allocation_in_process_and_on_workers():
    import json

    result = CliRunner().invoke(app, ["bench", "allocation", "--pack", "3", "--workers", "0,2",
                                      "--repeat", "4", "--json"])
    assert result.exit_code == 0, result.output
    timings = json.loads(result.output.strip().splitlines()[-1])
    assert set(timings) == {"0", "2"}
    assert all(t["median_ms"] > 0 and t["mean_ms"] > 0 for t in timings.values())


def test_bench_precision_option_takes_the_settings_values_and_tf32_only_on_cuda():
    assert precision_list("", "cpu") == []  # the config's own setting
    assert precision_list("float32, tf32,float32", "cuda") == ["float32", "tf32"]
    assert precision_list("auto,bfloat16", "cpu") == ["auto", "bfloat16"]
    with pytest.raises(OptionError, match="'fp16': not a precision; valid: auto, float32"):
        precision_list("float32,fp16", "cuda")
    with pytest.raises(OptionError, match="tf32 needs a CUDA device"):
        precision_list("tf32", "cpu")


@pytest.mark.parametrize("argv", [["sweep", "--precision", "fp16", "--packs", "1"],
                                  ["sweep", "--precision", "tf32", "--packs", "1"],
                                  ["learner", "--precision", "tf32"],
                                  ["learner", "--precision", "float32,tf32", "--device", "cuda"]])
def test_bench_refuses_a_precision_it_cannot_run_before_any_work(argv):
    result = CliRunner().invoke(app, ["bench", *argv])
    assert result.exit_code == 2, result.output
    assert "--precision" in result.output and "Traceback" not in result.output


def test_projection_is_per_precision_unless_told_to_take_the_fastest():
    # K = 128 timed in float32 and tf32, K = 32 in float32 only.
    f32 = [_pack(32, 40.0, 80e3, setup=5.0), _pack(128, 120.0, 107e3, setup=12.0)]
    tf32 = [_pack(128, 60.0, 213e3, setup=12.0)]
    for r in f32:
        r["precision"] = "float32"
    tf32[0]["precision"] = "tf32"
    measured = {"ball_balance": f32 + tf32}
    by = projections("paper", measured)["projection_by_precision"]
    assert set(by) == {"float32", "tf32"}
    (bb32,), (bbtf,) = by["float32"]["packs"], by["tf32"]["packs"]
    assert (bb32["precision"], bbtf["precision"]) == ("float32", "tf32")
    ms = 40.0 + (120.0 - 40.0) * (105 - 32) / (128 - 32)
    assert bb32["seconds"] == pytest.approx(12.0 + 10_000 * ms / 1e3)
    assert bbtf["seconds"] == pytest.approx(12.0 + 10_000 * 60.0 / 1e3)  # below: K = 128's
    # Told to: each K's fastest precision (tf32 at 128, float32 at 32, the only one there).
    fastest = projections("paper", measured, fastest_precision=True)["projection"]
    (bb,) = fastest["packs"]
    assert bb["precision"] == "tf32"
    ms = 40.0 + (60.0 - 40.0) * (105 - 32) / (128 - 32)
    assert bb["seconds"] == pytest.approx(12.0 + 10_000 * ms / 1e3)
    # One precision measured (or none recorded): one projection, as before.
    assert set(projections("paper", {"ball_balance": f32})) == {"projection"}
    assert projections("paper", {"ball_balance": f32})["projection"] == project(
        "paper", {"ball_balance": f32})


def test_projection_runs_packs_at_once_in_rounds_when_that_is_fastest():
    one = _pack(105, 50.0, 210e3, setup=20.0)
    two = {**_pack(53, 37.0, 287e3, setup=18.0), "at_once": 2}  # the GPU's rate, two packs
    proj = project("paper", {"ball_balance": [one, two]})
    (bb,) = proj["packs"]
    assert (bb["packs"], bb["pack_size"], bb["at_once"]) == (2, 53, 2)
    assert bb["seconds"] == pytest.approx(18.0 + 10_000 * 37.0 / 1e3)  # one round of two
    # Slower together than alone: one pack of 105 stays the plan.
    slow_two = {**two, "steady_robot_steps_per_s": 150e3}
    (bb,) = project("paper", {"ball_balance": [one, slow_two]})["packs"]
    assert (bb["packs"], bb["at_once"]) == (1, 1)
    assert bb["seconds"] == pytest.approx(20.0 + 10_000 * 50.0 / 1e3)
    # 90 humanoid jobs, best two at once of 16: ceil(90 / 16) = 6 packs of 15, three rounds
    # (a pack of 15 takes the time of the smallest measured, 16).
    (hu,) = project("paper", {"humanoid": [{**_pack(16, 80.0, 40e3, setup=7.0),
                                             "at_once": 2}]})["packs"]
    assert (hu["packs"], hu["pack_size"], hu["at_once"]) == (6, 15, 2)
    assert hu["seconds"] == pytest.approx(3 * (7.0 + 10_000 * 80.0 / 1e3))


def test_packs_at_once_run_together_and_add_up(tmp_path):
    """Two packs of two quick ball_balance jobs in their own processes, each allocating on two
    forked worker processes (which a daemonic Pool worker could not fork): the entry's rate is
    the sum of theirs, its step time and setup the slowest's."""
    from pipeline.bench.sweep import config_specs, measure_packs_at_once

    specs = config_specs("quick_ball_balance", "ball_balance", 6, tmp_path, "cpu", "cpu", 1)[:4]
    short = {"pretrain_steps": 5, "critic_pretrain_steps": 5, "pretrain_pairs": 64}
    specs = [{**s, "job_id": f"{s['job_id']}-{i}", "out_dir": f"{s['out_dir']}-{i}",
              "overrides": {**(s.get("overrides") or {}), "learner": short}}
             for i, s in enumerate(specs)]
    entry = measure_packs_at_once([specs[:2], specs[2:]], allocation_workers=2)
    a, b = entry["packs"]
    assert entry["at_once"] == 2 and entry["jobs"] == a["jobs"] == b["jobs"] == 2
    assert a["allocation_workers"] == b["allocation_workers"] == 2
    assert entry["steady_robot_steps_per_s"] == pytest.approx(
        a["steady_robot_steps_per_s"] + b["steady_robot_steps_per_s"])
    assert entry["steady_ms_per_step"] == max(a["steady_ms_per_step"], b["steady_ms_per_step"])
    assert entry["setup_s"] == max(a["setup_s"], b["setup_s"])
    assert entry["gpu_peak_gib"] is None  # CPU learners
    # Each pack saw the other one's CPU time as other processes' (Linux: /proc/stat).
    assert all(0.0 <= p["other_cpu"] <= 1.0 for p in entry["packs"])


def test_packs_at_once_start_their_steps_together_after_unequal_setups(tmp_path):
    """One pack takes 400 BC pretraining steps, the other 5: it finishes its setup seconds
    later, and the packs still start their first steps together (the start line), so that
    their timed steps overlap."""
    from pipeline.bench.sweep import config_specs, measure_packs_at_once

    specs = config_specs("quick_ball_balance", "ball_balance", 4, tmp_path, "cpu", "cpu", 1)[:2]

    def short(spec: dict, i: int, steps: int) -> dict:
        learner = {"pretrain_steps": steps, "critic_pretrain_steps": 5, "pretrain_pairs": 64}
        return {**spec, "job_id": f"{spec['job_id']}-{i}", "out_dir": f"{spec['out_dir']}-{i}",
                "overrides": {**(spec.get("overrides") or {}), "learner": learner}}

    entry = measure_packs_at_once([[short(specs[0], 0, 5)], [short(specs[1], 1, 400)]])
    quick, slow = entry["packs"]
    # (bounds relative to the setups' gap: 10 s here, less on a faster CPU)
    gap = slow["setup_s"] - quick["setup_s"]
    assert gap > 0.2
    assert abs(slow["steps_started_at"] - quick["steps_started_at"]) < min(0.5, gap / 4)


def test_a_pack_at_once_that_fails_in_setup_releases_the_others(tmp_path):
    """A pack whose setup fails never reaches the start line: the bench raises its error
    at once instead of leaving the other pack waiting there."""
    from pipeline.bench.sweep import config_specs, measure_packs_at_once

    specs = config_specs("quick_ball_balance", "ball_balance", 4, tmp_path, "cpu", "cpu", 1)[:2]
    bad = {**specs[1], "job_id": "bad", "out_dir": f"{specs[1]['out_dir']}-bad",
           "overrides": {"learner": {"pretrain_pairs": -1}}}
    started = time.perf_counter()
    with pytest.raises(RuntimeError, match="a pack run at once failed"):
        measure_packs_at_once([[specs[0]], [bad]])
    assert time.perf_counter() - started < 120  # not the start line's 900 s timeout


def test_bench_sweep_refuses_packs_at_once_below_one():
    result = CliRunner().invoke(app, ["bench", "sweep", "--at-once", "0", "--packs", "1"])
    assert result.exit_code == 2 and "--at-once" in result.output
    assert "Traceback" not in result.output


def test_projection_takes_each_tasks_faster_engine_and_interpolates_within_it():
    c = [{**_pack(32, 40.0, 80e3, setup=5.0), "backend": "cpu"},
         {**_pack(128, 120.0, 107e3, setup=12.0), "backend": "cpu"}]
    warp = [{**_pack(64, 30.0, 213e3, setup=60.0), "backend": "gpu"},
            {**_pack(128, 70.0, 183e3, setup=70.0), "backend": "gpu"}]
    (bb,) = project("paper", {"ball_balance": c + warp})["packs"]
    # Warp's K = 64 is the fastest entry: two packs of 53, between Warp's 64 and 128 only.
    assert (bb["backend"], bb["packs"], bb["pack_size"]) == ("gpu", 2, 53)
    assert bb["seconds"] == pytest.approx(2 * (60.0 + 10_000 * 30.0 / 1e3))
    (bb,) = project("paper", {"ball_balance": c})["packs"]
    assert bb["backend"] == "cpu" and bb["packs"] == 1


@pytest.mark.parametrize("backend", ["cpu,cuda", ",", "warp"])
def test_bench_sweep_refuses_an_unknown_engine_before_any_work(backend):
    result = CliRunner().invoke(app, ["bench", "sweep", "--backend", backend, "--packs", "1"])
    assert result.exit_code == 2, result.output
    assert "--backend" in result.output and "not cpu or gpu" in result.output
    assert "Traceback" not in result.output


@pytest.mark.parametrize("command", [["sweep", "--packs", "1"], ["learner", "--jobs", "2"]])
@pytest.mark.parametrize("graphs, says", [("on", "needs a CUDA device"),
                                          ("off,maybe", "not on or off"), (",", "not on or off")])
def test_the_benches_refuse_a_graph_setting_they_cannot_run_before_any_work(command, graphs,
                                                                            says):
    result = CliRunner().invoke(app, ["bench", *command, "--graphs", graphs])
    assert result.exit_code == 2, result.output
    assert "--graphs" in result.output and says in result.output
    assert "Traceback" not in result.output


def test_graph_list_reads_on_and_off():
    assert graph_list("on,off", "cuda") == [True, False]
    assert graph_list("off", "cpu") == [False]
    assert graph_list("off,off", "cpu") == [False]


def test_projection_takes_the_faster_graph_setting_of_each_pack():
    """Packs timed with the update as a CUDA graph and kernel by kernel: each K's faster one
    is projected, and the projection says which it was."""
    base = {"jobs": 53, "at_once": 1, "backend": "gpu", "setup_s": 10.0, "gate_step": 0,
            "pre_gate_ms_per_step": 0.0, "precision": "tf32", "learner_trained": True}
    slow = {**base, "cuda_graphs": False, "steady_ms_per_step": 40.0,
            "steady_robot_steps_per_s": 53 * 100 / 0.040}
    fast = {**base, "cuda_graphs": True, "steady_ms_per_step": 25.0,
            "steady_robot_steps_per_s": 53 * 100 / 0.025}
    (bb,) = project("paper", {"ball_balance": [slow, fast]})["packs"]
    assert bb["cuda_graphs"] is True
    assert bb["seconds"] == pytest.approx(bb["packs"] * (10.0 + 10_000 * 25.0 / 1e3))


def _short_specs(tmp_path, steps: int, batch: int) -> list[dict]:
    """Two quick ball_balance jobs (random allocation: its humans are busy from the first
    step) with a short pretraining and the learner batch `batch`."""
    from pipeline.bench.sweep import config_specs

    specs = [s for s in config_specs("quick_ball_balance", "ball_balance", steps, tmp_path,
                                     "cpu", "cpu", 1) if s["policy"] == "random"][:2]
    short = {"pretrain_steps": 5, "critic_pretrain_steps": 5, "pretrain_pairs": 64,
             "batch": batch}
    return [{**s, "overrides": {**(s.get("overrides") or {}), "learner": short}}
            for s in specs]


def test_steady_window_starts_where_the_pack_first_trains(tmp_path, monkeypatch):
    """The bench's gate step is the first step on which the pack's learner trained (as its
    `update` reported it), the steady window the steps from there on."""
    from pipeline.bench.sweep import measure_pack
    from workers.pack_learner import PackedLearner

    seen: list[int] = []
    update = PackedLearner.update

    def spy(self):
        trains = update(self)
        seen.append(int(trains.sum()))
        return trains

    monkeypatch.setattr(PackedLearner, "update", spy)
    entry = measure_pack(_short_specs(tmp_path, 12, batch=16))
    first = next(t for t, n in enumerate(seen) if n)
    assert 0 < first < 12 and entry["gate_step"] == first and entry["learner_trained"]
    assert entry["trained_jobs_last"] == seen[-1] >= 1
    assert entry["trained_jobs_mean"] == pytest.approx(sum(seen[first:]) / (12 - first))
    assert entry["steady_robot_steps_per_s"] == pytest.approx(
        2 * entry["robots"] / (entry["steady_ms_per_step"] / 1e3))
    assert entry["share"]["learning"] > 0 and entry["pre_gate_ms_per_step"] > 0


def test_a_bench_without_training_says_its_learning_is_not_measured(tmp_path):
    from pipeline.bench.sweep import measure_pack

    entry = measure_pack(_short_specs(tmp_path, 6, batch=512))
    assert not entry["learner_trained"] and entry["gate_step"] is None
    assert entry["trained_jobs_last"] == 0 and entry["share"]["learning"] < 0.05
    proj = project("paper", {"ball_balance": [{**entry, "jobs": 53}]})
    (bb,) = proj["packs"]
    assert not bb["learner_trained"] and bb["gate_step"] == 0


def test_an_open_gate_bench_trains_every_job_from_the_first_step(tmp_path):
    """With `bench_open_gate` (bench sweep --open-gate) the same jobs that never train in
    6 steps at batch 512 train from step 0, all of them, and the entry says so."""
    from pipeline.bench.sweep import measure_pack

    specs = [{**s, "bench_open_gate": True} for s in _short_specs(tmp_path, 6, batch=512)]
    entry = measure_pack(specs)
    assert entry["open_gate"] and entry["learner_trained"] and entry["gate_step"] == 0
    assert entry["trained_jobs_mean"] == entry["trained_jobs_last"] == 2
    assert entry["pre_gate_ms_per_step"] == 0.0 and entry["share"]["learning"] > 0.05


def test_projection_times_the_steps_before_the_gate_apart():
    measured = {"humanoid": [{**_pack(45, 70.0, 120e3, setup=30.0), "gate_step": 103,
                              "pre_gate_ms_per_step": 25.0, "at_once": 2}]}
    (hu,) = project("paper", measured)["packs"]
    assert (hu["packs"], hu["pack_size"], hu["gate_step"]) == (2, 45, 103)
    assert hu["seconds"] == pytest.approx(30.0 + (103 * 25.0 + (10_000 - 103) * 70.0) / 1e3)


def test_projection_splits_packs_that_would_not_fit_a_whole_run_in_memory():
    """Four humanoid packs of 23 fit a 150-step bench, but over 10,000 steps a job's rings
    hold every transition: on a card with room for 12 jobs in a quarter, 8 packs of 11-12
    run in two rounds of four."""
    from pathlib import Path

    from pipeline.config import expand, load_config
    from pipeline.run import packing

    need = max(packing.job_device_bytes(j.spec(Path("jobs") / j.job_id, "", 1))
               for j in expand(load_config("paper")) if j.task == "humanoid")
    free = int(4 * 12.5 * need / packing.GPU_MEMORY_SHARE)  # 12 jobs in a quarter
    entry = {**_pack(23, 63.7, 148e3, setup=27.0), "at_once": 4}
    (hu,) = project("paper", {"humanoid": [entry]}, gpu_free_bytes=free)["packs"]
    assert hu["memory_pack_limit"] == 12
    assert (hu["packs"], hu["pack_size"], hu["at_once"]) == (8, 12, 4)
    assert hu["seconds"] == pytest.approx(2 * (27.0 + 10_000 * 63.7 / 1e3))
    # Room for every job: the bench's packs stand.
    (hu,) = project("paper", {"humanoid": [entry]}, gpu_free_bytes=100 * free)["packs"]
    assert (hu["packs"], hu["pack_size"]) == (4, 23)
    assert hu["seconds"] == pytest.approx(27.0 + 10_000 * 63.7 / 1e3)


def test_packs_auto_are_the_packs_the_sweep_plans(tmp_path):
    """`--packs auto`: per task the largest pack --pack auto cuts its jobs into for the
    card's memory, as many at once as it runs (MuJoCo Warp: four), the same numbers as the
    dry run's plan."""
    from pipeline.bench.sweep import config_specs, planned_packs
    from pipeline.run import packing

    gib = 79 * 2**30
    for task, jobs in (("humanoid", 90), ("ball_balance", 105)):
        specs = config_specs("paper_gpu", task, 10, tmp_path / task, "gpu", "cuda", 4)
        specs = [{**s, "steps": 10_000} for s in specs]  # a whole run's memory
        fits = packing.auto_pack_size(specs, gib // 4)
        packs = math.ceil(math.ceil(jobs / fits) / 4) * 4
        assert planned_packs(specs, gib) == (math.ceil(jobs / packs), 4)
    assert planned_packs(specs, 10**15)[1] == 4  # one round: still four at once


@pytest.mark.parametrize("argv", [["--packs", "auto"],
                                  ["--packs", "auto", "--device", "cuda", "--at-once", "2"]])
def test_bench_sweep_packs_auto_needs_cuda_and_its_own_at_once(argv):
    result = CliRunner().invoke(app, ["bench", "sweep", *argv])
    assert result.exit_code == 2, result.output
    assert "--device cuda" in result.output and "Traceback" not in result.output


def test_bench_sweep_packs_auto_without_a_gpu_says_so_before_any_work():
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA GPU")
    result = CliRunner().invoke(app, ["bench", "sweep", "--packs", "auto", "--device", "cuda"])
    assert result.exit_code == 2, result.output
    assert "no CUDA GPU" in result.output and "Traceback" not in result.output


def test_the_projection_from_bench_files_merges_their_packs(tmp_path):
    """`python3 -m pipeline.bench.project_files CONFIG FILE...` (the GPU scripts' last step):
    every file's packs of a task count together, the first file's free GPU memory sizes
    them; no file leaves every task unmeasured."""
    import json
    import subprocess
    import sys

    from pipeline.bench.project_files import project_files

    bb = {"by_task": {"ball_balance": {"packs": [_pack(32, 40.0, 80e3, setup=5.0)]}},
          "gpu_free_bytes": None}
    more = {"by_task": {"ball_balance": {"packs": [_pack(128, 100.0, 128e3, setup=12.0)]},
                        "humanoid": {"packs": [_pack(16, 80.0, 20e3, setup=7.0)]}}}
    files = [tmp_path / "a.json", tmp_path / "b.json"]
    for f, r in zip(files, (bb, more), strict=True):
        f.write_text(json.dumps(r))
    expected = project("paper", {"ball_balance": bb["by_task"]["ball_balance"]["packs"]
                                 + more["by_task"]["ball_balance"]["packs"],
                                 "humanoid": more["by_task"]["humanoid"]["packs"]})
    assert project_files("paper", files) == expected
    printed = subprocess.run([sys.executable, "-m", "pipeline.bench.project_files", "paper",
                              *map(str, files)], capture_output=True, text=True, check=True)
    assert json.loads(printed.stdout) == json.loads(json.dumps(expected))
    assert project_files("paper", [])["unmeasured_tasks"] == {
        "ball_balance": 105, "humanoid": 90, "anymal": 90, "allegro_hand": 105}

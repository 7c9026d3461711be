"""`fleetpipe bench sweep`: robot-steps per second of packed jobs against independent jobs.

For each task asked for and each pack size K: one pack (`workers.pack.run_pack`) of the
first K jobs of the sweep config's jobs of that task (their own networks, policies, seeds
and settings; steps cut to `--steps`, in a temporary folder), timed by the pack's own
per-part timer. Reported: robot-steps/s over all steps (learning included) and over the
steps from the first one on which a job's learner trained (the learner gate,
rules.md#learner-gate; `steady`: what most of a 10,000-step job runs at; the steps before
it are timed apart), the setup time (models, expert, demonstrations,
batched pretraining), the share of time per part, and the GPU memory the pack held. In the
same run, per task, the baseline: `--processes` P independent `run_job` processes at once
(each one thread, physics and learner on the CPU, as `fleetpipe sweep --cpus-per-job 1`
runs them), robot-steps/s over the window in which all of their fleet loops ran.

With `--at-once M`, M packs of K jobs run at the same time on the one GPU, each in its own
process with 1/M of the threads (as `fleetpipe sweep --pack auto` places them): the entry's
rate is theirs together, its time per step the slowest pack's.

Projection: each measured task's jobs of the config in packs of that task's best K (fewer
where the task has fewer jobs), M at a time for the best entry's M (the pack count rounded
up to a multiple of M): per round, setup + the bench's gate step x its time per step
before the gate + the remaining steps x the steady per-step time of that pack size
(interpolated between that task's measured sizes with the same M; below the smallest,
its time), summed. On a GPU no pack holds more jobs than fit in 1/M of the card's free
memory over a whole run (`pipeline.run.packing.auto_pack_size`, as `sweep --pack auto`
plans them): more packs then run in more rounds. A task
with no measurement is not projected (its tasks' physics and networks differ too much for
another task's rate to stand in): the projection lists it with its job count. Per K the
fastest allocation setting counts; `--precision` values (the jobs' precision setting,
timed side by side) are projected one by one (`projection_by_precision`), or, with
`--fastest-precision`, each K's fastest of them is taken too.
"""

from __future__ import annotations

import itertools
import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Any

from pipeline.bench.options import OptionError
from pipeline.run.gpu_sharing import GpuSharing

ENGINES = {"cpu": "MuJoCo C", "gpu": "MuJoCo Warp"}  # the `backend` setting's physics
# How long packs at once wait at their start line for the slowest one's setup (seconds; an
# allegro_hand pack's setup, Warp's compile included, took 134 s on an H100, 2026-12-25).
START_LINE_TIMEOUT_S = 900.0

# A pack whose cores other processes kept busier than this share of the time (`other_cpu`)
# is flagged: a pack's threads wait for their slowest one, so every part slows down.
BUSY_SHARE = 0.05


def _busy_cpu_s() -> float | None:
    """CPU seconds all processes have spent busy since boot (/proc/stat; None elsewhere)."""
    try:
        with open("/proc/stat") as f:
            ticks = [int(v) for v in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")  # less idle, iowait


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def config_specs(config: str, task: str, steps: int, out: Path, backend: str, device: str,
                 threads: int, precision: str | None = None) -> list[dict[str, Any]]:
    """The config's job specs of `task`, steps cut to `steps`, outputs under `out`, with
    the precision setting `precision` (None: the config's)."""
    from pipeline.config import expand, load_config
    from tasks.paths import data_dir

    jobs = [j for j in expand(load_config(config)) if j.task == task]
    if not jobs:
        raise ValueError(f"config {config!r} has no job of task {task!r}")
    specs = []
    for job in jobs:
        spec = job.spec(out / job.job_id, str(data_dir()), threads)
        spec.update(steps=steps, backend=backend, device=device, progress=False)
        if precision is not None:
            spec["precision"] = precision
        specs.append(spec)
    return specs


def measure_pack(specs: list[dict[str, Any]], allocation_workers: int = 0,
                 start_line: Any = None) -> dict[str, Any]:
    """Run one pack and time it (robot-steps/s overall and after the gate, parts), its
    allocation on `allocation_workers` processes (0: the pack's own); `start_line`: a
    barrier the pack waits at between its setup and its first step (packs at once)."""
    import torch

    from workers.pack import run_pack

    steps, n = specs[0]["steps"], specs[0]["n_robots"]
    # The learner gate (rules.md#learner-gate) opens when a job's humans have given more
    # than `batch` samples: at about batch / H steps for jobs whose humans are busy, much
    # later (or never) for jobs that ask for help rarely. The pack's update costs nearly
    # the same for any number of training jobs (its host work and launches dominate,
    # docs/benchmarks.md), so the steady window starts at the first step on which any job
    # trained; the steps before it are timed apart (`pre_gate_ms_per_step`).
    marks: dict[str, Any] = {"trained": []}
    before: dict[str, float] = {}

    def on_step(t: int, totals: dict[str, float], trained: int) -> None:
        if trained and "gate" not in marks:
            marks["gate"], marks["at_gate"] = t, dict(before)
        if "gate" in marks:
            marks["trained"].append(trained)
        if t == steps // 2 - 1:
            marks["half"] = dict(totals)
        before.clear()
        before.update(totals)

    cuda = torch.cuda.is_available() and str(specs[0].get("device", "cpu")).startswith("cuda")
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    def on_ready() -> None:
        if start_line is not None:
            start_line.wait()
        marks["steps_started_at"] = time.time()

    busy_before, own_before = _busy_cpu_s(), _own_cpu_s()
    started = time.perf_counter()
    results = run_pack(specs, on_step=on_step, allocation_workers=allocation_workers,
                       on_ready=on_ready)
    wall = time.perf_counter() - started
    busy_after, own_after = _busy_cpu_s(), _own_cpu_s()
    other_cpu = (None if busy_before is None or busy_after is None else
                 max(0.0, (busy_after - busy_before) - (own_after - own_before))
                 / (wall * len(os.sched_getaffinity(0))))
    failed = [r for r in results if not r["ok"]]
    if failed:
        raise RuntimeError(f"{len(failed)} job(s) of the pack failed; first:\n"
                           f"{failed[0]['traceback']}")
    timing = results[0]["summary"]["timing_s"]
    setup = results[0]["summary"]["setup_s"] + timing.get("setup", 0.0)
    loop = {k: v for k, v in timing.items() if k != "setup"}
    loop_s = sum(loop.values())
    # No job trained in the bench's steps: the steady window is the second half, and the
    # entry says that its learning is not measured (`learner_trained`).
    trained = "gate" in marks
    gate = marks["gate"] if trained else steps // 2
    at_gate = {k: v for k, v in marks.get("at_gate" if trained else "half", {}).items()
               if k != "setup"}
    steady = {k: loop[k] - at_gate.get(k, 0.0) for k in loop}
    steady_s = sum(steady.values())
    pre_s = sum(at_gate.values())
    k = len(specs)
    return {
        "jobs": k, "allocation_workers": allocation_workers, "robots": n, "steps": steps,
        # what the learner computed in (the setting resolved on the device), and the setting
        "precision": results[0]["summary"]["precision"],
        "precision_setting": specs[0].get("precision"),
        # every job trained from the first step (`bench sweep --open-gate`)
        "open_gate": bool(specs[0].get("bench_open_gate")),
        # whether the forward and the update were replayed as CUDA graphs
        # (workers/update_graph.py)
        "cuda_graphs": bool(results[0]["summary"]["learner_config"].get("cuda_graphs")),
        # the first step on which a job's learner trained (None: none did)
        "gate_step": gate if trained else None, "learner_trained": trained,
        "trained_jobs_mean": (sum(marks["trained"]) / len(marks["trained"])
                              if marks["trained"] else 0.0),
        "trained_jobs_last": marks["trained"][-1] if marks["trained"] else 0,
        "robot_steps_per_s": k * n * steps / loop_s,
        "steady_robot_steps_per_s": k * n * (steps - gate) / steady_s,
        "steady_ms_per_step": 1e3 * steady_s / (steps - gate),
        "pre_gate_ms_per_step": 1e3 * pre_s / gate if gate else 0.0,
        "setup_s": setup, "wall_s": wall,
        # when the first step started (Unix time, s): packs at once start theirs together
        "steps_started_at": marks["steps_started_at"],
        "share": {part: v / steady_s for part, v in steady.items()},
        "gpu_peak_gib": torch.cuda.max_memory_allocated() / 2**30 if cuda else None,
        # the share of the machine's CPU time other processes used while the pack ran
        "other_cpu": other_cpu,
    }


def _measure_pack_in_child(conn, specs: list[dict[str, Any]], allocation_workers: int,
                           start_line: Any = None) -> None:
    """A child process's pack: its `measure_pack` entry, or its traceback, sent on `conn`."""
    try:
        conn.send(("ok", measure_pack(specs, allocation_workers, start_line)))
    except BaseException:  # noqa: BLE001 - the parent raises it with the child's traceback
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


def measure_packs_at_once(spec_lists: list[list[dict[str, Any]]],
                          allocation_workers: int = 0) -> dict[str, Any]:
    """Run len(spec_lists) packs at the same time, each in its own process, and combine
    them: robot-steps/s summed, per-step and setup times the slowest pack's, the parts'
    shares and GPU memory of the packs (`packs`: each one's `measure_pack` entry). The packs
    wait for each other between their setup and their first step (a start line), so that
    their steps run together however long each one's setup took."""
    from multiprocessing.connection import wait

    # Plain processes, not a Pool: a Pool's workers are daemonic and may not fork, and a
    # pack with allocation workers forks them.
    context = multiprocessing.get_context("spawn")
    start_line = context.Barrier(len(spec_lists), timeout=START_LINE_TIMEOUT_S)
    children = []
    for specs in spec_lists:
        mine, theirs = context.Pipe(duplex=False)
        child = context.Process(target=_measure_pack_in_child,
                                args=(theirs, specs, allocation_workers, start_line))
        child.start()
        theirs.close()
        children.append((child, mine))
    results: dict[int, Any] = {}
    waiting = {conn: i for i, (_, conn) in enumerate(children)}
    while waiting:
        for conn in wait(list(waiting)):
            i = waiting.pop(conn)
            try:
                status, value = conn.recv()
            except EOFError:
                status, value = "error", "the process died without a result"
            child = children[i][0]
            child.join()
            if status == "error":
                start_line.abort()  # the others may be waiting for it at the start line
                for other, _ in children:
                    other.kill()
                raise RuntimeError(f"a pack run at once failed (exit code {child.exitcode}):"
                                   f"\n{value}")
            results[i] = value
    packs = [results[i] for i in range(len(children))]
    slowest = max(packs, key=lambda r: r["steady_ms_per_step"])
    peaks = [r["gpu_peak_gib"] for r in packs]
    return {
        **slowest,
        "jobs": max(r["jobs"] for r in packs), "at_once": len(packs),
        "robot_steps_per_s": sum(r["robot_steps_per_s"] for r in packs),
        "steady_robot_steps_per_s": sum(r["steady_robot_steps_per_s"] for r in packs),
        "setup_s": max(r["setup_s"] for r in packs), "wall_s": max(r["wall_s"] for r in packs),
        "gpu_peak_gib": None if None in peaks else sum(peaks),
        "packs": packs,
    }


def _baseline_job(spec: dict[str, Any]) -> tuple[float, float, float]:
    from workers.fleet import run_job

    start = time.time()
    summary = run_job(spec)
    setup = summary["setup_s"] + summary["timing_s"].get("setup", 0.0)
    return start + setup, start + summary["wall_time_s"], summary["wall_time_s"]


def measure_processes(specs: list[dict[str, Any]]) -> dict[str, Any]:
    """P independent single-job processes at once; robot-steps/s over the window from the
    first loop start to the last loop end."""
    context = multiprocessing.get_context("spawn")
    started = time.perf_counter()
    with context.Pool(len(specs)) as pool:
        windows = pool.map(_baseline_job, specs)
    wall = time.perf_counter() - started
    first, last = min(w[0] for w in windows), max(w[1] for w in windows)
    n, steps = specs[0]["n_robots"], specs[0]["steps"]
    return {"processes": len(specs), "robot_steps_per_s": len(specs) * n * steps / (last - first),
            "wall_s": wall, "job_wall_s_median": sorted(w[2] for w in windows)[len(windows) // 2]}


def raw_physics(task: str, worlds: int, steps: int, backend: str, threads: int) -> float:
    from pipeline.bench.fleet import raw_physics_rate

    return raw_physics_rate(task, worlds, steps, backend=backend, threads=threads)


def project(config: str, measured: dict[str, list[dict[str, Any]]],
            precision: str | None = None, gpu_free_bytes: int | None = None) -> dict[str, Any]:
    """Wall time of the config's jobs of the measured tasks, each task in packs of its best
    measured K, M at once for that entry's M (`at_once`, default 1), on that entry's physics
    engine (`backend`); `measured` maps a task to its pack entries (`measure_pack`,
    `measure_packs_at_once`). Per K, M and engine the fastest entry counts (of its
    allocation settings, precisions and graph settings); `precision`: only the entries of
    that precision.
    `gpu_free_bytes`: the card's free memory; then no pack holds more jobs than fit in 1/M
    of it over a whole run (`packing.auto_pack_size`, as `sweep --pack auto` sizes them:
    a short bench's rings hold a fraction of a full run's transitions, so its K may not fit
    for 10,000 steps), and the extra packs run in more rounds."""
    from pipeline.config import expand, load_config
    from pipeline.run.packing import auto_pack_size, pack_count

    jobs = expand(load_config(config))
    counts = Counter(j.task for j in jobs)
    packs, total = [], 0.0
    for task, entries in measured.items():
        if precision is not None:
            entries = [r for r in entries if r.get("precision") == precision]
        if task not in counts or not entries:
            continue
        # per (K, M, engine), its fastest setting
        fastest: dict[tuple[int, int, str | None], dict[str, Any]] = {}
        for r in entries:
            key = (r["jobs"], r.get("at_once", 1), r.get("backend"))
            if key not in fastest or r["steady_ms_per_step"] < fastest[key]["steady_ms_per_step"]:
                fastest[key] = r
        best = max(fastest.values(), key=lambda r: r["steady_robot_steps_per_s"])
        at_once, engine = best.get("at_once", 1), best.get("backend")
        sizes = sorted((r for (_, m, b), r in fastest.items() if m == at_once and b == engine),
                       key=lambda r: r["jobs"])
        fits = None
        if gpu_free_bytes:
            fits = auto_pack_size([j.spec(Path("jobs") / j.job_id, "", 1) for j in jobs
                                   if j.task == task], int(gpu_free_bytes / at_once))
        n_packs = pack_count(counts[task], min(best["jobs"], fits or best["jobs"]), at_once)
        size = math.ceil(counts[task] / n_packs)  # equal packs: the last one is not a straggler
        steps = max(j.settings["steps"] for j in jobs if j.task == task)
        nearest = min(sizes, key=lambda r: abs(r["jobs"] - size))
        setup = nearest["setup_s"]
        # Before the learner gate the steps cost what they cost in the bench before it; a
        # bench in which no job trained leaves learning out (`learner_trained`).
        gate = min(nearest.get("gate_step") or 0, steps)
        steady_ms = _per_step_ms(sizes, size)
        pre_ms = nearest.get("pre_gate_ms_per_step", steady_ms)
        rounds = math.ceil(n_packs / at_once)
        seconds = rounds * (setup + (gate * pre_ms + (steps - gate) * steady_ms) / 1e3)
        total += seconds
        packs.append({"task": task, "jobs": counts[task], "packs": n_packs, "pack_size": size,
                      "at_once": at_once, "backend": engine, "best_pack": best["jobs"],
                      "allocation_workers": best.get("allocation_workers", 0),
                      "precision": best.get("precision"), "steps": steps,
                      "cuda_graphs": best.get("cuda_graphs"),
                      "gate_step": gate, "memory_pack_limit": fits,
                      "learner_trained": nearest.get("learner_trained", True),
                      "seconds": seconds})
    projected = {p["task"] for p in packs}
    return {"jobs_total": len(jobs), "jobs_projected": sum(p["jobs"] for p in packs),
            "packs": packs, "wall_s": total,
            "unmeasured_tasks": {t: c for t, c in sorted(counts.items()) if t not in projected}}


def projections(config: str, measured: dict[str, list[dict[str, Any]]],
                fastest_precision: bool = False,
                gpu_free_bytes: int | None = None) -> dict[str, Any]:
    """`{"projection": ...}` over all entries where they hold one precision or
    `fastest_precision` says so (each K's fastest precision counts), else
    `{"projection_by_precision": {precision: ...}}`, each precision on its own."""
    found = list(dict.fromkeys(r.get("precision") for entries in measured.values()
                               for r in entries))
    if fastest_precision or len(found) <= 1:
        return {"projection": project(config, measured, gpu_free_bytes=gpu_free_bytes)}
    return {"projection_by_precision": {p: project(config, measured, p, gpu_free_bytes)
                                        for p in found}}


def _per_step_ms(sizes: list[dict[str, Any]], k: int) -> float:
    """Steady ms per step of a pack of k jobs, linear between the measured sizes around k
    (`sizes` sorted by K); beyond the largest measured size, its time per job scaled to k;
    below the smallest, the smallest's time: a smaller pack's step is not faster in
    proportion (on an H100, ball_balance packs of 53, 27 and 14 jobs took 48.7, 40.5 and
    39.9 ms a step, docs/benchmarks.md), so this is an upper estimate."""
    below = [r for r in sizes if r["jobs"] <= k]
    above = [r for r in sizes if r["jobs"] >= k] or sizes[-1:]
    if not below:
        return sizes[0]["steady_ms_per_step"]
    lo, hi = below[-1], above[0]
    if hi["jobs"] == lo["jobs"]:
        return lo["steady_ms_per_step"] * k / lo["jobs"]
    w = (k - lo["jobs"]) / (hi["jobs"] - lo["jobs"])
    return lo["steady_ms_per_step"] * (1 - w) + hi["steady_ms_per_step"] * w


def planned_packs(specs: list[dict[str, Any]], free_bytes: int) -> tuple[int, int]:
    """(K, M): the largest pack `sweep --pack auto` cuts these jobs (one task's, one engine's,
    with their whole runs' steps) into on a GPU with `free_bytes` free, and how many such
    packs it runs at once."""
    from pipeline.run.packing import auto_pack_size, auto_packs_per_gpu, pack_count

    at_once = auto_packs_per_gpu(specs)
    count = pack_count(len(specs), auto_pack_size(specs, int(free_bytes / at_once)), at_once)
    return math.ceil(len(specs) / count), min(at_once, count)


def run(config: str, tasks: list[str], packs: list[int] | str, steps: int, backend: str,
        device: str, threads: int | None, processes: int, process_steps: int | None,
        physics_worlds: list[int], json_out: bool,
        out_json: Path | None = None,
        allocation_workers: list[int] | None = None, precisions: list[str] | None = None,
        fastest_precision: bool = False, at_once: list[int] | None = None,
        graphs: list[bool] | None = None, open_gate: bool = False,
        gpu_sharing: str = "auto") -> dict[str, Any]:
    """Measure each task in turn (baseline, packs, raw physics), rewriting `out_json` after
    every measurement so that a run cut short keeps what it measured; `backend`: one engine
    or several, comma-separated, timed side by side (each pack entry names its engine);
    `at_once`: the numbers of packs timed running together (default [1]); `packs` "auto":
    per task and engine the packs `sweep --pack auto` plans on this GPU (`planned_packs`),
    as many at once as it runs them; `graphs`: the packs' forward and update as CUDA graphs
    (True) or kernel by kernel (False), each timed side by side (default: the jobs' setting);
    `open_gate`: every job trains from the first step (the job setting `bench_open_gate`),
    so that the packs step at a whole run's training load (a short bench's first steps
    have few jobs past the learner gate, and on one GPU each training job's update also
    slows the other packs' MuJoCo Warp physics: docs/benchmarks.md, 2026-12-25);
    `gpu_sharing`: packs at once on the GPU in turns or under CUDA's Multi-Process Service
    (started before this process touches CUDA, so that it and every pack are its clients),
    or "auto" (MPS on a CUDA device that runs no other process; pipeline/run/gpu_sharing.py),
    recorded as the result's `gpu_sharing`."""
    with GpuSharing(gpu_sharing, cuda_work=device.startswith("cuda")) as sharing:
        if sharing.declined:
            print(f"warning: packs on one GPU take turns on it: {sharing.why}", file=sys.stderr,
                  flush=True)
        import platform

        import torch

        from pipeline.config import expand, load_config

        threads = threads or len(os.sched_getaffinity(0))
        engines = backend.split(",")
        card = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
        # what `sweep --pack auto` sizes packs by (the projection's memory limit)
        free = (int(torch.cuda.mem_get_info()[0]) if card and device.startswith("cuda")
                else None)
        result: dict[str, Any] = {
            "config": config, "tasks": tasks, "backend": backend, "device": device,
            "steps": steps, "threads": threads, "cpus": len(os.sched_getaffinity(0)),
            "allocation_workers": list(allocation_workers or [0]),
            "precisions": list(precisions or []), "fastest_precision": fastest_precision,
            "graphs": list(graphs or []), "open_gate": open_gate,
            "at_once": list(at_once or [1]), "pack_sizes": packs,
            "card": card, "gpu_free_bytes": free, "host": platform.node(),
            "torch": torch.__version__, "gpu_sharing": sharing.record(), "by_task": {},
        }

        def save() -> None:
            if out_json is not None:
                out_json.write_text(json.dumps(result, indent=1))

        for task in tasks:
            entry: dict[str, Any] = {"packs": [], "physics": []}
            result["by_task"][task] = entry
            with tempfile.TemporaryDirectory() as tmp:
                if processes:
                    specs = config_specs(config, task, process_steps or steps,
                                         Path(tmp) / "alone", "cpu", "cpu", 1)
                    specs = (specs * math.ceil(processes / len(specs)))[:processes]
                    specs = [{**s, "out_dir": f"{s['out_dir']}-{i}"} for i, s in enumerate(specs)]
                    entry["baseline"] = measure_processes(specs)
                    save()
                    print(json.dumps({"task": task, "baseline": entry["baseline"]}), flush=True)
                specs_of = {b: config_specs(config, task, steps, Path(tmp) / f"packed-{b}", b,
                                            device, threads) for b in engines}
                if packs == "auto":
                    if free is None:
                        raise OptionError("auto plans the packs for the GPU's memory, and "
                                          "this machine has no CUDA GPU", "--packs")
                    # sized for the jobs' whole runs, not the bench's steps
                    whole = max(j.settings["steps"] for j in expand(load_config(config))
                                if j.task == task)
                    shapes = {b: [planned_packs([{**s, "steps": whole} for s in specs_of[b]],
                                                free)] for b in engines}
                else:
                    shapes = {b: list(itertools.product(packs, at_once or [1])) for b in engines}
                for engine, (k, m), workers, precision, graphed in (
                        (b, shape, w, p, g) for b in engines for shape in shapes[b]
                        for w in allocation_workers or [0] for p in precisions or [None]
                        for g in graphs or [None]):
                    all_specs = specs_of[engine]
                    # M packs of K: the config's jobs in turn, then again from the first
                    specs = (all_specs * math.ceil(m * k / len(all_specs)))[:m * k]
                    specs = [{**s, "job_id": f"{s['job_id']}-{i}",
                              "out_dir": f"{s['out_dir']}-{i}-w{workers}-{precision or 'config'}"
                                         f"-m{m}-g{graphed}",
                              "threads": max(1, threads // m),
                              **({"precision": precision} if precision else {}),
                              **({"cuda_graphs": graphed} if graphed is not None else {}),
                              **({"bench_open_gate": True} if open_gate else {})}
                             for i, s in enumerate(specs)]
                    try:
                        if m == 1:
                            pack = measure_pack(specs, workers)
                        else:
                            pack = measure_packs_at_once(
                                [specs[i * k:(i + 1) * k] for i in range(m)], workers)
                    except Exception as e:  # noqa: BLE001 - e.g. out of GPU memory: keep the rest
                        label = f"{k}" if not workers else f"{k} (allocation on {workers})"
                        label += f", {engine}" if len(engines) > 1 else ""
                        label += f", {precision}" if precision else ""
                        label += f", {m} at once" if m > 1 else ""
                        label += "" if graphed is None else f", graphs {'on' if graphed else 'off'}"
                        entry.setdefault("errors", {})[label] = traceback.format_exc()
                        print(f"{task}: pack of {label} failed: {type(e).__name__}: {e}",
                              flush=True)
                        continue
                    pack["backend"] = engine
                    entry["packs"].append(pack)
                    result.pop("projection", None)
                    result.pop("projection_by_precision", None)
                    result.update(projections(config, {t: e["packs"] for t, e in
                                                       result["by_task"].items()},
                                              fastest_precision, free))
                    save()
                    print(json.dumps({"task": task, "pack": pack}), flush=True)
            for engine, worlds in itertools.product(engines, physics_worlds):
                rate = raw_physics(task, worlds, 200, engine, threads)
                entry["physics"].append({"worlds": worlds, "backend": engine,
                                         "robot_steps_per_s": rate})
                save()
        save()
        if json_out:
            print(json.dumps(result))
            return result
        _print(result)
        return result


def _print(result: dict[str, Any]) -> None:
    from pipeline.bench import print_table

    for task, entry in result["by_task"].items():
        base = entry.get("baseline")
        rows = []
        for r in entry["packs"]:
            ratio = (f"{r['steady_robot_steps_per_s'] / base['robot_steps_per_s']:.2f}x"
                     if base else "-")
            top = sorted(r["share"].items(), key=lambda kv: -kv[1])[:4]
            workers = r.get("allocation_workers", 0)
            m = r.get("at_once", 1)
            rows.append((f"{m} x {r['jobs']}" if m > 1 else str(r["jobs"]),
                         ENGINES.get(r.get("backend"), result["backend"]),
                         str(workers) if workers else "-",
                         str(r.get("precision") or "-")
                         + (" graph" if r.get("cuda_graphs") else ""),
                         f"{r['robot_steps_per_s']:,.0f}",
                         f"{r['steady_robot_steps_per_s']:,.0f}",
                         f"{r['steady_ms_per_step']:.1f}", f"{r['setup_s']:.1f}", ratio,
                         ", ".join(f"{p} {100 * s:.0f}%" for p, s in top),
                         "-" if r["gpu_peak_gib"] is None else f"{r['gpu_peak_gib']:.1f}"))
        notes = []
        if base:
            notes.append(f"baseline: {base['processes']} independent jobs (CPU, one thread "
                         f"each): {base['robot_steps_per_s']:,.0f} robot-steps/s")
        for p in entry["physics"]:
            notes.append(f"raw physics ({p.get('backend', result['backend'])}) at {p['worlds']} worlds: "
                         f"{p['robot_steps_per_s']:,.0f} robot-steps/s")
        for k, error in entry.get("errors", {}).items():
            notes.append(f"pack of {k} failed: {error.strip().splitlines()[-1]}")
        for r in entry["packs"]:
            if r.get("learner_trained") is False:
                notes.append(f"K = {r['jobs']}: no job's learner trained in the {r['steps']} "
                             "steps (the learner gate, rules.md#learner-gate): its steady rate "
                             "has no learning in it; give more --steps")
            elif r.get("gate_step") is not None and "pre_gate_ms_per_step" in r:
                notes.append(f"K = {r['jobs']}: learner gate at step {r['gate_step']} "
                             f"({r['pre_gate_ms_per_step']:.1f} ms a step before it), "
                             f"{r['trained_jobs_mean']:.0f} jobs training a step after it")
        for r in entry["packs"]:  # packs at once or on workers share the cores by design
            if (r.get("other_cpu") or 0.0) > BUSY_SHARE and r.get("at_once", 1) == 1 \
                    and not r.get("allocation_workers"):
                notes.append(f"K = {r['jobs']}: other processes used {100 * r['other_cpu']:.0f}% "
                             "of the machine's CPU time while the pack ran: its rate may be low")
        if any(r.get("cuda_graphs") for r in entry["packs"]):
            notes.append("graph: the step's forward and the update each replayed as one CUDA "
                         "graph (workers/update_graph.py)")
        print_table(f"packed jobs, {task}, {result['device']} learner, "
                    f"{result['card'] or 'no GPU'}, {result['cpus']} CPUs, {result['steps']} steps",
                    ("K", "physics", "alloc. workers", "precision", "robot-steps/s", "steady", "ms/step", "setup s",
                     "vs baseline",
                     "time per part (steady)", "GPU GiB"), rows, notes=notes, min_width=150)
    found = ({None: result["projection"]} if result.get("projection")
             else result.get("projection_by_precision", {}))
    for precision, proj in found.items():
        parts = ", ".join(f"{p['task']} {p['jobs']} jobs in {p['packs']} x {p['pack_size']}"
                          + (f", {p['at_once']} at once" if p.get("at_once", 1) > 1 else "")
                          + (f" on {ENGINES.get(p['backend'], p['backend'])}" if p.get("backend")
                             else "")
                          + (f" ({p['precision']})" if p.get("precision") else "")
                          + (f", at most {p['memory_pack_limit']} a pack by memory"
                             if p.get("memory_pack_limit") and
                             p["memory_pack_limit"] < p["best_pack"] else "")
                          + f": {p['seconds'] / 60:.1f} min"
                          + ("" if p.get("learner_trained", True) else " (learning not measured)")
                          for p in proj["packs"])
        missing = ", ".join(f"{t} ({c} jobs)" for t, c in proj["unmeasured_tasks"].items())
        print(f"projected {result['config']}" + (f" in {precision}" if precision else "")
              + f": {proj['wall_s'] / 60:.1f} min for {proj['jobs_projected']} of "
              f"{proj['jobs_total']} jobs ({parts}); not measured: {missing or 'none'}")

"""Robot-steps per second of a full job next to raw physics, and where the time goes.

A full job = physics + robot policy and signals + allocation + expert + learning + metrics,
timed by `run_job` itself (`summary["timing_s"]`). Raw physics steps the same task with
uniform random actions and no learner. Both run in this process, one after the other.
"""

from __future__ import annotations

import json
import tempfile


def raw_physics_rate(task: str, robots: int, steps: int, backend: str = "cpu",
                     seed: int = 0, threads: int = 1, warmup: int = 20,
                     warp_options: dict | None = None) -> float:
    """Robot-steps per second of the task's backend alone (random actions, auto-resets),
    on `threads` MuJoCo threads (1: as a job runs by default), after `warmup` untimed
    steps (MuJoCo Warp compiles its kernels and captures its graphs on the first ones);
    `warp_options`: MuJoCo Warp execution options (`GpuBackend.set_execution_options`)."""
    from pipeline.bench.physics import random_steps
    from tasks import make_task

    env = make_task(task, robots, seed=seed, backend=backend, nthread=threads)
    if warp_options:
        if backend != "gpu":
            raise ValueError("warp_options are for the gpu backend (MuJoCo Warp)")
        env.backend.set_execution_options(**warp_options)
    env.reset(None)
    return robots * steps / random_steps(env, steps, warmup, seed)["wall_s"]


def run(task: str, robots: int, humans: int, steps: int, policy: str, network: str,
        device: str, json_out: bool, backend: str = "cpu") -> dict:
    """Time one job and raw physics; print a table (or one JSON object) and return it."""
    from workers.fleet import run_job

    with tempfile.TemporaryDirectory() as out:
        summary = run_job({"task": task, "network": network, "policy": policy, "seed": 0,
                           "n_robots": robots, "n_humans": humans, "steps": steps,
                           "device": device, "backend": backend, "out_dir": out,
                           "progress": False})
    timing = summary["timing_s"]
    loop_s = sum(v for k, v in timing.items() if k != "setup")
    physics = raw_physics_rate(task, robots, steps, backend=backend,
                               threads=summary["spec"]["threads"] or 1)
    result = {
        "task": task, "robots": robots, "humans": humans, "steps": steps, "backend": backend,
        "policy": policy, "network": network,
        "job_robot_steps_per_s": robots * steps / loop_s,
        "raw_physics_robot_steps_per_s": physics,
        "setup_s": summary["setup_s"],
        "share": {k: v / loop_s for k, v in timing.items() if k != "setup"},
        "ms_per_step": {k: 1e3 * v / steps for k, v in timing.items() if k != "setup"},
    }
    if json_out:
        print(json.dumps(result))
        return result
    from pipeline.bench import print_table

    print_table(
        f"fleet step, {task}, N={robots}, H={humans}, T={steps}, {policy}, {backend} physics",
        ("part", "ms / step", "share"),
        [(part, f"{result['ms_per_step'][part]:.3f}", f"{100 * share:.1f}%")
         for part, share in sorted(result["share"].items(), key=lambda kv: -kv[1])],
        notes=[f"full job: {result['job_robot_steps_per_s']:,.0f} robot-steps/s; "
               f"raw physics: {physics:,.0f} robot-steps/s "
               f"(ratio {physics / result['job_robot_steps_per_s']:.1f}x); "
               f"setup (model, expert, demos, pretraining) {result['setup_s']:.1f} s"])
    return result

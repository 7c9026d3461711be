"""Robot-steps per second of the CPU backend (physics + task functions, no policy).

    fleetpipe bench physics [--task ball_balance] [--robots 100] [--steps 1000]
        [--engine batch|rollout] [--threads K] [--set timestep=0.01 ...] [--json]

Random actions in the action box, episodes reset as the fleet resets them (done or
violating). Prints robot-steps/s over the timed steps and whether the state stayed
finite, a coarse stability check for physics options.
"""

from __future__ import annotations

import time

import numpy as np


def bench(task: str = "ball_balance", robots: int = 100, steps: int = 1000,
          engine: str = "batch", threads: int | None = None,
          config: dict | None = None, seed: int = 0) -> dict:
    """Time `steps` env steps of `robots` worlds; returns a dict of the measurements."""
    from tasks.base import task_class
    from tasks.env import TaskEnv

    env = TaskEnv(task_class(task)(config), n=robots, seed=seed, nthread=threads,
                  engine=engine)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(env.action_low, env.action_high, size=(steps, robots, env.act_dim))
    violations = 0
    started = time.perf_counter()
    for t in range(steps):
        result = env.step(actions[t])
        violations += int(result.violation.sum())
        ended = result.done | result.violation
        if ended.any():
            env.reset(ended)
    wall = time.perf_counter() - started
    finite = bool(np.isfinite(env.backend.physics().qpos).all())
    return {"task": task, "robots": robots, "steps": steps, "engine": engine,
            "threads": env.backend.nthread, "config": env.task.config,
            "robot_steps_per_s": robots * steps / wall, "wall_s": wall,
            "finite": finite}


def run(task: str, robots: int, steps: int, engine: str, threads: int | None,
        config: dict, json_out: bool) -> dict:
    """`bench` with `config` as task-config overrides ({key: number or string}, parsed by
    the command from its KEY=VALUE options); prints one line (or one JSON object) and
    returns the measurements."""
    import json

    result = bench(task, robots, steps, engine, threads, config)
    if json_out:
        print(json.dumps(result))
    else:
        print(f"{result['task']} N={result['robots']} engine={result['engine']} "
              f"threads={result['threads']}: {result['robot_steps_per_s']:,.0f} robot-steps/s "
              f"(finite={result['finite']})")
    return result

"""Robot-steps per second of a task's backend (physics + task functions, no policy), and
where a step's time goes.

    fleetpipe bench physics [--task ball_balance] [--robots 100] [--steps 1000]
        [--backend cpu|gpu] [--engine batch|rollout] [--threads K] [--warmup W]
        [--reset-worlds R] [--set timestep=0.01 ...] [--json]

Random actions in the action box, episodes reset as the fleet resets them (done or
violating). Prints robot-steps/s over the timed steps, whether the state stayed finite (a
coarse stability check for physics options), and each part's milliseconds a step:
`backend` the backend's step (MuJoCo C's step on the cores; on MuJoCo Warp the control's
copy to the device, the substeps' graph and the wait for it), `pull` (MuJoCo Warp: the
copy of what the task functions read back to the host, after the device is done),
`reset` (the episodes that ended, each reset with its forward), `task` (the task's
functions on the host: controls, reward, violation, success, observation), and `resets`,
the worlds reset a step. Random actions end more episodes than a trained fleet's do.
"""

from __future__ import annotations

import time

import numpy as np


def bench(task: str = "ball_balance", robots: int = 100, steps: int = 1000,
          engine: str = "batch", threads: int | None = None,
          config: dict | None = None, seed: int = 0, backend: str = "cpu",
          warmup: int = 0, reset_worlds: int | None = None) -> dict:
    """Time `steps` env steps of `robots` worlds after `warmup` untimed ones (MuJoCo Warp
    compiles its kernels and captures its graphs on the first); returns a dict of the
    measurements (`ms_per_step`: each part's, module docstring). `reset_worlds`: MuJoCo
    Warp's spare Data size for resets (`GpuBackend.reset_worlds`; 0: every reset's forward
    on all worlds; None: the default)."""
    from tasks.base import task_class
    from tasks.env import TaskEnv

    env = TaskEnv(task_class(task)(config), n=robots, seed=seed, nthread=threads,
                  engine=engine, backend=backend)
    if reset_worlds is not None:
        if backend != "gpu":
            raise ValueError("reset_worlds is MuJoCo Warp's (backend gpu)")
        env.backend.reset_worlds = max(0, min(int(reset_worlds), robots - 1))
    parts = _PartTimer(env)
    run = random_steps(env, steps, warmup, seed, parts)
    totals = parts.totals
    ms = {"backend": totals["backend"] - totals["pull"], "pull": totals["pull"],
          "reset": totals["reset"], "task": totals["step"] - totals["backend"]}
    wall = run["wall_s"]
    finite = bool(np.isfinite(env.backend.physics().qpos).all())
    return {"task": task, "robots": robots, "steps": steps, "backend": backend,
            "engine": engine, "threads": getattr(env.backend, "nthread", None),
            "reset_worlds": getattr(env.backend, "reset_worlds", None),
            "config": env.task.config,
            "robot_steps_per_s": robots * steps / wall, "wall_s": wall,
            "ms_per_step": {k: 1e3 * v / steps for k, v in ms.items()},
            "resets_per_step": run["resets"] / steps, "finite": finite}


def random_steps(env, steps: int, warmup: int = 0, seed: int = 0,
                 parts: _PartTimer | None = None) -> dict:
    """Step `env` with uniform random actions in its action box, `warmup` untimed steps and
    then `steps` timed ones, resetting the worlds whose episode ended (done or violating)
    as the fleet does; `parts`: its "step" and "reset" seconds added up (and zeroed after
    the warm-up). Returns the timed steps' wall_s and resets (worlds)."""
    rng = np.random.default_rng(seed)
    # drawn before the clock starts (float32: half the memory of a large fleet's draws)
    actions = rng.uniform(env.action_low, env.action_high,
                          size=(warmup + steps, env.n, env.act_dim)).astype(np.float32)
    resets = 0
    started = time.perf_counter()
    for t in range(warmup + steps):
        if t == warmup:
            if parts is not None:
                parts.totals = dict.fromkeys(parts.totals, 0.0)
            resets = 0
            started = time.perf_counter()
        t0 = time.perf_counter()
        result = env.step(actions[t])
        if parts is not None:
            parts.totals["step"] += time.perf_counter() - t0
        ended = result.done | result.violation
        if ended.any():
            resets += int(ended.sum())
            t0 = time.perf_counter()
            env.reset(ended)
            if parts is not None:
                parts.totals["reset"] += time.perf_counter() - t0
    return {"wall_s": time.perf_counter() - started, "resets": resets}


class _PartTimer:
    """Seconds in the backend's step and (MuJoCo Warp) the step's host copy, by wrapping the
    env's backend; `totals` also holds the caller's "step" and "reset". On MuJoCo Warp the
    copy waits for the device first, so `pull` is the copy alone and `backend` the rest of
    the backend's step, the device's work with it (a reset's own copy stays the reset's)."""

    def __init__(self, env) -> None:
        self.totals = {"step": 0.0, "reset": 0.0, "backend": 0.0, "pull": 0.0}
        backend = env.backend
        step, in_step = backend.step, [False]

        def timed_step(ctrl, nstep):
            t0 = time.perf_counter()
            in_step[0] = True
            try:
                step(ctrl, nstep)
            finally:
                in_step[0] = False
            self.totals["backend"] += time.perf_counter() - t0

        backend.step = timed_step
        pull = getattr(backend, "_pull", None)
        if pull is not None:
            wp = backend._wp

            def timed_pull():
                if not in_step[0]:
                    pull()
                    return
                wp.synchronize_device(backend.device)
                t0 = time.perf_counter()
                pull()
                self.totals["pull"] += time.perf_counter() - t0

            backend._pull = timed_pull


def run(task: str, robots: int, steps: int, engine: str, threads: int | None,
        config: dict, json_out: bool, backend: str = "cpu", warmup: int = 0,
        reset_worlds: int | None = None) -> dict:
    """`bench` with `config` as task-config overrides ({key: number or string}, parsed by
    the command from its KEY=VALUE options); prints one line (or one JSON object) and
    returns the measurements."""
    import json

    result = bench(task, robots, steps, engine, threads, config, backend=backend,
                   warmup=warmup, reset_worlds=reset_worlds)
    if json_out:
        print(json.dumps(result))
    else:
        parts = ", ".join(f"{k} {v:.2f}" for k, v in result["ms_per_step"].items())
        print(f"{result['task']} N={result['robots']} backend={result['backend']} "
              f"engine={result['engine']} threads={result['threads']}: "
              f"{result['robot_steps_per_s']:,.0f} robot-steps/s (finite={result['finite']}); "
              f"ms a step: {parts}; {result['resets_per_step']:.1f} worlds reset a step")
    return result

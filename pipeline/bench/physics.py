"""Robot-steps per second of a task's backend (physics + task functions, no policy), and
where a step's time goes.

    fleetpipe bench physics [--task ball_balance] [--robots 100] [--steps 1000]
        [--backend cpu|gpu] [--engine batch|rollout] [--threads K] [--warmup W]
        [--reset-worlds R] [--kernels K] [--set timestep=0.01 ...] [--json]

Random actions in the action box, episodes reset as the fleet resets them (done or
violating). Prints robot-steps/s over the timed steps, whether the state stayed finite (a
coarse stability check for physics options), and each part's milliseconds a step:
`backend` the backend's step (MuJoCo C's step on the cores; on MuJoCo Warp the control's
copy to the device, the substeps' graph and the wait for it), `pull` (MuJoCo Warp: the
copy of what the task functions read back to the host, after the device is done),
`reset` (the episodes that ended, each reset with its forward), `task` (the task's
functions on the host: controls, reward, violation, success, observation), and `resets`,
the worlds reset a step. Random actions end more episodes than a trained fleet's do.

`--kernels K` (MuJoCo Warp on CUDA): K steps more with the backend's CUDA graphs off and
every CUDA activity timed on the device (Warp's `timing_begin`/`timing_end`: the launches
one by one, each between two events), by phase (step, reset) and kind, the 20 costliest by
name. Their sum is the device's work a step: against the replayed step's backend, pull
and reset it says whether the step waits on the card's arithmetic or on launches and the
host.
"""

from __future__ import annotations

import re
import time
from contextlib import contextmanager

import numpy as np


def bench(task: str = "ball_balance", robots: int = 100, steps: int = 1000,
          engine: str = "batch", threads: int | None = None,
          config: dict | None = None, seed: int = 0, backend: str = "cpu",
          warmup: int = 0, reset_worlds: int | None = None, kernels: int = 0) -> dict:
    """Time `steps` env steps of `robots` worlds after `warmup` untimed ones (MuJoCo Warp
    compiles its kernels and captures its graphs on the first); returns a dict of the
    measurements (`ms_per_step`: each part's, module docstring). `reset_worlds`: MuJoCo
    Warp's spare Data size for resets (`GpuBackend.reset_worlds`; 0: every reset's forward
    on all worlds; None: the default). `kernels`: then that many steps more with each
    kernel's device time (`kernel_profile`, under "kernels"; MuJoCo Warp on CUDA only)."""
    from tasks.base import task_class
    from tasks.env import TaskEnv

    env = TaskEnv(task_class(task)(config), n=robots, seed=seed, nthread=threads,
                  engine=engine, backend=backend)
    if reset_worlds is not None:
        if backend != "gpu":
            raise ValueError("reset_worlds is MuJoCo Warp's (backend gpu)")
        env.backend.reset_worlds = max(0, min(int(reset_worlds), robots - 1))
    if kernels:
        _cuda_warp(env.backend)  # before any step: a bad device is an error, not lost work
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
            "resets_per_step": run["resets"] / steps, "finite": finite,
            **({"kernels": kernel_profile(env, kernels, seed + 1)} if kernels else {})}


def random_steps(env, steps: int, warmup: int = 0, seed: int = 0,
                 parts: _PartTimer | _KernelTimer | None = None) -> dict:
    """Step `env` with uniform random actions in its action box, `warmup` untimed steps and
    then `steps` timed ones, resetting the worlds whose episode ended (done or violating)
    as the fleet does; `parts`: told where the timed steps begin (`begin_timed()`) and
    around each "step" and "reset" (`phase(name)`). Returns the timed steps' wall_s and
    resets (worlds)."""
    rng = np.random.default_rng(seed)
    # drawn before the clock starts (float32: half the memory of a large fleet's draws)
    actions = rng.uniform(env.action_low, env.action_high,
                          size=(warmup + steps, env.n, env.act_dim)).astype(np.float32)
    phase = parts.phase if parts is not None else _no_phase
    resets = 0
    started = time.perf_counter()
    for t in range(warmup + steps):
        if t == warmup:
            if parts is not None:
                parts.begin_timed()
            resets = 0
            started = time.perf_counter()
        with phase("step"):
            result = env.step(actions[t])
        ended = result.done | result.violation
        if ended.any():
            resets += int(ended.sum())
            with phase("reset"):
                env.reset(ended)
    return {"wall_s": time.perf_counter() - started, "resets": resets}


@contextmanager
def _no_phase(name: str):
    yield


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

    def begin_timed(self) -> None:
        """The timed steps start: what the warm-up added is dropped."""
        self.totals = dict.fromkeys(self.totals, 0.0)

    @contextmanager
    def phase(self, name: str):
        """Add the seconds of the block to `totals[name]`."""
        t0 = time.perf_counter()
        yield
        self.totals[name] += time.perf_counter() - t0


class _KernelTimer:
    """The device time of every CUDA activity (kernel, Warp's built-in kernels, copies,
    memsets) Warp records inside each "step" and "reset" (`warp.timing_begin/_end`: an
    event pair around each launch, so the launches are timed one by one, not replayed)."""

    def __init__(self, wp) -> None:
        self._wp = wp
        self._kinds = {wp.TIMING_KERNEL: "kernel", wp.TIMING_KERNEL_BUILTIN: "builtin",
                       wp.TIMING_MEMCPY: "memcpy", wp.TIMING_MEMSET: "memset",
                       wp.TIMING_GRAPH: "graph"}
        # (phase, kind, name) -> [launches, milliseconds]
        self.tally: dict[tuple[str, str, str], list[float]] = {}

    def begin_timed(self) -> None:
        self.tally = {}

    @contextmanager
    def phase(self, name: str):
        wp = self._wp
        wp.timing_begin(cuda_filter=wp.TIMING_ALL)
        try:
            yield
        finally:
            results = wp.timing_end()
        for r in results:
            entry = self.tally.setdefault(
                (name, self._kinds.get(r.filter, "other"), kernel_name(r.name)), [0, 0.0])
            entry[0] += 1
            entry[1] += r.elapsed


def kernel_name(recorded: str) -> str:
    """A recorded activity's name without Warp's decoration: "forward kernel
    solve_init_3f2a9c01" -> "solve_init" (the 8 hex digits are the kernel's hash, which
    differs between models and options)."""
    name = recorded.removeprefix("forward kernel ").removeprefix("builtin kernel ")
    return re.sub(r"_[0-9a-f]{8}$", "", name)


def kernel_table(tally: dict[tuple[str, str, str], list[float]], steps: int,
                 top: int = 20) -> dict:
    """Per env step: device milliseconds and launches by phase ("step", "reset") and by
    kind, and the `top` activities by milliseconds (name, phase, kind, ms, launches, share
    of all)."""
    total = sum(ms for _, ms in tally.values()) or 1.0
    by_phase: dict[str, dict[str, float]] = {}
    by_kind: dict[str, float] = {}
    for (phase, kind, _), (launches, ms) in tally.items():
        row = by_phase.setdefault(phase, {"ms": 0.0, "launches": 0.0})
        row["ms"] += ms / steps
        row["launches"] += launches / steps
        by_kind[kind] = by_kind.get(kind, 0.0) + ms / steps
    ranked = sorted(tally.items(), key=lambda item: -item[1][1])[:top]
    return {
        "steps": steps,
        "device_ms_per_step": sum(row["ms"] for row in by_phase.values()),
        "by_phase": by_phase, "by_kind_ms_per_step": by_kind,
        "top": [{"name": name, "phase": phase, "kind": kind, "ms_per_step": ms / steps,
                 "launches_per_step": launches / steps, "share": ms / total}
                for (phase, kind, name), (launches, ms) in ranked],
    }


def kernel_profile(env, steps: int, seed: int = 1, top: int = 20) -> dict:
    """`steps` more random-action steps of `env` (MuJoCo Warp on a CUDA device) with the
    backend's CUDA graphs off, so that each kernel's device time is recorded
    (`kernel_table`). The sum is the device's work a step; against the replayed step's
    wall time it says how much of that step the device spends computing. ValueError on
    another backend or device."""
    backend = env.backend
    timer = _KernelTimer(_cuda_warp(backend))
    backend.cuda_graphs = False
    try:
        wall = random_steps(env, steps, 0, seed, timer)["wall_s"]
    finally:
        backend.cuda_graphs = True
    return {**kernel_table(timer.tally, steps, top),
            "timed_ms_per_step": 1e3 * wall / steps}


def _cuda_warp(backend):
    """The Warp module of a MuJoCo Warp backend on a CUDA device; ValueError otherwise."""
    wp = getattr(backend, "_wp", None)
    if wp is None or not wp.get_device(backend.device).is_cuda:
        raise ValueError("kernel times need MuJoCo Warp on a CUDA device")
    return wp


def run(task: str, robots: int, steps: int, engine: str, threads: int | None,
        config: dict, json_out: bool, backend: str = "cpu", warmup: int = 0,
        reset_worlds: int | None = None, kernels: int = 0) -> dict:
    """`bench` with `config` as task-config overrides ({key: number or string}, parsed by
    the command from its KEY=VALUE options); prints one line (or one JSON object) and
    returns the measurements."""
    import json

    result = bench(task, robots, steps, engine, threads, config, backend=backend,
                   warmup=warmup, reset_worlds=reset_worlds, kernels=kernels)
    if json_out:
        print(json.dumps(result))
    else:
        parts = ", ".join(f"{k} {v:.2f}" for k, v in result["ms_per_step"].items())
        print(f"{result['task']} N={result['robots']} backend={result['backend']} "
              f"engine={result['engine']} threads={result['threads']}: "
              f"{result['robot_steps_per_s']:,.0f} robot-steps/s (finite={result['finite']}); "
              f"ms a step: {parts}; {result['resets_per_step']:.1f} worlds reset a step")
        if kernels:
            print(kernel_report(result["kernels"], result["ms_per_step"]))
    return result


def kernel_report(table: dict, timed_ms: dict[str, float]) -> str:
    """`kernel_table`'s result as text, beside the replayed steps' parts (`timed_ms`)."""
    replayed = timed_ms["backend"] + timed_ms["pull"] + timed_ms["reset"]
    phases = ", ".join(f"{p} {row['ms']:.2f} ms in {row['launches']:.0f} launches"
                       for p, row in table["by_phase"].items())
    lines = [f"device time a step, launched one by one over {table['steps']} steps: "
             f"{table['device_ms_per_step']:.2f} ms ({phases}), against "
             f"{replayed:.2f} ms a step of backend, pull and reset replayed from graphs",
             f"{'ms a step':>10} {'launches':>9} {'share':>6}  phase  kind     name"]
    for row in table["top"]:
        lines.append(f"{row['ms_per_step']:10.3f} {row['launches_per_step']:9.1f} "
                     f"{row['share']:6.1%}  {row['phase']:<6} {row['kind']:<8} {row['name']}")
    return "\n".join(lines)

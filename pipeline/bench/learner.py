"""`fleetpipe bench learner`: what the learner costs per fleet step.

Times, on synthetic data of the task's sizes (5000 human pairs, 20,000 critic transitions
with violations and successes):
  - update(): the per-step learning (iters_per_step x (ensemble step + critic step(s))),
  - its parts: one ensemble gradient step, one critics step (safety critic, and the goal
    critic with --goal-critic),
  - act(), risk() and goal_risk() for N robots,
  - the per-step learner cost = update + act + risk (+ goal_risk), and what it adds up to
    over a T-step job,
  - batched-vs-looped: one gradient step of E separate torch.nn MLPs (each its own Adam, the
    same precision through autocast), one after the other, divided by the batched ensemble
    step (best-of-repeat times of both).
Each number is the median over `repeat` timed calls (min beside it, and the median process
CPU time of all threads): the machine is shared, and the median shrugs off the calls another
process interrupts.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence

import numpy as np


def _timed(fn: Callable[[], object], repeat: int, sync: Callable[[], None] = lambda: None,
           warmup: int = 3) -> dict[str, float]:
    """Median and min wall time of fn() in ms, and the median process CPU time (all threads;
    the machine's other load inflates it far less than wall time). `sync` waits for queued
    device work (CUDA)."""
    for _ in range(warmup):
        fn()
    sync()
    wall, cpu = np.empty(repeat), np.empty(repeat)
    for i in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        sync()
        wall[i] = time.perf_counter() - start
        cpu[i] = time.process_time() - start_cpu
    return {"median_ms": float(np.median(wall) * 1e3), "min_ms": float(wall.min() * 1e3),
            "cpu_ms": float(np.median(cpu) * 1e3)}


def _looped_members_step(obs_dim: int, act_dim: int, members: int, hidden: int, batch: int,
                         lr: float, device: str, seed: int,
                         precision: str) -> Callable[[], None]:
    """One BC step of `members` separate nn.Sequential MLPs, looped (the unbatched way), at
    the learner's precision (bfloat16 through torch.autocast; tf32 through the process's
    CUDA matmul switch, which the learner built before it set)."""
    import torch
    from torch import nn

    torch.manual_seed(seed)
    nets = [nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden),
                          nn.ReLU(), nn.Linear(hidden, act_dim)).to(device)
            for _ in range(members)]
    opts = [torch.optim.Adam(net.parameters(), lr=lr) for net in nets]
    gen = torch.Generator(device=device).manual_seed(seed)
    obs = torch.randn(members, batch, obs_dim, generator=gen, device=device)
    act = torch.rand(members, batch, act_dim, generator=gen, device=device) * 2 - 1

    device_type = torch.device(device).type
    low_precision = precision == "bfloat16"

    def step() -> None:
        for e, (net, opt) in enumerate(zip(nets, opts, strict=True)):
            with torch.autocast(device_type, dtype=torch.bfloat16, enabled=low_precision):
                out = net(obs[e])
            loss = (torch.tanh(out.float()) - act[e]).square().mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

    return step


def measure(obs_dim: int = 24, act_dim: int = 3, device: str = "cpu", robots: int = 100,
            repeat: int = 50, steps: int = 10_000, precision: str = "auto",
            goal_critic: bool = False, threads: int | None = None, seed: int = 0) -> dict:
    """Run every timing and return one plain dict (see the module docstring)."""
    import torch

    from workers.learner import Learner, LearnerConfig

    if threads is not None:
        torch.set_num_threads(int(threads))
    config = LearnerConfig(precision=precision)
    rng = np.random.default_rng(seed)
    low, high = -np.ones(act_dim, np.float32), np.ones(act_dim, np.float32)
    learner = Learner(obs_dim, act_dim, low, high, config, device=device, seed=seed,
                      goal_critic=goal_critic)
    expert = rng.normal(size=(obs_dim, act_dim)) / np.sqrt(obs_dim)
    demo_obs = rng.normal(size=(5000, obs_dim)).astype(np.float32)
    learner.pretrain(demo_obs, np.tanh(demo_obs @ expert).astype(np.float32), steps=0)
    k = 20_000
    t_obs = rng.normal(size=(k, obs_dim)).astype(np.float32)
    t_next = (t_obs + 0.1 * rng.normal(size=(k, obs_dim))).astype(np.float32)
    violation = t_next[:, 0] > 1.5
    success = rng.random(k) < 0.01
    learner.add_transitions(t_obs, np.tanh(t_obs @ expert).astype(np.float32), violation,
                            t_next, violation | success | (rng.random(k) < 0.002), success)
    obs = rng.normal(size=(robots, obs_dim)).astype(np.float32)
    actions, _ = learner.act(obs)
    sync = torch.cuda.synchronize if learner.device.type == "cuda" else (lambda: None)

    timings = {
        "update": _timed(learner.update, repeat, sync),
        "ensemble_step": _timed(learner.policy_step, repeat, sync),
        "critics_step": _timed(learner.critics_step, repeat, sync),
        "act": _timed(lambda: learner.act(obs), 4 * repeat),
        "risk": _timed(lambda: learner.risk(obs, actions), 4 * repeat),
    }
    if goal_critic:
        timings["goal_risk"] = _timed(lambda: learner.goal_risk(obs, actions), 4 * repeat)
    looped = _timed(_looped_members_step(obs_dim, act_dim, config.members, config.hidden,
                                         config.batch, config.lr, device, seed,
                                         learner.precision), repeat, sync)
    timings["looped_members_step"] = looped
    signal_keys = ["act", "risk"] + (["goal_risk"] if goal_critic else [])
    per_step = timings["update"]["median_ms"] + sum(timings[k]["median_ms"]
                                                     for k in signal_keys)
    per_step_cpu = timings["update"]["cpu_ms"] + sum(timings[k]["cpu_ms"] for k in signal_keys)
    return {
        "obs_dim": obs_dim, "act_dim": act_dim, "device": device, "robots": robots,
        "precision": learner.precision, "goal_critic": goal_critic,
        "threads": torch.get_num_threads(), "torch": torch.__version__,
        "load_average": os.getloadavg()[0],
        "members": config.members, "batch": config.batch,
        "iters_per_step": config.iters_per_step,
        "timings": timings,
        "ms_per_update": timings["update"]["median_ms"],
        "ms_per_act": timings["act"]["median_ms"],
        "per_step_ms": per_step, "per_step_cpu_ms": per_step_cpu,
        "job_learner_s": per_step * steps / 1e3, "job_steps": steps,
        # Best-of-repeat times: the least disturbed by the machine's other load.
        "batched_vs_looped": looped["min_ms"] / timings["ensemble_step"]["min_ms"],
    }


def run(obs_dim: int, act_dim: int, device: str, robots: int, repeat: int, steps: int,
        precision: str, goal_critic: bool, threads: int | None, json_out: bool) -> dict:
    """Measure, then print a table (or one JSON object); returns the result."""
    result = measure(obs_dim=obs_dim, act_dim=act_dim, device=device, robots=robots,
                     repeat=repeat, steps=steps, precision=precision,
                     goal_critic=goal_critic, threads=threads)
    if json_out:
        print(json.dumps(result))
        return result
    from pipeline.bench import print_table

    print_table(
        f"learner: obs {obs_dim}, act {act_dim}, {device}, {result['precision']}, "
        f"{result['threads']} threads, torch {result['torch']}",
        ("call", "median ms", "min ms", "cpu ms"),
        [(f"{name} (N={robots})" if name in ("act", "risk", "goal_risk") else name,
          f"{t['median_ms']:.3f}", f"{t['min_ms']:.3f}", f"{t['cpu_ms']:.3f}")
         for name, t in result["timings"].items()],
        notes=[f"per fleet step (update + signals): {result['per_step_ms']:.2f} ms "
               f"(CPU {result['per_step_cpu_ms']:.2f} ms); x {steps} steps = "
               f"{result['job_learner_s']:.0f} s",
               f"batched vs looped members: {result['batched_vs_looped']:.2f}x faster; "
               f"load average {result['load_average']:.1f}"])
    return result


# Operators that only make a view, allocate or read metadata: no kernel on a GPU.
NO_KERNEL_OPS = frozenset(f"aten::{name}" for name in (
    "view", "_unsafe_view", "_reshape_alias", "reshape", "view_as", "unsqueeze", "squeeze",
    "expand", "expand_as", "select", "slice", "narrow", "split", "split_with_sizes",
    "unbind", "transpose", "t", "permute", "as_strided", "alias", "detach", "lift_fresh",
    "empty", "empty_like", "empty_strided", "resize_", "set_", "to", "contiguous",
    "resolve_conj", "resolve_neg", "result_type"))


def kernel_operators(events) -> int:
    """The operators of a torch.profiler event list that do arithmetic or copy memory:
    on each call path the lowest aten operator that is not a view, an allocation or a
    metadata query (`NO_KERNEL_OPS`). Each is one kernel launch on a GPU, so on the CPU
    this counts what the same calls would launch there."""
    memo: dict[int, bool] = {}

    def launches(e) -> bool:  # a kernel at e or below it
        if id(e) not in memo:
            below = [launches(c) for c in e.cpu_children]  # (all children, for the memo)
            memo[id(e)] = any(below) or (e.name.startswith("aten::")
                                         and e.name not in NO_KERNEL_OPS)
        return memo[id(e)]

    def is_kernel(e) -> bool:  # the lowest launching operator on its path
        return (e.name.startswith("aten::") and e.name not in NO_KERNEL_OPS
                and not any(launches(c) for c in e.cpu_children))

    return sum(1 for e in events if is_kernel(e))


def measure_packed(jobs: int, obs_dim: int, act_dim: int, device: str, precision: str,
                   repeat: int = 30, goal_every: int = 0, profile: bool = False,
                   seed: int = 0, sizes: dict | None = None, cuda_path: bool = False,
                   graphs: bool = False) -> dict:
    """One `PackedLearner.update()` of `jobs` jobs (every job past the gate, 2,000 human
    pairs and 20,000 critic transitions each; every `goal_every`-th job with a goal critic,
    0: none), median ms over `repeat` calls; with `profile`, the update's top operators
    by device time (torch.profiler), its kernel launch count and its kernel operators
    (`kernel_operators`: one launch each on a GPU). `sizes`: LearnerConfig
    fields to change (hidden, critic_hidden, batch): tiny networks leave the per-job host
    work, which is what a pack's update costs beyond its arithmetic. `cuda_path`: the
    elementwise functions in one call, as on CUDA (`PackedLearner.split_per_job` off).
    `graphs`: on CUDA, the update and the policy and signals each replayed as one CUDA
    graph (`workers.update_graph`)."""
    import inspect

    import torch

    from workers.learner_config import LearnerConfig
    from workers.pack_learner import PackedLearner

    config = LearnerConfig(precision=precision, **(sizes or {}))
    rng = np.random.default_rng(seed)
    low, high = -np.ones(act_dim, np.float32), np.ones(act_dim, np.float32)
    goals = [bool(goal_every) and j % goal_every == 0 for j in range(jobs)]
    # (older checkouts, which this file also times, name the switch update_graphs, or
    # have none)
    known = inspect.signature(PackedLearner).parameters
    graph_arg = next(({name: graphs} for name in ("cuda_graphs", "update_graphs")
                      if name in known), {})
    learner = PackedLearner(obs_dim, act_dim, low, high, [config] * jobs,
                            list(range(seed, seed + jobs)), goals, device=device,
                            max_transitions=40_000, **graph_arg)
    if cuda_path:
        learner.split_per_job = False
    expert = rng.normal(size=(obs_dim, act_dim)) / np.sqrt(obs_dim)
    pairs, k = 2_000, 20_000
    all_jobs = list(range(jobs))
    demo = rng.normal(size=(jobs * pairs, obs_dim)).astype(np.float32)
    learner.fit_normalizer(demo, all_jobs)
    learner.add_human_data(all_jobs, [pairs] * jobs, demo,
                           np.tanh(demo @ expert).astype(np.float32))
    t_obs = rng.normal(size=(jobs * k, obs_dim)).astype(np.float32)
    t_next = (t_obs + 0.1 * rng.normal(size=t_obs.shape)).astype(np.float32)
    violation = t_next[:, 0] > 1.5
    success = rng.random(jobs * k) < 0.01
    learner.add_transitions(np.arange(jobs), np.full(jobs, k), t_obs,
                            np.tanh(t_obs @ expert).astype(np.float32), violation, t_next,
                            violation | success, success)
    cuda = learner.device.type == "cuda"
    sync = torch.cuda.synchronize if cuda else (lambda: None)
    result = {"jobs": jobs, "precision": learner.precision, "device": device,
              "obs_dim": obs_dim, "act_dim": act_dim, "goal_jobs": sum(goals),
              "hidden": config.hidden, "critic_hidden": config.critic_hidden,
              "batch": config.batch,
              # (getattr: this file also times older checkouts, copied into them)
              "cuda_path": not getattr(learner, "split_per_job", learner.device.type == "cpu"),
              "graphs": bool(getattr(getattr(learner, "_updates", None), "graphs", False)),
              "load_average": os.getloadavg()[0],
              "update": _timed(learner.update, repeat, sync),
              "policy_step": _timed(lambda: learner.policy_step(all_jobs), repeat, sync),
              "critics_step": _timed(lambda: learner.critics_step(all_jobs), repeat, sync)}
    # The fleet step's other learner calls at N = 100 robots a job: the robot policy and
    # signals (one call where the learner has it, else `act` then `signals`, as older
    # checkouts step), and 5 new human labels a job.
    robots = 100
    fleet_obs = rng.normal(size=(jobs * robots, obs_dim)).astype(np.float32)
    if hasattr(learner, "act_and_signals"):
        def policy_and_signals():
            learner.act_and_signals(fleet_obs)
    else:
        def policy_and_signals():
            learner.signals(fleet_obs, learner.act(fleet_obs)[2])
    labels = fleet_obs[:jobs * 5]
    label_act = np.tanh(labels @ expert).astype(np.float32)
    result["policy_and_signals"] = _timed(policy_and_signals, repeat, sync)
    forward = getattr(learner, "act_and_signals", None)
    if forward is not None and "label" in inspect.signature(forward).parameters:
        # The fleet step's forward on CUDA: with the expert's labels at every robot (an
        # expert of humanoid's and allegro_hand's width, random weights).
        from tasks.experts.policy import Expert

        label = Expert(obs_dim, act_dim, [256, 128], np.zeros(obs_dim), np.ones(obs_dim),
                       5.0, low, high).to(learner.device).eval()
        result["policy_signals_labels"] = _timed(
            lambda: learner.act_and_signals(fleet_obs, label=label), repeat, sync)
    result["add_labels"] = _timed(lambda: learner.add_human_data(
        all_jobs, [5] * jobs, labels, label_act), repeat, sync)
    if profile:
        from torch.profiler import ProfilerActivity
        from torch.profiler import profile as torch_profile

        activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
        with torch_profile(activities=activities) as prof:
            learner.update()
            sync()
        events = prof.key_averages()
        key = "device_time_total" if cuda else "cpu_time_total"
        top = sorted(events, key=lambda e: getattr(e, key, 0.0), reverse=True)[:15]
        result["profile_top"] = [{"name": e.key, "count": e.count,
                                  "device_ms": getattr(e, "device_time_total", 0.0) / 1e3,
                                  "cpu_ms": e.cpu_time_total / 1e3} for e in top]
        result["launches"] = sum(e.count for e in events
                                 if e.key in ("cudaLaunchKernel", "cuLaunchKernel",
                                              "cudaLaunchKernelExC"))
        result["operators"] = kernel_operators(prof.events())
    return result


def run_packed(jobs: list[int], obs_dim: int, act_dim: int, device: str,
               precisions: list[str], repeat: int, goal_every: int, profile: bool,
               json_out: bool, sizes: dict | None = None,
               cuda_path: bool = False, graphs: Sequence[bool] = (False,)) -> list[dict]:
    """Each (K, precision, graphs) in turn, side by side in one process; a table or JSON
    lines."""
    results = []
    for k in jobs:
        for precision in precisions:
            for graphed in graphs:
                r = measure_packed(k, obs_dim, act_dim, device, precision, repeat,
                                   goal_every, profile, sizes=sizes, cuda_path=cuda_path,
                                   graphs=graphed)
                results.append(r)
                if json_out:
                    print(json.dumps(r), flush=True)
    if json_out:
        return results
    from pipeline.bench import print_table

    first = results[0]
    base = {r["jobs"]: r["update"]["median_ms"] for r in results
            if (r["precision"], r["graphs"]) == (first["precision"], first["graphs"])}
    print_table(f"packed learner update: obs {obs_dim}, act {act_dim}, {device}, hidden "
                f"{results[0]['hidden']}, batch {results[0]['batch']}",
                ("K jobs", "precision", "graphs", "update ms", "policy step ms",
                 "critics step ms",
                 "vs first", "launches", "operators", "policy + signals ms",
                 "+ expert ms", "labels ms"),
                [(str(r["jobs"]), r["precision"], "on" if r["graphs"] else "off",
                  f"{r['update']['median_ms']:.2f}",
                  f"{r['policy_step']['median_ms']:.2f}",
                  f"{r['critics_step']['median_ms']:.2f}",
                  f"{base[r['jobs']] / r['update']['median_ms']:.2f}x",
                  str(r.get("launches", "-")), str(r.get("operators", "-")),
                  f"{r['policy_and_signals']['median_ms']:.2f}",
                  (f"{r['policy_signals_labels']['median_ms']:.2f}"
                   if "policy_signals_labels" in r else "-"),
                  f"{r['add_labels']['median_ms']:.2f}")
                 for r in results],
                notes=["vs first: the first row's update time (its precision and graphs) / "
                       "this one's, same K",
                       "policy + signals: the fleet step's robot policy and signals at 100 "
                       "robots a job; + expert: the same forward with an expert's actions "
                       "at every robot (the CUDA fleet step's); labels: 5 new human "
                       "labels a job"])
    return results

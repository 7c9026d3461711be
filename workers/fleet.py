"""One job of the paper: N robots learn from H humans through an allocation policy.

`run_job(spec) -> summary` reads a plain dict (see `resolve_spec` for the fields and their
defaults), runs SPEC section 2's fleet step T times and writes `timeseries.parquet` and
`summary.json` into `spec["out_dir"]` atomically. Read top to bottom: setup, then the loop.

Per step t (SPEC section 2):
  1. robot policy actions a_i and signals u_i, r_i (and g_i for FT),
  2-3. keep rule, then the allocation policy assigns released humans (links may fail),
  4. blocked countdowns (inside the assignment object),
  5. held+violating -> hard reset (t_R idle steps, then reset, no data); held -> expert
     action and a human sample; violating and not held -> zero action, idle,
  6. physics, episodes that end without violation reset by themselves,
  7. the learner trains, 8. the step's counters are recorded.
"""

from __future__ import annotations

import functools
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from tasks.env import BACKENDS
from tasks.paths import REPO_ROOT
from workers.job_spec import (
    JOB_DEFAULTS,
    REQUIRED,
    SPEC_FIELDS,
    SPEC_OVERRIDE_KEYS,
    job_problems,
    settings_of_spec,
)


def resolve_spec(spec: dict[str, Any]) -> dict[str, Any]:
    """`spec` with `JOB_DEFAULTS` filled in, checked by `workers.job_spec` (the rules a
    sweep config applies too); raises ValueError naming the field."""
    from pydantic import ValidationError

    from tasks.base import TASKS
    from workers.allocation import POLICIES, load_task_hyperparams
    from workers.networks import NETWORK_NAMES

    missing = [k for k in REQUIRED if k not in spec]
    if missing:
        raise ValueError(f"job spec is missing required field(s): {', '.join(missing)}")
    resolved = {**JOB_DEFAULTS, **spec}
    if not isinstance(resolved["seed"], int) or isinstance(resolved["seed"], bool):
        raise ValueError(f"job spec field 'seed' must be an integer, got {resolved['seed']!r}")
    for key, valid in (("task", TASKS), ("network", NETWORK_NAMES), ("policy", POLICIES),
                       ("backend", BACKENDS)):
        if resolved[key] not in valid:
            raise ValueError(f"job spec field {key!r}: unknown value {resolved[key]!r}; "
                             f"valid: {', '.join(valid)}")
    try:
        settings = settings_of_spec(resolved)
    except ValidationError as e:
        first = e.errors()[0]
        field = ".".join(str(part) for part in first["loc"])
        raise ValueError(f"job spec field {field!r}: {first['msg']} (got "
                         f"{first.get('input')!r})") from None
    try:
        table = load_task_hyperparams(resolved["task"])
    except FileNotFoundError:
        table = None
    for problem in job_problems(resolved["task"], resolved["network"], resolved["policy"],
                                settings, table):
        raise ValueError(f"job spec field {_spec_field_name(problem.field)}: {problem.message}"
                         + (f"; {problem.hint}" if problem.hint else ""))
    if settings["learner"]:  # before any work: a bad learner setting is an input error
        from workers.learner import LearnerConfig

        try:
            LearnerConfig.for_task(resolved["task"], **settings["learner"])
        except ValidationError as e:
            first = e.errors()[0]
            field = ".".join(str(part) for part in first["loc"])
            text = "unknown key" if first["type"] == "extra_forbidden" else first["msg"]
            raise ValueError(f"job spec field 'overrides.learner.{field}': {text} (got "
                             f"{first.get('input')!r}); valid learner keys: "
                             f"{', '.join(LearnerConfig.model_fields)}") from None
    return resolved


def end_of_step_resets(env, result, violating: np.ndarray, reset_countdown: np.ndarray,
                       hard_resetting: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """After a physics step: count hard resets down (`reset_countdown` (N,), in place) and
    reset the worlds whose hard reset (`hard_resetting` (N,): begun or under way this step)
    is over or whose episode ended without a violation. Returns the observation (N, D) the
    next step starts from and the new `violating` (N,) flags (a violation stays flagged
    until its hard reset is over)."""
    violating = violating | result.violation
    reset_countdown[reset_countdown > 0] -= 1
    to_reset = (hard_resetting & (reset_countdown == 0)) | (result.done & ~violating)
    obs = result.obs
    if to_reset.any():
        obs = env.reset(to_reset)
        violating[to_reset] = False
    return obs, violating


# Where a job spec keeps each setting (a dict setting lives under `overrides`).
SPEC_FIELD_OF: dict[str, str] = {**{k: k for k in SPEC_FIELDS}, "policy": "policy",
                                 **{k: f"overrides.{v}" for k, v in SPEC_OVERRIDE_KEYS.items()}}


def _spec_field_name(setting: str) -> str:
    """The spec field of `setting`, quoted, with the sweep file's key where they differ
    (a user who wrote `policy_params` sees that name)."""
    field = SPEC_FIELD_OF[setting]
    return repr(field) if field == setting else f"{field!r} ({setting!r} in sweep files)"


def job_label(spec: dict[str, Any]) -> str:
    """`<task>-<network>-<policy>-s<seed>`: the name of a job run without an id. Sweeps and
    `fleetpipe job` pass the hashed id of `pipeline.config.job_id_for` instead."""
    return f"{spec['task']}-{spec['network']}-{spec['policy']}-s{spec['seed']}"


def job_seeds(seed: int) -> dict[str, int]:
    """Independent, reproducible seeds for each part of a job, derived from its seed
    (the network's is what `make_network` gets: figures redraw a job's exact p vector)."""
    parts = ("task", "network", "links", "policy", "learner")
    streams = np.random.SeedSequence(seed).spawn(len(parts))
    return {part: int(s.generate_state(1)[0]) for part, s in zip(parts, streams, strict=True)}


def policy_hyperparams(task: str, policy: str, overrides: dict[str, Any] | None) -> dict:
    """`policy`'s section of configs/policies/<task>.yaml with `overrides` on top."""
    from workers.allocation import load_task_hyperparams

    table = load_task_hyperparams(task)
    if policy not in table:
        raise ValueError(f"configs/policies/{task}.yaml has no section for policy {policy!r}")
    return {**table[policy], **(overrides or {})}


@functools.cache
def library_versions() -> dict[str, str]:
    """Versions of the code and of the libraries that decide the numbers, read once per
    process: what a process runs is the code it imported (and a pack's K jobs would
    otherwise each spend two git calls, about 16 ms, on the same answer)."""
    import mujoco
    import torch

    try:
        commit = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True,
            text=True, timeout=5, check=False,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=False,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", ""
    from importlib.metadata import PackageNotFoundError, version

    try:
        fleetpipe_version = version("fleetpipe")
    except PackageNotFoundError:
        fleetpipe_version = "unknown"
    return {
        "fleetpipe": fleetpipe_version,
        "git_commit": commit + ("+dirty" if dirty else "") if commit else "unknown",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "mujoco": mujoco.__version__,
    }


class _Timer:
    """Accumulates wall time per part of the fleet step (for `fleetpipe bench fleet`)."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, part: str) -> None:
        now = time.perf_counter()
        self.totals[part] = self.totals.get(part, 0.0) + now - self._last
        self._last = now


def _progress(enabled: bool | None, total: int, label: str):
    """A rich progress bar on a terminal, else a no-op advance function."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return None, lambda: None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    bar = Progress("[bold]{task.description}", BarColumn(), MofNCompleteColumn(),
                   TimeRemainingColumn(), transient=True)
    handle = bar.add_task(label, total=total)
    bar.start()
    return bar, lambda: bar.advance(handle)


def run_fleet(env, expert, learner, network, policy, assignment, *, steps: int, t_R: int,
              link_rng: np.random.Generator, uses_goal: bool = False,
              timer: _Timer | None = None, on_step=None) -> pd.DataFrame:
    """The fleet loop of SPEC section 2 over `steps` steps; returns the per-step frame.

    env: a task env (`reset(mask)`, `step(actions)`); expert: obs (k,D) -> actions (k,A);
    learner: `workers.learner.Learner`; network: `Network` (p(t)); policy: an allocation
    `Policy`; assignment: a fresh `HumanAssignment`. All state lives in local arrays.
    """
    from workers.metrics import MetricsRecorder
    from workers.pack_allocation import allocate_step

    timer = timer or _Timer()
    n = env.n
    recorder = MetricsRecorder(steps, n_humans=assignment.n_humans, n_robots=n)  # Eq. 3 factor
    obs = env.reset(None)
    violating = np.zeros(n, dtype=bool)  # sticky flag, cleared only by a reset
    reset_countdown = np.zeros(n, dtype=np.int64)  # > 0: idling in a hard reset
    timer.lap("setup")
    for t in range(steps):
        # 1. Robot policy and allocation signals.
        actions, uncertainty = learner.act(obs)
        risk = learner.risk(obs, actions)
        goal_risk = learner.goal_risk(obs, actions) if uses_goal else None
        timer.lap("policy")

        # 2-4. Keep rule, assignment of released humans, blocked countdowns.
        in_hard_reset = reset_countdown > 0
        held, effort = allocate_step(policy, assignment, network, link_rng, t, in_hard_reset,
                                     uncertainty, risk, goal_risk, violating, obs, actions)
        timer.lap("allocation")

        # 5. What each robot does this step.
        new_hard_reset = held & violating & ~in_hard_reset
        reset_countdown[new_hard_reset] = t_R
        waiting = violating & ~held
        idle = (reset_countdown > 0) | new_hard_reset | waiting
        human = held & ~violating & ~in_hard_reset
        if human.any():
            human_actions = expert(obs[human])
            actions[human] = human_actions
            learner.add_human_data(obs[human], human_actions)
        actions[idle] = 0.0
        timer.lap("expert")

        # 6. Physics; a robot whose hard reset is over resets now.
        result = env.step(actions)
        timer.lap("physics")
        acting = ~violating & ~idle  # transitions that carry information
        new_violation = result.violation & ~violating
        if acting.any():
            learner.add_transitions(obs[acting], actions[acting],
                                    new_violation[acting], result.obs[acting],
                                    result.done[acting],  # the learner ends on violations
                                    result.success[acting])
        obs, violating = end_of_step_resets(env, result, violating, reset_countdown,
                                            new_hard_reset | in_hard_reset)
        timer.lap("physics")

        # 7. Learning.
        learner.update()
        timer.lap("learning")

        # 8. The step's record.
        recorder.record(
            t,
            successes=int(result.success.sum()),
            violations=int(new_violation.sum()),
            hard_resets=int(new_hard_reset.sum()),
            idle=int(idle.sum()),
            human_effort=effort.effort,
            attempts=effort.attempts,
            failed_attempts=effort.failures,
            # SPEC 2.8: Eq. 3's reward sums over all robots, idle ones included.
            reward=float(result.reward.sum()),
            switches=effort.switches,
        )
        if on_step is not None:
            on_step()
        timer.lap("metrics")
    return recorder.to_frame()


class JobParts:
    """What one job is made of besides its physics and learner: the resolved spec, its seed
    streams, network, link generator, allocation policy and learner config, shared by
    `run_job` and the pack worker `workers.pack`."""

    def __init__(self, spec: dict[str, Any]) -> None:
        from workers.allocation import make_policy, policy_info
        from workers.learner import LearnerConfig
        from workers.networks import make_network

        self.started = time.perf_counter()
        spec = resolve_spec(spec)
        # Read at the start: a long job must record the code it started with, not the commit
        # checked out when it ends (a sweep runs for hours while its repository moves on).
        self.versions = dict(library_versions())
        spec.setdefault("job_id", job_label(spec))
        self.spec = spec
        self.out_dir = Path(spec["out_dir"])
        self.out_dir.mkdir(parents=True, exist_ok=True)
        overrides = spec["overrides"] or {}
        n, steps = spec["n_robots"], spec["steps"]
        self.seeds = job_seeds(spec["seed"])
        self.network = make_network(spec["network"], n, seed=self.seeds["network"],
                                    total_steps=steps, data_dir=spec["data_dir"],
                                    **overrides.get("network", {}))
        self.link_rng = np.random.default_rng(self.seeds["links"])
        self.hyper = policy_hyperparams(spec["task"], spec["policy"], overrides.get("policy"))
        policy = make_policy(spec["policy"], self.hyper, n_robots=n,
                             n_humans=spec["n_humans"], initial_p=self.network.initial_p,
                             rng=np.random.default_rng(self.seeds["policy"]),
                             total_steps=steps)
        from workers.signal_log import SignalRecorder, ThresholdShares

        # Every job counts how often its signals pass its thresholds (summary.json); with
        # `signals`, the full distributions are recorded too (signals.json).
        self.shares = ThresholdShares(policy, self.hyper)
        self.policy = SignalRecorder(self.shares, steps, n) if spec["signals"] else self.shares
        self.uses_goal = policy_info(spec["policy"]).needs_goal_risk
        self.learner_config = LearnerConfig.for_task(spec["task"],
                                                     **overrides.get("learner", {}))

    def write_outputs(self, frame: pd.DataFrame, learner_config: dict, setup_s: float,
                      timing: dict[str, float], shares: dict | None = None,
                      signals: dict | None = None) -> dict[str, Any]:
        """Write timeseries.parquet (and signals.json) and summary.json atomically; returns
        the summary. `shares` and `signals`: the threshold shares and the signals.json
        payload where the job's policy ran in another process (default: this one's)."""
        from tasks.atomic import write_json_atomic, write_parquet_atomic
        from workers.metrics import final_metrics

        spec = self.spec
        write_parquet_atomic(frame, self.out_dir / "timeseries.parquet")
        wall = time.perf_counter() - self.started
        summary = {
            "job_id": spec["job_id"],
            "spec": {k: v for k, v in spec.items() if k != "progress"},
            "policy_hyperparams": self.hyper,
            "learner_config": learner_config,
            "final": final_metrics(frame),
            "signal_shares": self.shares.summary() if shares is None else shares,
            "versions": self.versions,
            "host": platform.node(),
            "pid": os.getpid(),
            "setup_s": setup_s,
            "wall_time_s": wall,
            "timing_s": timing,
        }
        if spec["signals"]:
            if signals is None:
                signals = self.policy.summary(self.hyper, spec["signals_at"])
            write_json_atomic(signals, self.out_dir / "signals.json")
        write_json_atomic(summary, self.out_dir / "summary.json")
        return summary


def run_job(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one (task, network, policy, seed) job; returns the summary written to disk."""
    import torch

    from tasks import make_task
    from tasks.demos import noisy_transitions, pretraining_pairs
    from tasks.experts import load_expert
    from workers.assignment import HumanAssignment
    from workers.learner import Learner

    parts = JobParts(spec)
    spec = parts.spec
    n, steps = spec["n_robots"], spec["steps"]
    if spec["threads"]:
        torch.set_num_threads(int(spec["threads"]))
    device = spec["device"]
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"

    env = make_task(spec["task"], n, seed=parts.seeds["task"], backend=spec["backend"],
                    nthread=spec["threads"])
    expert = load_expert(spec["task"], device=device)
    learner = Learner(env.obs_dim, env.act_dim, env.action_low, env.action_high,
                      parts.learner_config, device=device, seed=parts.seeds["learner"],
                      goal_critic=parts.uses_goal)
    demo_obs, demo_act = pretraining_pairs(spec["task"], learner.config.pretrain_pairs)
    learner.pretrain(demo_obs, demo_act)
    if learner.config.critic_pretrain_steps > 0:
        learner.pretrain_critic(*noisy_transitions(spec["task"]))

    assignment = HumanAssignment(spec["n_humans"], n, spec["t_T"], spec["t_B"])
    setup_s = time.perf_counter() - parts.started
    bar, advance = _progress(spec["progress"], steps, spec["job_id"])
    timer = _Timer()
    try:
        frame = run_fleet(env, expert, learner, parts.network, parts.policy, assignment,
                          steps=steps, t_R=spec["t_R"], link_rng=parts.link_rng,
                          uses_goal=parts.uses_goal, timer=timer, on_step=advance)
    finally:
        if bar is not None:
            bar.stop()
    return parts.write_outputs(frame, learner.config_dict(), setup_s, timer.totals)

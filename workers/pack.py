"""The fleet engine: K >= 1 jobs of one task in one process, in lockstep.

`run_pack(specs) -> [result per job]` runs the fleet step (rules.md#fleet-step) T times for
K jobs at once; a job run alone (`workers.fleet.run_job`, `fleetpipe job`, an unpacked sweep
job) is a pack of one. Each job stays a job: it keeps its own seed streams (task resets, network,
links, policy, learner), its own humans, allocation policy and metrics, and it writes its
own `timeseries.parquet` and `summary.json` (`workers.job.JobParts`). What the pack shares
is the arithmetic. Per step t, on job-major flat arrays of K x N robots (rows
j*N .. (j+1)*N - 1 are job j's):

  1. robot policy actions a_i and signals u_i, r_i (and g_i for FT):
     `PackedLearner.act_and_signals`, one forward over all K x E members and K x 2 (x 2)
     critics (on CUDA with the expert's action at every robot, step 5's labels; one CUDA
     graph), one copy back to the host;
  2-4. keep rule, then each job's allocation policy assigns its released humans (links may
     fail), blocked countdowns: the keep rule and the countdowns for all jobs at once
     (`workers.assignment.AssignmentPack`), each job's policy job by job, in this process
     or split over forked worker processes (`workers.pack_allocation`;
     `allocation_workers`);
  5. held+violating -> hard reset (t_R idle steps, then reset, no data); held -> expert
     action and a human sample (every job's labels in one pass); violating and not held ->
     zero action, idle;
  6. physics of all K x N worlds in one backend call (`tasks.packed_env.PackedTaskEnv`:
     MuJoCo C over the threads given, or MuJoCo Warp with nworld = K x N); the acting
     robots' transitions into their jobs' replays (timed apart, as "replay"); episodes that
     end without violation reset by themselves;
  7. learning: every job past the learner gate (rules.md#learner-gate) in one batched step
     (`workers.pack_learner`);
  8. every job's counters in one call to the pack's `MetricsRecorder`.

On the CPU backend and CPU learner a job's files are the same bit for bit whether it runs
alone or in a pack (tests/test_pack.py). A job whose own part fails (its spec, its policy,
non-finite observations of its worlds) is recorded failed and dropped from the pack; its
pack-mates go on. An error in the shared parts fails every job still running.

`pack_group(spec)` says which jobs may share a pack: same task, robots, steps, backend,
device and threads, and the same learner shapes and precision (`workers.pack_learner.pack_key`;
TF32 is a switch of the whole process, so jobs of other precisions never share one).
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from workers.job import JobParts
from workers.job_spec import resolve_spec
from workers.timing import ProgressFiles, Timer, progress_bar

# Spec fields all jobs of a pack share (besides the learner shapes).
SHARED_FIELDS: tuple[str, ...] = ("task", "n_robots", "steps", "backend", "device", "threads")


def pack_group(spec: dict[str, Any]) -> str:
    """The key of the packs `spec` may join: jobs with equal keys can run in one pack."""
    from workers.job import learner_config_of

    resolved = resolve_spec(spec)
    return _group_key(resolved, learner_config_of(resolved))


def _group_key(resolved: dict[str, Any], learner) -> str:
    """`pack_group` of a resolved spec whose `LearnerConfig` is `learner`."""
    import json

    from workers.pack_learner import pack_key

    shared = {k: resolved[k] for k in SHARED_FIELDS}
    return json.dumps({**shared, "learner": pack_key(learner)}, sort_keys=True)


def end_of_step_resets(env, result, violating: np.ndarray, reset_countdown: np.ndarray,
                       hard_resetting: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """After a physics step: count hard resets down (`reset_countdown` (K*N,), in place) and
    reset the worlds whose hard reset (`hard_resetting` (K*N,): begun or under way this
    step) is over or whose episode ended without a violation. Returns the observation
    (K*N, D) the next step starts from and the new `violating` (K*N,) flags (a violation
    stays flagged until its hard reset is over)."""
    violating = violating | result.violation
    reset_countdown[reset_countdown > 0] -= 1
    to_reset = (hard_resetting & (reset_countdown == 0)) | (result.done & ~violating)
    obs = result.obs
    if to_reset.any():
        obs = env.reset(to_reset)
        violating[to_reset] = False
    return obs, violating


def _failure(job_id: str, error: str, exc: BaseException | None = None) -> dict[str, Any]:
    """A failed job's outcome; `exception` is what was raised where it is known (the caller
    tells a full or read-only disk from the job's own fault by it)."""
    return {"job_id": job_id, "ok": False, "traceback": error, "summary": None,
            "exception": exc}


def run_pack(specs: Sequence[dict[str, Any]],
             on_step: Callable[[int, dict[str, float], int], None] | None = None,
             allocation_workers: int | None = None,
             on_ready: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """Run the jobs `specs` (each a job spec, `workers.job_spec`) as one pack; returns, per
    spec in order,
    {job_id, ok, traceback, summary, exception}. Never raises for a job's own failure. `on_step(t,
    seconds per part so far, jobs whose learner trained at step t)` is called after every
    step, and `on_ready()` once between the setup and the first step (benchmarks: packs in
    other processes wait there for each other, so that their steps are timed together).
    `allocation_workers`:
    forked processes for the jobs' allocation (0: this one; `workers.pack_allocation`;
    None: the first job's `allocation_workers` setting, a sweep's choice for the pack)."""
    import torch

    from tasks.demos import noisy_transitions, pretraining_pairs
    from tasks.experts import load_expert
    from tasks.packed_env import make_packed_task
    from workers.pack_learner import PackedLearner

    started = time.perf_counter()
    results: list[dict[str, Any] | None] = [None] * len(specs)
    parts: list[JobParts] = []
    index: list[int] = []  # position in `specs` of parts[k]
    for i, spec in enumerate(specs):
        try:
            parts.append(JobParts(spec))
            index.append(i)
        except Exception as e:  # noqa: BLE001 - a bad job fails alone
            results[i] = _failure(str(spec.get("job_id", i)), traceback.format_exc(), e)
    if parts:
        groups = {_group_key(p.spec, p.learner_config) for p in parts}
        if len(groups) > 1:
            raise ValueError("jobs of one pack must share " + ", ".join(SHARED_FIELDS)
                             + " and the learner shapes (workers.pack.pack_group)")
        first = parts[0].spec
        if allocation_workers is None:
            allocation_workers = int(first.get("allocation_workers") or 0)
        try:
            outcomes = _run_lockstep(parts, first, started, torch, make_packed_task,
                                     load_expert, pretraining_pairs, noisy_transitions,
                                     PackedLearner, on_step, allocation_workers, on_ready)
        except Exception as e:  # noqa: BLE001 - a shared part failed: every job fails
            error = traceback.format_exc()
            outcomes = [_failure(p.spec["job_id"], error, e) for p in parts]
        for i, outcome in zip(index, outcomes, strict=True):
            results[i] = outcome
    return [r for r in results if r is not None]


def _run_lockstep(parts: list[JobParts], first: dict, started: float, torch, make_packed_task,
                  load_expert, pretraining_pairs, noisy_transitions, PackedLearner,
                  on_step, workers: int, on_ready=None) -> list[dict[str, Any]]:
    from workers.metrics import MetricsRecorder
    from workers.pack_allocation import make_allocation

    k = len(parts)
    task, n, steps = first["task"], first["n_robots"], first["steps"]
    if first["threads"]:
        torch.set_num_threads(int(first["threads"]))
    device = first["device"]
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    env = make_packed_task(task, n, [p.seeds["task"] for p in parts],
                           backend=first["backend"], nthread=first["threads"])
    expert = load_expert(task, device=device)
    critic_pretrain = parts[0].learner_config.critic_pretrain_steps > 0
    noisy = noisy_transitions(task) if critic_pretrain else None
    learner = PackedLearner(env.obs_dim, env.act_dim, env.action_low, env.action_high,
                            [p.learner_config for p in parts],
                            [p.seeds["learner"] for p in parts],
                            [p.uses_goal for p in parts], device=device,
                            max_transitions=n * steps + (len(noisy[0]) if noisy else 0),
                            cuda_graphs=bool(first.get("cuda_graphs", True)), robots=n)
    learner.pretrain(*pretraining_pairs(task, parts[0].learner_config.pretrain_pairs))
    if noisy is not None:
        learner.pretrain_critic(*noisy)
    if first.get("bench_open_gate"):  # benchmarks: a whole run's training load from step 0
        learner.fleet_samples[:] = np.maximum(learner.fleet_samples, learner.config.batch + 1)
    recorder = MetricsRecorder(steps, n_humans=[p.spec["n_humans"] for p in parts],
                               n_robots=n, jobs=k)
    t_R = np.repeat([p.spec["t_R"] for p in parts], n).astype(np.int64)
    setup_s = time.perf_counter() - started
    errors: dict[int, str] = {}
    alive = np.ones(k, dtype=bool)

    def fail(j: int, error: str) -> None:
        errors[j] = error
        alive[j] = False
        learner.active[j] = False

    bar, bar_advance = progress_bar(first["progress"], steps,
                                    first["job_id"] if k == 1 else f"pack of {k}")
    if on_ready is not None:  # before the timer: a wait there is not the pack's setup
        on_ready()
    timer = Timer()
    progress = ProgressFiles([p.spec.get("out_dir") for p in parts], steps, n)

    def advance(t: int, trained: int) -> None:
        bar_advance()
        progress.step(t)
        if on_step is not None:
            on_step(t, timer.totals, trained)

    obs = env.reset(None)
    allocation = make_allocation(parts, n, workers, obs, env.act_dim)
    try:
        try:
            fleet_loop(env, obs, expert, learner, allocation, recorder, t_R, steps,
                       [p.spec["job_id"] for p in parts], alive, fail, timer, advance)
        finally:
            if bar is not None:
                bar.stop()
        outcomes = []
        # The pack's share of the machine, for sizing packs (`pipeline.run.packing`): its
        # jobs, threads and the most GPU memory its process held.
        cuda = str(device).startswith("cuda")
        pack_info = {"jobs": k, "threads": int(first.get("threads") or 1),
                     "gpu_peak_gib": (torch.cuda.max_memory_allocated(device) / 2**30
                                      if cuda else None)}
        for j, p in enumerate(parts):
            job_id = p.spec["job_id"]
            if not alive[j]:
                outcomes.append(_failure(job_id, errors[j]))
                continue
            try:
                shares, signals = allocation.summaries(j)
                summary = p.write_outputs(recorder.to_frame(j), learner.config_dict(j),
                                          setup_s, timer.totals, shares=shares,
                                          signals=signals, pack=pack_info,
                                          replay=learner.replay_rows(j))
                outcomes.append({"job_id": job_id, "ok": True, "traceback": None,
                                 "summary": summary, "exception": None})
            except Exception as e:  # noqa: BLE001
                outcomes.append(_failure(job_id, traceback.format_exc(), e))
    finally:
        allocation.close()
    return outcomes


def fleet_loop(env, obs: np.ndarray, expert, learner, allocation, recorder,
               t_R: np.ndarray, steps: int, job_ids: Sequence[str], alive: np.ndarray,
               fail: Callable[[int, str], None], timer: Timer,
               advance: Callable[[int, int], None]) -> None:
    """The fleet step (rules.md#fleet-step; module docstring) for K jobs of N robots, `steps`
    times, from the first observations `obs` (K*N, D).

    env: `reset(mask (K*N,))`, `step(actions (K*N, A)) -> TaskStep`, `n` = K*N; expert:
    obs (k, D) -> actions (k, A) (on CUDA, a torch module acts inside step 1); learner:
    `PackedLearner` of the K jobs; allocation: its `step` and one job state per job
    (`workers.pack_allocation`); recorder: the K jobs' `MetricsRecorder`; t_R (K*N,) int:
    each robot's job's hard-reset length in steps; alive (K,) bool, cleared through
    `fail(job, error)`; `advance(t, trained)` after every step, `trained` the number of
    jobs whose learner trained in it."""
    import torch

    from workers.metrics import MetricsError
    from workers.pack_allocation import EFFORT_COLUMN as EFFORT

    k = len(job_ids)
    n = env.n // k
    total = k * n
    # On the CPU each job's labels come from its own expert call on its held robots, so
    # that they are the numbers it gets alone (BLAS picks its kernel by the row count); on
    # CUDA the expert acts at every robot inside step 1's forward (one CUDA graph with the
    # policy and signals), and the held robots' rows are the labels.
    label_per_job = learner.device.type == "cpu"
    label = expert if not label_per_job and isinstance(expert, torch.nn.Module) else None
    job_of_robot = np.repeat(np.arange(k), n)
    robot_in_job = np.tile(np.arange(n), k)  # each robot's index in its job
    violating = np.zeros(total, dtype=bool)
    reset_countdown = np.zeros(total, dtype=np.int64)
    timer.lap("setup")
    for t in range(steps):
        # Worlds whose observations are not finite fail their job (the networks would
        # carry NaN into its signals); the learner sees zeros there instead.
        finite = np.isfinite(obs).reshape(k, -1).all(axis=1)
        for j in np.flatnonzero(alive & ~finite):
            fail(int(j), f"job {job_ids[j]}: observations contain NaN or inf at step {t}\n")
        dead = ~alive[job_of_robot]
        clean = np.where(dead[:, None], np.float32(0), obs) if dead.any() else obs

        # 1. Robot policy and allocation signals of every job (on CUDA also the expert's
        # action at every robot, in the same forward: the labels of step 5).
        forward = learner.act_and_signals(clean, label=label)
        actions, uncertainty, risk, goal_risk = forward[:4]
        timer.lap("policy")

        # 2-4. Keep rule, assignment of released humans, blocked countdowns: each job's own
        # (a job whose allocation raises fails, the pack goes on).
        in_hard_reset = reset_countdown > 0
        held, efforts, failures = allocation.step(t, alive, in_hard_reset, uncertainty, risk,
                                                  goal_risk, violating, obs, actions)
        for j, error in failures.items():
            fail(j, error)
        dead = ~alive[job_of_robot]
        timer.lap("allocation")

        # 5. What each robot does this step (every job at once).
        new_hard_reset = held & violating & ~in_hard_reset
        reset_countdown[new_hard_reset] = t_R[new_hard_reset]
        waiting = violating & ~held
        idle = (reset_countdown > 0) | new_hard_reset | waiting
        human = held & ~violating & ~in_hard_reset
        if human.any():
            counts = np.bincount(job_of_robot[human], minlength=k)
            jobs = np.flatnonzero(counts)
            if label_per_job:  # a matrix product's rows depend on its row count on the CPU
                human_actions = np.concatenate([expert(obs[j * n:(j + 1) * n][human[j * n:(
                    j + 1) * n]]) for j in jobs])
            elif label is not None:
                human_actions = forward.labels[human]
            else:  # an expert that is not a torch module (scripted tests)
                human_actions = expert(obs[human])
            actions[human] = human_actions
            learner.add_human_data(jobs, counts[jobs], obs[human], human_actions)
        actions[idle | dead] = 0.0
        timer.lap("expert")

        # 6. Physics of all worlds; a robot whose hard reset is over resets now.
        result = env.step(actions)
        timer.lap("physics")
        acting = ~violating & ~idle & ~dead
        new_violation = result.violation & ~violating
        if acting.any():
            counts = np.bincount(job_of_robot[acting], minlength=k)
            jobs = np.flatnonzero(counts)
            learner.add_transitions(jobs, counts[jobs], obs[acting], actions[acting],
                                    new_violation[acting], result.obs[acting],
                                    result.done[acting], result.success[acting],
                                    robots=robot_in_job[acting])
        timer.lap("replay")
        obs, violating = end_of_step_resets(env, result, violating, reset_countdown,
                                            new_hard_reset | in_hard_reset)
        timer.lap("physics")

        # 7. Learning: every job past the gate, in one batched step.
        trained = int(learner.update().sum())
        timer.lap("learning")

        # 8. Each job's record (every alive job at once).
        per_job = lambda x: x.reshape(k, n).sum(axis=1)  # noqa: E731
        unstable = (per_job(result.unstable) if result.unstable is not None
                    else np.zeros(k, dtype=np.int64))  # an env that does not check
        live = np.flatnonzero(alive)
        try:
            recorder.record(
                t, jobs=live, successes=per_job(result.success)[live],
                violations=per_job(new_violation)[live],
                hard_resets=per_job(new_hard_reset)[live], idle=per_job(idle)[live],
                human_effort=efforts[live, EFFORT["effort"]],
                attempts=efforts[live, EFFORT["attempts"]],
                failed_attempts=efforts[live, EFFORT["failures"]],
                # rules.md#rohe-reward: Eq. 3's reward sums over all robots, idle ones included.
                reward=per_job(result.reward)[live],
                switches=efforts[live, EFFORT["switches"]], instabilities=unstable[live])
        except MetricsError as e:
            for j, why in e.failed.items():
                fail(j, why + "\n")
        timer.lap("metrics")
        advance(t, trained)
        if not alive.any():
            return

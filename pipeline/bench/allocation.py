"""`fleetpipe bench allocation`: milliseconds per fleet step of every allocation policy.

A timed step is the allocation part of a fleet step, exactly as the fleet worker runs it:
`begin_step` (keep rule), `policy.allocate` (signals to M, the greedy or the ranking, the
attempts with their link draws) and `end_step`. Inputs are random but realistic:
allegro_hand sizes (obs 88, act 16) and its hyperparameters (all seven policies run on it);
states and actions in 12 clusters (robots in similar phases of the task); uncertainty
0.25*LogNormal(0, 0.8) and risk Beta(0.6, 6), so that ~40% of robots have a nonzero ASA
informativeness (u >= 0.53 or r >= 0.12) and ~74% pass FD's u >= 0.15; ~2% of robots
violating, sticky, cleared by a hard reset once a human holds them; links like
mixed_scarce (70% at 0.9, 30% at 0.1). Steps start at t = 3000, after every warm-up.

Humans released together are assigned together, so with t_T = t_B = 5 the fleet makes its
decisions in bursts and most steps have no free human. The headline number (and `--json`)
is therefore the median over *decision steps*, those that start with at least one free
human; the table adds the median over all steps and the worst case, a step with all H
humans free. Times are wall-clock on whatever else the machine is running, so the table
also gives each decision step's process CPU time. (ASA/n-ASA run their similarity product
on one BLAS thread themselves; `blas_threads` can limit BLAS for the whole benchmark.)
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipeline.bench.reference import FleetState

TASK = "allegro_hand"
OBS_DIM, ACT_DIM = 88, 16
T_T, T_B, T_R = 5, 5, 5
TOTAL_STEPS = 10_000
T0 = 3000
POOL = 48  # distinct signal snapshots, cycled
WARMUP_STEPS = 20  # untimed steps first (humans take up their holds)
ALL_FREE_REPEATS = 15
TARGET_MS = {(100, 5): dict.fromkeys(("random", "fd", "fe", "ft", "n_fd", "n_asa", "asa"), 0.3),
             (1000, 50): {"asa": 10.0, "n_asa": 50.0},
             (10000, 500): {"asa": 20.0, "n_asa": 20.0}}


def signal_pool(n: int, rng: np.random.Generator) -> list[dict[str, np.ndarray]]:
    """POOL snapshots of per-robot signals (violations and p are set per step)."""
    centers = rng.normal(size=(12, OBS_DIM))
    act_centers = rng.normal(size=(12, ACT_DIM))
    pool = []
    for _ in range(POOL):
        cluster = rng.integers(0, 12, size=n)
        pool.append(dict(
            states=centers[cluster] + 0.6 * rng.normal(size=(n, OBS_DIM)),
            actions=np.tanh(act_centers[cluster] + 0.5 * rng.normal(size=(n, ACT_DIM))),
            uncertainty=0.25 * rng.lognormal(0.0, 0.8, size=n),
            risk=rng.beta(0.6, 6.0, size=n),
            goal_risk=rng.beta(2.0, 2.0, size=n),
        ))
    return pool


def facility_rule(path: str | None):
    """The `SparseRule` of ASA / n-ASA for path None (the default: dense up to
    DEFAULT_RULE.dense_max_robots robots, cells above), "dense" or "sparse" (forced)."""
    import dataclasses

    from workers.allocation.sparse import DEFAULT_RULE

    if path is None:
        return DEFAULT_RULE
    if path == "dense":
        return dataclasses.replace(DEFAULT_RULE, dense_max_robots=2**62)
    if path == "sparse":
        return dataclasses.replace(DEFAULT_RULE, dense_max_robots=0)
    raise ValueError(f"facility path must be dense or sparse, got {path!r}")


def time_policy(name: str, hyper: dict, n: int, h: int, repeat: int, seed: int,
                path: str | None = None, observe: Callable | None = None) -> dict:
    """Timings (ms) and activity of one policy over `repeat` fleet steps (ASA / n-ASA on
    the `facility_rule(path)` path). observe: called untimed at each timed decision step
    with the fleet state after the keep rule (`pipeline.bench.reference.FleetState`), the
    step's time then excludes the call; `decision_steps_ms` lists every decision step's
    time in order."""
    from workers.allocation import StepSignals, make_policy
    from workers.assignment import HumanAssignment

    rng = np.random.default_rng(seed)
    pool = signal_pool(n, rng)
    p = np.where(rng.permutation(n) < round(0.7 * n), 0.9, 0.1)
    policy = make_policy(name, hyper, n, h, p, np.random.default_rng(seed + 1), TOTAL_STEPS)
    if hasattr(policy, "sparse_rule"):
        policy.sparse_rule = facility_rule(path)
    assignment = HumanAssignment(h, n, T_T, T_B)
    link = np.random.default_rng(seed + 2)
    fleet = np.random.default_rng(seed + 3)

    def connect(j: int) -> bool:
        return bool(link.random() < p[j])

    violating = fleet.random(n) < 0.02
    countdown = np.zeros(n, dtype=np.int64)
    times, cpu_times, decision, attempts, effort = [], [], [], [], []
    for k in range(WARMUP_STEPS + repeat):
        snap = pool[k % POOL]
        signals = StepSignals(t=T0 + k, violating=violating.copy(), p_now=p, **snap)
        in_hard_reset = countdown > 0
        start, cpu_start = time.perf_counter(), time.process_time()
        assignment.begin_step(in_hard_reset)
        free = assignment.free_humans()
        if observe is not None and free > 0 and k >= WARMUP_STEPS:
            paused, cpu_paused = time.perf_counter(), time.process_time()
            observe(FleetState(signals, assignment.held.copy(), assignment.timer.copy(),
                               assignment.blocked.copy(), in_hard_reset.copy(), free))
            resumed, cpu_resumed = time.perf_counter(), time.process_time()
            start += resumed - paused
            cpu_start += cpu_resumed - cpu_paused
        policy.allocate(signals, assignment, connect)
        held = assignment.robot_held()
        step = assignment.end_step()
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        if k >= WARMUP_STEPS:
            times.append(elapsed)
            cpu_times.append(cpu)
            decision.append(free > 0)
            attempts.append(step.attempts)
            effort.append(step.effort)
        # A crude fleet between steps: held violators go through a hard reset, new
        # violations appear at a low rate.
        countdown[held & violating & ~in_hard_reset] = T_R
        countdown[countdown > 0] -= 1
        violating &= ~(in_hard_reset & (countdown == 0))
        violating |= fleet.random(n) < 0.002

    # Worst case: every human free at once (the first step, or a synchronised release).
    all_free = []
    for k in range(ALL_FREE_REPEATS):
        signals = StepSignals(t=T0 + k, violating=fleet.random(n) < 0.02, p_now=p, **pool[k])
        fresh = HumanAssignment(h, n, T_T, T_B)
        start = time.perf_counter()
        fresh.begin_step(None)
        policy.allocate(signals, fresh, connect)
        fresh.end_step()
        all_free.append(time.perf_counter() - start)

    ms, cpu_ms = 1e3 * np.asarray(times), 1e3 * np.asarray(cpu_times)
    decision = np.asarray(decision)
    return dict(
        decision_ms=float(np.median(ms[decision])) if decision.any() else float("nan"),
        decision_cpu_ms=float(np.median(cpu_ms[decision])) if decision.any() else float("nan"),
        all_steps_ms=float(np.median(ms)),
        mean_ms=float(ms.mean()),
        all_free_ms=float(1e3 * np.median(all_free)),
        decision_share=float(decision.mean()),
        attempts=float(np.mean(attempts)),
        effort=float(np.mean(effort)),
        decision_steps_ms=ms[decision].tolist(),
    )


def _blas_limit(threads: int | None):
    """Context limiting BLAS threads (threadpoolctl, installed with mlflow's scikit-learn);
    a no-op when threads is None or threadpoolctl is missing."""
    import contextlib

    if threads is None:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=threads, user_api="blas")


def coverage_check(n: int, h: int, seed: int = 0, snapshots: int = 3, task: str = TASK
                   ) -> dict[str, dict[str, float]]:
    """Expected coverage of the sparse path's picks against the exact dense greedy's, on
    `snapshots` steps of the bench's signals with all H humans free and nothing held.
    n-ASA: its list; ASA: its picks when every attempt connects (the greedy on
    p_hat x gain). Both scored by the exact F on the dense M (`expected_coverage`, p =
    the initial p). Two settings: "timed" (t = 3000, after the warm-up, so violating
    robots carry the 10^4 diagonal term) and "similarity" (t = t_W - 1: the diagonal is
    negative, floored at 0, so F is the similarity coverage alone). Returns
    {policy: {setting: median relative loss 1 - F(sparse) / F(dense), setting_max: the
    largest}}; a negative loss: the sparse greedy's picks happened to cover more."""
    from workers.allocation import (
        StepSignals,
        expected_coverage,
        load_task_hyperparams,
        make_policy,
    )
    from workers.allocation.submodular import facility_matrix_T
    from workers.assignment import HumanAssignment

    table = load_task_hyperparams(task)
    rng = np.random.default_rng(seed)
    pool = signal_pool(n, rng)[:snapshots]
    p = np.where(rng.permutation(n) < round(0.7 * n), 0.9, 0.1)
    violating = [rng.random(n) < 0.02 for _ in pool]
    out: dict[str, dict[str, float]] = {}
    for name in ("n_asa", "asa"):
        losses: dict[str, list[float]] = {"timed": [], "similarity": []}
        for setting, t in (("timed", T0), ("similarity", int(table[name]["t_W"]) - 1)):
            for snap, viol in zip(pool, violating, strict=True):
                signals = StepSignals(t=t, violating=viol, p_now=p, **snap)
                F = {}
                for path in ("dense", "sparse"):
                    policy = make_policy(name, table[name], n, h, p, np.random.default_rng(seed),
                                         TOTAL_STEPS)
                    policy.sparse_rule = facility_rule(path)
                    if name == "n_asa":
                        picks = policy.priority_list(signals, np.zeros(n, dtype=bool), h)
                    else:
                        assignment = HumanAssignment(h, n, T_T, T_B)
                        assignment.begin_step(None)
                        made: list[int] = []
                        policy.allocate(signals, assignment,
                                        lambda j, made=made: made.append(j) or True)
                        picks = made
                    MT, rows = facility_matrix_T(signals, policy.params)
                    F[path] = expected_coverage(MT.T, p, picks)
                    del MT
                losses[setting].append(1.0 - F["sparse"] / F["dense"] if F["dense"] else 0.0)
        out[name] = {**{s: float(np.median(v)) for s, v in losses.items()},
                     **{f"{s}_max": float(np.max(v)) for s, v in losses.items()}}
    return out


def run(robots: int = 100, humans: int = 5, repeat: int = 200, json_out: bool = False,
        task: str = TASK, seed: int = 0, blas_threads: int | None = None,
        policies: tuple[str, ...] | None = None, both_paths: bool = False,
        check_exact: bool = False) -> dict[str, float]:
    """Time every policy (or `policies`); print a table, or with json_out exactly one JSON
    object {policy: median ms per decision step}; return that dict. both_paths: ASA and
    n-ASA also on the path the fleet size does not default to ("asa (dense)" / "asa
    (sparse)" rows, rules.md#policy-sparse); check_exact: print the sparse path's coverage
    loss against the exact dense greedy (`coverage_check`)."""
    from workers.allocation import POLICIES, load_task_hyperparams
    from workers.allocation.sparse import DEFAULT_RULE

    if robots < 1 or humans < 0 or repeat < 1:
        raise ValueError(f"bench allocation: need robots >= 1, humans >= 0, repeat >= 1; got "
                         f"robots={robots}, humans={humans}, repeat={repeat}")
    table = load_task_hyperparams(task)
    names = [name for name in POLICIES if name in table and (not policies or name in policies)]
    other = "dense" if DEFAULT_RULE.sparse_for(robots) else "sparse"
    with _blas_limit(blas_threads):
        results = {}
        for name in names:
            results[name] = time_policy(name, table[name], robots, humans, repeat, seed)
            if both_paths and name in ("asa", "n_asa"):
                results[f"{name} ({other})"] = time_policy(name, table[name], robots, humans,
                                                           repeat, seed, path=other)
        check = coverage_check(robots, humans, seed, task=task) if check_exact else None
    # null when a policy never had a free human to decide for (nothing to time).
    headline = {name: round(r["decision_ms"], 4) if np.isfinite(r["decision_ms"]) else None
                for name, r in results.items()}
    if json_out:
        print(json.dumps(headline))
        return headline

    from pipeline.bench import print_table

    targets = TARGET_MS.get((robots, humans), {})
    rows = []
    for name, r in results.items():
        target = targets.get(name)
        verdict = "-" if target is None else (
            f"{target:g} {'ok' if r['decision_ms'] <= target else 'MISSED'}")
        rows.append((name, f"{r['decision_ms']:.3f}", verdict, f"{r['decision_cpu_ms']:.3f}",
                     f"{r['all_steps_ms']:.3f}", f"{r['mean_ms']:.3f}",
                     f"{r['all_free_ms']:.3f}", f"{r['decision_share']:.2f}",
                     f"{r['attempts']:.2f}", f"{r['effort']:.2f}"))
    print_table(
        f"allocation ms per fleet step: N={robots}, H={humans}, {repeat} steps, "
        f"{task} hyperparameters, BLAS threads {blas_threads or 'default'}, ASA / n-ASA "
        f"{'sparse (cells)' if DEFAULT_RULE.sparse_for(robots) else 'dense'}",
        ("policy", "decision", "target", "cpu", "all", "mean", "burst", "share", "attempts",
         "effort"), rows,
        caption="decision = median over steps with a free human (the --json number); "
                "cpu = its process CPU time; all = median over all steps; "
                "burst = all H humans free; share = fraction of decision steps",
        min_width=100)
    if check is not None:
        for name, c in check.items():
            print(f"{name} sparse vs exact dense greedy, relative loss of expected coverage "
                  f"(median / max over 3 steps, all H free): {c['timed']:.2e} / "
                  f"{c['timed_max']:.2e} at t = {T0}; similarity only (t < t_W): "
                  f"{c['similarity']:.2e} / {c['similarity_max']:.2e}")
    return headline


def time_pack_allocation(config: str, task: str, jobs: int, workers: list[int], steps: int,
                         seed: int = 0) -> dict[int, dict[str, float]]:
    """A pack's allocation alone (`workers.pack_allocation`): the first `jobs` jobs of the
    config's `task` jobs (their policies, networks and humans; the list repeats when short),
    N = 100, fed the same synthetic signal stream (`signal_pool`, about 2% of robots
    violating) for `steps` steps from t = 3000, once per worker count (0: the pack's own
    process). Returns {workers: {median_ms, mean_ms}} per step (all K jobs)."""
    import tempfile
    from pathlib import Path

    from pipeline.bench.sweep import config_specs
    from workers.job import JobParts
    from workers.pack_allocation import make_allocation

    n, start = 100, 3000
    out: dict[int, dict[str, float]] = {}
    rng = np.random.default_rng(seed)
    pool = signal_pool(n * jobs, rng)
    for snap in pool:  # the dtypes a pack passes, converted before any timing
        snap["states"] = snap["states"].astype(np.float32)
        snap["actions"] = snap["actions"].astype(np.float32)
    after_pool = rng.bit_generator.state  # each worker count gets the same violating draws
    with tempfile.TemporaryDirectory() as tmp:
        specs = config_specs(config, task, start + steps, Path(tmp), "cpu", "cpu", 1)
        specs = (specs * -(-jobs // len(specs)))[:jobs]
        for w in workers:
            rng.bit_generator.state = after_pool
            parts = [JobParts({**s, "out_dir": f"{s['out_dir']}-{i}-w{w}"})
                     for i, s in enumerate(specs)]
            allocation = make_allocation(parts, n, w, pool[0]["states"],
                                         pool[0]["actions"].shape[1])
            alive, times = np.ones(jobs, dtype=bool), []
            no_resets = np.zeros(n * jobs, dtype=bool)
            try:
                for t in range(steps):
                    snap = pool[t % len(pool)]
                    goal = {j: snap["goal_risk"][j * n:(j + 1) * n] for j in range(jobs)}
                    violating = rng.random(n * jobs) < 0.02
                    started = time.perf_counter()
                    _, _, failures = allocation.step(
                        start + t, alive, no_resets, snap["uncertainty"], snap["risk"], goal,
                        violating, snap["states"], snap["actions"])
                    times.append(time.perf_counter() - started)
                    if failures:
                        raise RuntimeError(next(iter(failures.values())))
            finally:
                allocation.close()
            out[w] = {"median_ms": 1e3 * float(np.median(times)),
                      "mean_ms": 1e3 * float(np.mean(times))}
    return out


REFERENCE_SIZES = (100, 300, 1000, 3000, 10000)
REFERENCE_CAP_S = 10.0
REFERENCE_STEPS = 10
AGREEMENT_MAX_ROBOTS = 1000
AGREEMENT_SNAPSHOTS = 3


def reference_agreement(name: str, cls: type, hyper: dict, n: int, h: int, seed: int = 0,
                        snapshots: int = AGREEMENT_SNAPSHOTS) -> dict[str, float] | None:
    """Do the reference's ASA / n-ASA pick the robots ours picks on the same inputs? On
    `snapshots` of the bench's signals with all H humans free, nothing held and every
    attempt connecting (ASA) or the whole list (n-ASA), in two settings: "timed" (t = 3000,
    violations weigh alpha_K) and "similarity" (t = t_W - 1, the similarity coverage
    alone). Returns {setting: mean over snapshots of |ours & theirs| / max(|ours|,
    |theirs|), setting_same: fraction of snapshots with the same picks in the same order};
    None when the reference cannot run this size (`ReferenceRunner.refusal`)."""
    from pipeline.bench.reference import ReferenceRunner
    from workers.allocation import StepSignals, make_policy
    from workers.assignment import HumanAssignment

    rng = np.random.default_rng(seed)
    pool = signal_pool(n, rng)[:snapshots]
    p = np.where(rng.permutation(n) < round(0.7 * n), 0.9, 0.1)
    violating = [rng.random(n) < 0.02 for _ in pool]
    out: dict[str, float] = {}
    for setting, t in (("timed", T0), ("similarity", int(hyper["t_W"]) - 1)):
        shares, same = [], []
        for snap, viol in zip(pool, violating, strict=True):
            signals = StepSignals(t=t, violating=viol, p_now=p, **snap)
            runner = ReferenceRunner(name, cls, hyper, n, h, p, TOTAL_STEPS, T_T, seed)
            empty = FleetState(signals, np.full(h, -1), np.zeros(h, dtype=np.int64),
                               np.zeros(h, dtype=np.int64), np.zeros(n, dtype=bool), h)
            if runner.refusal(empty) is not None:
                return None
            theirs = runner.picks_all_free(signals)
            policy = make_policy(name, hyper, n, h, p, np.random.default_rng(seed), TOTAL_STEPS)
            if name == "n_asa":
                ours = [int(j) for j in policy.priority_list(signals, np.zeros(n, dtype=bool), h)]
            else:
                assignment = HumanAssignment(h, n, T_T, T_B)
                assignment.begin_step(None)
                ours = []
                policy.allocate(signals, assignment, lambda j, made=ours: made.append(int(j)) or True)
            shares.append(len(set(ours) & set(theirs)) / max(len(ours), len(theirs), 1))
            same.append(ours == theirs)
        out[setting] = float(np.mean(shares))
        out[f"{setting}_same"] = float(np.mean(same))
    return out


def run_reference(reference: str | Path, sizes: tuple[int, ...] = REFERENCE_SIZES,
                  repeat: int = 200, reference_steps: int = REFERENCE_STEPS,
                  cap_s: float = REFERENCE_CAP_S, json_out: bool = False, task: str = TASK,
                  seed: int = 0, policies: tuple[str, ...] | None = None,
                  agreement_max_robots: int = AGREEMENT_MAX_ROBOTS) -> dict:
    """Ours and the authors' reference implementation (a checkout at `reference`, see
    `pipeline.bench.reference`) side by side, per policy, for each N in `sizes` with
    H = max(1, N // 20). Ours runs its `repeat` fleet steps as `run` does; the fleet states
    of its first `reference_steps` decision steps are given to the reference, step by step.
    Both numbers are medians over those same decision steps, in ms per decision step. A
    policy's reference stops (for that N and every larger one) at the first step that runs
    past `cap_s` seconds, that it cannot run (memory, n-ASA's 2^k outcomes) or that fails.
    ASA / n-ASA up to `agreement_max_robots` robots: `reference_agreement` too. Prints a
    table (or with json_out one JSON object) and returns {"reference", "rows", ...}."""
    from pipeline.bench.reference import (
        ReferenceError,
        ReferenceRunner,
        checkout_commit,
        load_reference,
        median_ms,
    )
    from workers.allocation import POLICIES, load_task_hyperparams

    if not sizes or min(sizes) < 1:
        raise ReferenceError(f"need robot counts >= 1, got {list(sizes)}", "--sizes")
    if repeat < 1 or reference_steps < 1:
        raise ReferenceError(f"need --repeat >= 1 and --reference-steps >= 1, got {repeat} "
                             f"and {reference_steps}", "--reference-steps")
    if not cap_s > 0:
        raise ReferenceError(f"the cap must be > 0 seconds, got {cap_s}", "--cap")
    table = load_task_hyperparams(task)
    names = [name for name in POLICIES if name in table and (not policies or name in policies)]
    classes = load_reference(reference, names)  # every problem reported before any timing
    stopped: dict[str, str] = {}
    rows, agreement = [], []
    for n in sizes:
        h = max(1, n // 20)
        for name in names:
            states: list[FleetState] = []
            ours = time_policy(name, table[name], n, h, repeat, seed,
                               observe=lambda s, states=states: len(states) < reference_steps
                               and states.append(s))
            row = dict(N=n, H=h, policy=name, ours_ms=median_ms(
                ours["decision_steps_ms"][:len(states)]), ours_all_ms=ours["decision_ms"],
                reference_ms=None, similarity_ms=None, ratio=None, steps=0, status="ok",
                why="")
            if not states:
                row.update(status="no decision step", why="no step had a free human")
            elif name in stopped:
                row.update(status="not run", why=stopped[name])
            else:
                p = states[0].signals.p_now
                history = [dict(goal_risk=s.signals.goal_risk, uncertainty=s.signals.uncertainty)
                           for s in states] if name == "ft" else None
                try:
                    runner = ReferenceRunner(name, classes[name], table[name], n, h, p,
                                             TOTAL_STEPS, T_T, seed,
                                             history_steps=T0 if name == "ft" else 0,
                                             history=history)
                    steps = [runner.step(states[0], cap_s)]
                    while steps[-1].status == "ok" and len(steps) < len(states):
                        steps.append(runner.step(states[len(steps)], cap_s))
                except ReferenceError:
                    raise
                except Exception as e:  # noqa: BLE001 - their constructor failed
                    from pipeline.bench.reference import ReferenceStep

                    steps = [ReferenceStep(None, status="error", why=f"{type(e).__name__}: {e}")]
                done = [s for s in steps if s.status == "ok"]
                last = steps[-1]
                row.update(steps=len(done))
                if last.status == "ok":
                    ref = median_ms([s.ms for s in done])
                    row.update(reference_ms=ref, similarity_ms=median_ms(
                        [s.similarity_ms for s in done]),
                        ratio=ref / row["ours_ms"] if row["ours_ms"] else None)
                else:
                    why = last.why if last.status != "cap" else (
                        f"a step ran {last.ms / 1e3:.1f} s, past the {cap_s:g} s cap"
                        f"{_cap_detail(name, states[len(steps) - 1], last, h)}")
                    row.update(status=last.status, why=why,
                               reference_ms=last.ms if last.status == "cap" else None)
                    stopped[name] = f"stopped at N = {n}: {why}"
                if (last.status == "ok" and name in ("asa", "n_asa")
                        and n <= agreement_max_robots):
                    share = reference_agreement(name, classes[name], table[name], n, h, seed)
                    if share is not None:
                        agreement.append(dict(N=n, H=h, policy=name, **share))
            rows.append(row)
            if not json_out:
                print(_reference_line(row, cap_s), flush=True)
    result = dict(reference=dict(dir=str(reference), commit=checkout_commit(reference)),
                  task=task, repeat=repeat, reference_steps=reference_steps, cap_s=cap_s,
                  rows=rows, agreement=agreement)
    if json_out:
        print(json.dumps(result))
        return result
    from pipeline.bench import print_table

    print_table(
        f"allocation ms per decision step, ours vs the reference "
        f"({result['reference']['commit'] or 'checkout'} at {reference}); {task} "
        f"hyperparameters, H = N / 20, medians over the first {reference_steps} decision "
        f"steps of {repeat}",
        ("N", "H", "policy", "ours ms", "reference ms", "ratio", "note"),
        [(f"{r['N']}", f"{r['H']}", r["policy"], _ms(r["ours_ms"]), _reference_ms(r, cap_s),
          "-" if r["ratio"] is None else f"{r['ratio']:.1f}x", _note(r)) for r in rows],
        caption="ratio = reference / ours; reference ASA / n-ASA include their (N, N) "
                "similarity matrices (note)", min_width=120)
    for a in agreement:
        print(f"agreement N={a['N']} H={a['H']} {a['policy']}: shared picks {a['timed']:.2f} "
              f"(same list {a['timed_same']:.2f}) at t = {T0}; {a['similarity']:.2f} "
              f"(same {a['similarity_same']:.2f}) at t < t_W")
    return result


def _cap_detail(name: str, state: FleetState, step, h: int) -> str:
    """What the capped step had to do: ASA's picks made of its free humans, n-ASA's picks
    to enumerate (the reference places H minus the kept humans, blocked ones included)."""
    if name == "asa":
        return f" ({len(step.picks)} of {state.free} free humans placed)"
    if name == "n_asa":
        k = h - int(np.count_nonzero(state.held >= 0))
        return f" ({k} humans to place, up to 2^{k} link outcomes)"
    return ""


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}" if value < 10 else f"{value:,.1f}"


def _reference_ms(row: dict, cap_s: float) -> str:
    if row["status"] == "cap":
        return f"> {1e3 * cap_s:,.0f}"
    return _ms(row["reference_ms"])


def _note(row: dict) -> str:
    if row["status"] != "ok":
        return f"{row['status']}: {row['why']}"
    if row["similarity_ms"]:
        return f"{row['steps']} steps; similarity {_ms(row['similarity_ms'])} ms of it"
    return f"{row['steps']} steps"


def _reference_line(row: dict, cap_s: float) -> str:
    return (f"N={row['N']} H={row['H']} {row['policy']}: ours {_ms(row['ours_ms'])} ms, "
            f"reference {_reference_ms(row, cap_s)} ms ({_note(row)})")

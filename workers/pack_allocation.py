"""Allocation of a pack's jobs (rules.md#step-3-assignment, steps 2-4), in the pack's process or on
worker processes.

Each job's allocation is its own: its human assignment, its policy (with the generator it
draws from), its network and its link generator. Nothing in one job's allocation reads
another's, so the K jobs can be split over W worker processes, each running its block of
jobs one after another, and every job draws and decides exactly what it would in the
pack's own process (tests/test_pack.py checks the files bit for bit).

- `InProcessAllocation`: in this process (K small, or no spare cores): the keep rule, the
  close of the step (`AssignmentPack`) and the threshold shares for all its jobs at once,
  the policies' attempts job after job, for the jobs with a free human.
- `PooledAllocation`: W forked workers; the step's signals go to them through shared
  memory (anonymous shared mappings made before the fork), the held robots and the effort
  counts come back the same way, and a pipe per worker carries only the step number and
  the jobs that failed. Workers are forked, not spawned: they inherit the jobs' fresh
  allocation state (nothing is pickled) and touch no GPU.

W is the caller's (`run_pack(..., allocation_workers=W)`, `fleetpipe bench sweep
--allocation-workers 0,8`); the default is 0. On the 2-core machine a pool gains nothing
(docs/benchmarks.md, "Packed jobs"): each worker's share of the jobs ran about 25% slower
than in the pack's process (it wakes on an idle core every step), which ate what the
second core gave.
"""

from __future__ import annotations

import dataclasses
import mmap
import multiprocessing
import traceback
from collections.abc import Sequence

import numpy as np

from workers.assignment import AssignmentPack, HumanAssignment, StepEffort

# A step's effort row: `StepEffort`'s fields in order (effort, holding, attempts, failures,
# blocked_at_start, switches).
EFFORT_FIELDS = len(dataclasses.fields(StepEffort))
EFFORT_COLUMN = {f.name: i for i, f in enumerate(dataclasses.fields(StepEffort))}
# The per-robot inputs of a step, as the workers read them from the shared buffers.
_SIGNALS = ("in_hard_reset", "uncertainty", "risk", "goal_risk", "violating", "states",
            "actions")


def allocate_step(policy, assignment: HumanAssignment, network, link_rng, t: int,
                  uncertainty: np.ndarray, risk: np.ndarray, goal_risk: np.ndarray | None,
                  violating: np.ndarray, states: np.ndarray, actions: np.ndarray):
    """Step 3 of one job's fleet step, between its assignment's begin and end of the step
    (steps 2 and 4, `AssignmentPack`): the policy's attempts, each link drawn from
    `link_rng` at the network's current p. Returns the step's `StepSignals`."""
    from workers.allocation import StepSignals
    from workers.networks import connect

    p_now = network.p(t)
    signals = StepSignals(t=t, uncertainty=uncertainty, risk=risk, goal_risk=goal_risk,
                          violating=violating, states=states, actions=actions, p_now=p_now)
    policy.allocate(signals, assignment, lambda i: bool(connect(link_rng, p_now[i])))
    return signals


class _JobState:
    """One job's allocation state (what `allocate_step` needs) from its `JobParts`, its
    assignment a row of the pack's `AssignmentPack`."""

    def __init__(self, parts, assignment: HumanAssignment) -> None:
        self.parts = parts
        self.assignment = assignment

    def step(self, t: int, rows: slice, uncertainty, risk, goal_risk, violating, states,
             actions):
        p = self.parts
        return allocate_step(p.allocator, self.assignment, p.network, p.link_rng, t,
                             uncertainty[rows], risk[rows],
                             goal_risk if p.uses_goal else None, violating[rows],
                             states[rows], actions[rows])

    def signals_summary(self) -> dict | None:
        """The signals.json payload, or None when the job records no signals."""
        p = self.parts
        return (p.allocator.summary(p.hyper, p.spec["signals_at"]) if p.spec["signals"]
                else None)


class InProcessAllocation:
    """The K jobs' allocation in this process: steps 2 and 4 (the keep rule, the close of
    the step) and the threshold shares for all jobs at once, step 3 (the policy's
    attempts) job after job, for the jobs that have a free human to send (or whose policy
    must see every step: `JobParts.every_step`). A policy called with no free human does
    nothing and draws nothing, so leaving it out changes no number."""

    def __init__(self, parts: Sequence, n: int) -> None:
        from workers.signal_log import ThresholdShares

        self.n = n
        specs = [p.spec for p in parts]
        self.pack = AssignmentPack([s["n_humans"] for s in specs], n,
                                   [s["t_T"] for s in specs], [s["t_B"] for s in specs])
        self.jobs = [_JobState(p, self.pack.job(j)) for j, p in enumerate(parts)]
        self.shares = ThresholdShares([p.hyper for p in parts],
                                      [hasattr(p.policy, "combined_z") for p in parts])
        self.every_step = np.array([p.every_step for p in parts], dtype=bool)

    def step(self, t: int, alive: np.ndarray, in_hard_reset: np.ndarray,
             uncertainty: np.ndarray, risk: np.ndarray, goal_risk: dict[int, np.ndarray],
             violating: np.ndarray, states: np.ndarray, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, dict[int, str]]:
        """Steps 2-4 of every alive job; arrays over all K x N robots, job-major, and
        goal_risk {job: (N,)}. Returns (held (K*N,) bool, efforts (K, EFFORT_FIELDS) int64:
        each job's `StepEffort` as a row, zero for a job that did not allocate, {job:
        traceback} for the jobs whose allocation raised)."""
        n, k = self.n, len(self.jobs)
        live = np.flatnonzero(alive)
        self.pack.begin_step(live, in_hard_reset.reshape(k, n)[live])
        self.shares.count(live, violating.reshape(k, n)[live],
                          {"uncertainty": uncertainty.reshape(k, n)[live],
                           "risk": risk.reshape(k, n)[live]})
        deciding = live[(self.pack.free_humans(live) > 0) | self.every_step[live]]
        failures: dict[int, str] = {}
        for j in deciding:
            j = int(j)
            rows = slice(j * n, (j + 1) * n)
            try:
                signals = self.jobs[j].step(t, rows, uncertainty, risk, goal_risk.get(j),
                                            violating, states, actions)
                if self.shares.counts_z[j]:  # after allocate: the policy observed the step
                    self.shares.count_z(j, self.jobs[j].parts.policy.combined_z(signals),
                                        violating[rows])
            except Exception:  # noqa: BLE001 - this job fails, the pack goes on
                failures[j] = traceback.format_exc()
        efforts = np.zeros((k, EFFORT_FIELDS), dtype=np.int64)
        efforts[live] = self.pack.end_step(live)
        held = self.pack.holder >= 0
        held[~alive] = False
        if failures:
            efforts[list(failures)] = 0
            held[list(failures)] = False
        return held.reshape(-1), efforts, failures

    def summaries(self, job: int) -> tuple[dict, dict | None]:
        """(threshold shares for summary.json, the signals.json payload or None)."""
        return self.shares.summary(job), self.jobs[job].signals_summary()

    def close(self) -> None:
        return None


def _shared(shape: tuple[int, ...], dtype) -> np.ndarray:
    """A zeroed array in an anonymous shared mapping (shared with processes forked later)."""
    dtype = np.dtype(dtype)
    size = max(int(np.prod(shape)) * dtype.itemsize, 1)
    return np.frombuffer(mmap.mmap(-1, size), dtype=dtype, count=int(np.prod(shape))
                         ).reshape(shape)


class PooledAllocation:
    """The K jobs' allocation on `workers` forked processes, worker w running the jobs
    `blocks[w]` (contiguous, as even as possible). Same interface as
    `InProcessAllocation`; the obs dtype and the dimensions are fixed at construction."""

    def __init__(self, parts: Sequence, n: int, workers: int, obs_dim: int, act_dim: int,
                 obs_dtype, act_dtype=np.float32) -> None:
        k = len(parts)
        self.n, self.k = n, k
        kn = k * n
        self.buf = {
            "alive": _shared((k,), bool), "in_hard_reset": _shared((kn,), bool),
            "uncertainty": _shared((kn,), np.float64), "risk": _shared((kn,), np.float64),
            "goal_risk": _shared((kn,), np.float64), "violating": _shared((kn,), bool),
            "states": _shared((kn, obs_dim), obs_dtype),
            "actions": _shared((kn, act_dim), act_dtype),
            "held": _shared((kn,), bool),
            "efforts": _shared((k, EFFORT_FIELDS), np.int64),
        }
        edges = np.linspace(0, k, workers + 1).round().astype(int)
        self.blocks = [range(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:],
                                                              strict=True) if b > a]
        context = multiprocessing.get_context("fork")
        self.conns, self.procs = [], []
        for block in self.blocks:
            mine, theirs = context.Pipe()
            proc = context.Process(target=_serve, args=(theirs, parts, block, n, self.buf),
                                   daemon=True, name=f"fleetpipe-allocation-{block.start}")
            proc.start()
            theirs.close()
            self.conns.append(mine)
            self.procs.append(proc)
        self.lost: set[int] = set()  # workers that died

    def step(self, t, alive, in_hard_reset, uncertainty, risk, goal_risk, violating,
             states, actions):
        """As `InProcessAllocation.step`."""
        buf, n = self.buf, self.n
        for name, x in (("states", states), ("actions", actions)):
            if x.dtype != buf[name].dtype:  # a cast would change what the policies see
                raise TypeError(f"PooledAllocation: {name} are {x.dtype}, the buffers "
                                f"{buf[name].dtype}")
        buf["alive"][:] = alive
        buf["in_hard_reset"][:] = in_hard_reset
        buf["uncertainty"][:] = uncertainty
        buf["risk"][:] = risk
        for j, g in goal_risk.items():
            buf["goal_risk"][j * n:(j + 1) * n] = g
        buf["violating"][:] = violating
        buf["states"][:] = states
        buf["actions"][:] = actions
        live = [w for w in range(len(self.blocks)) if w not in self.lost]
        for w in live:
            self._send(w, ("step", t))
        failures: dict[int, str] = {}
        for w in live:
            failures.update(self._recv(w, alive))
        held = buf["held"].copy()
        efforts = buf["efforts"].copy()
        # Rows of jobs that did not allocate this step are zero, as in process.
        efforts[~alive] = 0
        if failures:
            efforts[list(failures)] = 0
        return held, efforts, failures

    def _send(self, w: int, message) -> None:
        try:
            self.conns[w].send(message)
        except (BrokenPipeError, OSError):
            pass  # the reply's EOF reports it

    def _recv(self, w: int, alive: np.ndarray) -> dict[int, str]:
        try:
            return self.conns[w].recv()
        except (EOFError, OSError):
            self.lost.add(w)
            # The pipe's EOF comes as the worker's descriptors close, before the kernel
            # lets its parent reap it: exitcode is None until the process is joined.
            proc = self.procs[w]
            proc.join(timeout=10)
            if proc.is_alive():  # the pipe closed but the process lives on: end it
                proc.kill()
                proc.join(timeout=5)
            code = proc.exitcode
            return {j: f"allocation worker {w} (jobs {self.blocks[w].start}.."
                       f"{self.blocks[w].stop - 1}) exited (code {code})\n"
                    for j in self.blocks[w] if alive[j]}

    def summaries(self, job: int) -> tuple[dict, dict | None]:
        w = next(i for i, block in enumerate(self.blocks) if job in block)
        self._send(w, ("summaries", job))
        reply = self.conns[w].recv()
        if isinstance(reply, str):
            raise RuntimeError(reply)
        return reply

    def close(self) -> None:
        for w in range(len(self.blocks)):
            self._send(w, ("stop",))
        for proc in self.procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        for conn in self.conns:
            conn.close()


def _serve(conn, parts: Sequence, block: range, n: int, buf: dict[str, np.ndarray]) -> None:
    """A worker: at every ("step", t), an `InProcessAllocation` of the jobs of `block` on
    copies of their rows (a policy may keep what it was given; the buffers change next
    step); their held robots and effort counts go into the shared buffers, the reply is
    {job: traceback} of the jobs that failed. ("summaries", j) -> job j's summaries;
    ("stop",) ends it."""
    local = InProcessAllocation([parts[j] for j in block], n)
    first, rows = block.start, slice(block.start * n, block.stop * n)
    while True:
        try:
            message = conn.recv()
        except EOFError:
            return
        if message[0] == "stop":
            return
        if message[0] == "summaries":
            try:
                conn.send(local.summaries(message[1] - first))
            except Exception:  # noqa: BLE001 - reported to the pack
                conn.send(traceback.format_exc())
            continue
        mine = {name: buf[name][rows].copy() for name in _SIGNALS}
        goal = {i: mine["goal_risk"][i * n:(i + 1) * n] for i in range(len(block))}
        held, efforts, failures = local.step(
            message[1], buf["alive"][first:block.stop].copy(), mine["in_hard_reset"],
            mine["uncertainty"], mine["risk"], goal, mine["violating"], mine["states"],
            mine["actions"])
        buf["held"][rows] = held
        buf["efforts"][first:block.stop] = efforts
        conn.send({first + i: error for i, error in failures.items()})


def make_allocation(parts: Sequence, n: int, workers: int, states: np.ndarray,
                    act_dim: int, act_dtype=np.float32
                    ) -> InProcessAllocation | PooledAllocation:
    """`PooledAllocation` with `workers` processes (where fork exists), else in process;
    `states` (K*N, D): the first observations (their dtype sizes the buffers)."""
    if workers >= 2 and "fork" in multiprocessing.get_all_start_methods():
        return PooledAllocation(parts, n, workers, states.shape[1], act_dim, states.dtype,
                                act_dtype)
    return InProcessAllocation(parts, n)

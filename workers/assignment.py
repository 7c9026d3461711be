"""Human assignment protocol and effort accounting (rules.md#step-3-assignment, steps 2-4 and 8).

A small state object updated in place with arrays. One fleet step is

    assignment.begin_step(in_hard_reset)      # step 2: keep rule, blocked-at-start recorded
    policy.allocate(signals, assignment, connect)   # step 3: attempts via attempt()/walk()
    effort = assignment.end_step()            # step 4: blocked countdowns, timers advance

Timing semantics (step indices t; t_T, t_B as given to the constructor):

* A success at step t sets the human's timer to 0; `end_step` adds 1 to the timer of every
  holding human. At `begin_step` of step t + k the timer is k, and the human is kept while
  k < t_T or while its robot is in hard reset. So a hold lasts exactly max(t_T, 1) steps
  (t, ..., t + t_T - 1) unless a hard reset prolongs it; the human is released at the start
  of step t + t_T and may be assigned again in that same step (to any robot, its old one
  included: that is a fresh attempt with a fresh connection draw).
* A failed attempt at step t sets the human's blocked countdown to t_B; `end_step`
  decrements it. The human counts as a failed attempt at step t, as blocked at the start
  of steps t + 1, ..., t + t_B - 1, and is free again at step t + t_B. A failure therefore
  costs exactly max(t_B, 1) effort units and max(t_B, 1) steps of that human.
* Each human makes at most one attempt per step and each robot receives at most one
  attempt per step (a failed robot is not retried by the next human in the same step).
* "Next free human" = the free, unblocked human with the lowest index.
* Effort of a step = humans holding a robot after the step's attempts + failed attempts
  of this step + humans blocked at the start of this step (these three sets are disjoint,
  so effort <= H). A switch = a successful attempt by a human on a robot other than the
  last robot it held (its first ever hold is not a switch).

Differences from the reference implementation, both following rules.md#step-2-keep-rule
literally: released humans are released before any attempt, so the robot a human just left
is not "held" and can be re-attempted; and a human released with nothing to do simply
becomes free.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepEffort:
    """One step's accounting (counts of humans or attempts)."""

    effort: int  # holding + failures + blocked_at_start
    holding: int  # humans holding a robot after this step's attempts
    attempts: int  # connection attempts this step
    failures: int  # failed attempts this step
    blocked_at_start: int  # humans blocked when the step began
    switches: int  # successful attempts on a robot other than the human's last one


# A job's per-step counters: the columns of `AssignmentPack.counts`.
_IN_STEP, _FREE_AT_START, _N_FREE, _BLOCKED_AT_START, _ATTEMPTS, _FAILURES, _SWITCHES = range(7)


class AssignmentPack:
    """The human assignments of K jobs of N robots each, job j with H_j humans, as (K, H)
    arrays (H = max H_j; the columns past a job's H_j are never free), so that the keep
    rule (step 2) and the close of the step (step 4) run for many jobs in one call. Each
    job's attempts (step 3) go through its `HumanAssignment`, `job(j)`, whose arrays are
    views of these rows. A job's numbers are those of the job alone: the same operations on
    its own row."""

    def __init__(self, n_humans: Sequence[int], n_robots: int, t_T: Sequence[int],
                 t_B: Sequence[int]) -> None:
        for j in range(len(n_humans)):
            for name, value, low in (("n_humans", n_humans[j], 0), ("n_robots", n_robots, 1),
                                     ("t_T", t_T[j], 0), ("t_B", t_B[j], 0)):
                if int(value) != value or value < low:
                    raise ValueError(f"HumanAssignment: {name} must be an integer >= {low}, "
                                     f"got {value!r}")
        k, self.n_robots = len(n_humans), int(n_robots)
        self.k = k
        self.n_humans = np.asarray(n_humans, dtype=np.int64).reshape(k)
        h = int(self.n_humans.max(initial=0))
        self.t_T = np.asarray(t_T, dtype=np.int64).reshape(k, 1)
        self.t_B = np.asarray(t_B, dtype=np.int64).reshape(k, 1)
        self.present = np.arange(h)[None, :] < self.n_humans[:, None]  # (K, H) real humans
        self.held = np.full((k, h), -1, dtype=np.int64)
        self.timer = np.zeros((k, h), dtype=np.int64)
        self.blocked = np.zeros((k, h), dtype=np.int64)
        self.last_held = np.full((k, h), -1, dtype=np.int64)
        self.holder = np.full((k, self.n_robots), -1, dtype=np.int64)  # robot -> human
        self.attempted = np.zeros((k, self.n_robots), dtype=bool)  # robot attempted this step
        self.free_order = np.zeros((k, h), dtype=np.int64)  # free humans first, by index
        self.counts = np.zeros((k, 7), dtype=np.int64)  # the _IN_STEP .. _SWITCHES columns
        self._jobs = [HumanAssignment.view_of(self, j) for j in range(k)]

    def free_humans(self, jobs: np.ndarray) -> np.ndarray:
        """(k,) int64: the humans of each job of `jobs` that may still attempt a robot this
        step (as `HumanAssignment.free_humans`)."""
        return self.counts[jobs, _N_FREE]

    def job(self, j: int) -> HumanAssignment:
        """Job j's assignment (its arrays are views of row j)."""
        return self._jobs[j]

    def begin_step(self, jobs: np.ndarray | slice,
                   in_hard_reset: np.ndarray | None = None) -> None:
        """Step 2 of the jobs `jobs` ((k,) indices, or a slice of them): the keep rule and
        the humans blocked at the start of the step. in_hard_reset: (k, N) bool, robots
        idling in a hard reset (None: none are). A holding human is kept if its timer < t_T
        or its robot is in hard reset; others are released."""
        rows = _rows(jobs)
        if self.counts[rows, _IN_STEP].any():
            raise RuntimeError("HumanAssignment.begin_step called twice without end_step")
        held, timer = self.held[rows], self.timer[rows]  # views for a slice, else copies
        holding = held >= 0
        keep = holding & (timer < self.t_T[rows])
        if in_hard_reset is not None:
            keep |= holding & np.take_along_axis(in_hard_reset, np.where(holding, held, 0),
                                                 axis=1)
        release = holding & ~keep
        if release.any():
            which, _ = np.nonzero(release)
            job_index = (np.arange(self.k)[rows])[which]
            self.holder[job_index, held[release]] = -1
            held[release] = -1
            timer[release] = 0
            if not isinstance(rows, slice):
                self.held[rows], self.timer[rows] = held, timer
        blocked = self.blocked[rows]
        free = (held < 0) & (blocked == 0) & self.present[rows]
        self.attempted[rows] = False
        counts = self.counts[rows]
        counts[:, _IN_STEP] = 1
        counts[:, _FREE_AT_START] = counts[:, _N_FREE] = free.sum(axis=1)
        counts[:, _BLOCKED_AT_START] = (blocked > 0).sum(axis=1)
        counts[:, _ATTEMPTS:] = 0
        if not isinstance(rows, slice):
            self.counts[rows] = counts
        # Free humans in index order; attempts take them from the front.
        self.free_order[rows] = np.argsort(~free, axis=1, kind="stable")

    def end_step(self, jobs: np.ndarray | slice) -> np.ndarray:
        """Step 4 of the jobs `jobs`: decrement blocked countdowns, advance the timers of
        holding humans. Returns the step's accounting, (k, 6) int64 rows of `StepEffort`'s
        fields in order."""
        rows = _rows(jobs)
        counts = self.counts[rows]
        if not counts[:, _IN_STEP].all():
            raise RuntimeError("HumanAssignment.end_step called without begin_step")
        holds = self.held[rows] >= 0
        holding = holds.sum(axis=1)
        failures, blocked_at_start = counts[:, _FAILURES], counts[:, _BLOCKED_AT_START]
        efforts = np.stack([holding + failures + blocked_at_start, holding, counts[:, _ATTEMPTS],
                            failures, blocked_at_start, counts[:, _SWITCHES]], axis=1)
        blocked, timer = self.blocked[rows], self.timer[rows]
        np.subtract(blocked, 1, out=blocked, where=blocked > 0)
        timer += holds
        if not isinstance(rows, slice):
            self.blocked[rows], self.timer[rows] = blocked, timer
        self.counts[rows, _IN_STEP] = 0
        return efforts


def _rows(jobs: np.ndarray | slice) -> np.ndarray | slice:
    """`jobs` as a slice where they are consecutive (numpy then gives views, not copies)."""
    if isinstance(jobs, slice):
        return jobs
    jobs = np.asarray(jobs, dtype=np.int64)
    if len(jobs) and jobs[-1] - jobs[0] == len(jobs) - 1 and np.all(np.diff(jobs) == 1):
        return slice(int(jobs[0]), int(jobs[-1]) + 1)
    return jobs


class HumanAssignment:
    """Which robot each of H humans holds, with timers and blocked countdowns.

    Arrays (updated in place): `held (H,) int64` robot index or -1, `timer (H,) int64` steps
    on the current robot, `blocked (H,) int64` remaining blocked countdown, `last_held (H,)`
    the last robot each human held (-1 never). A job alone owns an `AssignmentPack` of one;
    a job of a pack is a view of its row (`AssignmentPack.job`).
    """

    def __init__(self, n_humans: int, n_robots: int, t_T: int, t_B: int) -> None:
        self._bind(AssignmentPack([n_humans], n_robots, [t_T], [t_B]), 0)

    @classmethod
    def view_of(cls, pack: AssignmentPack, j: int) -> HumanAssignment:
        """Job j of `pack`."""
        assignment = cls.__new__(cls)
        assignment._bind(pack, j)
        return assignment

    def _bind(self, pack: AssignmentPack, j: int) -> None:
        h = int(pack.n_humans[j])
        self._pack, self._row = pack, slice(j, j + 1)
        self.n_humans, self.n_robots = h, pack.n_robots
        self.t_T, self.t_B = int(pack.t_T[j, 0]), int(pack.t_B[j, 0])
        self.held, self.timer = pack.held[j, :h], pack.timer[j, :h]
        self.blocked, self.last_held = pack.blocked[j, :h], pack.last_held[j, :h]
        self._holder, self._attempted = pack.holder[j], pack.attempted[j]
        self._free_order, self._counts = pack.free_order[j], pack.counts[j]

    # -- step 2 -------------------------------------------------------------------------
    def begin_step(self, in_hard_reset: np.ndarray | None = None) -> None:
        """Apply the keep rule and record the humans blocked at the start of the step.

        in_hard_reset: (N,) bool, robots idling in a hard reset (None: none are). A holding
        human is kept if its timer < t_T or its robot is in hard reset; others are released.
        """
        if in_hard_reset is not None:
            in_hard_reset = np.asarray(in_hard_reset)
            if in_hard_reset.shape != (self.n_robots,) or in_hard_reset.dtype != bool:
                raise ValueError(f"begin_step: in_hard_reset must be a ({self.n_robots},) bool "
                                 f"array, got shape {in_hard_reset.shape} dtype {in_hard_reset.dtype}")
            in_hard_reset = in_hard_reset[None, :]
        self._pack.begin_step(self._row, in_hard_reset)

    # -- step 3 -------------------------------------------------------------------------
    def free_humans(self) -> int:
        """Humans that may still attempt a robot this step (not holding, not blocked, not
        tried yet)."""
        return int(self._counts[_N_FREE])

    def robot_held(self) -> np.ndarray:
        """(N,) bool: robots held by a human (a fresh array)."""
        return self._holder >= 0

    def robot_holder(self) -> np.ndarray:
        """(N,) int64: the human holding each robot, -1 none (a copy)."""
        return self._holder.copy()

    def attempted(self) -> np.ndarray:
        """(N,) bool: robots attempted this step (a copy)."""
        return self._attempted.copy()

    def attempt(self, robot: int, connected: bool) -> bool:
        """The next free human tries `robot`; `connected` is the link draw C ~ Bernoulli(p).

        Success: the human holds the robot, timer 0. Failure: the human is blocked for t_B
        steps (see the module docstring). Returns `connected`.
        """
        counts = self._counts
        if not counts[_IN_STEP]:
            raise RuntimeError("HumanAssignment.attempt called outside begin_step/end_step")
        robot = int(robot)
        if not 0 <= robot < self.n_robots:
            raise ValueError(f"attempt: robot {robot} out of range [0, {self.n_robots})")
        if counts[_N_FREE] == 0:
            raise RuntimeError("attempt: no free human left this step")
        if self._holder[robot] >= 0:
            raise ValueError(f"attempt: robot {robot} is already held by human {self._holder[robot]}")
        if self._attempted[robot]:
            raise ValueError(f"attempt: robot {robot} was already attempted this step")
        human = int(self._free_order[counts[_FREE_AT_START] - counts[_N_FREE]])  # lowest free
        self._attempted[robot] = True
        counts[_ATTEMPTS] += 1
        counts[_N_FREE] -= 1
        if connected:
            if self.last_held[human] >= 0 and self.last_held[human] != robot:
                counts[_SWITCHES] += 1
            self.held[human] = robot
            self.timer[human] = 0
            self.last_held[human] = robot
            self._holder[robot] = human
        else:
            counts[_FAILURES] += 1
            self.blocked[human] = self.t_B
        return bool(connected)

    def walk(self, priority: Iterable[int], connect: Callable[[int], bool]) -> None:
        """Walk a priority list: skip held or already attempted robots, one attempt per
        robot, the next free human each time, until the list or the free humans run out.

        connect(j) -> bool draws the link outcome for robot j; it is called only for robots
        actually attempted, in list order.
        """
        free = self.free_humans()  # each attempt takes exactly one free human
        for robot in priority:
            if free == 0:
                break
            robot = int(robot)
            if self._holder[robot] >= 0 or self._attempted[robot]:
                continue
            self.attempt(robot, bool(connect(robot)))
            free -= 1

    # -- step 4 -------------------------------------------------------------------------
    def end_step(self) -> StepEffort:
        """Close the step: decrement blocked countdowns, advance the timers of holding
        humans, return the step's accounting."""
        return StepEffort(*(int(x) for x in self._pack.end_step(self._row)[0]))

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

from collections.abc import Callable, Iterable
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


class HumanAssignment:
    """Which robot each of H humans holds, with timers and blocked countdowns.

    Arrays (updated in place): `held (H,) int64` robot index or -1, `timer (H,) int64` steps
    on the current robot, `blocked (H,) int64` remaining blocked countdown, `last_held (H,)`
    the last robot each human held (-1 never).
    """

    def __init__(self, n_humans: int, n_robots: int, t_T: int, t_B: int) -> None:
        for name, value, low in (("n_humans", n_humans, 0), ("n_robots", n_robots, 1),
                                 ("t_T", t_T, 0), ("t_B", t_B, 0)):
            if int(value) != value or value < low:
                raise ValueError(f"HumanAssignment: {name} must be an integer >= {low}, got {value!r}")
        self.n_humans, self.n_robots = int(n_humans), int(n_robots)
        self.t_T, self.t_B = int(t_T), int(t_B)
        self.held = np.full(self.n_humans, -1, dtype=np.int64)
        self.timer = np.zeros(self.n_humans, dtype=np.int64)
        self.blocked = np.zeros(self.n_humans, dtype=np.int64)
        self.last_held = np.full(self.n_humans, -1, dtype=np.int64)
        self._holder = np.full(self.n_robots, -1, dtype=np.int64)  # robot -> human
        # Per-step state.
        self._in_step = False
        self._attempted = np.zeros(self.n_robots, dtype=bool)  # robot attempted this step
        self._n_free = 0
        self._free_queue: list[int] = []
        self._blocked_at_start = 0
        self._attempts = self._failures = self._switches = 0

    # -- step 2 -------------------------------------------------------------------------
    def begin_step(self, in_hard_reset: np.ndarray | None = None) -> None:
        """Apply the keep rule and record the humans blocked at the start of the step.

        in_hard_reset: (N,) bool, robots idling in a hard reset (None: none are). A holding
        human is kept if its timer < t_T or its robot is in hard reset; others are released.
        """
        if self._in_step:
            raise RuntimeError("HumanAssignment.begin_step called twice without end_step")
        holding = self.held >= 0
        keep = holding & (self.timer < self.t_T)
        if in_hard_reset is not None:
            in_hard_reset = np.asarray(in_hard_reset)
            if in_hard_reset.shape != (self.n_robots,) or in_hard_reset.dtype != bool:
                raise ValueError(f"begin_step: in_hard_reset must be a ({self.n_robots},) bool "
                                 f"array, got shape {in_hard_reset.shape} dtype {in_hard_reset.dtype}")
            keep |= holding & in_hard_reset[np.where(holding, self.held, 0)]
        release = holding & ~keep
        self._holder[self.held[release]] = -1
        self.held[release] = -1
        self.timer[release] = 0
        self._blocked_at_start = int(np.count_nonzero(self.blocked > 0))
        self._attempted[:] = False
        self._attempts = self._failures = self._switches = 0
        # Free humans in index order; attempts take them from the front.
        self._free_queue = np.flatnonzero((self.held < 0) & (self.blocked == 0)).tolist()
        self._n_free = len(self._free_queue)
        self._in_step = True

    # -- step 3 -------------------------------------------------------------------------
    def free_humans(self) -> int:
        """Humans that may still attempt a robot this step (not holding, not blocked, not
        tried yet)."""
        return self._n_free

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
        if not self._in_step:
            raise RuntimeError("HumanAssignment.attempt called outside begin_step/end_step")
        robot = int(robot)
        if not 0 <= robot < self.n_robots:
            raise ValueError(f"attempt: robot {robot} out of range [0, {self.n_robots})")
        if self._n_free == 0:
            raise RuntimeError("attempt: no free human left this step")
        if self._holder[robot] >= 0:
            raise ValueError(f"attempt: robot {robot} is already held by human {self._holder[robot]}")
        if self._attempted[robot]:
            raise ValueError(f"attempt: robot {robot} was already attempted this step")
        human = self._free_queue[len(self._free_queue) - self._n_free]  # lowest free index
        self._attempted[robot] = True
        self._attempts += 1
        self._n_free -= 1
        if connected:
            if self.last_held[human] >= 0 and self.last_held[human] != robot:
                self._switches += 1
            self.held[human] = robot
            self.timer[human] = 0
            self.last_held[human] = robot
            self._holder[robot] = human
        else:
            self._failures += 1
            self.blocked[human] = self.t_B
        return bool(connected)

    def walk(self, priority: Iterable[int], connect: Callable[[int], bool]) -> None:
        """Walk a priority list: skip held or already attempted robots, one attempt per
        robot, the next free human each time, until the list or the free humans run out.

        connect(j) -> bool draws the link outcome for robot j; it is called only for robots
        actually attempted, in list order.
        """
        for robot in priority:
            if self._n_free == 0:
                break
            robot = int(robot)
            if self._holder[robot] >= 0 or self._attempted[robot]:
                continue
            self.attempt(robot, bool(connect(robot)))

    # -- step 4 -------------------------------------------------------------------------
    def end_step(self) -> StepEffort:
        """Close the step: decrement blocked countdowns, advance the timers of holding
        humans, return the step's accounting."""
        if not self._in_step:
            raise RuntimeError("HumanAssignment.end_step called without begin_step")
        holding = int(np.count_nonzero(self.held >= 0))
        effort = StepEffort(
            effort=holding + self._failures + self._blocked_at_start,
            holding=holding,
            attempts=self._attempts,
            failures=self._failures,
            blocked_at_start=self._blocked_at_start,
            switches=self._switches,
        )
        np.subtract(self.blocked, 1, out=self.blocked, where=self.blocked > 0)
        self.timer[self.held >= 0] += 1
        self._in_step = False
        return effort

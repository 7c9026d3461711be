"""The learner sized for the fleet (rules.md#learner-fleet-scale) and a job's learner memory.

`fleet_learner` is the one place the scale stage's rule lives: from the fleet (N robots, H
humans, T steps) and the job's learner as its config sets it (the paper's by default, sized
for N = 100, H = 5, T = 10,000), the learner keys the stage changes. The sweep's expansion
applies it (`pipeline.config.schema.STAGES["scale"]`), the docs and tests read it here.

`learner_memory` states what one job's learner holds, in bytes, from its `LearnerConfig`
and the task's observation and action sizes (`tasks.base.task_info`), as
`workers.pack_learner.PackedLearner` allocates it: the critic replay ring, the two event
rings, the human dataset at the capacity its doublings reach, and the networks with their
Adam moments (and targets). All float32 (bfloat16 jobs keep float32 weights and stores);
the bootstrap index is int64. Checked against the tensors of a built learner in
tests/test_learner_sizing.py.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from tasks.demos import NOISY_TRANSITIONS

# The fleet the default learner is sized for (rules.md#defaults): its replay, 1e6, is all of
# an N = 100, T = 10,000 job, and its batch 512 per member meets the data of H = 5 humans.
PAPER_HUMANS = 5
# What the scale stage's rings may take of one GPU: half of an 80 GB card, the rest left to
# the physics, the update's working set and the allocator. Beyond it the replay holds the
# last rows that fit instead of the whole run (ball_balance: past N x T = 1.66e8).
RING_BUDGET_BYTES = 40 * 2**30
# The learner keys `fleet_learner` may set: the scale stage varies them with the fleet
# (its table and claim compare jobs that differ in these, n_robots and n_humans alone).
FLEET_SIZED_KEYS = ("replay_capacity", "event_capacity", "batch", "pretrain_batch")
# Observation rows an append-only `workers.pack_stores.TransitionStore` starts with beyond
# one a transition (its next observation): a robot's observation is stored again only where it
# is not the one its last transition ended in (a reset, a hard reset, a spell under a
# human). Measured 2026-12-25 (20 robots, 2 humans, 1000 steps, seed 0, tiny networks): 0.2%
# of the fleet's transitions on allegro_hand FT, 0.35% on ball_balance ASA and anymal FD,
# 2.7% on humanoid Random (`docs/benchmarks.md`, "Memory: each observation once").
STATE_MARGIN = 0.125


def shares_observations(transitions: int, capacity: int) -> bool:
    """Whether a replay of `capacity` rows that will be given `transitions` transitions
    keeps every observation of the run, append-only (`TransitionStore(grows=True)`): where
    the ring holds all of them but at most STATE_MARGIN / 2 of its capacity (the critic's
    pretraining transitions, which come first, are the ones a ring sized N x T drops), the
    store's first rows hold the run's observations."""
    return transitions <= capacity + math.floor(STATE_MARGIN / 2 * capacity)
FLOAT_BYTES, INDEX_BYTES = 4, 8  # float32 stores and networks; int64 bootstrap index
# The growth of the bootstrap lists: mean and variance of one sample's multiplicity in one
# member's list (workers.ensemble: Poisson(1), Bernoulli(0.5), none).
_MULTIPLICITY = {"poisson": (1.0, 1.0), "bernoulli": (0.5, 0.25), "none": (0.0, 0.0)}


def _config(task: str, learner: Mapping[str, Any] | None):
    from workers.learner_config import LearnerConfig

    return LearnerConfig.for_task(task, **dict(learner or {}))


def _check_fleet(n_robots: int, n_humans: int, steps: int) -> None:
    for name, value, low in (("n_robots", n_robots, 1), ("n_humans", n_humans, 0),
                             ("steps", steps, 1)):
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def row_bytes(task: str) -> int:
    """Bytes of one critic transition of `task` in a replay or event ring: obs (D), act (A),
    next_obs (D), violation, done, success as float32: 4 x (2D + A + 3)."""
    from tasks.base import task_info

    info = task_info(task)
    return FLOAT_BYTES * (2 * info.obs_dim + info.act_dim + 3)


def fleet_learner(task: str, n_robots: int, n_humans: int, steps: int,
                  learner: Mapping[str, Any] | None = None) -> dict[str, int]:
    """The learner keys the scale stage sets for a job of `task` with `n_robots` robots,
    `n_humans` humans and `steps` fleet steps, whose learner as configured is `learner`
    (LearnerConfig keys; the task's defaults fill the rest). rules.md#learner-fleet-scale:

    - replay_capacity (transitions) = max(configured, N x T): the ring holds the whole run,
      as the paper's 1e6 holds an N = 100, T = 10,000 job; at most what keeps the three
      rings within RING_BUDGET_BYTES;
    - event_capacity (transitions per ring) grows by the same factor as the replay;
    - batch (samples per member and per critic step) = max(configured, configured x H / 5,
      rounded): the gradient samples per step over the new human samples per step stay the
      paper's (and the learner gate, `batch` human samples, still opens after the paper's
      ~batch / H steps);
    - pretrain_batch = the configured batch when `batch` grows: pretraining stays the same
      at every N (the same 5000 pairs, the same pretrained robot);
    - iters_per_step and everything else as configured.

    Nothing shrinks below the configured learner, so at N = 100, H = 5 (T <= 10,000) and on
    smaller fleets the learner is the configured one. Returns only the keys whose value
    differs from the configured learner's ({} at the paper's fleet), so that those jobs keep
    their settings and ids. Raises ValueError for a bad fleet or learner key."""
    _check_fleet(n_robots, n_humans, steps)
    base = _config(task, learner)
    whole_run = n_robots * steps
    ratio = base.event_capacity / base.replay_capacity
    budget_rows = int(RING_BUDGET_BYTES // (row_bytes(task) * (1 + 2 * ratio)))
    replay = max(base.replay_capacity, min(whole_run, budget_rows))
    event = max(base.event_capacity,
                -(-base.event_capacity * replay // base.replay_capacity))
    batch = max(base.batch, (2 * base.batch * n_humans + PAPER_HUMANS) // (2 * PAPER_HUMANS))
    sized = {"replay_capacity": replay, "event_capacity": event, "batch": batch,
             "pretrain_batch": base.batch if batch != base.batch and base.pretrain_batch is None
             else base.pretrain_batch}
    return {k: v for k, v in sized.items() if v != getattr(base, k)}


def _doubled(capacity: int, first: int, per_step: int, total: int) -> int:
    """The rows a store that starts at `capacity` rows reaches when `first` rows come in one
    add and then `per_step` rows per add until it holds `total`, each overflow growing it to
    max(rows needed, 2 x capacity) (`workers.pack_stores._grown`)."""
    capacity = max(int(capacity), 1)
    rows = int(first)
    if rows > capacity:
        capacity = max(rows, 2 * capacity)
    if per_step <= 0:
        return capacity
    while total > capacity:  # one pass per doubling, never per step
        rows += per_step * ((capacity - rows) // per_step)  # the last add that fits
        rows += per_step  # the add that overflows
        capacity = max(rows, 2 * capacity)
    return capacity


@dataclass(frozen=True)
class LearnerMemory:
    """One job's learner memory (bytes; the device's, CUDA or CPU) and the rows behind it.

    replay: the store of all critic transitions (`workers.pack_stores.TransitionStore`):
    (replay_rows, A + 3) float32 rows of act and flags, (replay_rows, 2) int64 links, and
    (state_rows, D) float32 observations (when it holds the whole run, its robots'
    consecutive transitions share them: replay_rows x (1 + STATE_MARGIN) + N to start,
    more only if the run's robots start over from new observations more often; else 2 x
    replay_rows); events: the violating and the successful stores, event_rows rows each,
    of act, flags and two links into the same observations where those are shared, else
    whole (event_rows, 2D + A + 3) float32 rows; human: the human
    dataset at the capacity its doublings reach with every human busy on every step, obs
    (human_rows, D) and act (human_rows, A) float32 and the bootstrap index (members,
    index_slots) int64; networks: the actor members with their two Adam moments, the
    critics online, target and two Adam moments, the normaliser. `total` is what stays
    allocated; `peak` adds `update`, an estimate (not measured) of one update step's working
    set (sampled batches, activations kept for the backward pass, gradients), and the old
    copy of the human dataset while it doubles."""

    replay: int
    events: int
    human: int
    networks: int
    update: int
    replay_rows: int
    state_rows: int
    event_rows: int
    human_rows: int
    index_slots: int

    @property
    def total(self) -> int:
        """Bytes the learner keeps allocated once its stores are full: replay + events +
        human + networks."""
        return self.replay + self.events + self.human + self.networks

    @property
    def peak(self) -> int:
        """Upper estimate of the learner's largest footprint (bytes): total + the update's
        working set + the human dataset's old half during its last doubling."""
        return self.total + self.update + self.human // 2

    def parts(self) -> dict[str, int]:
        """{part: bytes} of the persistent parts and the total."""
        return {"replay": self.replay, "events": self.events, "human": self.human,
                "networks": self.networks, "total": self.total}


def learner_memory(task: str, n_robots: int, n_humans: int, steps: int,
                   learner: Mapping[str, Any] | None = None,
                   goal_critic: bool = False) -> LearnerMemory:
    """The learner memory of one job of `task` (N = `n_robots`, H = `n_humans`, T = `steps`)
    with the LearnerConfig keys `learner` (the task's defaults fill the rest; pass the job's
    resolved learner, the scale stage's keys included) and, for Fleet-ThriftyDAgger,
    `goal_critic`. Rows as `workers.pack_learner.PackedLearner` sizes them: each ring
    min(capacity, N x T + the critic's pretraining transitions); the human dataset from
    `human_capacity` doubling to the pretraining pairs + H x T labels (an upper bound: every
    human labels one sample on every step); the bootstrap lists to their expected length
    plus four standard deviations. Raises ValueError for a bad fleet or learner key."""
    from tasks.base import task_info

    _check_fleet(n_robots, n_humans, steps)
    cfg = _config(task, learner)
    info = task_info(task)
    d, a, e = info.obs_dim, info.act_dim, cfg.members
    width = 2 * d + a + 3
    noisy = NOISY_TRANSITIONS if cfg.critic_pretrain_steps > 0 else 0
    transitions = max(n_robots * steps + noisy, 1)
    replay_rows = min(cfg.replay_capacity, transitions)
    shared = shares_observations(transitions, replay_rows)
    state_rows = (replay_rows + math.ceil(STATE_MARGIN * replay_rows) + n_robots if shared
                  else 2 * replay_rows)
    link_row = FLOAT_BYTES * (a + 3) + 2 * INDEX_BYTES  # act, flags and two links
    event_rows = min(cfg.event_capacity, transitions)
    pairs = cfg.pretrain_pairs if cfg.pretrain_data_in_dataset else 0
    human_rows = _doubled(cfg.human_capacity, pairs, n_humans, pairs + n_humans * steps)
    mean, var = _MULTIPLICITY[cfg.bootstrap]

    def longest(samples: int) -> int:  # a member's list after `samples` rows, + 4 sigma
        return math.ceil(mean * samples + 4 * math.sqrt(var * samples))

    index_slots = _doubled(cfg.human_capacity, longest(pairs), math.ceil(mean * n_humans),
                           longest(pairs + n_humans * steps))
    h, hc = cfg.hidden, cfg.critic_hidden
    actor = e * (d * h + h + h * h + h + h * a + a)
    heads = 2 if goal_critic else 1
    critic = heads * 2 * ((d + a) * hc + hc + hc * hc + hc + hc + 1)  # twin Q per head
    networks = FLOAT_BYTES * (3 * actor + 4 * critic + 2 * d)
    # One update step's working set (an estimate): the actor step's members x batch x
    # (inputs, two hidden layers, outputs) kept for the backward pass and their gradients;
    # the critic step's sampled rows, pi(s') through the members, and the twins' online
    # and target activations with their gradients, per head.
    batch = cfg.batch
    update = FLOAT_BYTES * batch * (2 * e * (2 * d + 2 * h + 3 * a)
                                    + heads * (3 * width + 2 * e * h + 4 * (d + a) + 20 * hc))
    return LearnerMemory(
        replay=link_row * replay_rows + FLOAT_BYTES * d * state_rows,
        events=2 * event_rows * (link_row if shared else FLOAT_BYTES * width),
        human=FLOAT_BYTES * (d + a) * human_rows + INDEX_BYTES * e * (index_slots + 1),
        networks=networks, update=update, replay_rows=replay_rows, state_rows=state_rows,
        event_rows=event_rows,
        human_rows=human_rows, index_slots=index_slots)


def job_learner_memory(task: str, policy: str, settings: Mapping[str, Any]) -> LearnerMemory:
    """`learner_memory` of a job from its resolved settings (a sweep job's `settings`, or a
    `JobSettings` dump): n_robots, n_humans, steps, learner; the goal critic when `policy`
    reads goal risk."""
    from workers.allocation import policy_info

    return learner_memory(task, settings["n_robots"], settings["n_humans"], settings["steps"],
                          settings.get("learner") or {}, policy_info(policy).needs_goal_risk)


def format_bytes(n: int) -> str:
    """`n` bytes as a short decimal figure: 5.35 GB, 6.7 MB, 512 kB."""
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n} B"

"""The human-assignment protocol on hand-built scenarios (rules.md#step-3-assignment, steps
2-4, 8)."""

from __future__ import annotations

import numpy as np
import pytest

from workers.assignment import HumanAssignment

N = 10


def hard_reset(*robots):
    mask = np.zeros(N, dtype=bool)
    mask[list(robots)] = True
    return mask


def step(a, attempts=(), in_hard_reset=None):
    """One step: begin, attempts [(robot, connected)], end -> StepEffort."""
    a.begin_step(in_hard_reset)
    for robot, ok in attempts:
        a.attempt(robot, ok)
    return a.end_step()


def test_success_holds_for_exactly_t_T_steps_then_releases():
    a = HumanAssignment(n_humans=1, n_robots=N, t_T=5, t_B=5)
    efforts = [step(a, [(3, True)])]
    assert a.held[0] == 3
    for _ in range(4):  # steps 1..4: kept, no new decision possible
        a.begin_step(None)
        assert a.held[0] == 3 and a.free_humans() == 0
        efforts.append(a.end_step())
    a.begin_step(None)  # step 5 = t + t_T: released before any attempt
    assert a.held[0] == -1 and a.timer[0] == 0 and a.free_humans() == 1
    assert not a.robot_held().any()
    efforts.append(a.end_step())
    assert [e.holding for e in efforts] == [1, 1, 1, 1, 1, 0]
    assert [e.effort for e in efforts] == [1, 1, 1, 1, 1, 0]


def test_keep_rule_uses_timer_below_t_T():
    a = HumanAssignment(2, N, t_T=3, t_B=5)
    step(a, [(0, True)])
    step(a, [(1, True)])  # human 1 starts a step later
    a.begin_step(None)  # step 2: timers 2 and 1
    assert list(a.held) == [0, 1]
    a.end_step()
    a.begin_step(None)  # step 3: human 0 at 3 released, human 1 at 2 kept
    assert list(a.held) == [-1, 1]
    assert list(a.timer) == [0, 2]
    a.end_step()


def test_released_human_may_retake_its_robot_without_a_switch():
    a = HumanAssignment(1, N, t_T=1, t_B=5)
    assert step(a, [(4, True)]).switches == 0  # first hold is not a switch
    e = step(a, [(4, True)])  # released at once (t_T = 1), fresh attempt on the same robot
    assert e.attempts == 1 and e.switches == 0 and a.held[0] == 4
    e = step(a, [(6, True)])
    assert e.switches == 1
    e = step(a, [])  # released, idle: holding nothing is not a switch
    assert e.switches == 0 and a.held[0] == -1
    e = step(a, [(4, True)])  # last held was 6
    assert e.switches == 1


def test_hard_reset_keeps_the_human_past_t_T():
    a = HumanAssignment(1, N, t_T=2, t_B=5)
    step(a, [(7, True)])
    step(a)
    # Step 2: timer 2 = t_T, but robot 7 is in hard reset: kept.
    for _ in range(3):
        a.begin_step(hard_reset(7))
        assert a.held[0] == 7
        a.end_step()
    # Another robot's hard reset does not keep it.
    a.begin_step(hard_reset(2))
    assert a.held[0] == -1
    a.end_step()


def test_failed_attempt_blocks_for_t_B_steps():
    t_B = 4
    a = HumanAssignment(2, N, t_T=5, t_B=t_B)
    a.begin_step(None)
    assert not a.attempt(5, False)
    assert a.blocked[0] == t_B and a.free_humans() == 1
    # The next free human tries the next robot in the same step; the failed robot is not retried.
    with pytest.raises(ValueError, match="already attempted"):
        a.attempt(5, True)
    assert a.attempt(6, True) and a.held[1] == 6
    first = a.end_step()
    assert (first.attempts, first.failures, first.holding, first.blocked_at_start) == (2, 1, 1, 0)
    assert first.effort == 2
    efforts = [first.effort]
    for k in range(1, t_B):  # steps 1..t_B-1: human 0 blocked at the start
        a.begin_step(None)
        assert a.free_humans() == 0, k  # human 1 holds robot 6 until step 5
        efforts.append(a.end_step().effort)
    a.begin_step(None)  # step t_B: human 0 free again
    assert a.blocked[0] == 0 and a.free_humans() == 1
    assert a.attempt(5, True) and a.held[0] == 5
    efforts.append(a.end_step().effort)
    # Human 1 holds throughout (1 each step) plus human 0: t_B units for the failure, then holding.
    assert efforts == [2, 2, 2, 2, 2]


def test_blocked_human_costs_t_B_effort_units_alone():
    for t_B in (0, 1, 3, 5):
        a = HumanAssignment(1, N, t_T=5, t_B=t_B)
        efforts = [step(a, [(2, False)]).effort]
        free_at = None
        for s in range(1, 8):
            a.begin_step(None)
            if a.free_humans() and free_at is None:
                free_at = s
            efforts.append(a.end_step().effort)
        assert sum(efforts) == max(t_B, 1)
        assert free_at == max(t_B, 1)


def test_one_attempt_per_human_per_step_even_without_blocking():
    a = HumanAssignment(1, N, t_T=5, t_B=0)
    a.begin_step(None)
    a.attempt(1, False)
    assert a.free_humans() == 0
    with pytest.raises(RuntimeError, match="no free human"):
        a.attempt(2, True)
    a.end_step()
    a.begin_step(None)
    assert a.free_humans() == 1
    a.end_step()


def test_effort_is_holding_plus_failures_plus_blocked_at_start():
    a = HumanAssignment(5, N, t_T=3, t_B=3)
    # Step 0: humans 0,1 connect, 2 fails, 3 fails, 4 stays free.
    e0 = step(a, [(0, True), (1, True), (2, False), (3, False)])
    assert (e0.holding, e0.failures, e0.blocked_at_start, e0.effort) == (2, 2, 0, 4)
    # Step 1: humans 2,3 blocked at start; human 4 connects.
    e1 = step(a, [(4, True)])
    assert (e1.holding, e1.failures, e1.blocked_at_start, e1.effort) == (3, 0, 2, 5)
    # Step 2: still blocked (3 - 2 = 1 left); nobody free.
    a.begin_step(None)
    assert a.free_humans() == 0
    e2 = a.end_step()
    assert (e2.holding, e2.blocked_at_start, e2.effort) == (3, 2, 5)
    # Step 3: humans 0,1 released (timer 3); humans 2,3 free again; human 4 kept.
    a.begin_step(None)
    assert a.free_humans() == 4 and list(a.held) == [-1, -1, -1, -1, 4]
    e3 = a.end_step()
    assert (e3.holding, e3.failures, e3.blocked_at_start, e3.effort) == (1, 0, 0, 1)


def test_next_free_human_is_lowest_index_and_holders_are_consistent():
    a = HumanAssignment(3, N, t_T=2, t_B=2)
    step(a, [(9, True)])  # human 0 on 9
    a.begin_step(None)
    a.attempt(4, False)  # human 1 fails
    a.attempt(5, True)  # human 2
    a.end_step()
    assert list(a.held) == [9, -1, 5]
    holder = a.robot_holder()
    assert holder[9] == 0 and holder[5] == 2 and (holder >= 0).sum() == 2
    np.testing.assert_array_equal(a.robot_held(), holder >= 0)


def test_walk_skips_held_one_attempt_per_robot_until_humans_run_out():
    a = HumanAssignment(3, N, t_T=5, t_B=5)
    step(a, [(2, True)])
    calls = []

    def connect(j):
        calls.append(j)
        return j != 7

    a.begin_step(None)
    a.walk([2, 7, 7, 2, 8, 1, 0], connect)  # 2 held, 7 fails once, 8 connects, no humans left
    assert calls == [7, 8]
    assert list(a.held) == [2, -1, 8]
    assert a.blocked[1] == 5 and a.free_humans() == 0
    e = a.end_step()
    assert (e.attempts, e.failures, e.effort) == (2, 1, 3)


def test_misuse_raises_clear_errors():
    a = HumanAssignment(1, N, 5, 5)
    with pytest.raises(RuntimeError, match="outside"):
        a.attempt(0, True)
    with pytest.raises(RuntimeError, match="without begin_step"):
        a.end_step()
    a.begin_step(None)
    with pytest.raises(RuntimeError, match="twice"):
        a.begin_step(None)
    with pytest.raises(ValueError, match="out of range"):
        a.attempt(N, True)
    a.attempt(0, True)
    a.end_step()
    a.begin_step(None)
    with pytest.raises(ValueError, match="bool"):
        HumanAssignment(1, N, 5, 5).begin_step(np.zeros(N))
    a.end_step()
    with pytest.raises(ValueError, match="t_T"):
        HumanAssignment(1, N, -1, 5)
    b = HumanAssignment(2, N, 5, 5)
    b.begin_step(None)
    b.attempt(3, True)
    with pytest.raises(ValueError, match="already held"):
        b.attempt(3, True)


def random_protocol_run(seed, steps=300, H=4, n=12):
    rng = np.random.default_rng(seed)
    a = HumanAssignment(H, n, t_T=3, t_B=2)
    log = []
    for _ in range(steps):
        in_reset = rng.random(n) < 0.1
        a.begin_step(in_reset)
        prio = rng.permutation(n)[: rng.integers(0, n)]
        a.walk(prio, lambda j: rng.random() < 0.6)
        e = a.end_step()
        holder = a.robot_holder()
        # Invariants: one human per robot, holder/held agree, effort <= H.
        assert e.effort <= H and e.holding == (holder >= 0).sum()
        for h in range(H):
            assert a.held[h] < 0 or holder[a.held[h]] == h
            assert a.held[h] < 0 or a.blocked[h] == 0
        log.append((e, a.held.copy(), a.timer.copy(), a.blocked.copy()))
    return log


def test_seeded_protocol_run_is_reproducible():
    one, two = random_protocol_run(5), random_protocol_run(5)
    assert len(one) == len(two)
    for x, y in zip(one, two, strict=True):
        assert x[0] == y[0]
        for u, v in zip(x[1:], y[1:], strict=True):
            np.testing.assert_array_equal(u, v)
    other = random_protocol_run(6)
    assert [x[0] for x in one] != [x[0] for x in other]


def test_a_pack_of_assignments_equals_each_job_alone():
    """Three jobs with their own humans, t_T and t_B, stepped together (steps 2 and 4 in one
    call, over the alive jobs, job 1 leaving after step 30) under random walks and hard
    resets: every job's arrays and efforts are those of the same job alone, step by step."""
    from workers.assignment import AssignmentPack

    humans, t_T, t_B = [3, 1, 4], [2, 5, 0], [3, 1, 2]
    pack = AssignmentPack(humans, N, t_T, t_B)
    alone = [HumanAssignment(h, N, a, b) for h, a, b in zip(humans, t_T, t_B, strict=True)]
    rng = np.random.default_rng(7)
    for t in range(60):
        live = np.array([0, 1, 2]) if t < 30 else np.array([0, 2])
        resets = rng.random((3, N)) < 0.2
        pack.begin_step(live, resets[live])
        for j in live:
            alone[j].begin_step(resets[j])
        for j in live:
            order, links = rng.permutation(N), rng.random(N) < 0.6
            for a in (pack.job(j), alone[j]):
                a.walk(order, links.__getitem__)
        efforts = pack.end_step(live)
        for row, j in zip(efforts, live, strict=True):
            e = alone[j].end_step()
            assert tuple(row) == (e.effort, e.holding, e.attempts, e.failures,
                                  e.blocked_at_start, e.switches)
            mine, theirs = pack.job(j), alone[j]
            for name in ("held", "timer", "blocked", "last_held"):
                np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name))
            np.testing.assert_array_equal(mine.robot_holder(), theirs.robot_holder())
    assert sum(int(a.last_held.max()) >= 0 for a in alone) == 3  # every job held robots
    with pytest.raises(RuntimeError, match="without begin_step"):
        pack.end_step(np.array([0]))

"""A pack's allocation in its own process: which jobs' policies it calls, and what it counts
for all jobs at once."""

from types import SimpleNamespace

import numpy as np

from workers.networks import make_network
from workers.pack_allocation import EFFORT_COLUMN, InProcessAllocation

N, STEPS = 4, 12


class AttemptFirstFree:
    """Attempts the lowest-index free robot with every free human; records the steps it
    was called at."""

    def __init__(self) -> None:
        self.called_at: list[int] = []

    def allocate(self, signals, assignment, connect) -> None:
        self.called_at.append(signals.t)
        held = assignment.robot_held()
        for robot in np.flatnonzero(~held)[:assignment.free_humans()]:
            assignment.attempt(int(robot), connect(int(robot)))


def job(every_step: bool, hyper: dict, t_T: int = 4):
    policy = AttemptFirstFree()
    return SimpleNamespace(spec={"n_humans": 1, "t_T": t_T, "t_B": 2, "signals": False},
                           policy=policy,
                           allocator=policy, hyper=hyper, every_step=every_step,
                           network=make_network("always", N, seed=0, total_steps=STEPS),
                           link_rng=np.random.default_rng(0), uses_goal=False)


def test_only_jobs_with_a_free_human_or_that_see_every_step_are_called():
    jobs = [job(False, {"u_thresh": 0.5}), job(True, {"u_thresh": 0.25, "r_thresh": 0.5})]
    allocation = InProcessAllocation(jobs, N)
    alive = np.ones(2, dtype=bool)
    rng = np.random.default_rng(1)
    u_all, efforts_all = [], []
    for t in range(STEPS):
        u = rng.random(2 * N)
        u_all.append(u.reshape(2, N))
        _, efforts, failures = allocation.step(
            t, alive, np.zeros(2 * N, dtype=bool), u, np.full(2 * N, 0.5), {},
            np.zeros(2 * N, dtype=bool), np.zeros((2 * N, 3), np.float32),
            np.zeros((2 * N, 2), np.float32))
        assert not failures
        efforts_all.append(efforts[:, EFFORT_COLUMN["effort"]])
    # `always` connects: the one human holds for t_T = 4 steps, free again at 4, 8.
    assert jobs[0].policy.called_at == [0, 4, 8]
    assert jobs[1].policy.called_at == list(range(STEPS))
    assert all(list(e) == [1, 1] for e in efforts_all)  # skipping changes no count
    # The shares count every step of every job, called or not.
    u_all = np.stack(u_all)
    for j, threshold in enumerate([0.5, 0.25]):
        shares, _ = allocation.summaries(j)
        assert shares["u_thresh"]["robot_steps"] == STEPS * N
        assert shares["u_thresh"]["share"] == (u_all[:, j] >= threshold).sum() / (STEPS * N)
    assert "r_thresh" not in allocation.summaries(0)[0]
    assert allocation.summaries(1)[0]["r_thresh"]["share"] == 1.0


def test_no_policy_draws_or_attempts_without_a_free_human():
    """What makes calling a policy only when it has a free human exact: every registered
    policy, given a step whose humans are all busy, draws no random number and makes no
    attempt (a policy that must see every step overrides `observe`, and is called)."""
    from workers.allocation import POLICIES, StepSignals, load_task_hyperparams, make_policy
    from workers.allocation.base import Policy
    from workers.assignment import HumanAssignment

    hyper = load_task_hyperparams("allegro_hand")  # all seven policies
    n, rng = 8, np.random.default_rng(3)
    for name in POLICIES:
        policy = make_policy(name, hyper[name], n, 1, np.full(n, 0.9),
                             np.random.default_rng(0), 100)
        assignment = HumanAssignment(1, n, 10, 5)
        assignment.begin_step(None)
        assignment.attempt(0, True)  # the one human is now busy
        before = policy.rng.bit_generator.state
        kept = {k: np.copy(v) for k, v in vars(policy).items() if isinstance(v, np.ndarray)}
        signals = StepSignals(t=50, uncertainty=rng.random(n), risk=rng.random(n),
                              goal_risk=rng.random(n), violating=rng.random(n) < 0.5,
                              states=rng.normal(size=(n, 3)), actions=rng.normal(size=(n, 2)),
                              p_now=np.full(n, 0.9))

        def connect(robot, name=name):
            raise AssertionError(f"{name} attempted robot {robot} with no free human")

        policy.allocate(signals, assignment, connect)
        assert policy.rng.bit_generator.state == before, name
        assert assignment.attempted().sum() == 1, name
        if type(policy).observe is Policy.observe:  # (FT's running moments do move)
            for key, value in kept.items():
                assert np.array_equal(getattr(policy, key), value), (name, key)
        assignment.end_step()

"""The seven allocation policies of rules.md#policies through their one interface."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from oracles import facility_matrix, greedy_expected_coverage

from workers.allocation import (
    POLICIES,
    StepSignals,
    expected_coverage,
    load_task_hyperparams,
    make_policy,
)
from workers.allocation.submodular import facility_matrix_T
from workers.assignment import HumanAssignment

FACILITY = dict(u_thresh=0.0, r_thresh=0.0, t_W=100, threshold=0.0, alpha_S=0.6, alpha_U=0.7)
FD = dict(u_thresh=0.3, r_thresh=0.5, t_W=100)
HYPER = {
    "random": dict(budget=20000),
    "fd": FD,
    "fe": dict(u_thresh=0.3),
    "ft": dict(alpha=0.4, thresh=0.5),
    "n_fd": FD,
    "n_asa": FACILITY,
    "asa": FACILITY,
}
TASKS = ("allegro_hand", "anymal", "ball_balance", "humanoid")
# The paper's appendix A.3 Table 2, transcribed (pipeline/read/reference/README.md).
TABLE2 = Path(__file__).resolve().parents[1] / "pipeline" / "read" / "reference" / "table2.csv"


def signals(rng, n, t=500, frac_violating=0.1, d=6, a=3, p=None, goal=True):
    return StepSignals(
        t=t,
        uncertainty=rng.random(n),
        risk=rng.random(n),
        goal_risk=rng.random(n) if goal else None,
        violating=rng.random(n) < frac_violating,
        states=rng.normal(size=(n, d)),
        actions=rng.normal(size=(n, a)),
        p_now=np.ones(n) if p is None else p,
    )


def zero_signals(n, t=500):
    return StepSignals(t=t, uncertainty=np.zeros(n), risk=np.zeros(n), goal_risk=np.zeros(n),
                       violating=np.zeros(n, bool), states=np.ones((n, 4)),
                       actions=np.ones((n, 2)), p_now=np.ones(n))


def policy(name, n, h, p=None, seed=0, hyper=None, steps=10_000):
    p = np.ones(n) if p is None else p
    return make_policy(name, HYPER[name] if hyper is None else hyper, n, h, p,
                       np.random.default_rng(seed), steps)


def recording(outcome=lambda j: True):
    calls: list[int] = []

    def connect(j):
        calls.append(int(j))
        return bool(outcome(j))

    return connect, calls


def run_steps(name, seed, steps=40, n=30, h=4, hyper=None):
    """A seeded multi-step run through HumanAssignment; returns the attempt log."""
    rng = np.random.default_rng(seed)
    p = np.where(rng.random(n) < 0.7, 0.9, 0.1)
    pol = policy(name, n, h, p=p, seed=seed, hyper=hyper)
    a = HumanAssignment(h, n, t_T=3, t_B=2)
    link = np.random.default_rng(seed + 1)
    log = []
    for t in range(steps):
        s = signals(rng, n, t=80 + t, p=p)
        a.begin_step(rng.random(n) < 0.05)
        connect, calls = recording(lambda j: link.random() < p[j])
        pol.allocate(s, a, connect)
        e = a.end_step()
        log.append((tuple(calls), e))
    return log


# -- registry and configs -------------------------------------------------------------------
def test_unknown_policy_lists_valid_names():
    with pytest.raises(ValueError, match="valid: random, fd, fe, ft, n_fd, n_asa, asa"):
        make_policy("asa2", {}, 5, 1, np.ones(5), np.random.default_rng(0), 10)
    assert POLICIES == ("random", "fd", "fe", "ft", "n_fd", "n_asa", "asa")


def test_hyperparameters_are_checked_strictly():
    with pytest.raises(ValueError, match=r"unknown hyperparameter\(s\) \['tw'\]"):
        policy("fd", 5, 1, hyper=dict(FD, tw=3))
    with pytest.raises(ValueError, match=r"missing hyperparameter\(s\) \['alpha_U'\]"):
        policy("asa", 5, 1, hyper={k: v for k, v in FACILITY.items() if k != "alpha_U"})
    with pytest.raises(ValueError, match="p_hat must be one of"):
        policy("asa", 5, 1, hyper=dict(FACILITY, p_hat="oracle"))
    with pytest.raises(ValueError, match="'t_W' must be int"):
        policy("fd", 5, 1, hyper=dict(FD, t_W=2.5))
    with pytest.raises(ValueError, match="alpha_S.*\\[0, 1\\]"):
        policy("n_asa", 5, 1, hyper=dict(FACILITY, alpha_S=1.5))
    with pytest.raises(ValueError, match="initial_p"):
        make_policy("fd", FD, 5, 1, np.ones(4), np.random.default_rng(0), 10)


@pytest.mark.parametrize("task", TASKS)
def test_task_configs_build_every_policy(task):
    table = load_task_hyperparams(task)
    goal_conditioned = task in ("allegro_hand", "ball_balance")
    expected = set(POLICIES) if goal_conditioned else set(POLICIES) - {"ft"}
    assert set(table) == expected
    for name, hyper in table.items():
        make_policy(name, hyper, 20, 5, np.full(20, 0.5), np.random.default_rng(0), 10_000)
    assert table["n_fd"]["p_thresh"] == 0.4 and table["fd"]["r_thresh"] == 0.5
    assert table["asa"]["p_hat"] == "current"


def test_task_configs_match_paper_table_2():
    text = TABLE2.read_text()
    rows = {"allegro_hand": "AllegroHand", "anymal": "AnyMAL", "ball_balance": "BallBalance",
            "humanoid": "Humanoid"}
    keys = ("u_thresh", "r_thresh", "t_W", "threshold", "alpha_S", "alpha_U")
    for task, label in rows.items():
        line = re.search(rf"^{label},(.*)$", text, flags=re.MULTILINE).group(1)
        numbers = [float(x) for x in line.split(",")][2:]  # drop |S|, |A|
        table = load_task_hyperparams(task)
        for name in ("asa", "n_asa"):
            assert [table[name][k] for k in keys] == numbers, (task, name)


def test_missing_task_config_is_a_clear_error():
    with pytest.raises(FileNotFoundError, match="tasks with a file"):
        load_task_hyperparams("cartpole")


# -- shared rules ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["fd", "fe", "ft", "n_asa", "asa"])
def test_zero_signal_robots_are_left_off_and_humans_stay_free(name):
    n, h = 12, 3
    hyper = dict(HYPER[name])
    if name in ("asa", "n_asa"):
        hyper["threshold"] = 1e-9  # nothing to cover: every gain is 0
    pol = policy(name, n, h, hyper=hyper)
    a = HumanAssignment(h, n, 5, 5)
    if name == "ft":  # z-scores need a history with spread, then a step of all-average robots
        pol.observe(signals(np.random.default_rng(1), n, goal=True))
    s = zero_signals(n)
    if name == "ft":
        s.goal_risk[:] = pol.goal_moments.mean
        s.uncertainty[:] = pol.unc_moments.mean
    a.begin_step(None)
    connect, calls = recording()
    pol.allocate(s, a, connect)
    e = a.end_step()
    assert calls == [] and e.effort == 0 and e.attempts == 0
    if name not in ("asa",):
        assert len(pol.priority_list(s, np.zeros(n, bool))) == 0


def test_fd_list_is_the_tuple_sort_of_spec():
    rng = np.random.default_rng(4)
    n, h = 40, 3
    for t in (10, 500):  # warm-up and after
        s = signals(rng, n, t=t, frac_violating=0.25)
        held = rng.random(n) < 0.1
        pol = policy("fd", n, h, seed=9)
        got = pol.priority_list(s, held)
        tie = np.random.default_rng(9).random(n)  # the policy's first draw
        rank = np.cumsum(s.violating)
        c = np.where(s.violating, -1.0 if t < FD["t_W"] else 0.0, 0.0)
        if t >= FD["t_W"]:
            c[s.violating & (rank <= h)] = 1.0
        u = np.where(s.uncertainty < FD["u_thresh"], 0, s.uncertainty)
        r = np.where(s.risk < FD["r_thresh"], 0, s.risk)
        want = sorted((i for i in range(n) if not held[i] and (c[i] > 0 or u[i] > 0 or r[i] > 0)),
                      key=lambda i: (c[i], u[i], r[i], tie[i]), reverse=True)
        assert list(got) == want
        if t < FD["t_W"]:  # warm-up: violating robots rank below every other listed robot
            listed_viol = [i for i in got if s.violating[i]]
            assert all(not s.violating[i] for i in got[: len(got) - len(listed_viol)])
        else:  # the first H violating robots lead the list
            first = [i for i in np.flatnonzero(s.violating)[:h] if not held[i]]
            assert set(got[: len(first)]) == set(first)


def test_fe_list_is_u_then_c():
    rng = np.random.default_rng(5)
    n, h = 30, 2
    s = signals(rng, n, t=0, frac_violating=0.3)  # fe has no warm-up even at t = 0
    pol = policy("fe", n, h, seed=2)
    got = pol.priority_list(s, np.zeros(n, bool))
    tie = np.random.default_rng(2).random(n)
    c = (s.violating & (np.cumsum(s.violating) <= h)).astype(float)
    u = np.where(s.uncertainty < 0.3, 0, s.uncertainty)
    want = sorted((i for i in range(n) if u[i] > 0 or c[i] > 0),
                  key=lambda i: (u[i], c[i], tie[i]), reverse=True)
    assert list(got) == want


def test_n_fd_filters_initial_p_below_0_4_and_never_updates():
    n = 10
    p = np.array([0.1, 0.39, 0.4, 0.41, 0.9, 0.0, 1.0, 0.3999, 0.5, 0.2])
    pol = make_policy("n_fd", dict(FD, t_W=0), n, 3, p, np.random.default_rng(0), 100)
    s = StepSignals(t=5, uncertainty=np.ones(n), risk=np.ones(n), goal_risk=None,
                    violating=np.zeros(n, bool), states=np.ones((n, 2)), actions=np.ones((n, 2)),
                    p_now=1.0 - p)  # the link changes: n_fd must not care
    got = pol.priority_list(s, np.zeros(n, bool))
    assert set(got) == {2, 3, 4, 6, 8}
    fd = make_policy("fd", dict(FD, t_W=0), n, 3, p, np.random.default_rng(0), 100)
    assert list(got) == [i for i in fd.priority_list(s, np.zeros(n, bool)) if p[i] >= 0.4]


def test_ft_running_z_scores_match_numpy_on_full_history():
    rng = np.random.default_rng(6)
    n, h = 25, 3
    pol = policy("ft", n, h, seed=3)
    goal_hist, unc_hist = [], []
    for t in range(6):
        s = signals(rng, n, t=t, frac_violating=0.2)
        s.goal_risk *= 1 + t  # drifting scale: a stale mean would show
        goal_hist.append(s.goal_risk.copy())
        unc_hist.append(s.uncertainty.copy())
        pol.observe(s)
        g_all, u_all = np.concatenate(goal_hist), np.concatenate(unc_hist)
        assert pol.goal_moments.count == g_all.size
        assert pol.goal_moments.mean == pytest.approx(g_all.mean(), rel=1e-12)
        assert pol.goal_moments.std == pytest.approx(g_all.std(), rel=1e-12)
        assert pol.unc_moments.std == pytest.approx(u_all.std(), rel=1e-12)
        eps = 1e-8
        z = (0.4 * (s.goal_risk - g_all.mean()) / (g_all.std() + eps)
             + 0.6 * (s.uncertainty - u_all.mean()) / (u_all.std() + eps))
        np.testing.assert_allclose(pol.combined_z(s), z, rtol=1e-10, atol=1e-12)
        got = pol.priority_list(s, np.zeros(n, bool))
        zt = np.where(z <= 0.5, 0, z)
        c = s.violating.astype(float)  # FT: c = 1 for every violating robot
        listed = {i for i in range(n) if zt[i] != 0 or c[i] > 0}
        assert set(got) == listed
        assert all(zt[a] >= zt[b] for a, b in zip(got[:-1], got[1:], strict=True))


def test_ft_requires_goal_risk():
    pol = policy("ft", 5, 1)
    with pytest.raises(ValueError, match="goal_risk"):
        pol.observe(signals(np.random.default_rng(0), 5, goal=False))


def test_random_list_held_then_violating_then_random_cut_to_k():
    rng = np.random.default_rng(7)
    n, h, steps = 50, 10, 2000
    pol = policy("random", n, h, hyper=dict(budget=30_000), steps=steps)
    held = np.zeros(n, bool)
    held[[3, 17]] = True
    ks = []
    for _ in range(300):
        s = signals(rng, n, frac_violating=0.1)
        lst = pol.priority_list(s, held)
        k = len(lst)
        ks.append(k)
        assert 0 <= k <= h and len(set(lst)) == k
        groups = [0 if held[i] else 1 if s.violating[i] else 2 for i in lst]
        assert groups == sorted(groups)
        if k >= 2:
            assert list(lst[:2]) == [3, 17]
    # budget / T = 15 > H: clipped to H most of the time; mean close to 10.
    assert np.mean(ks) > 9.5
    pol = policy("random", n, h, hyper=dict(budget=6_000), steps=steps)
    ks = [len(pol.priority_list(signals(rng, n), np.zeros(n, bool))) for _ in range(2000)]
    assert np.mean(ks) == pytest.approx(3.0, abs=0.05)  # Normal(3, 0.5) rounded


# -- facility location: ASA and n-ASA -------------------------------------------------------
def test_facility_matrix_and_warmup_sign_of_violation_term():
    rng = np.random.default_rng(8)
    n = 8
    hyper = dict(FACILITY, t_W=50)
    pol = policy("asa", n, 2, hyper=hyper)
    for t, sign in ((49, -1.0), (50, 1.0)):
        s = signals(rng, n, t=t, frac_violating=0.4)
        s.violating[[1, 2]] = True
        M = facility_matrix(s, pol.params)
        unit_s = s.states / np.linalg.norm(s.states, axis=1, keepdims=True)
        unit_a = s.actions / np.linalg.norm(s.actions, axis=1, keepdims=True)
        S = 0.6 * unit_s @ unit_s.T + 0.4 * unit_a @ unit_a.T
        U = 0.7 * s.uncertainty + 0.3 * s.risk
        want = S * U[:, None] + np.diag(sign * 1e4 * s.violating)
        np.testing.assert_allclose(M, want, atol=1e-6)  # similarities in float32
        diag_offset = np.diag(M) - np.diag(S * U[:, None])
        np.testing.assert_allclose(diag_offset, sign * 1e4 * s.violating, atol=1e-6)
        # The restricted (needed rows only) matrix is the same rows, and gives the same f.
        MT, rows = facility_matrix_T(s, pol.params)
        np.testing.assert_allclose(MT.T, M[rows], atol=1e-12)
        sel = [0, 3, 5]
        assert expected_coverage(MT.T, np.ones(n), sel) == pytest.approx(
            expected_coverage(M, np.ones(n), sel))


def test_asa_prioritises_violating_robots_only_after_warmup():
    n, h = 10, 1
    rng = np.random.default_rng(9)
    hyper = dict(FACILITY, t_W=50)
    for t, expect_violator in ((49, False), (50, True)):
        s = signals(rng, n, t=t, frac_violating=0.0)
        s.violating[4] = True
        pol = policy("asa", n, h, hyper=hyper)
        a = HumanAssignment(h, n, 5, 5)
        a.begin_step(None)
        connect, calls = recording()
        pol.allocate(s, a, connect)
        a.end_step()
        assert (calls == [4]) == expect_violator


def orthogonal_signals(u, p_now=None, t=500):
    """Robots with orthogonal states and actions: S = I, so the gain of j is p_j U_j."""
    n = len(u)
    eye = np.eye(n)
    return StepSignals(t=t, uncertainty=np.asarray(u, float), risk=np.zeros(n), goal_risk=None,
                       violating=np.zeros(n, bool), states=eye, actions=eye,
                       p_now=np.ones(n) if p_now is None else p_now)


def test_asa_stopping_threshold():
    u = [0.8, 0.1, 0.5, 0.25, 0.3, 0.05]
    hyper = dict(FACILITY, alpha_U=1.0, threshold=0.25)
    pol = policy("asa", 6, 6, hyper=hyper)
    a = HumanAssignment(6, 6, 5, 5)
    a.begin_step(None)
    connect, calls = recording()
    pol.allocate(orthogonal_signals(u), a, connect)
    assert a.free_humans() == 2  # the two humans left stay free (no effort)
    e = a.end_step()
    assert calls == [0, 2, 4, 3]  # gain 0.25 == threshold is kept; 0.1, 0.05 are not
    assert e.holding == 4 and e.effort == 4
    # With p: gains p_j U_j; initial p is ASA's first p_hat.
    p = np.array([0.25, 1.0, 1.0, 1.0, 1.0, 1.0])
    pol = make_policy("asa", hyper, 6, 6, p, np.random.default_rng(0), 100)
    a = HumanAssignment(6, 6, 5, 5)
    a.begin_step(None)
    connect, calls = recording()
    pol.allocate(orthogonal_signals(u, p_now=p), a, connect)
    a.end_step()
    assert calls == [2, 4, 3]  # robot 0: 0.25 * 0.8 = 0.2 < 0.25
    n_asa = make_policy("n_asa", hyper, 6, 6, p, np.random.default_rng(0), 100)
    assert list(n_asa.priority_list(orthogonal_signals(u, p_now=p), np.zeros(6, bool))) == [2, 4, 3]


def test_asa_conditions_on_outcomes_and_refreshes_p_hat():
    u = [0.9, 0.8, 0.7, 0.6, 0.5]
    p0 = np.full(5, 0.5)
    p_now = np.array([0.1, 0.2, 0.3, 0.4, 0.6])
    hyper = dict(FACILITY, alpha_U=1.0, threshold=0.0)
    pol = make_policy("asa", hyper, 5, 3, p0, np.random.default_rng(0), 100)
    a = HumanAssignment(3, 5, 5, 5)
    a.begin_step(None)
    connect, calls = recording(lambda j: j != 0)  # robot 0's link fails
    pol.allocate(orthogonal_signals(u, p_now=p_now), a, connect)
    a.end_step()
    assert calls == [0, 1, 2]  # the failed robot is not retried; the next human moves on
    assert list(a.held) == [-1, 1, 2]
    np.testing.assert_allclose(pol.p_hat, [0.1, 0.2, 0.3, 0.5, 0.5])  # contact reveals p
    # p_hat: outcomes moves p_hat toward the outcome by the EWMA step.
    pol = make_policy("asa", dict(hyper, p_hat="outcomes", p_hat_rate=0.25), 5, 3, p0,
                      np.random.default_rng(0), 100)
    a = HumanAssignment(3, 5, 5, 5)
    a.begin_step(None)
    pol.allocate(orthogonal_signals(u, p_now=p_now), a, recording(lambda j: j != 0)[0])
    a.end_step()
    np.testing.assert_allclose(pol.p_hat, [0.375, 0.625, 0.625, 0.5, 0.5])


def test_asa_adapts_a_second_pick_to_a_failure():
    """Two near-identical robots: after 0 connects, 1 is worth little; after 0 fails, 1 is next."""
    n = 4
    states = np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0.01], [0, 1.0, 0, 0], [0, 0, 1.0, 0]])
    s = StepSignals(t=500, uncertainty=np.array([1.0, 0.5, 0.6, 0.3]), risk=np.zeros(n),
                    goal_risk=None, violating=np.zeros(n, bool), states=states, actions=states,
                    p_now=np.ones(n))
    hyper = dict(FACILITY, alpha_U=1.0, alpha_S=1.0)
    for outcome, second in ((True, 2), (False, 1)):
        pol = make_policy("asa", hyper, n, 2, np.full(n, 0.5), np.random.default_rng(0), 100)
        a = HumanAssignment(2, n, 5, 5)
        a.begin_step(None)
        connect, calls = recording(lambda j, o=outcome: o if j == 0 else True)
        pol.allocate(s, a, connect)
        a.end_step()
        assert calls == [0, second]


def held_assignment(h, n, held_robots):
    """An assignment whose first humans hold `held_robots` (kept by the keep rule)."""
    a = HumanAssignment(h, n, t_T=5, t_B=5)
    a.begin_step(None)
    for j in held_robots:
        a.attempt(j, True)
    a.end_step()
    a.begin_step(None)
    return a


@pytest.mark.parametrize("seed", range(8))
def test_n_asa_with_p_one_equals_asa_with_p_one(seed):
    rng = np.random.default_rng(seed)
    n, h = 40, 6
    s = signals(rng, n, t=500 if seed % 2 else 50, frac_violating=0.1, d=8, a=4)
    held_robots = list(rng.choice(n, size=2, replace=False)) if seed % 3 else []
    hyper = dict(FACILITY, u_thresh=0.3, r_thresh=0.4, threshold=0.05)
    asa = policy("asa", n, h, hyper=hyper)
    a = held_assignment(h, n, held_robots)
    connect, calls = recording()
    asa.allocate(s, a, connect)
    a.end_step()
    n_asa = policy("n_asa", n, h, hyper=hyper)
    held = np.zeros(n, bool)
    held[held_robots] = True
    lst = n_asa.priority_list(s, held, max_len=h - len(held_robots))
    assert calls == list(lst)
    assert len(calls) > 0


@pytest.mark.parametrize("seed", range(6))
def test_n_asa_list_is_greedy_on_exact_expected_coverage(seed):
    """n-ASA's list = plain greedy on F with the kept robots as base, on the full M."""
    rng = np.random.default_rng(50 + seed)
    n, h = 14, 5
    p = rng.random(n)
    s = signals(rng, n, t=500, frac_violating=0.15, p=p)
    hyper = dict(FACILITY, threshold=0.01)
    pol = make_policy("n_asa", hyper, n, h, p, np.random.default_rng(0), 1000)
    held = np.zeros(n, bool)
    held[rng.choice(n, size=2, replace=False)] = True
    got = list(pol.priority_list(s, held, max_len=3))
    M = facility_matrix(s, pol.params)
    base = np.maximum(M[:, held].max(axis=1), 0)
    picks = []
    for _ in range(3):
        now = expected_coverage(M, p, picks, base)
        gains = np.array([expected_coverage(M, p, picks + [j], base) - now
                          if not held[j] and j not in picks else -np.inf for j in range(n)])
        if gains.max() < 0.01:
            break
        picks.append(int(np.argmax(gains)))
    assert got == picks
    assert got == greedy_expected_coverage(M, p, 3, base=base, candidates=np.flatnonzero(~held),
                                           threshold=0.01, lazy=False)


def test_n_asa_walks_its_list_with_failures():
    u = [0.9, 0.8, 0.7, 0.6]
    hyper = dict(FACILITY, alpha_U=1.0, threshold=0.0)
    pol = make_policy("n_asa", hyper, 4, 3, np.full(4, 0.5), np.random.default_rng(0), 100)
    a = HumanAssignment(3, 4, 5, 5)
    a.begin_step(None)
    connect, calls = recording(lambda j: j != 0)
    pol.allocate(orthogonal_signals(u), a, connect)
    e = a.end_step()
    assert calls == [0, 1, 2] and (e.failures, e.holding, e.effort) == (1, 2, 3)


# -- reproducibility ------------------------------------------------------------------------
@pytest.mark.parametrize("name", POLICIES)
def test_seeded_run_is_reproducible(name):
    one, two = run_steps(name, seed=3), run_steps(name, seed=3)
    assert one == two
    assert sum(e.attempts for _, e in one) > 0


@pytest.mark.parametrize("name", ["asa", "n_asa"])
def test_lazy_and_plain_greedy_give_the_same_policy_decisions(name, monkeypatch):
    """Small matrices use plain greedy, large ones lazy greedy: same picks either way."""
    from workers.allocation.coverage import LazyGreedy

    hyper = dict(FACILITY, u_thresh=0.3, r_thresh=0.4, threshold=0.02)
    logs = {}
    for mode, limit in (("plain", 10**12), ("lazy", 0)):
        monkeypatch.setattr(LazyGreedy, "EAGER_MAX_ENTRIES", limit)
        logs[mode] = run_steps(name, seed=11, steps=25, n=60, h=8, hyper=hyper)
    assert logs["plain"] == logs["lazy"]
    assert sum(len(calls) for calls, _ in logs["lazy"]) > 20


def test_bench_allocation_prints_one_json_object(capsys):
    import json

    from pipeline.bench.allocation import run

    result = run(robots=30, humans=3, repeat=5, json_out=True)
    printed = json.loads(capsys.readouterr().out)
    assert printed == result and set(printed) == set(POLICIES)
    assert all(v >= 0 for v in printed.values())


@pytest.mark.parametrize("name", ["asa", "n_asa"])
@pytest.mark.parametrize("threshold", [0.0, -1.0])
def test_threshold_zero_sends_every_free_human_zero_gain_picks_included(name, threshold):
    """rules.md#policy-threshold: at threshold 0 picks go on while humans are free. Robot 2
    is the only one with a signal (gain 0.5); the two other humans take zero-gain robots,
    lowest index first (ties); robot 0 is held and is never picked again."""
    n, humans = 6, 4
    params = dict(FACILITY, alpha_U=1.0, t_W=0, threshold=threshold)
    u = np.zeros(n)
    u[2] = 0.5
    for held_robots, want in (([], [2, 0, 1, 3]), ([0], [2, 1, 3])):
        pol = make_policy(name, params, n, humans, np.ones(n), np.random.default_rng(0), 10)
        a = held_assignment(humans, n, held_robots)
        connect, calls = recording()
        pol.allocate(orthogonal_signals(u), a, connect)
        e = a.end_step()
        assert calls == want
        assert (e.attempts, e.holding, e.effort) == (len(want), humans, humans)
    # A positive threshold still stops at zero gain: only robot 2 is worth a human.
    pol = make_policy(name, dict(params, threshold=1e-9), n, humans, np.ones(n),
                      np.random.default_rng(0), 10)
    a = HumanAssignment(humans, n, 5, 5)
    a.begin_step(None)
    connect, calls = recording()
    pol.allocate(orthogonal_signals(u), a, connect)
    assert calls == [2] and a.end_step().effort == 1


def test_asa_at_threshold_zero_retries_nothing_and_moves_on_after_failures():
    """Zero-gain picks at threshold 0 follow the same protocol: a failed robot is not
    retried, the failed human is blocked, the next free human takes the next robot."""
    n, humans = 5, 3
    params = dict(FACILITY, alpha_U=1.0, t_W=0, threshold=0.0)
    pol = make_policy("asa", params, n, humans, np.full(n, 0.5), np.random.default_rng(0), 10)
    a = HumanAssignment(humans, n, 5, 5)
    a.begin_step(None)
    connect, calls = recording(lambda j: j != 0)
    pol.allocate(orthogonal_signals(np.zeros(n), p_now=np.full(n, 0.5)), a, connect)
    e = a.end_step()
    assert calls == [0, 1, 2]
    assert (e.failures, e.holding, e.effort) == (1, 2, 3)


def test_n_fd_sends_every_free_human_to_a_reachable_robot():
    """rules.md#policy-n-fd: n-FD's leading term 1[p >= 0.4] counts as a signal. With no
    uncertainty, risk or violation anywhere, every reachable robot is listed (in the random
    tie-break order), unreachable ones never; every free human is sent."""
    n, humans = 8, 3
    p = np.array([0.9, 0.1, 0.5, 0.39, 0.4, 1.0, 0.0, 0.8])
    reachable = [0, 2, 4, 5, 7]
    s = zero_signals(n)
    pol = make_policy("n_fd", FD, n, humans, p, np.random.default_rng(5), 100)
    got = pol.priority_list(s, np.zeros(n, bool))
    tie = np.random.default_rng(5).random(n)  # the policy's first draw
    assert list(got) == sorted(reachable, key=lambda i: tie[i], reverse=True)
    held = np.zeros(n, bool)
    held[[got[0], 1]] = True  # held robots are never listed
    assert set(pol.priority_list(s, held)) == set(reachable) - {got[0]}
    # Through the assignment: all three humans connect although nothing needs them.
    pol = make_policy("n_fd", FD, n, humans, p, np.random.default_rng(5), 100)
    a = HumanAssignment(humans, n, 5, 5)
    a.begin_step(None)
    connect, calls = recording()
    pol.allocate(s, a, connect)
    e = a.end_step()
    assert calls == list(got[:humans]) and e.effort == humans
    # Signals still order the list: a violating robot (after warm-up) first, then u, then r.
    s = zero_signals(n, t=500)
    s.violating[7] = True
    s.uncertainty[4] = 0.35  # >= u_thresh 0.3
    s.risk[2] = 0.6  # >= r_thresh 0.5
    s.risk[1] = 0.9  # unreachable: still left off
    got = list(make_policy("n_fd", FD, n, humans, p, np.random.default_rng(5),
                           100).priority_list(s, np.zeros(n, bool)))
    assert got[:3] == [7, 4, 2] and set(got[3:]) == {0, 5} and 1 not in got
    # Warm-up: the violating robot's c = -1 puts it last, but it stays listed.
    s.t = 10
    got = list(make_policy("n_fd", FD, n, humans, p, np.random.default_rng(5),
                           100).priority_list(s, np.zeros(n, bool)))
    assert got[:2] == [4, 2] and got[-1] == 7 and len(got) == 5


def test_ft_gives_c_one_to_every_violating_robot():
    """rules.md#policy-ft: FT's c_i = 1 for every violating robot (not fd's first-H rule).
    With every z at the threshold or below, the list is exactly the violating robots, all
    five of them although H = 2, in tie-break order; fd lists only the first H."""
    n, humans = 10, 2
    pol = policy("ft", n, humans, seed=4)
    pol.observe(signals(np.random.default_rng(1), n, goal=True))  # moments with spread
    s = zero_signals(n)
    s.goal_risk[:] = pol.goal_moments.mean
    s.uncertainty[:] = pol.unc_moments.mean
    violating = [1, 3, 4, 6, 9]
    s.violating[violating] = True
    pol.observe(s)
    np.testing.assert_allclose(pol.combined_z(s), 0.0, atol=1e-6)
    tie = np.random.default_rng(4).random(n)  # the policy's first draw
    got = list(pol.priority_list(s, np.zeros(n, bool)))
    assert got == sorted(violating, key=lambda i: tie[i], reverse=True)
    fd = policy("fd", n, humans, hyper=dict(FD, t_W=0))
    quiet = zero_signals(n)
    quiet.violating[violating] = True
    assert set(fd.priority_list(quiet, np.zeros(n, bool))) == {1, 3}

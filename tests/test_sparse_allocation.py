"""The block-sparse facility path of ASA / n-ASA (workers/allocation/sparse.py,
rules.md#policy-sparse): exact with one block, exact greedy on the kept entries, bounded
coverage loss against the dense greedy, memory O(N x k)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.oracles import facility_matrix
from workers.allocation import StepSignals, expected_coverage, make_policy
from workers.allocation.sparse import DEFAULT_RULE, SparseRule, group, stable_order
from workers.allocation.submodular import facility_cells, facility_matrix_T
from workers.assignment import HumanAssignment

FACILITY = dict(u_thresh=0.3, r_thresh=0.4, t_W=100, threshold=0.02, alpha_S=0.4,
                alpha_U=0.6)
HYPER = {"n_asa": FACILITY, "asa": dict(FACILITY, p_hat="current", p_hat_rate=0.2)}
DENSE = dataclasses.replace(DEFAULT_RULE, dense_max_robots=2**62)


def clustered_signals(rng, n, t=500, clusters=5, d=8, a=3, p=None):
    """Robots in a few clusters of similar states and actions (what cells exploit)."""
    c = rng.integers(0, clusters, size=n)
    centres, act = rng.normal(size=(clusters, d)), rng.normal(size=(clusters, a))
    return StepSignals(
        t=t, uncertainty=rng.random(n), risk=rng.random(n), goal_risk=None,
        violating=rng.random(n) < 0.05,
        states=centres[c] + 0.7 * rng.normal(size=(n, d)),
        actions=act[c] + 0.7 * rng.normal(size=(n, a)),
        p_now=np.ones(n) if p is None else p)


def run_log(name, rule, seed, steps=20, n=60, h=6):
    """Attempts of a seeded multi-step run (as tests/test_allocation.py's run_steps)."""
    rng = np.random.default_rng(seed)
    p = np.where(rng.random(n) < 0.7, 0.9, 0.1)
    pol = make_policy(name, HYPER[name], n, h, p, np.random.default_rng(seed), 10_000)
    pol.sparse_rule = rule
    a = HumanAssignment(h, n, 3, 2)
    link = np.random.default_rng(seed + 1)
    log = []
    for t in range(steps):
        s = clustered_signals(rng, n, t=80 + t, p=p)
        a.begin_step(rng.random(n) < 0.05)
        calls: list[int] = []
        pol.allocate(s, a, lambda j, calls=calls: calls.append(int(j)) or link.random() < p[j])
        log.append((tuple(calls), a.end_step()))
    return log


def test_paper_scale_keeps_the_exact_dense_path():
    pol = make_policy("asa", HYPER["asa"], 100, 5, np.ones(100), np.random.default_rng(0), 10)
    assert pol.sparse_rule is DEFAULT_RULE and not DEFAULT_RULE.sparse_for(1000)
    assert DEFAULT_RULE.sparse_for(DEFAULT_RULE.dense_max_robots + 1)


@pytest.mark.parametrize("name", ["asa", "n_asa"])
@pytest.mark.parametrize("seed", range(3))
def test_one_block_reproduces_the_dense_path_bit_for_bit(name, seed):
    """cells = 1 and k >= N: the block is the dense M (float64, same products), and the
    plain greedy over it makes the dense lazy greedy's picks: identical attempt logs."""
    one_block = SparseRule(dense_max_robots=0, cells=1, k=60)
    assert run_log(name, one_block, seed) == run_log(name, DENSE, seed)
    assert sum(len(calls) for calls, _ in run_log(name, one_block, seed)) > 10


def test_one_block_matrix_equals_the_dense_matrix_bit_for_bit():
    rng = np.random.default_rng(4)
    s = clustered_signals(rng, 50)
    pol = make_policy("n_asa", HYPER["n_asa"], 50, 5, np.ones(50), np.random.default_rng(0), 10)
    cf = facility_cells(s, pol.params, SparseRule(dense_max_robots=0, cells=1, k=50))
    MT, rows = facility_matrix_T(s, pol.params)
    assert len(cf.MT) == 1 and cf.MT[0].dtype == np.float64
    assert np.array_equal(cf.rows[0], rows) and np.array_equal(cf.MT[0], MT)


def test_blocks_hold_the_dense_values_where_kept():
    """Several blocks: each kept entry is the dense M's (float32 blocks: to 1e-6
    relative), every robot's own entry is kept, and blocks never exceed k robots."""
    rng = np.random.default_rng(5)
    n = 300
    s = clustered_signals(rng, n)
    pol = make_policy("asa", HYPER["asa"], n, 5, np.ones(n), np.random.default_rng(0), 10)
    cf = facility_cells(s, pol.params, SparseRule(dense_max_robots=0, cells=9, k=40))
    M = facility_matrix(s, pol.params)
    assert len(cf.MT) >= 9 and max(m.size for m in cf.members) <= 40
    for members, rows, MT in zip(cf.members, cf.rows, cf.MT, strict=True):
        assert np.isin(rows, members).all()
        np.testing.assert_allclose(MT.T, M[np.ix_(rows, members)], rtol=1e-6, atol=1e-6)
    assert sorted(np.concatenate(cf.members)) == list(range(n))


@pytest.mark.parametrize("seed", range(4))
def test_n_asa_sparse_list_is_greedy_on_the_kept_entries(seed):
    """The cell greedy is exact on f_k (M with the left-out entries 0): each pick is the
    argmax of the brute-force expected marginal gain over that matrix."""
    rng = np.random.default_rng(20 + seed)
    n, h = 40, 5
    p = rng.random(n)
    s = clustered_signals(rng, n, p=p)
    pol = make_policy("n_asa", HYPER["n_asa"], n, h, p, np.random.default_rng(0), 1000)
    pol.sparse_rule = SparseRule(dense_max_robots=0, cells=4, k=40)
    held = np.zeros(n, bool)
    held[rng.choice(n, size=2, replace=False)] = True
    got = list(pol.priority_list(s, held, max_len=4))
    pol._centres = None  # rebuild the same cells as the call above
    Mk = facility_cells(s, pol.params, pol.sparse_rule).dense()
    base = np.maximum(Mk[:, held].max(axis=1), 0)
    picks: list[int] = []
    for _ in range(4):
        now = expected_coverage(Mk, p, picks, base)
        gains = np.array([expected_coverage(Mk, p, picks + [j], base) - now
                          if not held[j] and j not in picks else -np.inf for j in range(n)])
        if gains.max() < FACILITY["threshold"]:
            break
        best = np.flatnonzero(gains >= gains.max() - 1e-9)
        assert got[len(picks)] in best
        picks.append(got[len(picks)])
    assert got == picks and len(got) > 0


def test_coverage_loss_against_the_dense_greedy_at_1000_robots():
    """N = 1000, H = 50, the bench's clustered signals, sparse path forced (20 cells).
    Measured 2026-12-21 over seeds 0-29 x 2 steps (60 steps) of `coverage_check`, relative
    loss 1 - F(sparse picks) / F(dense greedy's picks), F exact on the dense M:
    similarity only (t < t_W): n-ASA median 3.0e-3, max 1.0e-2; ASA median 6e-4, max
    6.4e-3 (negative down to -4e-3: the sparse picks covered more); as timed (t = 3000,
    violation terms included): max 1.1e-5 both. Bounds: twice the measured maxima."""
    from pipeline.bench.allocation import coverage_check

    for seed in range(3):
        check = coverage_check(1000, 50, seed=seed, snapshots=2)
        for name in ("n_asa", "asa"):
            assert check[name]["similarity_max"] <= 0.02, (seed, name, check[name])
            assert check[name]["timed_max"] <= 2.5e-5, (seed, name, check[name])


def test_memory_grows_with_n_times_k_not_n_squared():
    """Kept entries <= R x k, and everything the step allocates (the structure and the
    policy's reusable buffers) stays O(N x (k + D)): far below one dense N x N float32."""
    rng = np.random.default_rng(7)
    k = 64
    per_robot = []
    for n in (2000, 4000, 8000):
        s = clustered_signals(rng, n, clusters=12, d=20, a=4)
        pol = make_policy("n_asa", HYPER["n_asa"], n, n // 20, np.full(n, 0.9),
                          np.random.default_rng(0), 10)
        pol.sparse_rule = SparseRule(dense_max_robots=0, k=k)
        held = np.zeros(n, bool)
        pol.priority_list(s, held, n // 20)
        cf = facility_cells(s, pol.params, pol.sparse_rule)
        rows = sum(r.size for r in cf.rows)
        assert cf.entries <= rows * k
        allocated = cf.nbytes + sum(b.nbytes for b in pol.workspace._buffers.values()) + sum(
            b.nbytes for w in pol._cell_workspaces for b in w._buffers.values())
        d = s.states.shape[1] + s.actions.shape[1]
        assert allocated <= 16 * n * (k + d + 32), (n, allocated)
        per_robot.append(allocated / n)
    assert allocated < 0.05 * 4 * n * n  # at N = 8000: under 5% of one dense N x N float32
    assert per_robot[-1] <= 1.5 * per_robot[0]  # per-robot memory does not grow with N


@pytest.mark.parametrize("name", ["asa", "n_asa"])
def test_sparse_run_is_reproducible_and_sends_humans(name):
    rule = SparseRule(dense_max_robots=0, cells=6, k=16)
    one, two = run_log(name, rule, seed=9), run_log(name, rule, seed=9)
    assert one == two and sum(len(calls) for calls, _ in one) > 10


@pytest.mark.parametrize("name", ["asa", "n_asa"])
def test_sparse_threshold_zero_ties_go_to_the_lowest_index(name):
    """All-zero signals but every human sent (threshold 0): zero-gain picks, lowest index
    first, as on the dense path."""
    n, h = 30, 4
    s = StepSignals(t=500, uncertainty=np.zeros(n), risk=np.zeros(n), goal_risk=None,
                    violating=np.zeros(n, bool), states=np.ones((n, 4)),
                    actions=np.ones((n, 2)), p_now=np.ones(n))
    hyper = dict(HYPER[name], threshold=0.0)
    logs = []
    for rule in (DENSE, SparseRule(dense_max_robots=0, cells=3, k=8)):
        pol = make_policy(name, hyper, n, h, np.ones(n), np.random.default_rng(0), 1000)
        pol.sparse_rule = rule
        a = HumanAssignment(h, n, 3, 2)
        a.begin_step(None)
        calls: list[int] = []
        pol.allocate(s, a, lambda j, calls=calls: calls.append(int(j)) or True)
        logs.append(calls)
    assert logs[0] == logs[1] == [0, 1, 2, 3]


def test_stable_order_and_group_match_numpy():
    rng = np.random.default_rng(0)
    for high in (5, 70_000):
        keys = rng.integers(0, high, size=5000)
        assert np.array_equal(stable_order(keys), np.argsort(keys, kind="stable"))
    order, bounds = group(np.array([2, 0, 2, 1, 0]), 4)
    assert order.tolist() == [1, 4, 3, 0, 2] and bounds.tolist() == [0, 2, 3, 5, 5]


def test_bench_prints_both_paths_and_the_coverage_loss(capsys):
    from pipeline.bench.allocation import run

    result = run(robots=60, humans=3, repeat=3, policies=("asa", "n_asa", "fd"),
                 both_paths=True, check_exact=True)
    out = capsys.readouterr().out
    assert set(result) == {"fd", "asa", "n_asa", "asa (sparse)", "n_asa (sparse)"}
    assert "relative loss of expected coverage" in out

"""Exact expected coverage and the (lazy) greedy on it, against brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from oracles import base_cover, greedy_expected_coverage

from workers.allocation import cosine_similarity, expected_coverage
from workers.allocation.coverage import (
    DeterministicCover,
    LazyGreedy,
    StochasticCover,
)


def brute_force_coverage(M, p, selected, base=None):
    """E[sum_i max(b_i, max_j C_j M[i,j])] by enumerating all 2^k outcomes."""
    floor = np.zeros(M.shape[0]) if base is None else np.maximum(base, 0.0)
    total = 0.0
    for outcome in itertools.product((0, 1), repeat=len(selected)):
        prob = 1.0
        cover = floor.copy()
        for j, c in zip(selected, outcome, strict=True):
            prob *= p[j] if c else 1.0 - p[j]
            if c:
                cover = np.maximum(cover, M[:, j])
        total += prob * cover.sum()
    return total


def random_instance(rng, rows, cols):
    M = rng.normal(size=(rows, cols))  # about half the entries negative
    p = rng.random(cols)
    p[rng.random(cols) < 0.2] = 1.0  # exact 0 and 1 happen in practice (always, 5g floor)
    p[rng.random(cols) < 0.1] = 0.0
    return M, p


@pytest.mark.parametrize("seed", range(25))
def test_expected_coverage_equals_enumeration(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 11))
    rows = int(rng.integers(1, 11))
    M, p = random_instance(rng, rows, n)
    k = int(rng.integers(1, n + 1))
    selected = rng.choice(n, size=k, replace=False)
    base = rng.normal(size=rows)  # negative entries act as 0
    assert expected_coverage(M, p, selected) == pytest.approx(
        brute_force_coverage(M, p, selected), abs=1e-9)
    assert expected_coverage(M, p, selected, base=base) == pytest.approx(
        brute_force_coverage(M, p, selected, base), abs=1e-9)


def test_expected_coverage_edge_cases():
    rng = np.random.default_rng(0)
    M, p = random_instance(rng, 6, 6)
    base = np.array([-1.0, 0.0, 0.5, 2.0, -3.0, 0.1])
    assert expected_coverage(M, p, []) == 0.0
    assert expected_coverage(M, p, [], base=base) == pytest.approx(2.6)
    # p = 1 everywhere is deterministic facility location.
    ones = np.ones(6)
    sel = [1, 4, 2]
    assert expected_coverage(M, ones, sel) == pytest.approx(np.maximum(M[:, sel].max(1), 0).sum())
    # Duplicate columns with ties in value do not change the answer's exactness.
    M2 = np.tile(M[:, :1], (1, 3))
    assert expected_coverage(M2, np.array([0.3, 0.5, 0.7]), [0, 1, 2]) == pytest.approx(
        brute_force_coverage(M2, np.array([0.3, 0.5, 0.7]), [0, 1, 2]), abs=1e-12)


@pytest.mark.parametrize("bad, match", [
    (dict(selected=[1, 1]), "distinct"),
    (dict(selected=[7]), r"\[0, 6\)"),
    (dict(p=np.full(6, 1.5)), r"\[0, 1\]"),
    (dict(p=np.ones(5)), "shape"),
    (dict(base=np.ones(3)), "base"),
])
def test_expected_coverage_rejects_bad_input(bad, match):
    rng = np.random.default_rng(0)
    M, p = random_instance(rng, 6, 6)
    args = dict(M=M, p=p, selected=[0, 1], base=None) | bad
    with pytest.raises(ValueError, match=match):
        expected_coverage(**args)


def test_polynomial_at_fifty_selected():
    """k = 50 (H = 50) is out of reach of enumeration; the closed form is instant and agrees
    with the greedy's incremental distribution."""
    rng = np.random.default_rng(3)
    M, p = random_instance(rng, 300, 1000)
    sel = rng.choice(1000, size=50, replace=False)
    cover = StochasticCover(np.ascontiguousarray(M.T), np.zeros(300))
    incremental = 0.0  # F(empty) = 0, then the sum of the exact marginal gains
    for j in sel:
        incremental += p[j] * cover.gains(np.array([j]))[0]
        cover.add(int(j), float(p[j]))
    assert expected_coverage(M, p, sel) == pytest.approx(incremental, rel=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_stochastic_cover_gains_are_exact_marginals(seed):
    rng = np.random.default_rng(seed)
    M, p = random_instance(rng, 8, 9)
    base = np.maximum(rng.normal(size=8), 0)
    cover = StochasticCover(np.ascontiguousarray(M.T), base)
    chosen: list[int] = []
    for j in (3, 0, 7):
        cover.add(j, float(p[j]))
        chosen.append(j)
        rest = np.array([c for c in range(9) if c not in chosen])
        before = expected_coverage(M, p, chosen, base)
        expect = [(expected_coverage(M, p, chosen + [int(c)], base) - before) / p[c]
                  if p[c] > 0 else np.nan for c in rest]
        got = cover.gains(rest)
        ok = p[rest] > 0
        np.testing.assert_allclose(got[ok], np.array(expect)[ok], atol=1e-10)


def plain_greedy(M, p, k, base=None, threshold=-np.inf):
    """Textbook greedy: every round, every candidate's gain from expected_coverage."""
    picks: list[int] = []
    for _ in range(k):
        now = expected_coverage(M, p, picks, base)
        gains = np.array([expected_coverage(M, p, picks + [j], base) - now
                          if j not in picks else -np.inf for j in range(M.shape[1])])
        j = int(np.argmax(gains))
        if gains[j] < threshold:
            break
        picks.append(j)
    return picks


@pytest.mark.parametrize("seed", range(20))
def test_lazy_greedy_equals_plain_greedy(seed):
    rng = np.random.default_rng(seed)
    n, rows = 12, 12
    M, p = random_instance(rng, rows, n)
    base = np.maximum(rng.normal(size=rows), 0) if seed % 2 else None
    k = 6
    lazy = greedy_expected_coverage(M, p, k, base=base, lazy=True)
    eager = greedy_expected_coverage(M, p, k, base=base, lazy=False)
    assert lazy == eager == plain_greedy(M, p, k, base)


def test_lazy_greedy_deterministic_cover_equals_plain():
    rng = np.random.default_rng(11)
    for _ in range(20):
        M = rng.normal(size=(30, 40))
        w = rng.random(40)
        picks = {}
        for lazy in (True, False):
            g = LazyGreedy(DeterministicCover(np.ascontiguousarray(M.T), np.zeros(30)), w,
                           np.arange(40), lazy=lazy)
            out = []
            for _ in range(10):
                j, _gain = g.best()
                out.append(j)
                g.add(j)
            picks[lazy] = out
        # Independent plain greedy on w_j * (f(X + j) - f(X)).
        ref, cur = [], np.zeros(30)
        for _ in range(10):
            gains = w * np.maximum(M - cur[:, None], 0).sum(axis=0)
            gains[ref] = -np.inf
            j = int(np.argmax(gains))
            ref.append(j)
            cur = np.maximum(cur, M[:, j])
        assert picks[True] == picks[False] == ref


def test_greedy_threshold_stops():
    M = np.diag([5.0, 3.0, 1.0, 0.5])
    p = np.ones(4)
    assert greedy_expected_coverage(M, p, 4, threshold=1.0) == [0, 1, 2]
    assert greedy_expected_coverage(M, p, 4, threshold=1.0001) == [0, 1]
    assert greedy_expected_coverage(M, p * 0.5, 4, threshold=1.0) == [0, 1]


@pytest.mark.parametrize("seed", range(30))
def test_greedy_within_one_minus_one_over_e_of_optimum(seed):
    rng = np.random.default_rng(100 + seed)
    n, k = 9, 3
    M, p = random_instance(rng, 9, n)
    base = np.maximum(rng.normal(size=9) - 1.0, 0) if seed % 3 == 0 else None
    greedy_value = expected_coverage(M, p, greedy_expected_coverage(M, p, k, base=base), base)
    best = max(expected_coverage(M, p, list(s), base) for s in itertools.combinations(range(n), k))
    assert greedy_value >= (1 - 1 / np.e) * best - 1e-12
    assert greedy_value <= best + 1e-12


def test_cosine_similarity_and_base_cover():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(7, 4))
    x[3] = 0.0
    S = cosine_similarity(x)
    for i in range(7):
        for j in range(7):
            ni, nj = np.linalg.norm(x[i]), np.linalg.norm(x[j])
            want = 0.0 if ni == 0 or nj == 0 else x[i] @ x[j] / (ni * nj)
            assert S[i, j] == pytest.approx(want, abs=1e-12)
    np.testing.assert_allclose(cosine_similarity(x, rows=np.array([5, 1])), S[[5, 1]])
    M = rng.normal(size=(5, 6))
    held = np.zeros(6, dtype=bool)
    held[[1, 4]] = True
    np.testing.assert_allclose(base_cover(M, held), np.maximum(M[:, [1, 4]].max(1), 0))
    np.testing.assert_allclose(base_cover(M, np.zeros(6, bool)), np.zeros(5))


@pytest.mark.parametrize("first_batch", [1, 4, 16])
def test_lazy_greedy_with_mixed_staleness_equals_plain(first_batch):
    """Larger instance: candidates refreshed at different picks (mixed versions) are caught
    up exactly."""
    rng = np.random.default_rng(21)
    n, rows, k = 80, 50, 20
    centers = rng.normal(size=(5, rows))
    M = centers[rng.integers(0, 5, size=n)].T + 0.3 * rng.normal(size=(rows, n))  # clustered
    p = rng.choice([0.1, 0.5, 0.9, 1.0], size=n)
    base = np.maximum(rng.normal(size=rows) - 1.5, 0)
    MT = np.ascontiguousarray(M.T)
    g = LazyGreedy(StochasticCover(MT, base), p, np.arange(n), lazy=True, first_batch=first_batch)
    lazy = []
    for _ in range(k):
        j, gain = g.best()
        before = expected_coverage(M, p, lazy, base)
        assert gain == pytest.approx(expected_coverage(M, p, lazy + [j], base) - before, abs=1e-9)
        lazy.append(j)
        g.add(j, float(p[j]))
    assert lazy == greedy_expected_coverage(M, p, k, base=base, lazy=False)
    assert lazy[:8] == plain_greedy(M, p, 8, base)

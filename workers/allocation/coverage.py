"""Facility location under random connections: exact expected coverage and lazy greedy.

Convention: M[i, j] is the value of candidate robot j covering robot i (rows = covered
robots, columns = candidates). With connection outcomes C_j ~ Bernoulli(p_j), independent,

    f_C(X) = sum_i max(b_i, max_{j in X} C_j M[i, j]),   b_i = max(0, base_i),

where base_i is the coverage already provided by robots that are held for sure (the keep
rule's robots, C = 1). F(X) = E_C[f_C(X)].

Closed form (SPEC section 3): for row i, sort the selected columns by v_k = max(b_i, M[i,k])
descending; then E[max(b_i, max_k C_k M[i,k])] = sum_k v_(k) p_(k) prod_{l<k} (1 - p_(l))
+ b_i prod_k (1 - p_k). O(N k log k) instead of the reference's 2^k enumeration.

The greedy keeps, per row, the distribution of the current coverage value V_i as a small
set of support points (value, weight). Adding column k with probability p_k moves the
weight below a_k = M[i,k] to a_k with probability p_k, so the marginal gain of a candidate
with column c is p_c * sum_i E[(c_i - V_i)^+] = p_c * sum_i sum_l w_il (c_i - v_il)^+. Both
covers below store the matrix transposed (candidates x rows) so that a candidate's column
is a contiguous row.
"""

from __future__ import annotations

import numpy as np


def cosine_similarity(x: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
    """Cosine similarity of the rows of x (N, D): (N, N), or (len(rows), N) for the given
    rows. A zero row has similarity 0 with everything (itself included)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"cosine_similarity: x must be (N, D), got shape {x.shape}")
    unit = normalize_rows(x)
    return (unit if rows is None else unit[rows]) @ unit.T


def normalize_rows(x: np.ndarray) -> np.ndarray:
    """Rows of x scaled to unit norm; zero rows stay zero."""
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    return x / np.where(norm > 0, norm, 1.0)


def base_cover(M: np.ndarray, held: np.ndarray) -> np.ndarray:
    """Per-row coverage of robots held for sure: max(0, max_{k in held} M[i, k]), (rows,)."""
    M = np.asarray(M, dtype=np.float64)
    held = np.asarray(held)
    idx = np.flatnonzero(held) if held.dtype == bool else held.astype(np.int64)
    if idx.size == 0:
        return np.zeros(M.shape[0])
    return np.maximum(M[:, idx].max(axis=1), 0.0)


def expected_coverage(M: np.ndarray, p: np.ndarray, selected, base: np.ndarray | None = None) -> float:
    """E_C[sum_i max(b_i, max_{j in selected} C_j M[i,j])] exactly, C_j ~ Bernoulli(p_j).

    M: (R, N) values (any sign); p: (N,) probabilities in [0, 1]; selected: distinct column
    indices (k,); base: (R,) coverage already held for sure, b_i = max(0, base_i) (default
    0, so a row never counts below 0). Cost O(R k log k).
    """
    M = np.asarray(M, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    if M.ndim != 2:
        raise ValueError(f"expected_coverage: M must be 2-D (rows, candidates), got shape {M.shape}")
    if p.shape != (M.shape[1],):
        raise ValueError(f"expected_coverage: p must have shape ({M.shape[1]},), got {p.shape}")
    if np.any(~np.isfinite(p)) or np.any((p < 0) | (p > 1)):
        raise ValueError("expected_coverage: p must lie in [0, 1]")
    sel = np.asarray(selected, dtype=np.int64).reshape(-1)
    if sel.size and (sel.min() < 0 or sel.max() >= M.shape[1]):
        raise ValueError(f"expected_coverage: selected indices must lie in [0, {M.shape[1]})")
    if np.unique(sel).size != sel.size:
        raise ValueError("expected_coverage: selected indices must be distinct (one C_j each)")
    if base is None:
        floor = np.zeros(M.shape[0])
    else:
        base = np.asarray(base, dtype=np.float64)
        if base.shape != (M.shape[0],):
            raise ValueError(f"expected_coverage: base must have shape ({M.shape[0]},), got {base.shape}")
        floor = np.maximum(base, 0.0)
    if sel.size == 0:
        return float(floor.sum())
    values = np.maximum(M[:, sel], floor[:, None])  # (R, k)
    order = np.argsort(-values, axis=1, kind="stable")
    v_sorted = np.take_along_axis(values, order, axis=1)
    p_sorted = p[sel][order]  # (R, k)
    # Probability that every higher-ranked column failed: exclusive cumulative product.
    survive = np.cumprod(1.0 - p_sorted, axis=1)
    before = np.concatenate([np.ones((M.shape[0], 1)), survive[:, :-1]], axis=1)
    per_row = (v_sorted * p_sorted * before).sum(axis=1) + floor * survive[:, -1]
    return float(per_row.sum())


class DeterministicCover:
    """Coverage when every added candidate is connected for sure (ASA after the outcome).

    MT: (N, R) transposed matrix (MT[j, i] = M[i, j]); base: (R,) coverage held for sure.
    """

    def __init__(self, MT: np.ndarray, base: np.ndarray) -> None:
        self.MT = MT
        self.cur = np.maximum(base, 0.0).astype(MT.dtype, copy=True)

    def gains(self, cols: np.ndarray) -> np.ndarray:
        """Exact marginal coverage of each candidate in cols (B,) before the p factor."""
        return np.maximum(self.MT[cols] - self.cur, 0.0).sum(axis=1)

    def add(self, j: int, p: float = 1.0) -> None:
        """Candidate j is connected: coverage becomes max(cur, M[:, j])."""
        np.maximum(self.cur, self.MT[j], out=self.cur)


class StochasticCover:
    """Coverage of a list whose outcomes are not seen yet (n-ASA): per row, the exact
    distribution of the coverage value as support points `vals (m+1, R)` with weights
    `w (m+1, R)` (each column of w sums to 1)."""

    def __init__(self, MT: np.ndarray, base: np.ndarray) -> None:
        self.MT = MT
        self.vals = np.maximum(base, 0.0).astype(MT.dtype)[None, :].copy()
        self.w = np.ones_like(self.vals)

    def gains(self, cols: np.ndarray) -> np.ndarray:
        """Exact E[sum_i (M[i, j] - V_i)^+] of each candidate j in cols (B,), before p_j."""
        c = self.MT[cols]  # (B, R)
        excess = np.maximum(c[:, None, :] - self.vals[None, :, :], 0.0)  # (B, m+1, R)
        return (excess * self.w[None]).sum(axis=(1, 2))

    def add(self, j: int, p: float) -> None:
        """Candidate j joins with connection probability p."""
        a = self.MT[j]
        below = self.vals < a  # support points that a success would raise to a
        moved = p * np.where(below, self.w, 0.0).sum(axis=0)
        self.w = np.where(below, self.w * (1.0 - p), self.w)
        self.vals = np.vstack([self.vals, a[None, :]])
        self.w = np.vstack([self.w, moved[None, :]])


class LazyGreedy:
    """Greedy maximisation of weight_j * cover.gains(j) with lazy (Minoux) evaluation.

    Stale gains are upper bounds (the objective is submodular); the best candidate is the
    argmax of the bounds, lowest index on ties, accepted once its bound is fresh, so the
    picks equal those of plain greedy (max gain, lowest index). Stale candidates are
    refreshed in growing vectorised batches.
    """

    def __init__(self, cover: DeterministicCover | StochasticCover, weight: np.ndarray,
                 candidates: np.ndarray, lazy: bool = True) -> None:
        self.cover = cover
        self.weight = np.asarray(weight, dtype=np.float64)
        self.lazy = lazy
        n = self.weight.shape[0]
        self.bound = np.full(n, -np.inf)
        self.fresh = np.zeros(n, dtype=bool)
        self.alive = np.zeros(n, dtype=bool)
        self.alive[candidates] = True
        self._refresh(np.flatnonzero(self.alive))

    def _refresh(self, cols: np.ndarray) -> None:
        if cols.size:
            self.bound[cols] = self.weight[cols] * self.cover.gains(cols)
            self.fresh[cols] = True

    def best(self) -> tuple[int, float] | None:
        """(candidate, exact gain) of the best remaining candidate, or None if none is left."""
        if not self.lazy:
            self._refresh(np.flatnonzero(self.alive & ~self.fresh))
        batch = 1
        while True:
            j = int(np.argmax(self.bound))
            if not self.alive[j]:
                return None  # every bound is -inf
            if self.fresh[j]:
                return j, float(self.bound[j])
            if batch == 1:
                self._refresh(np.array([j]))
            else:
                stale = np.flatnonzero(self.alive & ~self.fresh)
                if stale.size > batch:
                    stale = stale[np.argpartition(-self.bound[stale], batch - 1)[:batch]]
                self._refresh(stale)
            batch = min(batch * 2, 64)

    def remove(self, j: int) -> None:
        """Candidate j is no longer available (selected or attempted)."""
        self.alive[j] = False
        self.fresh[j] = False
        self.bound[j] = -np.inf

    def add(self, j: int, p: float = 1.0) -> None:
        """Add j to the solution (with connection probability p for a stochastic cover);
        every remaining gain becomes stale."""
        self.remove(j)
        self.cover.add(j, p)
        self.fresh[:] = False


def greedy_expected_coverage(M: np.ndarray, p: np.ndarray, k: int, base: np.ndarray | None = None,
                             candidates: np.ndarray | None = None, threshold: float = -np.inf,
                             lazy: bool = True) -> list[int]:
    """Non-adaptive greedy on F (n-ASA's list): up to k columns of M (R, N), each the
    argmax of the exact expected marginal gain, stopping when the best gain < threshold."""
    M = np.asarray(M, dtype=np.float64)
    n = M.shape[1]
    cand = np.arange(n) if candidates is None else np.asarray(candidates)
    base = np.zeros(M.shape[0]) if base is None else np.asarray(base, dtype=np.float64)
    greedy = LazyGreedy(StochasticCover(np.ascontiguousarray(M.T), base), p, cand, lazy=lazy)
    picks: list[int] = []
    while len(picks) < k:
        best = greedy.best()
        if best is None or best[1] < threshold:
            break
        picks.append(best[0])
        greedy.add(best[0], float(p[best[0]]))
    return picks

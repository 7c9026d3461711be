"""Facility location under random connections: exact expected coverage and lazy greedy.

Convention: M[i, j] is the value of candidate robot j covering robot i (rows = covered
robots, columns = candidates). With connection outcomes C_j ~ Bernoulli(p_j), independent,

    f_C(X) = sum_i max(b_i, max_{j in X} C_j M[i, j]),   b_i = max(0, base_i),

where base_i is the coverage already provided by robots that are held for sure (the keep
rule's robots, C = 1). F(X) = E_C[f_C(X)].

Closed form (rules.md#policy-n-asa): for row i, sort the selected columns by v_k = max(b_i, M[i,k])
descending; then E[max(b_i, max_k C_k M[i,k])] = sum_k v_(k) p_(k) prod_{l<k} (1 - p_(l))
+ b_i prod_k (1 - p_k). O(N k log k) instead of the reference's 2^k enumeration.

The marginal gain of candidate j is p_j * sum_i E[(M[i,j] - V_i)^+], V_i the current
coverage value of row i; `StochasticCover` keeps these expectations up to date exactly
with an elementwise update per pick (see its docstring). The covers store the matrix
transposed (candidates x rows) so that a candidate's column is a contiguous row.
"""

from __future__ import annotations

import math

import numpy as np


class Workspace:
    """Reusable scratch arrays. Fresh multi-megabyte temporaries every fleet step cost page
    faults (several ms at N = 1000); these buffers are allocated once and reused."""

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def array(self, name: str, shape: tuple[int, ...], dtype=np.float64) -> np.ndarray:
        """A C-contiguous (uninitialised) array of `shape`, backed by the named buffer."""
        size = math.prod(shape)
        buf = self._buffers.get(name)
        if buf is None or buf.size < size or buf.dtype != np.dtype(dtype):
            buf = np.empty(size, dtype=dtype)
            self._buffers[name] = buf
        return buf[:size].reshape(shape)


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
    norm = np.sqrt(np.einsum("ij,ij->i", x, x))[:, None]
    return x / np.where(norm > 0, norm, 1.0)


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

    def __init__(self, MT: np.ndarray, base: np.ndarray, workspace: Workspace | None = None) -> None:
        self.MT = MT
        self.cur = np.maximum(base, 0.0).astype(MT.dtype, copy=True)
        self.workspace = workspace or Workspace()

    def all_gains(self) -> np.ndarray:
        """Marginal coverage of every candidate (N,), before the p factor."""
        tmp = self.workspace.array("cover_scratch", self.MT.shape, self.MT.dtype)
        np.subtract(self.MT, self.cur, out=tmp)
        np.maximum(tmp, 0.0, out=tmp)
        return tmp.sum(axis=1)

    def gains(self, cols) -> np.ndarray:
        """Exact marginal coverage of each candidate in cols (B,) before the p factor."""
        return np.maximum(self.MT[cols] - self.cur, 0.0).sum(axis=1)

    def add(self, j: int, p: float = 1.0) -> None:
        """Candidate j is connected: coverage becomes max(cur, M[:, j])."""
        np.maximum(self.cur, self.MT[j], out=self.cur)


class StochasticCover:
    """Coverage of a list whose outcomes are not seen yet (n-ASA).

    Keeps H[j, i] = h_i(M[i, j]) with h_i(c) = E[(c - V_i)^+], V_i the coverage value of row
    i under the list so far, so that candidate j's marginal gain is p_j * sum_i H[j, i].
    Adding pick k (column a = M[:, k], probability p_k) changes h_i exactly to
        h_i'(c) = (1 - p_k) h_i(c)        if c <= a_i,
        h_i'(c) = h_i(c) - p_k h_i(a_i)   if c >  a_i,
    (from (c - max(V, a))^+ = (c - V)^+ - (a - V)^+ for c > a), and since h_i is
    non-decreasing this is h_i'(c) = h_i(c) - p_k min(h_i(c), h_i(a_i)): an elementwise
    update that needs only h_i(a_i) = H[k, i] at the time of the pick, not M. Rows of H are
    brought up to date lazily: a candidate pays only for the picks since its last refresh.
    """

    def __init__(self, MT: np.ndarray, base: np.ndarray, workspace: Workspace | None = None) -> None:
        self.MT = MT
        self.workspace = workspace or Workspace()
        # H (N, R), row j valid as of pick ver[j].
        self.H = self.workspace.array("cover_H", MT.shape, MT.dtype)
        np.subtract(MT, np.maximum(base, 0.0), out=self.H)
        np.maximum(self.H, 0.0, out=self.H)
        self.ver = np.zeros(MT.shape[0], dtype=np.int64)
        self._p: list[float] = []
        self._hk: list[np.ndarray] = []  # H[k_l] when k_l was picked

    def _catch_up(self, cols: np.ndarray) -> None:
        m = len(self._p)
        stale = cols[self.ver[cols] < m]
        if stale.size == 0:
            return
        since = self.ver[stale]
        order = np.argsort(since, kind="stable")
        stale, since = stale[order], since[order]
        Hs = self.H[stale]
        D = np.empty_like(Hs)
        for pick in range(int(since[0]), m):
            # Rows are sorted by version, so the rows that still need this pick are a prefix.
            k = int(np.searchsorted(since, pick, side="right"))
            # h is non-decreasing, so [c <= a] selects H = h(c) <= h(a) = hk: the update
            # H -= p * (H if c <= a else hk) is H -= p * min(H, hk), branch-free.
            np.minimum(Hs[:k], self._hk[pick], out=D[:k])
            D[:k] *= self._p[pick]
            Hs[:k] -= D[:k]
        self.H[stale] = Hs
        self.ver[stale] = m

    def all_gains(self) -> np.ndarray:
        """Gains (N,) of every candidate, bringing all of H up to date in place (the eager
        path: no gathers when every row is equally stale)."""
        m = len(self._p)
        low = int(self.ver.min())
        if low < m and int(self.ver.max()) == low:
            D = self.workspace.array("cover_scratch", self.H.shape, self.H.dtype)
            for pick in range(low, m):
                np.minimum(self.H, self._hk[pick], out=D)
                D *= self._p[pick]
                self.H -= D
            self.ver[:] = m
        elif low < m:
            self._catch_up(np.arange(self.H.shape[0]))
        return self.H.sum(axis=1)

    def gains(self, cols: np.ndarray) -> np.ndarray:
        """Exact E[sum_i (M[i, j] - V_i)^+] of each candidate j in cols (B,), before p_j."""
        cols = np.asarray(cols, dtype=np.int64)
        self._catch_up(cols)
        return self.H[cols].sum(axis=1)

    def add(self, j: int, p: float) -> None:
        """Candidate j joins the list with connection probability p."""
        self._catch_up(np.array([j]))
        self._p.append(float(p))
        self._hk.append(self.H[j].copy())


class LazyGreedy:
    """Greedy maximisation of weight_j * cover.gains(j) with lazy (Minoux) evaluation.

    Stale gains are upper bounds (the objective is submodular); the best candidate is the
    argmax of the bounds, lowest index on ties, accepted once its bound is fresh, so the
    picks equal those of plain greedy (max gain, lowest index). Stale candidates are
    refreshed in growing vectorised batches. lazy=False is plain greedy (every gain after
    every pick); lazy=None picks plain greedy for small matrices, where it is faster.
    """

    # Below this many matrix entries, recomputing every gain after each pick (a few array
    # operations) beats the bookkeeping of lazy evaluation.
    EAGER_MAX_ENTRIES = 40_000

    def __init__(self, cover: DeterministicCover | StochasticCover, weight: np.ndarray,
                 candidates: np.ndarray, lazy: bool | None = None, first_batch: int = 16) -> None:
        self.cover = cover
        self.weight = np.asarray(weight, dtype=np.float64)
        self.lazy = cover.MT.size > self.EAGER_MAX_ENTRIES if lazy is None else lazy
        self.first_batch = first_batch
        n = self.weight.shape[0]
        self.alive = np.zeros(n, dtype=bool)
        self.alive[candidates] = True
        self.bound = np.where(self.alive, self.weight * cover.all_gains(), -np.inf)
        self.fresh = self.alive.copy()

    def _refresh(self, cols: np.ndarray) -> None:
        if cols.size:
            self.bound[cols] = self.weight[cols] * self.cover.gains(cols)
            self.fresh[cols] = True

    def best(self) -> tuple[int, float] | None:
        """(candidate, exact gain) of the best remaining candidate, or None if none is left."""
        j = int(self.bound.argmax())
        if not self.lazy and not self.fresh[j]:
            # Plain greedy: every remaining gain, exactly, in one vectorised pass.
            np.multiply(self.weight, self.cover.all_gains(), out=self.bound)
            self.bound[~self.alive] = -np.inf
            self.fresh[:] = self.alive
            j = int(self.bound.argmax())
        batch = self.first_batch
        while True:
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
                self._refresh(np.sort(stale))
            batch = min(batch * 2, 128)
            j = int(self.bound.argmax())

    def remove(self, j: int) -> None:
        """Candidate j is no longer available (selected or attempted)."""
        self.alive[j] = False
        self.fresh[j] = False
        self.bound[j] = -np.inf

    def add(self, j: int, p: float = 1.0) -> None:
        """Add j to the solution (with connection probability p for a stochastic cover);
        every remaining gain becomes stale."""
        self.cover.add(j, p)
        self.remove(j)
        self.fresh[:] = False

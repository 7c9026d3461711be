"""Slow, plainly written references the tests compare the production code with (and
small test-only utilities); nothing in pipeline/, workers/ or tasks/ uses them."""

from __future__ import annotations

import numpy as np
import torch

from workers.allocation.coverage import LazyGreedy, StochasticCover
from workers.allocation.signals import StepSignals
from workers.allocation.submodular import FacilityParams, facility_matrix_T


def base_cover(M: np.ndarray, held: np.ndarray) -> np.ndarray:
    """Per-row coverage of robots held for sure: max(0, max_{k in held} M[i, k]), (rows,)."""
    M = np.asarray(M, dtype=np.float64)
    held = np.asarray(held)
    idx = np.flatnonzero(held) if held.dtype == bool else held.astype(np.int64)
    if idx.size == 0:
        return np.zeros(M.shape[0])
    return np.maximum(M[:, idx].max(axis=1), 0.0)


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


def facility_matrix(signals: StepSignals, params: FacilityParams) -> np.ndarray:
    """The full M (N, N), M[i, j] = value of candidate j covering robot i ."""
    MT, _ = facility_matrix_T(signals, params, rows=np.arange(signals.n_robots))
    return MT.T.copy()


def copy_member(ensemble, source: int, target: int) -> None:
    """Overwrite member `target`'s weights of a `workers.ensemble.BatchedMLP` with member
    `source`'s."""
    with torch.no_grad():
        for p in [*ensemble.weights, *ensemble.biases]:
            p[target].copy_(p[source])

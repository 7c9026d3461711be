"""ASA and n-ASA (rules.md#policy-facility): facility location over the fleet.

M[i, j] = S(i, j) * U(i) (+ K on the diagonal) is the value of candidate j covering robot i:
S = alpha_S*cos(states) + alpha_A*cos(actions), alpha_A = 1 - alpha_S;
U = alpha_U*u + (1-alpha_U)*r with u, r set to 0 below their thresholds;
M[i, i] += alpha_K*v_i once t >= t_W, -= alpha_K*v_i before. f(X) = sum_i max(0, max_{j in X} M[i,j])
with the robots kept by the keep rule already in X.

Similarities are computed in float32 (cosines exact to ~1e-7), the rest in float64.
Only rows that can ever contribute are built: robot i's row is identically <= 0 unless
U(i) > 0 or (v_i and t >= t_W), so the matrix is (R, N) with R the robots that need anything,
stored transposed (N, R). This is exact, not an approximation.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np

from workers.allocation.base import Connect, ListPolicy, Policy, parse_params, require_unit
from workers.allocation.coverage import (
    DeterministicCover,
    LazyGreedy,
    StochasticCover,
    Workspace,
)
from workers.allocation.priority import thresholded
from workers.allocation.signals import StepSignals
from workers.allocation.sparse import (
    DEFAULT_RULE,
    CellFacility,
    CellGreedy,
    Centres,
    SparseRule,
    cell_facility,
    initial_centres,
)
from workers.assignment import HumanAssignment

P_HAT_MODES = ("current", "outcomes")
# Products above this many multiply-adds run on one BLAS thread: at fleet sizes a
# multi-threaded BLAS gains little when idle and loses badly on a busy machine (measured:
# 0.6 ms vs 20 ms median at N = 1000 with other jobs running).
SINGLE_THREAD_BLAS_ABOVE = 1_000_000
_blas_controller = None


def _one_blas_thread(work: int):
    """Context running BLAS on one thread for products of `work` multiply-adds or more
    (threadpoolctl, installed with mlflow's scikit-learn; a no-op without it)."""
    global _blas_controller
    if work < SINGLE_THREAD_BLAS_ABOVE:
        return contextlib.nullcontext()
    if _blas_controller is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - the dependency comes with mlflow
            _blas_controller = False
        else:
            _blas_controller = ThreadpoolController()
    if _blas_controller is False:
        return contextlib.nullcontext()
    return _blas_controller.limit(limits=1, user_api="blas")


@dataclass(frozen=True)
class FacilityParams:
    u_thresh: float
    r_thresh: float
    t_W: int
    threshold: float  # stop when the best (expected) marginal gain is below this
    alpha_S: float
    alpha_U: float
    alpha_K: float = 10000.0  # violation weight on the diagonal (paper A.1.3)

    def check(self, policy: str) -> None:
        require_unit(policy, "alpha_S", self.alpha_S)
        require_unit(policy, "alpha_U", self.alpha_U)


@dataclass(frozen=True)
class ASAParams(FacilityParams):
    p_hat: str = "current"  # refresh after an attempt: link's current p, or EWMA of outcomes
    p_hat_rate: float = 0.2  # EWMA step for p_hat: outcomes

    def check(self, policy: str) -> None:
        super().check(policy)
        if self.p_hat not in P_HAT_MODES:
            raise ValueError(f"policy {policy!r}: p_hat must be one of {P_HAT_MODES}, got {self.p_hat!r}")
        require_unit(policy, "p_hat_rate", self.p_hat_rate)


def informativeness(signals: StepSignals, params: FacilityParams) -> np.ndarray:
    """U = alpha_U * u + (1 - alpha_U) * r after thresholding, (N,) float64."""
    u = thresholded(signals.uncertainty, params.u_thresh)
    r = thresholded(signals.risk, params.r_thresh)
    return params.alpha_U * u + (1.0 - params.alpha_U) * r


def needed_rows(signals: StepSignals, params: FacilityParams, U: np.ndarray) -> np.ndarray:
    """Robots whose row of M can be positive: U > 0, or violating once t >= t_W."""
    need = U > 0
    if signals.t >= params.t_W:
        need |= np.asarray(signals.violating)
    return np.flatnonzero(need)


def similarity_features(signals: StepSignals, alpha_S: float,
                        workspace: Workspace | None = None) -> np.ndarray:
    """Z (N, D+A) float32 with Z_i . Z_j = alpha_S cos(s_i, s_j) + (1-alpha_S) cos(a_i, a_j):
    one matrix product gives S. Zero vectors get zero rows (similarity 0)."""
    states = np.asarray(signals.states, dtype=np.float64)
    actions = np.asarray(signals.actions, dtype=np.float64)
    n, d = states.shape
    Z = (workspace or Workspace()).array("features", (n, d + actions.shape[1]), np.float32)
    for x, weight, cols in ((states, alpha_S, slice(0, d)), (actions, 1.0 - alpha_S, slice(d, None))):
        norm = np.sqrt(np.einsum("ij,ij->i", x, x))
        scale = np.sqrt(weight) / np.where(norm > 0, norm, 1.0)
        np.multiply(x, scale[:, None], out=Z[:, cols], casting="same_kind")
    return Z


def facility_matrix_T(signals: StepSignals, params: FacilityParams,
                      rows: np.ndarray | None = None,
                      workspace: Workspace | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(MT (N, R), rows (R,)): MT[j, r] = M[rows[r], j]. rows default: `needed_rows`.
    With a workspace, MT lives in its buffer (valid until the next call)."""
    U = informativeness(signals, params)
    if rows is None:
        rows = needed_rows(signals, params, U)
    if rows.size == 0:
        return np.zeros((signals.n_robots, 0)), rows
    workspace = workspace or Workspace()
    Z = similarity_features(signals, params.alpha_S, workspace)
    # The product S(i, j) * U(i) in float32 (cosines to ~1e-7, half the cost of float64);
    # everything after it, the 10^4 violation term included, in float64.
    covered = Z[rows] * U[rows].astype(np.float32)[:, None]
    shape = (signals.n_robots, rows.size)
    S = workspace.array("similarity", shape, np.float32)
    with _one_blas_thread(Z.size * rows.size):
        np.matmul(Z, covered.T, out=S)
    MT = workspace.array("facility", shape, np.float64)
    np.copyto(MT, S)
    violating = np.asarray(signals.violating)[rows]
    sign = 1.0 if signals.t >= params.t_W else -1.0
    MT[rows, np.arange(rows.size)] += sign * params.alpha_K * violating
    return MT, rows


def facility_cells(signals: StepSignals, params: FacilityParams, rule: SparseRule,
                   centres: Centres | None = None,
                   workspace: Workspace | None = None, fill: bool = True) -> CellFacility:
    """M restricted to blocks of similar robots (rules.md#policy-sparse); the same values
    as `facility_matrix_T` where kept. centres: the previous step's `next_centres`
    (None: start from `initial_centres`); fill: compute every block now (else each on
    `CellFacility.fill`, under `sparse_blas_thread`)."""
    U = informativeness(signals, params)
    rows = needed_rows(signals, params, U)
    Z = similarity_features(signals, params.alpha_S, workspace)
    n_cells = rule.cells_for(signals.n_robots)
    with sparse_blas_thread(signals.n_robots):
        if centres is None or centres.fine.shape[1] != Z.shape[1]:
            centres = initial_centres(Z, n_cells)
        violating = np.asarray(signals.violating)[rows]
        sign = 1.0 if signals.t >= params.t_W else -1.0
        cf = cell_facility(Z, U, rows, sign * params.alpha_K * violating, centres, rule.k,
                           workspace)
        return cf.fill_all() if fill else cf


def sparse_blas_thread(n_robots: int):
    """The sparse path's products (N x cells, the blocks) on one BLAS thread, as the
    dense path's."""
    return _one_blas_thread(n_robots * 64 * 100)


class _FacilityPolicy(Policy):
    params_cls: type = FacilityParams

    def __init__(self, hyperparams, n_robots, n_humans, initial_p, rng, total_steps) -> None:
        super().__init__(n_robots, n_humans, initial_p, rng, total_steps)
        self.params = parse_params(self.params_cls, self.name, hyperparams)
        self.workspace = Workspace()
        # Dense exact M up to rule.dense_max_robots robots, sparse above
        # (rules.md#policy-sparse); callers may replace it before the first step.
        self.sparse_rule: SparseRule = DEFAULT_RULE
        self._centres: Centres | None = None  # the sparse path's cells follow the fleet
        self._cell_workspaces: list[Workspace] = []

    def _setup(self, signals: StepSignals, held: np.ndarray):
        """Transposed matrix, per-row coverage of the held robots, candidate robots."""
        MT, _ = facility_matrix_T(signals, self.params, workspace=self.workspace)
        held_idx = np.flatnonzero(held)
        base = (np.maximum(MT[held_idx].max(axis=0), 0.0) if held_idx.size
                else np.zeros(MT.shape[1]))
        return MT, base, np.flatnonzero(~held)

    def _greedy(self, signals: StepSignals, held: np.ndarray, weight: np.ndarray,
                stochastic: bool):
        """The step's greedy (dense `LazyGreedy` or `SparseGreedy`, as the rule says)."""
        if self.sparse_rule.sparse_for(signals.n_robots):
            cf = facility_cells(signals, self.params, self.sparse_rule, self._centres,
                                self.workspace, fill=False)
            self._centres = cf.next_centres
            with sparse_blas_thread(signals.n_robots):  # the blocks are filled here
                return CellGreedy(cf, held, weight, np.flatnonzero(~held), stochastic,
                                  self.workspace, self._cell_workspaces)
        MT, base, cand = self._setup(signals, held)
        cover_cls = StochasticCover if stochastic else DeterministicCover
        return LazyGreedy(cover_cls(MT, base, self.workspace), weight, cand)


class NonAdaptiveSubmodular(_FacilityPolicy, ListPolicy):
    """n-ASA: the whole list by lazy greedy on the exact expected coverage F under
    Bernoulli(initial p), before any outcome; stop when the best gain < threshold (at
    threshold <= 0 the list runs to the free humans, zero-gain picks included; ties go to
    the lowest index)."""

    name = "n_asa"

    def priority_list(self, signals: StepSignals, held: np.ndarray,
                      max_len: int | None = None) -> np.ndarray:
        """Greedy list (k,) int64 of at most max_len robots (default: H - held)."""
        if max_len is None:
            max_len = self.n_humans - int(held.sum())
        if max_len <= 0:
            return np.zeros(0, dtype=np.int64)
        greedy = self._greedy(signals, held, self.initial_p, stochastic=True)
        picks: list[int] = []
        while len(picks) < max_len:
            best = greedy.best()
            # Gains are >= 0, so threshold <= 0 picks while humans are free, zero-gain picks
            # included (rules.md#policy-threshold: "set to 0 if all human supervisors want to be
            # allocated").
            if best is None or best[1] < self.params.threshold:
                break
            picks.append(best[0])
            greedy.add(best[0], float(self.initial_p[best[0]]))
        return np.asarray(picks, dtype=np.int64)

    def allocate(self, signals: StepSignals, assignment: HumanAssignment, connect: Connect) -> None:
        n_free = assignment.free_humans()
        if n_free == 0:
            return
        assignment.walk(self.priority_list(signals, assignment.robot_held(), n_free), connect)


class AdaptiveSubmodular(_FacilityPolicy):
    """ASA: one robot per free human by lazy greedy on p_hat_j * (f(X + j) - f(X)), X the
    robots actually connected (kept ones included); a failed robot adds nothing and is not
    retried this step; stop when the best gain < threshold (at threshold <= 0, while humans
    are free: zero-gain picks included, lowest index first). p_hat starts at the initial p;
    after each attempt on j it becomes the link's current p_j (`p_hat: current`) or moves
    toward the outcome by an EWMA (`p_hat: outcomes`)."""

    name = "asa"
    params_cls = ASAParams

    def __init__(self, hyperparams, n_robots, n_humans, initial_p, rng, total_steps) -> None:
        super().__init__(hyperparams, n_robots, n_humans, initial_p, rng, total_steps)
        self.p_hat = self.initial_p.copy()

    def allocate(self, signals: StepSignals, assignment: HumanAssignment, connect: Connect) -> None:
        if assignment.free_humans() == 0:
            return
        greedy = self._greedy(signals, assignment.robot_held(), self.p_hat, stochastic=False)
        p_now = np.asarray(signals.p_now)
        outcomes = self.params.p_hat == "outcomes"
        rate = self.params.p_hat_rate
        while assignment.free_humans() > 0:
            best = greedy.best()
            # threshold <= 0: every free human is sent, zero-gain picks included
            # (rules.md#policy-threshold).
            if best is None or best[1] < self.params.threshold:
                break
            j = best[0]
            ok = assignment.attempt(j, bool(connect(j)))
            # The greedy holds a reference to p_hat, but j is out of the running this step,
            # so the refresh only affects later steps.
            if outcomes:
                self.p_hat[j] += rate * (float(ok) - self.p_hat[j])
            else:
                self.p_hat[j] = p_now[j]
            if ok:
                greedy.add(j)
            else:
                greedy.remove(j)

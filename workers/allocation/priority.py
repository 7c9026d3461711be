"""The priority-list baselines of rules.md#policies: random, fd, fe, ft, n_fd.

Each returns robots best first; the assignment walks the list (skipping held robots, one
attempt per robot). Signals below their thresholds are set to 0 (u < u_thresh -> 0,
r < r_thresh -> 0), and a robot whose remaining ranking signals are all <= 0 (no positive
violation priority, no uncertainty, no risk) is left off the list, so humans stay free when
nothing needs them. Like the reference, a violating robot under the warm-up penalty
(c = -1) with no uncertainty or risk counts as needing nothing. n_fd is the exception that
rules.md#policy-n-fd makes: its leading reachability term 1[p_i >= p_thresh] counts as a
signal, so every reachable robot is listed and every free human is sent. Ties are broken by
a uniform random number drawn per robot per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workers.allocation.base import ListPolicy, parse_params, require_unit
from workers.allocation.signals import StepSignals


def violation_priority(violating: np.ndarray, n_humans: int | None, warmup: bool) -> np.ndarray:
    """c_i: 1 for the first H violating robots (by index), 0 for the rest and for
    non-violating robots; -1 for every violating robot while warming up. (N,) float.
    n_humans=None: 1 for every violating robot (FT's c_i, rules.md#policy-ft)."""
    if warmup:
        return -violating.astype(np.float64)
    if n_humans is None:
        return violating.astype(np.float64)
    rank = np.cumsum(violating)
    return (violating & (rank <= n_humans)).astype(np.float64)


def thresholded(x: np.ndarray, thresh: float) -> np.ndarray:
    """x with entries below thresh set to 0, float64 (N,)."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x < thresh, 0.0, x)


def rank_descending(keys: list[np.ndarray], keep: np.ndarray) -> np.ndarray:
    """Indices of robots with keep, sorted descending by the tuple keys[0], keys[1], ...
    (the last key should be a random tie-break), (k,) int64."""
    idx = np.flatnonzero(keep)
    # lexsort: last key is primary; negate for descending.
    order = np.lexsort([-k[idx] for k in reversed(keys)])
    return idx[order]


class RunningMoments:
    """Mean and population std of every value seen so far, by Welford/Chan batch updates
    (constant memory)."""

    def __init__(self) -> None:
        self.count = 0
        self.mean = 0.0
        self.m2 = 0.0  # sum of squared deviations from the mean

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        n_b = x.size
        if n_b == 0:
            return
        mean_b = float(x.mean())
        m2_b = float(((x - mean_b) ** 2).sum())
        n = self.count + n_b
        delta = mean_b - self.mean
        self.mean += delta * n_b / n
        self.m2 += m2_b + delta * delta * self.count * n_b / n
        self.count = n

    @property
    def std(self) -> float:
        return float(np.sqrt(self.m2 / self.count)) if self.count else 0.0

    def z(self, x: np.ndarray, eps: float) -> np.ndarray:
        """(x - mean) / (std + eps)."""
        return (np.asarray(x, dtype=np.float64) - self.mean) / (self.std + eps)


# -- random ------------------------------------------------------------------------------
@dataclass(frozen=True)
class RandomParams:
    budget: float  # total human-steps over the run; mean busy humans = budget / T
    std_frac: float = 0.05  # std of the busy-human count, as a fraction of H

    def check(self, policy: str) -> None:
        if self.budget < 0 or self.std_frac < 0:
            raise ValueError(f"policy {policy!r}: budget and std_frac must be >= 0")


class RandomPolicy(ListPolicy):
    """k = round(Normal(budget/T, std_frac*H)) clipped to [0, H] busy humans; list = held
    robots, then violating robots (by index), then the others in random order, cut to k."""

    name = "random"

    def __init__(self, hyperparams, n_robots, n_humans, initial_p, rng, total_steps) -> None:
        super().__init__(n_robots, n_humans, initial_p, rng, total_steps)
        self.params = parse_params(RandomParams, self.name, hyperparams)

    def busy_humans(self) -> int:
        k = np.rint(self.rng.normal(self.params.budget / self.total_steps,
                                    self.params.std_frac * self.n_humans))
        return int(np.clip(k, 0, self.n_humans))

    def priority_list(self, signals: StepSignals, held: np.ndarray) -> np.ndarray:
        k = self.busy_humans()
        violating = np.asarray(signals.violating)
        others = self.rng.permutation(self.n_robots)
        others = others[~held[others] & ~violating[others]]
        order = np.concatenate([np.flatnonzero(held), np.flatnonzero(violating & ~held), others])
        return order[:k].astype(np.int64)


# -- fd and n_fd -------------------------------------------------------------------------
@dataclass(frozen=True)
class FDParams:
    u_thresh: float
    r_thresh: float
    t_W: int  # warm-up steps: violating robots get c = -1 while t < t_W


@dataclass(frozen=True)
class NFDParams:
    u_thresh: float
    r_thresh: float
    t_W: int
    p_thresh: float = 0.4  # robots with initial p below this are never attempted

    def check(self, policy: str) -> None:
        require_unit(policy, "p_thresh", self.p_thresh)


class FleetDAgger(ListPolicy):
    """Fleet-DAgger: descending by (c_i, u_i, r_i, random)."""

    name = "fd"
    params_cls: type = FDParams

    def __init__(self, hyperparams, n_robots, n_humans, initial_p, rng, total_steps) -> None:
        super().__init__(n_robots, n_humans, initial_p, rng, total_steps)
        self.params = parse_params(self.params_cls, self.name, hyperparams)

    def keys(self, signals: StepSignals) -> tuple[list[np.ndarray], np.ndarray]:
        """The ranking tuple's arrays and the robots that need anything."""
        c = violation_priority(np.asarray(signals.violating), self.n_humans,
                               warmup=signals.t < self.params.t_W)
        u = thresholded(signals.uncertainty, self.params.u_thresh)
        r = thresholded(signals.risk, self.params.r_thresh)
        needed = (c > 0) | (u > 0) | (r > 0)
        return [c, u, r, self.rng.random(self.n_robots)], needed

    def priority_list(self, signals: StepSignals, held: np.ndarray) -> np.ndarray:
        keys, needed = self.keys(signals)
        return rank_descending(keys, needed & ~held)


class NetworkFleetDAgger(FleetDAgger):
    """n-FD: Fleet-DAgger with a leading term 1[p_i >= p_thresh] on the initial p, robots
    below p_thresh left off (p is never updated). The leading term counts as a signal
    (rules.md#policy-n-fd, the reference's behaviour): every reachable robot is listed, those with
    zero c, u and r last (in random order), so every free human is sent to one."""

    name = "n_fd"
    params_cls = NFDParams

    def priority_list(self, signals: StepSignals, held: np.ndarray) -> np.ndarray:
        keys, _ = self.keys(signals)
        reachable = self.initial_p >= self.params.p_thresh
        # The leading term is 1 on every robot that survives the filter.
        return rank_descending([reachable.astype(np.float64)] + keys, reachable & ~held)


# -- fe ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class FEParams:
    u_thresh: float


class FleetEnsembleDAgger(ListPolicy):
    """Fleet-EnsembleDAgger: descending by (u_i, c_i, random), no warm-up."""

    name = "fe"

    def __init__(self, hyperparams, n_robots, n_humans, initial_p, rng, total_steps) -> None:
        super().__init__(n_robots, n_humans, initial_p, rng, total_steps)
        self.params = parse_params(FEParams, self.name, hyperparams)

    def priority_list(self, signals: StepSignals, held: np.ndarray) -> np.ndarray:
        c = violation_priority(np.asarray(signals.violating), self.n_humans, warmup=False)
        u = thresholded(signals.uncertainty, self.params.u_thresh)
        needed = (u > 0) | (c > 0)
        return rank_descending([u, c, self.rng.random(self.n_robots)], needed & ~held)


# -- ft ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class FTParams:
    alpha: float  # weight of the goal-risk z-score
    thresh: float  # combined z <= thresh becomes 0
    eps: float = 1e-8  # added to the running std

    def check(self, policy: str) -> None:
        require_unit(policy, "alpha", self.alpha)
        if self.eps < 0:
            raise ValueError(f"policy {policy!r}: eps must be >= 0, got {self.eps}")


class FleetThriftyDAgger(ListPolicy):
    """Fleet-ThriftyDAgger: z = alpha*z(g) + (1-alpha)*z(u) with running z-scores over every
    value seen so far (this step's included); z <= thresh -> 0; descending by
    (z, c_i, random) with c_i = 1 for every violating robot (the reference; not fd's
    first-H rule), no warm-up. u and g enter raw (no threshold)."""

    name = "ft"

    def __init__(self, hyperparams, n_robots, n_humans, initial_p, rng, total_steps) -> None:
        super().__init__(n_robots, n_humans, initial_p, rng, total_steps)
        self.params = parse_params(FTParams, self.name, hyperparams)
        self.goal_moments = RunningMoments()
        self.unc_moments = RunningMoments()
        self._observed_t: int | None = None

    def observe(self, signals: StepSignals) -> None:
        if signals.goal_risk is None:
            raise ValueError("policy 'ft' needs StepSignals.goal_risk (the goal critic's g = 1 - Q)")
        self.goal_moments.update(signals.goal_risk)
        self.unc_moments.update(signals.uncertainty)
        self._observed_t = signals.t

    def combined_z(self, signals: StepSignals) -> np.ndarray:
        """alpha*z(g) + (1-alpha)*z(u) with the running moments, before thresholding (N,)."""
        a, eps = self.params.alpha, self.params.eps
        return a * self.goal_moments.z(signals.goal_risk, eps) + (1 - a) * self.unc_moments.z(
            signals.uncertainty, eps)

    def priority_list(self, signals: StepSignals, held: np.ndarray) -> np.ndarray:
        if self._observed_t != signals.t:
            raise RuntimeError("policy 'ft': call observe(signals) once per step before priority_list")
        z = self.combined_z(signals)
        z = np.where(z <= self.params.thresh, 0.0, z)
        c = violation_priority(np.asarray(signals.violating), None, warmup=False)
        needed = (z != 0) | (c > 0)
        return rank_descending([z, c, self.rng.random(self.n_robots)], needed & ~held)

"""The per-step inputs every allocation policy reads."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class StepSignals:
    """Allocation signals of one fleet step for N robots.

    t: step index (0 .. T-1); uncertainty (N,): normalised ensemble variance u_i
    (rules.md#signals: mean over action dims divided by max_var), raw, before any threshold;
    risk (N,): safety-critic risk r_i in [0, 1]; goal_risk (N,) or None: g_i = 1 - Q_goal
    (FT only); violating (N,) bool: sticky violation flags; states (N, D) observations;
    actions (N, A) robot-policy actions; p_now (N,): each link's current connection
    probability p_i(t) (what contact reveals to ASA).
    """

    t: int
    uncertainty: np.ndarray
    risk: np.ndarray
    goal_risk: np.ndarray | None
    violating: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    p_now: np.ndarray

    def __post_init__(self) -> None:
        shape = _shape(self.uncertainty)
        if len(shape) != 1:
            raise ValueError(f"StepSignals.uncertainty must be (N,), got shape {shape}")
        n = shape[0]
        for name in ("risk", "violating", "p_now") + (("goal_risk",) if self.goal_risk is not None else ()):
            shape = _shape(getattr(self, name))
            if shape != (n,):
                raise ValueError(f"StepSignals.{name} must have shape ({n},), got {shape}")
        for name in ("states", "actions"):
            shape = _shape(getattr(self, name))
            if len(shape) != 2 or shape[0] != n:
                raise ValueError(f"StepSignals.{name} must have shape ({n}, dim), got {shape}")
        violating = self.violating
        dtype = violating.dtype if isinstance(violating, np.ndarray) else np.asarray(violating).dtype
        if dtype != np.bool_:
            raise ValueError("StepSignals.violating must be a bool array")

    @property
    def n_robots(self) -> int:
        return int(np.shape(self.uncertainty)[0])


def _shape(x) -> tuple[int, ...]:
    """x's shape (an array's own attribute: the fleet builds one StepSignals per job and
    step, so the check must cost little)."""
    return x.shape if isinstance(x, np.ndarray) else np.shape(x)

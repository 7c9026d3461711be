"""Select an allocation policy by name."""

from __future__ import annotations

from typing import Any

import numpy as np

from workers.allocation.base import Policy
from workers.allocation.priority import (
    FleetDAgger,
    FleetEnsembleDAgger,
    FleetThriftyDAgger,
    NetworkFleetDAgger,
    RandomPolicy,
)
from workers.allocation.submodular import AdaptiveSubmodular, NonAdaptiveSubmodular

_CLASSES: dict[str, type[Policy]] = {
    "random": RandomPolicy,
    "fd": FleetDAgger,
    "fe": FleetEnsembleDAgger,
    "ft": FleetThriftyDAgger,
    "n_fd": NetworkFleetDAgger,
    "n_asa": NonAdaptiveSubmodular,
    "asa": AdaptiveSubmodular,
}
POLICIES: tuple[str, ...] = tuple(_CLASSES)


def make_policy(name: str, hyperparams: dict[str, Any] | None, n_robots: int, n_humans: int,
                initial_p: np.ndarray, rng: np.random.Generator, total_steps: int) -> Policy:
    """The policy `name` (one of POLICIES) for N robots and H humans.

    hyperparams: that policy's section of configs/policies/<task>.yaml (strictly checked);
    initial_p (N,): connection probabilities at t = 0 (n_fd, n_asa, asa's first p_hat);
    rng: the policy's own generator (tie-breaks, random's draws); total_steps: T.
    """
    if name not in _CLASSES:
        raise ValueError(f"unknown allocation policy {name!r}; valid: {', '.join(POLICIES)}")
    if int(n_robots) != n_robots or n_robots < 1:
        raise ValueError(f"make_policy: n_robots must be an integer >= 1, got {n_robots!r}")
    if int(n_humans) != n_humans or n_humans < 0:
        raise ValueError(f"make_policy: n_humans must be an integer >= 0, got {n_humans!r}")
    if int(total_steps) != total_steps or total_steps < 1:
        raise ValueError(f"make_policy: total_steps must be an integer >= 1, got {total_steps!r}")
    initial_p = np.asarray(initial_p, dtype=np.float64)
    if initial_p.shape != (n_robots,):
        raise ValueError(f"make_policy: initial_p must have shape ({n_robots},), got {initial_p.shape}")
    if np.any(~np.isfinite(initial_p)) or np.any((initial_p < 0) | (initial_p > 1)):
        raise ValueError("make_policy: initial_p must lie in [0, 1]")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"make_policy: rng must be a numpy Generator, got {type(rng).__name__}")
    return _CLASSES[name](hyperparams, int(n_robots), int(n_humans), initial_p, rng, int(total_steps))

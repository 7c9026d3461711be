"""The one list of allocation policies: their names, classes and capabilities.

Config types and checks, the worker, the tables' "best baseline" and the figures derive from
`REGISTRY`. A new policy is its class (a module in workers/allocation/) plus one entry here,
plus its section in every configs/policies/<task>.yaml (tests/test_registries.py checks
that the files and this list agree).
"""

from __future__ import annotations

from dataclasses import dataclass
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


@dataclass(frozen=True)
class PolicyInfo:
    """A policy's name, class and what it needs of the fleet.

    needs_goal_risk: it reads `StepSignals.goal_risk`, so the fleet trains a goal critic and
    the task must be goal-conditioned (FT). proposed: the paper's own method, never the
    "best baseline" it is compared with (ASA, n-ASA)."""

    name: str
    cls: type[Policy]
    needs_goal_risk: bool = False
    proposed: bool = False


REGISTRY: dict[str, PolicyInfo] = {info.name: info for info in (
    PolicyInfo("random", RandomPolicy),
    PolicyInfo("fd", FleetDAgger),
    PolicyInfo("fe", FleetEnsembleDAgger),
    PolicyInfo("ft", FleetThriftyDAgger, needs_goal_risk=True),
    PolicyInfo("n_fd", NetworkFleetDAgger),
    PolicyInfo("n_asa", NonAdaptiveSubmodular, proposed=True),
    PolicyInfo("asa", AdaptiveSubmodular, proposed=True),
)}
POLICIES: tuple[str, ...] = tuple(REGISTRY)
GOAL_POLICIES: tuple[str, ...] = tuple(n for n, i in REGISTRY.items() if i.needs_goal_risk)
PROPOSED: tuple[str, ...] = tuple(n for n, i in REGISTRY.items() if i.proposed)


def policy_info(name: str) -> PolicyInfo:
    """The registry entry of policy `name`."""
    if name not in REGISTRY:
        raise ValueError(f"unknown allocation policy {name!r}; valid: {', '.join(POLICIES)}")
    return REGISTRY[name]


def make_policy(name: str, hyperparams: dict[str, Any] | None, n_robots: int, n_humans: int,
                initial_p: np.ndarray, rng: np.random.Generator, total_steps: int) -> Policy:
    """The policy `name` (one of POLICIES) for N robots and H humans.

    hyperparams: that policy's section of configs/policies/<task>.yaml (strictly checked);
    initial_p (N,): connection probabilities at t = 0 (n_fd, n_asa, asa's first p_hat);
    rng: the policy's own generator (tie-breaks, random's draws); total_steps: T.
    """
    info = policy_info(name)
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
    return info.cls(hyperparams, int(n_robots), int(n_humans), initial_p, rng, int(total_steps))

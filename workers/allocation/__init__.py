"""Allocation policies (rules.md#policies) and exact facility location under random links.

    policy = make_policy("asa", hyperparams, n_robots, n_humans, initial_p, rng, total_steps)
    policy.allocate(StepSignals(...), assignment, connect)   # attempts via HumanAssignment
"""

from workers.allocation.base import ListPolicy, Policy
from workers.allocation.coverage import cosine_similarity, expected_coverage
from workers.allocation.hyperparams import load_task_hyperparams
from workers.allocation.registry import (
    GOAL_POLICIES,
    POLICIES,
    PROPOSED,
    REGISTRY,
    PolicyInfo,
    make_policy,
    policy_info,
)
from workers.allocation.signals import StepSignals

__all__ = [
    "GOAL_POLICIES",
    "POLICIES",
    "PROPOSED",
    "REGISTRY",
    "PolicyInfo",
    "ListPolicy",
    "Policy",
    "StepSignals",
    "cosine_similarity",
    "expected_coverage",
    "load_task_hyperparams",
    "make_policy",
    "policy_info",
]

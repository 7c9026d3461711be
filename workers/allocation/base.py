"""The one interface of all allocation policies, and strict hyperparameter parsing."""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from workers.allocation.signals import StepSignals
from workers.assignment import HumanAssignment

Connect = Callable[[int], bool]
P = TypeVar("P")


def parse_params(cls: type[P], policy: str, hyperparams: dict[str, Any] | None) -> P:
    """Build the frozen dataclass `cls` from a dict: unknown or missing keys, and values
    of the wrong type, raise ValueError naming the policy, the key and the valid keys."""
    given = dict(hyperparams or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(given) - set(fields))
    if unknown:
        raise ValueError(f"policy {policy!r}: unknown hyperparameter(s) {unknown}; "
                         f"valid: {sorted(fields)}")
    required = [n for n, f in fields.items() if f.default is dataclasses.MISSING]
    missing = [n for n in required if n not in given]
    if missing:
        raise ValueError(f"policy {policy!r}: missing hyperparameter(s) {missing} "
                         f"(see configs/policies/<task>.yaml)")
    values = {}
    for name, value in given.items():
        kind = fields[name].type
        try:
            if kind in ("float", float):
                values[name] = float(value)
            elif kind in ("int", int):
                if float(value) != int(value):
                    raise ValueError
                values[name] = int(value)
            else:
                values[name] = str(value)
        except (TypeError, ValueError):
            raise ValueError(f"policy {policy!r}: hyperparameter {name!r} must be {kind}, "
                             f"got {value!r}") from None
    params = cls(**values)
    check = getattr(params, "check", None)
    if check is not None:
        check(policy)
    return params


def require_unit(policy: str, name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"policy {policy!r}: hyperparameter {name!r} must lie in [0, 1], got {value}")


class Policy(ABC):
    """An allocation policy for N robots and H humans.

    `allocate(signals, assignment, connect)` performs this step's connection attempts
    through `assignment` (after its `begin_step`); `connect(j) -> bool` draws the link
    outcome of robot j and is called once per attempt.
    """

    name: str = ""

    def __init__(self, n_robots: int, n_humans: int, initial_p: np.ndarray,
                 rng: np.random.Generator, total_steps: int) -> None:
        self.n_robots, self.n_humans, self.total_steps = n_robots, n_humans, total_steps
        self.initial_p = np.asarray(initial_p, dtype=np.float64).copy()
        self.rng = rng

    def observe(self, signals: StepSignals) -> None:
        """Update state that must see every step (FT's running moments); default none."""
        return None

    @abstractmethod
    def allocate(self, signals: StepSignals, assignment: HumanAssignment, connect: Connect) -> None:
        ...


class ListPolicy(Policy):
    """A policy that ranks robots once per step; the assignment walks the list."""

    @abstractmethod
    def priority_list(self, signals: StepSignals, held: np.ndarray) -> np.ndarray:
        """Robots to attempt, best first, (k,) int64; held (N,) bool robots already held.
        Call `observe(signals)` first in the same step."""

    def allocate(self, signals: StepSignals, assignment: HumanAssignment, connect: Connect) -> None:
        self.observe(signals)
        if assignment.free_humans() == 0:
            return  # nothing to decide; saves the ranking (and its random draws)
        assignment.walk(self.priority_list(signals, assignment.robot_held()), connect)

"""The records the task code, the env and the physics backends pass each other.

At the bottom of tasks/: the backends and the env import these, never tasks.base (which
imports the env), so the task package has no import circle.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class TaskStep(NamedTuple):
    """What `TaskEnv.step` returns, all (N,) except obs (N, D) float32.

    reward: float64 this step's reward. violation: bool, sticky until the world resets.
    success: bool, an event this step. done: bool, the episode ended this step by timeout
    or success; never set for a violating world (it waits for a hard reset instead).
    unstable: bool, the world's physics blew up this step (MuJoCo reset it): it counts as a
    violation (set in `violation`), never as a success, and its reward is 0. None from an
    env that does not check.
    """

    obs: np.ndarray
    reward: np.ndarray
    violation: np.ndarray
    success: np.ndarray
    done: np.ndarray
    unstable: np.ndarray | None = None


class Physics(NamedTuple):
    """A batch of physics states as the task functions see them (units SI)."""

    qpos: Any
    qvel: Any
    ctrl: Any
    sensordata: Any


class ResetState(NamedTuple):
    """Initial physics state of k worlds: qpos (k, nq), qvel (k, nv), ctrl (k, nu)."""

    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray

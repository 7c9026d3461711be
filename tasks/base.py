"""The task interface, the step record, and the task registry.

A task (MuJoCo Playground style) is a small class: its sizes and bounds, a MuJoCo model
builder, and its logic as batched functions over arrays: reset distribution, action ->
ctrl, observation, reward, violation, success. The backend owns the physics state; the
env (`tasks.env.TaskEnv`) owns the episode bookkeeping (elapsed steps, return, sticky
violation). Task functions use only operators and methods that numpy arrays and torch
tensors share, so a GPU backend can call them on its own arrays.

Shapes: N worlds, D observation size, A action size; `Physics` fields are (N, nq), (N, nv),
(N, nu), (N, nsensordata).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from tasks.env import TaskEnv
from tasks.records import Physics, ResetState, TaskStep

__all__ = ["Physics", "ResetState", "Task", "TaskEnv", "TaskInfo", "TaskNotBuiltError",
           "TaskStep", "make_task", "task_class", "task_info"]


@dataclass(frozen=True)
class TaskInfo:
    """A task's declared sizes, known before its model is built (config validation)."""

    name: str
    obs_dim: int
    act_dim: int
    episode_length: int
    goal_conditioned: bool
    module: str | None  # "tasks.<module>:<Class>" once built, None while not built yet


class Task:
    """Base class of a task. Subclasses set the class attributes and the functions below.

    The action space is the box [action_low, action_high]^A; `control_dt` (s) is the time
    one env step advances, in `n_substeps` physics substeps of the model's timestep.
    `success_ends_episode`: True (default) when a success ends the episode; False for tasks
    whose every reached goal is a success that draws a new goal (`sample_goals`,
    `with_goals`) while the episode goes on.
    """

    name: ClassVar[str]
    obs_dim: ClassVar[int]
    act_dim: ClassVar[int]
    episode_length: ClassVar[int]
    goal_conditioned: ClassVar[bool]
    control_dt: ClassVar[float]
    success_ends_episode: ClassVar[bool] = True

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """Tunable options of the task (physics and thresholds); overridable per env."""
        return {}

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        defaults = self.default_config()
        config = dict(config or {})
        unknown = sorted(set(config) - set(defaults))
        if unknown:
            raise ValueError(f"{self.name}: unknown config keys {unknown}; "
                             f"valid keys: {sorted(defaults)}")
        self.config = {**defaults, **config}
        self.model = self.build_model()
        steps = self.control_dt / self.model.opt.timestep
        self.n_substeps = int(round(steps))
        if abs(steps - self.n_substeps) > 1e-9 or self.n_substeps < 1:
            raise ValueError(f"{self.name}: control_dt {self.control_dt} is not a whole "
                             f"number of physics timesteps {self.model.opt.timestep}")

    @property
    def action_low(self) -> np.ndarray:
        return -np.ones(self.act_dim, dtype=np.float32)

    @property
    def action_high(self) -> np.ndarray:
        return np.ones(self.act_dim, dtype=np.float32)

    # --- the task logic: batched functions over arrays ---------------------------------
    def build_model(self):
        """The MuJoCo model (mujoco.MjModel) of one world."""
        raise NotImplementedError

    def sample_reset(self, rng: np.random.Generator, k: int) -> ResetState:
        """Initial states of k worlds drawn from the reset distribution."""
        raise NotImplementedError

    def sample_goals(self, rng: np.random.Generator, k: int) -> np.ndarray:
        """New goals of k worlds (tasks with `success_ends_episode` False)."""
        raise NotImplementedError

    def with_goals(self, ctrl: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """ctrl rows (k, nu) carrying `goals` (k, ...) instead of their current goals."""
        raise NotImplementedError

    def ctrl_from_action(self, action: Any, ctrl: Any) -> Any:
        """New ctrl (N, nu) from actions (N, A) in the action box and the current ctrl."""
        raise NotImplementedError

    def observation(self, physics: Physics) -> Any:
        """Observation (N, D)."""
        raise NotImplementedError

    def reward(self, physics: Physics) -> Any:
        """Reward (N,) of arriving in this state."""
        raise NotImplementedError

    def violation(self, physics: Physics) -> Any:
        """(N,) bool: the state breaks the task's constraint now."""
        raise NotImplementedError

    def success(self, physics: Physics, episode_return: Any, timeout: Any,
                violation: Any) -> Any:
        """(N,) bool success event. Default ("as humanoid"): the episode times out without
        violation and its return exceeds config['success_return']."""
        return timeout & ~violation & (episode_return > self.config["success_return"])

    def success_rule(self) -> str:
        """What `success` counts, in words (expert reports)."""
        return (f"episode ends without violation with return > "
                f"{self.config['success_return']}")


# --- registry ----------------------------------------------------------------------------
# The one list of tasks: everything else (config types and checks, the worker's checks,
# table order, FT's eligibility) derives from it. A new task is one entry here, built or not
# (module None: its sizes are known, `task_class` refuses it); its class must declare the
# same sizes (`task_class` checks, tests/test_registries.py too).
_REGISTRY: dict[str, TaskInfo] = {
    "ball_balance": TaskInfo("ball_balance", 24, 3, 500, True,
                             "tasks.ball_balance:BallBalance"),
    "humanoid": TaskInfo("humanoid", 108, 21, 1000, False, "tasks.humanoid:Humanoid"),
    "anymal": TaskInfo("anymal", 48, 12, 2500, False, "tasks.anymal:Anymal"),
    "allegro_hand": TaskInfo("allegro_hand", 88, 16, 600, True,
                             "tasks.allegro_hand:AllegroHand"),
}
TASKS: tuple[str, ...] = tuple(_REGISTRY)


class TaskNotBuiltError(NotImplementedError):
    """The task is declared (sizes known) but its MuJoCo port does not exist yet."""


def task_info(name: str) -> TaskInfo:
    """Declared sizes of task `name` (works for tasks not built yet)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown task {name!r}; valid tasks: {list(TASKS)}")
    return _REGISTRY[name]


def task_class(name: str) -> type[Task]:
    """The Task subclass of `name`; TaskNotBuiltError for declared tasks not built yet."""
    info = task_info(name)
    if info.module is None:
        built = [t for t, i in _REGISTRY.items() if i.module is not None]
        raise TaskNotBuiltError(f"task {name!r} is not built yet (declared: obs "
                                f"{info.obs_dim}, act {info.act_dim}); built tasks: {built}")
    module, cls = info.module.split(":")
    task = getattr(importlib.import_module(module), cls)  # by name: only the task asked for loads
    declared = {k: getattr(info, k) for k in _DECLARED}
    defined = {k: getattr(task, k, None) for k in _DECLARED}
    if declared != defined:
        raise TypeError(f"{info.module} defines {defined}, but the registry (tasks/base.py) "
                        f"declares {declared}")
    return task


_DECLARED = ("name", "obs_dim", "act_dim", "episode_length", "goal_conditioned")


def why_task_cannot_run(task: str) -> tuple[str, str] | None:
    """(why jobs of `task` cannot run here, the same in a few words), or None when they
    can: the task is declared but not built, or built but without a trained expert (its
    jobs' supervisors). ValueError for a task the registry does not know."""
    from tasks.experts.policy import expert_path

    try:
        task_class(task)
    except TaskNotBuiltError as e:
        return str(e), "task not built"
    path = expert_path(task)
    if not path.exists():
        return (f"task {task!r} has no trained expert at {path} (train one with "
                f"`fleetpipe expert train {task}`)", "no trained expert")
    return None


def make_task(name: str, n: int, seed: int, backend: str = "cpu",
              config: dict[str, Any] | None = None, nthread: int | None = None):
    """The batched env of `n` worlds of task `name` (`tasks.env.TaskEnv`), seeded.

    backend: "cpu" (MuJoCo C on a thread pool); nthread: its threads (None: all cores).
    """
    task = task_class(name)(config)
    return TaskEnv(task, n=n, seed=seed, backend=backend, nthread=nthread)

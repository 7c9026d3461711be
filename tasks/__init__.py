"""MuJoCo tasks (model + batched task logic), physics backends, experts and demonstrations."""

from tasks.base import TASKS, TaskNotBuiltError, TaskStep, make_task, task_info
from tasks.physics_log import route_mujoco_warnings

route_mujoco_warnings()  # no MUJOCO_LOG.TXT in the working directory

__all__ = ["TASKS", "TaskNotBuiltError", "TaskStep", "make_task", "task_info"]

"""MuJoCo tasks (model + batched task logic), physics backends, experts and demonstrations."""

from tasks.base import TASKS, TaskNotBuiltError, TaskStep, make_task, task_info

__all__ = ["TASKS", "TaskNotBuiltError", "TaskStep", "make_task", "task_info"]

"""Per-task policy hyperparameters from configs/policies/<task>.yaml."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

from tasks.paths import CONFIGS

DEFAULT_DIR = CONFIGS / "policies"


def load_task_hyperparams(task: str, config_dir: str | os.PathLike | None = None) -> dict[str, dict[str, Any]]:
    """{policy: {hyperparameter: value}} for `task` (yaml.safe_load of <config_dir>/<task>.yaml)."""
    folder = Path(config_dir) if config_dir is not None else DEFAULT_DIR
    path = folder / f"{task}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in folder.glob("*.yaml"))
        raise FileNotFoundError(f"no policy hyperparameters for task {task!r}: {path} is missing "
                                f"(tasks with a file: {known})")
    with open(path) as f:
        table = yaml.safe_load(f) or {}
    if not isinstance(table, dict) or not all(isinstance(v, dict) for v in table.values()):
        raise ValueError(f"{path}: expected a mapping policy -> {{hyperparameter: value}}")
    return table

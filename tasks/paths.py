"""Where things live: the repository root, shipped artifacts, configs, the network data folder.

At the lowest floor (tasks/) so that every layer may use it."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO_ROOT / "artifacts"
CONFIGS = REPO_ROOT / "configs"
DATA_ENV_VAR = "FLEETPIPE_DATA_DIR"


def data_dir(explicit: str | os.PathLike | None = None) -> Path:
    """The folder holding the network CSVs: the argument, else $FLEETPIPE_DATA_DIR, else
    ../shared/data beside the checkout (where tests and CI find it)."""
    if explicit is not None:
        return Path(explicit)
    env = os.environ.get(DATA_ENV_VAR)
    if env:
        return Path(env)
    return REPO_ROOT.parent / "shared" / "data"

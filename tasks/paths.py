"""Where things live: the repository root, shipped artifacts, configs, the network data folder.

At the lowest floor (tasks/) so that every layer may use it."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO_ROOT / "artifacts"
CONFIGS = REPO_ROOT / "configs"
DATA_ENV_VAR = "FLEETPIPE_DATA_DIR"
DATA_DIR = REPO_ROOT / "data" / "networks"  # the repository's own network data


def data_dir(explicit: str | os.PathLike | None = None) -> Path:
    """The folder holding the network CSVs: the argument, else $FLEETPIPE_DATA_DIR, else the
    repository's own `data/networks/` (files, sources, licences and checksums in its
    README.md)."""
    if explicit is not None:
        return Path(explicit)
    env = os.environ.get(DATA_ENV_VAR)
    if env:
        return Path(env)
    return DATA_DIR

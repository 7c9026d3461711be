"""MuJoCo's warnings go to Python logging, never to a file in the working directory.

MuJoCo's own warning handler prints to stderr and appends to `MUJOCO_LOG.TXT` in whatever
folder the process runs in (a job's, a test's, the repository). `route_mujoco_warnings()`
installs a handler that logs each message on the `mujoco` logger instead, unless the
application installed its own; `tasks` calls it on import, so every process that runs our
physics routes them. The messages are for people: the backends count unstable worlds
themselves, per world and step (`unstable()`), and the fleet records the count.
"""

from __future__ import annotations

import logging

import mujoco

LOGGER = logging.getLogger("mujoco")


def _log_warning(message: str) -> None:
    LOGGER.warning("%s", message.strip())


def route_mujoco_warnings() -> None:
    """Install the logging handler for MuJoCo's warnings (idempotent; a handler someone
    else installed is left in place)."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_log_warning)

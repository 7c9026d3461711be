"""Batched unit-quaternion algebra (and array helpers) for the task functions, numpy and
torch alike.

Quaternions are MuJoCo's (w, x, y, z), arrays of shape (N, 4); vectors (N, 3). Only
operators and methods that numpy arrays and torch tensors share are used, so a backend's
tensors pass through unchanged (tasks/base.py).
"""

from __future__ import annotations

from typing import Any


def array_namespace(x: Any):
    """The array namespace of x: numpy, or torch for a backend's tensors."""
    import numpy as np

    if isinstance(x, np.ndarray):
        return np
    import torch

    return torch


def cat(parts: list[Any]) -> Any:
    """Concatenate (N, k) blocks along axis 1 (numpy and torch alike)."""
    import numpy as np

    if isinstance(parts[0], np.ndarray):
        return np.concatenate(parts, axis=1)
    import torch  # a GPU backend's tensors

    return torch.cat(parts, dim=1)


def quat_rotate_inverse(q: Any, v: Any) -> Any:
    """v (N, 3) expressed in the frame of unit quaternions q (N, 4): R(q)^T v."""
    w, x, y, z = q[:, 0:1], q[:, 1:2], q[:, 2:3], q[:, 3:4]
    vx, vy, vz = v[:, 0:1], v[:, 1:2], v[:, 2:3]
    # R^T v = v (2w^2 - 1) - 2w (u x v) + 2u (u . v), u = (x, y, z)
    a = 2.0 * w * w - 1.0
    dot = x * vx + y * vy + z * vz
    return cat([
        vx * a - 2.0 * w * (y * vz - z * vy) + 2.0 * x * dot,
        vy * a - 2.0 * w * (z * vx - x * vz) + 2.0 * y * dot,
        vz * a - 2.0 * w * (x * vy - y * vx) + 2.0 * z * dot,
    ])


def quat_conjugate(q: Any) -> Any:
    """(w, -x, -y, -z): the inverse of a unit quaternion."""
    return cat([q[:, 0:1], -q[:, 1:4]])


def quat_rotate(q: Any, v: Any) -> Any:
    """v (N, 3) rotated by unit quaternions q (N, 4): R(q) v (body frame -> world frame)."""
    return quat_rotate_inverse(quat_conjugate(q), v)


def quat_mul(a: Any, b: Any) -> Any:
    """Hamilton product a * b (N, 4): the rotation b, then a."""
    aw, ax, ay, az = a[:, 0:1], a[:, 1:2], a[:, 2:3], a[:, 3:4]
    bw, bx, by, bz = b[:, 0:1], b[:, 1:2], b[:, 2:3], b[:, 3:4]
    return cat([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])

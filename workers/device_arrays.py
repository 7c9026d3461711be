"""Host index arithmetic and host-to-device copies shared by the pack's stores and random
streams."""

from __future__ import annotations

import numpy as np
import torch


def to_device(x: np.ndarray, device: torch.device) -> torch.Tensor:
    """A host array on `device`. To CUDA through pinned memory without waiting: a plain
    `.to("cuda")` of a host tensor synchronises the stream, which would stall the CPU on
    every index array while the GPU still works on the last update."""
    t = torch.from_numpy(np.ascontiguousarray(x))
    if device.type != "cuda":
        return t
    return t.pin_memory().to(device, non_blocking=True)


def ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The concatenation of arange(starts[i], starts[i] + counts[i]) over i (int64), in
    a few whole-array operations."""
    starts = np.asarray(starts, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    block = np.cumsum(counts) - counts
    return np.repeat(starts - block, counts) + np.arange(total, dtype=np.int64)

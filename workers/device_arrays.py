"""Host index arithmetic and host-to-device copies shared by the pack's stores and random
streams, and the host inputs of a planned (capturable) computation."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import numpy as np
import torch


class HostArrayInCapture(RuntimeError):
    """`to_device` was called inside `no_host_arrays()`: a planned computation copies a host
    array where it must run on the device alone (a bug in the plan, not the device's)."""


def to_device(x: np.ndarray, device: torch.device) -> torch.Tensor:
    """A host array on `device`. To CUDA through pinned memory without waiting: a plain
    `.to("cuda")` of a host tensor synchronises the stream, which would stall the CPU on
    every index array while the GPU still works on the last update. Refused inside
    `no_host_arrays()` (a planned computation that must run on the device alone)."""
    if _no_host_arrays:
        raise HostArrayInCapture("to_device inside a computation that must not read host "
                                 "arrays (a captured update: plan its host inputs with "
                                 "HostInputs)")
    t = torch.from_numpy(np.ascontiguousarray(x))
    if device.type != "cuda":
        return t
    return t.pin_memory().to(device, non_blocking=True)


_no_host_arrays = 0


@contextlib.contextmanager
def no_host_arrays() -> Iterator[None]:
    """Within the block `to_device` raises: what a CUDA graph captures must not copy host
    arrays (the copy would be replayed from memory that is gone), and a test on the CPU
    checks the same of the code a graph holds."""
    global _no_host_arrays
    _no_host_arrays += 1
    try:
        yield
    finally:
        _no_host_arrays -= 1


def ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The concatenation of arange(starts[i], starts[i] + counts[i]) over i (int64), in
    a few whole-array operations."""
    starts = np.asarray(starts, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    block = np.cumsum(counts) - counts
    return np.repeat(starts - block, counts) + np.arange(total, dtype=np.int64)


class HostInputs:
    """The host values a planned computation reads at each run, gathered into one float64
    vector, so that they reach the device in one copy (and a captured CUDA graph reads them
    from one fixed buffer). A plan registers each input once, with the function that reads
    it from the host state (`add`, which returns where it lies in the vector); `fill()` calls
    them in the order added. Integers up to 2^53 and float32 values are exact in float64."""

    def __init__(self) -> None:
        self._readers: list[tuple[int, Callable[[], np.ndarray]]] = []
        self.size = 0

    def add(self, n: int, read: Callable[[], np.ndarray]) -> slice:
        """Register n values read by `read()` (an array of n numbers) at every fill."""
        at = slice(self.size, self.size + int(n))
        self._readers.append((int(n), read))
        self.size += int(n)
        return at

    def fill(self) -> np.ndarray:
        """(size,) float64: every input read now, in the order added."""
        out = np.empty(self.size, dtype=np.float64)
        at = 0
        for n, read in self._readers:
            values = np.asarray(read())  # cast into `out` below, without a float64 copy
            if values.size != n:
                raise RuntimeError(f"HostInputs: an input read {values.size} values, not {n}")
            out[at:at + n] = values.reshape(-1)
            at += n
        return out

"""A planned computation run again and again, replayed as one CUDA graph on a GPU.

The pack's update (`PackedLearner.update`) is a few hundred small kernels, and at K = 128
jobs most of its time on a GPU was the host launching them (docs/benchmarks.md, "The update
against its baseline"); the fleet step's forward (`PackedLearner.act_and_signals`: policy,
signals and, on CUDA, the expert's labels) is some fifty more every step. A plan
(`PackedLearner._plan`, `_plan_forward`) splits such a computation into the host values it
reads at each run (`workers.device_arrays.HostInputs`: sizes, stream counters, Adam's bias
corrections; the forward's observations) and device work alone on those values. `PlannedRuns` keeps the plan while its
key (which jobs train, which event rings hold rows, the stores' addresses) stays the same,
and on CUDA:

- the first run of a plan is eager, on the stream the graph will be captured on (the
  warm-up CUDA graphs need: cuBLAS and autograd set up their state on a first call);
- the second is captured into a graph (`torch.cuda.graph`, in one memory pool per learner)
  and replayed;
- later runs copy the inputs into the graph's fixed input buffer (one host-to-device copy
  from pinned memory) and replay it: one launch instead of hundreds.

A graph replays the kernels it captured, on the same tensors: so each run computes what the
eager run computes, on the same data (tests/test_update_graph.py checks it where CUDA is).
On the CPU every run is eager (and the same bits as without a plan, tests/test_pack.py).
Where this torch or driver cannot capture a plan, its runs stay eager: a
`GraphCaptureWarning` says why (once per `PlannedRuns`), `capture_failure` keeps it, and
`graphs` turns False (what a job's summary then records).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Hashable
from typing import Any

import torch

from workers.device_arrays import HostArrayInCapture, HostInputs, no_host_arrays, to_device

Plan = tuple[HostInputs, Callable[[torch.Tensor], Any]]


class GraphCaptureWarning(RuntimeWarning):
    """A planned computation could not be captured as a CUDA graph: it runs kernel by kernel
    (slower, the same arithmetic). `PlannedRuns.capture_failure` holds why."""


class PlannedRuns:
    """Runs the plan of the current key (`run`); replayed as a CUDA graph when `graphs` and
    the device is CUDA. `graph_runs` and `eager_runs` count how each run went, `captures`
    how many graphs were captured (one per new key that ran twice)."""

    def __init__(self, device: torch.device, graphs: bool = True) -> None:
        self.device = device
        self.graphs = bool(graphs) and device.type == "cuda"
        self._key: Hashable | None = None
        self._plan: Plan | None = None
        self._runs = 0
        self._graph: torch.cuda.CUDAGraph | None = None
        self._out: Any = None
        self._host: torch.Tensor | None = None  # the graph's inputs: pinned, then on the GPU
        self._static: torch.Tensor | None = None
        self._copied: torch.cuda.Event | None = None
        self._pool = torch.cuda.graph_pool_handle() if self.graphs else None
        self._stream = torch.cuda.Stream(device) if self.graphs else None
        self.graph_runs = self.eager_runs = self.captures = 0
        self.capture_failure: str | None = None

    def run(self, key: Hashable, plan: Callable[[], Plan]) -> Any:
        """Run the plan of `key` once (made by `plan()` when the key is new) on its inputs
        as the host holds them now; returns what the plan's run returns."""
        if key != self._key or self._plan is None:
            self._drop()
            self._plan, self._key, self._runs = plan(), key, 0
        inputs, fn = self._plan
        values = inputs.fill()
        self._runs += 1
        if not self.graphs:
            self.eager_runs += 1
            return fn(to_device(values, self.device))
        if self._runs == 1:  # the warm-up, on the capture stream
            self.eager_runs += 1
            self._stream.wait_stream(torch.cuda.current_stream(self.device))
            with torch.cuda.stream(self._stream):
                out = fn(to_device(values, self.device))
            torch.cuda.current_stream(self.device).wait_stream(self._stream)
            return out
        if self._graph is None:
            if not self._capture(values):  # not capturable here: this run and later eager
                self.eager_runs += 1
                return fn(to_device(values, self.device))
        else:
            self._copy_in(values)
        self._graph.replay()
        self.graph_runs += 1
        return self._out

    def _capture(self, values) -> bool:
        """Capture the plan's run as the graph; False (graphs off from now on, with a
        warning) where it cannot be captured. A plan that copies a host array inside is a
        bug and raises."""
        inputs, fn = self._plan
        self._host = torch.empty(values.size, dtype=torch.float64, pin_memory=True)
        self._static = torch.empty(values.size, dtype=torch.float64, device=self.device)
        self._copy_in(values)
        graph = torch.cuda.CUDAGraph()
        try:
            # No host array may be copied inside: the graph would copy it again at every
            # replay, from memory that is gone by then.
            with no_host_arrays(), torch.cuda.graph(graph, pool=self._pool,
                                                    stream=self._stream):
                self._out = fn(self._static)
        except HostArrayInCapture:
            raise
        except Exception as e:  # noqa: BLE001 - any other capture failure: run eager
            torch.cuda.synchronize(self.device)
            self.capture_failure = f"{type(e).__name__}: {e}".strip()
            self.graphs = False
            self._graph = self._out = self._host = self._static = None
            warnings.warn(f"no CUDA graph of a planned computation ({self.capture_failure}); "
                          "it runs kernel by kernel, which is slower", GraphCaptureWarning,
                          stacklevel=3)
            return False
        self._graph = graph
        self.captures += 1
        return True

    def _copy_in(self, values) -> None:
        """The inputs into the graph's buffer; the pinned buffer is reused only once the GPU
        has read its last contents (the copy is asynchronous)."""
        if self._copied is not None:
            self._copied.synchronize()
        self._host.numpy()[:] = values
        self._static.copy_(self._host, non_blocking=True)
        self._copied = torch.cuda.Event()
        self._copied.record()

    def _drop(self) -> None:
        """Forget the current plan and its graph (its memory goes back to the pool)."""
        if self._copied is not None:
            self._copied.synchronize()
        self._plan = self._graph = self._out = self._host = self._static = None
        self._copied = None

"""K jobs' worlds in one env: one backend call steps all K x N worlds, each job resets its
own worlds from its own generator.

`PackedTaskEnv` is a `tasks.env.TaskEnv` of K x N worlds (job j owns worlds j*N ..
(j+1)*N - 1) whose resets and new goals draw job by job: job j's worlds get their states
from job j's generator, in the order a `TaskEnv` of N worlds with job j's seed draws them. Every
world's physics is independent of the others (MuJoCo C steps each world's row on its own;
MuJoCo Warp runs one world per thread block), so on the CPU backend each job's worlds
follow exactly the trajectories they follow alone (tests/test_pack.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from tasks.env import TaskEnv


class PackedTaskEnv(TaskEnv):
    """K x N worlds of `task`; seeds[j] seeds job j's resets (as `TaskEnv`'s seed)."""

    def __init__(self, task: Any, n_per_job: int, seeds: Sequence[int], backend: str = "cpu",
                 nthread: int | None = None, device: str | None = None) -> None:
        self.jobs, self.n_per_job = len(seeds), int(n_per_job)
        if self.jobs < 1 or self.n_per_job < 1:
            raise ValueError(f"need >= 1 job and >= 1 world per job, got {self.jobs}, "
                             f"{self.n_per_job}")
        self.rngs = [np.random.default_rng(int(s)) for s in seeds]
        super().__init__(task, self.jobs * self.n_per_job, seed=0, backend=backend,
                         nthread=nthread, device=device)

    def _draw(self, ids: np.ndarray, sample: Any) -> Any:
        """`sample(rng, k)` for worlds `ids` (k,) in world order, each job's worlds from its
        own generator (resets and new goals alike)."""
        owner = ids // self.n_per_job
        counts = np.bincount(owner, minlength=self.jobs)
        parts = [sample(self.rngs[j], int(c)) for j, c in enumerate(counts) if c]
        if isinstance(parts[0], tuple):  # a ResetState: concatenate field by field
            return type(parts[0])(*(np.concatenate(column)
                                    for column in zip(*parts, strict=True)))
        return np.concatenate(parts)


def make_packed_task(name: str, n_per_job: int, seeds: Sequence[int], backend: str = "cpu",
                     config: dict[str, Any] | None = None, nthread: int | None = None,
                     device: str | None = None) -> PackedTaskEnv:
    """`tasks.make_task` for K jobs of n_per_job worlds each (seeds[j]: job j's task seed)."""
    from tasks.base import task_class

    return PackedTaskEnv(task_class(name)(config), n_per_job, seeds, backend=backend,
                         nthread=nthread, device=device)

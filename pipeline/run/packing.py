"""Packs for `fleetpipe sweep --pack`: which pending jobs share a pack, how many, and the
worker side of one pack.

A pack is K jobs that `workers.pack.run_pack` runs in one process (on one GPU or a share of one): jobs of one
`workers.pack.pack_group` (same task, robots, steps, backend, device, learner shapes and
precision: TF32 is a switch of the whole process).
The driver splits each group's pending jobs into near-equal packs of at most K, as many as a
multiple of the packs that run at once (so that no GPU idles while another runs a pack and no pack is a small
straggler: the packs of a group finish together), submits each pack as one Ray task holding its
share of a GPU (`num_gpus` 1, or 1 / `auto_packs_per_gpu` under `auto`, when its jobs learn
on CUDA), and records every job of a finished pack as a
single job's result would be recorded. Sizes: `--pack K`, or `auto` (the default): on CUDA
jobs, `auto_packs_per_gpu` packs share each GPU (each with that share of its memory and of
the CPUs per GPU), each as many jobs as fit in its share of the GPU's memory
(`job_device_bytes` of its own group's jobs, at most `MAX_AUTO_PACK`); jobs on the CPU are not packed (independent
processes use the cores as well, docs/benchmarks.md), unless `--pack K` asks for it.
`--gpus-per-pack` and `--cpus-per-pack` override the shares.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

# Largest pack `auto` forms: the largest size measured (docs/benchmarks.md, "Packed jobs").
MAX_AUTO_PACK = 128
GPU_MEMORY_SHARE = 0.8  # of the free GPU memory a pack may plan for
# Packs `auto` runs at once on one GPU, by the jobs' physics engine (`backend`): one pack's
# physics and allocation on its cores overlap another's update on the card. MuJoCo Warp:
# four packs projected each task's jobs 1.14-1.36x faster than two, and eight ball_balance
# packs no faster than four (an H100, 16 cores, TF32, 2026-12-24, docs/benchmarks.md).
# MuJoCo C: two (ball_balance, 1.33x one pack on an H200, 2026-12-21); more were not
# measured, and its physics already shares the machine's cores.
AUTO_PACKS_PER_GPU = {"gpu": 4, "cpu": 2}


def auto_packs_per_gpu(specs: Sequence[dict[str, Any]]) -> int:
    """Packs `auto` runs at once on a GPU for these jobs: the fewest of their engines'."""
    return min(AUTO_PACKS_PER_GPU.get(str(s.get("backend", "cpu")), 2) for s in specs)
# Allocation worker processes `auto` gives each pack (workers/pack_allocation.py): none, as
# measured so far (docs/benchmarks.md, "Allocation on worker processes"). On the 2-core
# machine a pool of 2 ran 32 jobs' allocation at 0.81-0.90x the pack's own process; on an
# H200 machine (16 cores, 2026-12-24) a ball_balance pack of 105 on MuJoCo C ran at 0.97x
# with 8 workers (they took the cores of its physics). With MuJoCo Warp, which leaves the
# cores idle, the comparison is step P of pipeline/bench/gpu_measurements.sh.
AUTO_ALLOCATION_WORKERS = 0


def pack_allocation_workers(setting: int | str, cpus: float) -> int:
    """A pack's allocation worker processes: `setting` (`--allocation-workers`) when a
    count, else (`auto`) AUTO_ALLOCATION_WORKERS, at most the pack's CPUs less the one its
    own process runs on."""
    if setting != "auto":
        return int(setting)
    return max(0, min(AUTO_ALLOCATION_WORKERS, int(cpus) - 1))


def uses_cuda(spec: dict[str, Any], cluster_gpus: float) -> bool:
    """Whether the job learns on a CUDA device (device cuda, or auto with GPUs around)."""
    device = str(spec.get("device", "cpu"))
    return device.startswith("cuda") or (device == "auto" and cluster_gpus > 0)


def job_device_bytes(spec: dict[str, Any]) -> int:
    """Device memory one job of a pack needs (bytes, an upper estimate): its learner's
    `workers.learner_sizing.LearnerMemory.peak` (the replay and event rings, the human
    dataset and bootstrap index at their doubled size with its old copy, the networks with
    Adam state and targets, and the update's working set)."""
    from workers.job_spec import JOB_DEFAULTS
    from workers.learner_sizing import learner_memory

    resolved = {**JOB_DEFAULTS, **spec}
    goal = False
    if "policy" in spec:
        from workers.allocation import policy_info

        goal = policy_info(spec["policy"]).needs_goal_risk
    return learner_memory(spec["task"], int(resolved["n_robots"]), int(resolved["n_humans"]),
                          int(resolved["steps"]),
                          (spec.get("overrides") or {}).get("learner") or {}, goal).peak


def auto_pack_size(specs: Sequence[dict[str, Any]], free_bytes: int) -> int:
    """The largest pack of these jobs that fits in `free_bytes` of GPU memory."""
    need = max(job_device_bytes(s) for s in specs)
    return max(1, min(MAX_AUTO_PACK, int(GPU_MEMORY_SHARE * free_bytes // need)))


def pack_count(jobs: int, size: int, slots: int = 1) -> int:
    """How many near-equal packs of at most `size` a group of `jobs` jobs is cut into: that
    count rounded up to a multiple of `slots` (the packs that run at once), at most `jobs`."""
    count = math.ceil(jobs / size)
    return min(jobs, math.ceil(count / max(slots, 1)) * max(slots, 1))


def split_packs(job_ids: Sequence[str], groups: dict[str, str], size: int | Mapping[str, int],
                slots: int = 1) -> list[list[str]]:
    """Job ids (in order) cut into packs: each group's jobs into ceil(n / size) packs of
    near-equal size (`size`: one for all groups, or each group's own), that count rounded up
    to a multiple of `slots` (the packs that run at once: the GPUs), so that every GPU gets
    a pack and the last ones finish together; groups in order of their first job."""
    by_group: dict[str, list[str]] = {}
    for job_id in job_ids:
        by_group.setdefault(groups[job_id], []).append(job_id)
    packs = []
    for group, members in by_group.items():
        count = pack_count(len(members), size[group] if isinstance(size, Mapping) else size,
                           slots)
        base, extra = divmod(len(members), count)
        start = 0
        for i in range(count):
            stop = start + base + (1 if i < extra else 0)
            packs.append(members[start:stop])
            start = stop
    return packs


def gpu_free_bytes() -> int | None:
    """Free memory of a GPU the packs will run on: this machine's first GPU, else one
    probed through Ray (None when no GPU answers)."""
    try:
        import torch

        if torch.cuda.is_available():
            return int(torch.cuda.mem_get_info()[0])
    except Exception:  # noqa: BLE001 - no usable CUDA here
        pass
    import ray

    if not ray.is_initialized() or ray.cluster_resources().get("GPU", 0) < 1:
        return None

    @ray.remote(num_gpus=1, num_cpus=0)
    def probe() -> int | None:
        import torch

        return int(torch.cuda.mem_get_info()[0]) if torch.cuda.is_available() else None

    try:
        return ray.get(probe.remote(), timeout=120)
    except Exception:  # noqa: BLE001
        return None

"""`fleetpipe bench learner --jobs ... --profile` (pipeline/bench/learner.py): on the CUDA
code path (`--cuda-path`) a pack's update calls about the same number of kernel operators
whatever K is (no per-job work left: each is a launch on a GPU); the CPU's exactness split
adds calls per job."""

from __future__ import annotations

from pipeline.bench.learner import measure_packed

TINY = {"hidden": 4, "critic_hidden": 4, "batch": 8}


def operators(jobs: int, cuda_path: bool) -> int:
    r = measure_packed(jobs, 6, 2, "cpu", "float32", repeat=1, goal_every=3, profile=True,
                       sizes=TINY, cuda_path=cuda_path)
    assert r["cuda_path"] is cuda_path and r["update"]["median_ms"] > 0
    # The fleet step's other learner calls are timed beside the update.
    assert r["policy_and_signals"]["median_ms"] > 0 and r["add_labels"]["median_ms"] > 0
    return r["operators"]


def test_the_cuda_paths_update_calls_as_many_operators_for_any_pack_size():
    small, large = operators(3, True), operators(12, True)
    # Jobs 0, 3, 6, 9 have goal critics: both kinds in each pack. A few copies depend on
    # the shapes (a gradient's layout), none on the jobs: one operator per job and call
    # would add at least 9 x 4 here.
    assert abs(large - small) <= 4
    assert operators(12, False) > large + 9 * 4  # the CPU's per-job elementwise splits

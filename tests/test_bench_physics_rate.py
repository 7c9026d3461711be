"""`raw_physics_rate`: the task's backend alone, timed after its untimed warm-up steps (where
MuJoCo Warp compiles its kernels and captures its graphs)."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from pipeline.bench.fleet import raw_physics_rate


class SlowFirstStepEnv:
    """A fake env whose first step takes 0.5 s (a compile), the rest nothing."""

    def __init__(self, n: int) -> None:
        self.n, self.act_dim, self.steps = n, 2, 0
        self.action_low, self.action_high = -np.ones(2), np.ones(2)

    def reset(self, mask) -> None:
        return None

    def step(self, actions):
        assert actions.shape == (self.n, self.act_dim)
        if self.steps == 0:
            time.sleep(0.5)
        self.steps += 1
        return SimpleNamespace(done=np.zeros(self.n, bool), violation=np.zeros(self.n, bool))


def test_the_warm_up_is_not_timed(monkeypatch):
    envs = []

    def make_task(task, n, seed, backend, nthread):
        envs.append(SlowFirstStepEnv(n))
        return envs[-1]

    monkeypatch.setattr("tasks.make_task", make_task)
    rate = raw_physics_rate("ball_balance", 10, 50, warmup=3)
    assert envs[0].steps == 53
    assert rate > 10 * 50 / 0.5  # the 0.5 s first step lies outside the timed window
    slow = raw_physics_rate("ball_balance", 10, 50, warmup=0)
    assert slow < 10 * 50 / 0.5


def test_bench_physics_parts_add_up_to_the_step(monkeypatch):
    """`bench physics`: the parts' milliseconds add up to the timed steps' wall time (the
    loop's own bookkeeping aside), resets are counted, and MuJoCo C has no host copy."""
    from pipeline.bench.physics import bench

    result = bench("humanoid", robots=40, steps=30, threads=1, warmup=2)
    ms = result["ms_per_step"]
    assert set(ms) == {"backend", "pull", "reset", "task"} and ms["pull"] == 0.0
    assert min(ms.values()) >= 0.0 and ms["backend"] > ms["task"] > 0.0
    total_s = sum(ms.values()) * 30 / 1e3
    assert 0.9 * result["wall_s"] <= total_s <= result["wall_s"]
    assert result["resets_per_step"] > 0  # random actions topple humanoids


def test_bench_physics_on_mujoco_warp_times_its_host_copy_apart():
    import pytest

    pytest.importorskip("mujoco_warp")
    from pipeline.bench.physics import bench

    for reset_worlds, expected in ((None, 7), (0, 0)):  # the default: the worlds less one
        result = bench("humanoid", robots=8, steps=30, backend="gpu", warmup=1,
                       reset_worlds=reset_worlds)
        ms = result["ms_per_step"]
        assert result["backend"] == "gpu" and result["reset_worlds"] == expected
        assert ms["pull"] > 0.0 and ms["backend"] > 0.0 and min(ms.values()) >= 0.0
        assert result["resets_per_step"] > 0  # (a reset on all worlds copies back too)
        total_s = sum(ms.values()) * 30 / 1e3
        assert 0.9 * result["wall_s"] <= total_s <= result["wall_s"]

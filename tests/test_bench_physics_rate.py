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

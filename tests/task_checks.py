"""Checks every task's tests make the same way (test-only; tests/test_<task>.py call them)."""

from __future__ import annotations

import numpy as np

from tasks.base import make_task, task_info


def random_trajectory(name: str, n: int, seed: int, steps: int,
                      nthread: int | None = 1) -> list[np.ndarray]:
    """Observations, rewards and violation flags of `n` worlds of task `name` (reset with
    `seed`) under the same uniform random actions (generator seed 7) for `steps` steps,
    worlds reset when they end; the arrays in the order they arose."""
    env = make_task(name, n, seed=seed, nthread=nthread)
    act_dim = task_info(name).act_dim
    rng = np.random.default_rng(7)
    out = [env.reset(None)]
    for _ in range(steps):
        step = env.step(rng.uniform(-1, 1, (n, act_dim)))
        out += [step.obs, step.reward, step.violation]
        ended = step.done | step.violation
        if ended.any():
            out.append(env.reset(ended))
    return out


def assert_deterministic_per_seed(name: str, n: int, steps: int,
                                  nthread: int | None = 1) -> None:
    """Same seed: bit-identical trajectories; another seed: other initial states."""
    a, b, c = (random_trajectory(name, n, seed, steps, nthread) for seed in (0, 0, 1))
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def rollout(name: str, policy, n: int, steps: int, seed: int = 11,
            nthread: int | None = 1):
    """Run `policy` (obs (n, D) -> actions (n, A)) on `n` worlds for `steps` steps without
    resets. Returns (share of worlds that violated, mean return up to each world's first
    violation, the env at the end)."""
    env = make_task(name, n, seed=seed, nthread=nthread)
    obs, violated, ret = env.reset(None), np.zeros(n, bool), np.zeros(n)
    for _ in range(steps):
        step = env.step(policy(obs))
        ret += np.where(violated, 0.0, step.reward)
        violated |= step.violation
        obs = step.obs
    return violated.mean(), ret.mean(), env

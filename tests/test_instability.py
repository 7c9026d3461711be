"""Physics instability is seen and counted.

A world whose state blows up (NaN, inf or a huge qvel) is reset by MuJoCo C to the model's
defaults (MuJoCo Warp's worlds by the backend): the env flags it violating, never
successful, reward 0, so it waits for a hard reset like any violating robot; the job's
timeseries and summary count it. MuJoCo's warning goes to the `mujoco` logger, not to a
MUJOCO_LOG.TXT in the working directory.
"""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd
import pytest

from tasks.base import task_class
from tasks.env import TaskEnv


def _blow_up(env: TaskEnv, world: int) -> None:
    env.backend.physics().qvel[world] = 1e300  # live view of the world's state


@pytest.mark.parametrize("engine", ["batch", "rollout"])
def test_a_blown_up_world_is_a_violation_never_a_success(engine, tmp_path, monkeypatch,
                                                          caplog):
    monkeypatch.chdir(tmp_path)
    env = TaskEnv(task_class("ball_balance")(None), 4, seed=0, nthread=1, engine=engine)
    zero = np.zeros((4, env.act_dim))
    assert not env.step(zero).unstable.any()
    _blow_up(env, 1)
    with caplog.at_level(logging.WARNING, logger="mujoco"):
        step = env.step(zero)
    assert step.unstable.tolist() == [False, True, False, False]
    assert step.violation[1] and not step.success[1] and not step.done[1]
    assert step.reward[1] == 0 and np.isfinite(step.obs).all()
    assert env.unstable_steps == 1
    if engine == "batch":  # MuJoCo's message reached Python logging
        assert any("unstable" in r.getMessage() for r in caplog.records)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    # It stays violating (sticky) until reset, then steps on like the others.
    assert env.step(zero).violation[1] and not env.step(zero).unstable.any()
    env.reset(np.array([False, True, False, False]))
    step = env.step(zero)
    assert not step.violation[1] and not step.unstable.any()


def test_a_blown_up_warp_world_is_reset_and_flagged():
    pytest.importorskip("mujoco_warp")
    env = TaskEnv(task_class("ball_balance")(None), 3, seed=0, backend="gpu", device="cpu")
    d = env.backend._d
    qvel = d.qvel.numpy()
    qvel[2] = np.nan
    d.qvel.assign(qvel)
    step = env.step(np.zeros((3, env.act_dim)))
    assert step.unstable.tolist() == [False, False, True]
    assert step.violation[2] and not step.success[2] and np.isfinite(step.obs).all()
    qpos0 = env.task.model.qpos0.astype(np.float32)  # the device holds float32
    assert np.array_equal(env.backend.physics().qpos[2], qpos0)


def test_a_job_counts_the_instability_as_a_violation(tmp_path, monkeypatch):
    """World 1 of a 5-robot job blows up at step 5: the Parquet's `instabilities` column and
    the summary count it, it is that step's violation, and its robot is hard reset."""
    import tasks.backend_cpu as backend_cpu
    from workers.fleet import run_job

    n, steps, at = 5, 40, 5
    calls, resets = {"step": 0}, []
    step, reset = backend_cpu.BatchEngine.step, TaskEnv.reset

    def blowing_step(self, ctrl, nstep):
        if self.n == n:  # the fleet's worlds, not the demonstrations'
            if calls["step"] == at:
                self._qvel[1] = 1e300
            calls["step"] += 1
        step(self, ctrl, nstep)

    def recording_reset(self, mask=None):
        if self.n == n and mask is not None:
            resets.append((calls["step"], np.flatnonzero(mask).tolist()))
        return reset(self, mask)

    monkeypatch.setattr(backend_cpu.BatchEngine, "step", blowing_step)
    monkeypatch.setattr(TaskEnv, "reset", recording_reset)
    spec = {"task": "ball_balance", "network": "always", "policy": "random", "seed": 1,
            "n_robots": n, "n_humans": n, "steps": steps, "t_R": 3, "threads": 1,
            "progress": False, "out_dir": str(tmp_path),
            "overrides": {"learner": {"hidden": 16, "critic_hidden": 16, "batch": 16,
                                      "pretrain_steps": 5, "critic_pretrain_steps": 5,
                                      "pretrain_pairs": 100}}}
    summary = run_job(spec)
    frame = pd.read_parquet(tmp_path / "timeseries.parquet")
    assert frame["instabilities"].tolist() == [int(t == at) for t in range(steps)]
    assert frame["cum_instabilities"].iat[-1] == 1
    assert summary["final"]["cumulative_instabilities"] == 1
    assert frame["violations"].iat[at] >= 1
    # The blown-up robot waits for a human, idles t_R steps, then is reset.
    assert any(t > at + 1 and 1 in ids for t, ids in resets), resets

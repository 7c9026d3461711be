"""The task interface, the ball_balance task and the CPU backend."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from task_checks import assert_deterministic_per_seed

from tasks import TASKS, TaskNotBuiltError, make_task, task_info
from tasks.ball_balance import BallBalance
from tasks.base import Physics, ResetState
from tasks.env import TaskEnv


@pytest.fixture(scope="module")
def task() -> BallBalance:
    return BallBalance()


def _resting_state(task: BallBalance, k: int, ball_xyz=(0.0, 0.0, 0.67)) -> ResetState:
    """Robot in its default pose, ball still at ball_xyz."""
    qpos = np.tile(task.qpos0, (k, 1))
    qpos[:, task.ball_qpos:task.ball_qpos + 3] = ball_xyz
    return ResetState(qpos, np.zeros((k, task.model.nv)), np.zeros((k, task.model.nu)))


def _physics(task: BallBalance, ball_pos, ball_vel) -> Physics:
    ball_pos, ball_vel = np.atleast_2d(ball_pos), np.atleast_2d(ball_vel)
    k = ball_pos.shape[0]
    qpos, qvel = np.tile(task.qpos0, (k, 1)), np.zeros((k, task.model.nv))
    qpos[:, task.ball_qpos:task.ball_qpos + 3] = ball_pos
    qvel[:, task.ball_dof:task.ball_dof + 3] = ball_vel
    return Physics(qpos, qvel, np.zeros((k, 3)), np.zeros((k, task.model.nsensordata)))


def test_registry_declares_all_four_tasks():
    assert set(TASKS) == {"ball_balance", "humanoid", "anymal", "allegro_hand"}
    sizes = {t: (task_info(t).obs_dim, task_info(t).act_dim) for t in TASKS}
    assert sizes == {"ball_balance": (24, 3), "humanoid": (108, 21), "anymal": (48, 12),
                     "allegro_hand": (88, 16)}
    goal = {t for t in TASKS if task_info(t).goal_conditioned}
    assert goal == {"ball_balance", "allegro_hand"}
    assert [task_info(t).episode_length for t in TASKS] == [500, 1000, 2500, 600]


def test_unbuilt_tasks_raise_clearly(monkeypatch):
    # Every declared task is built now; a declared one without a module still refuses.
    import tasks.base as base

    monkeypatch.setitem(base._REGISTRY, "cartpole",
                        base.TaskInfo("cartpole", 4, 1, 500, False, None))
    with pytest.raises(TaskNotBuiltError, match="not built yet") as err:
        make_task("cartpole", 2, seed=0)
    assert "built tasks: ['ball_balance', 'humanoid', 'anymal', 'allegro_hand']" in str(err.value)
    assert issubclass(TaskNotBuiltError, NotImplementedError)
    assert all(task_info(t).module is not None for t in TASKS)


def test_bad_names_and_options_raise():
    with pytest.raises(ValueError, match="unknown task"):
        make_task("cartpole", 2, seed=0)
    with pytest.raises(ValueError, match="backend"):
        make_task("ball_balance", 2, seed=0, backend="tpu")
    with pytest.raises(ValueError, match="unknown config keys"):
        BallBalance({"timestpe": 0.01})


def test_model_geometry_matches_isaac(task):
    data = mujoco.MjData(task.model)
    mujoco.mj_forward(task.model, data)
    for i, deg in enumerate((0, 120, 240)):
        a = np.radians(deg)
        np.testing.assert_allclose(data.site(f"foot{i}").xpos,
                                   [0.4 * np.cos(a), 0.4 * np.sin(a), 0.02], atol=1e-9)
    assert abs(data.body("tray").xpos[2] - 0.559) < 1e-3
    assert np.abs(data.efc_pos[data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY]).max() < 1e-9
    np.testing.assert_allclose(task.model.body("ball").mass, 4 / 3 * np.pi * 0.1**3 * 200)
    np.testing.assert_allclose(task.model.body("tray").mass, np.pi * 0.5**2 * 0.02 * 100)
    np.testing.assert_allclose(np.degrees(task.model.actuator_ctrlrange), [[-70, 90]] * 3)
    np.testing.assert_allclose(task.model.actuator_gainprm[:, 0], 4000)


def test_shapes_and_bounds():
    env = make_task("ball_balance", 8, seed=0)
    obs = env.reset(None)
    assert obs.shape == (8, 24) and obs.dtype == np.float32
    assert env.action_low.shape == env.action_high.shape == (3,)
    step = env.step(np.full((8, 3), 50.0))  # clipped to the box: target moves 0.2 rad
    assert step.obs.shape == (8, 24) and step.obs.dtype == np.float32
    for field in (step.reward, step.violation, step.success, step.done):
        assert field.shape == (8,)
    assert step.violation.dtype == step.success.dtype == step.done.dtype == bool
    np.testing.assert_allclose(env.backend.physics().ctrl, 0.2)
    assert np.all((step.reward > 0) & (step.reward <= 1))
    for _ in range(20):
        env.step(np.ones((8, 3)))
    np.testing.assert_allclose(env.backend.physics().ctrl, np.radians(90))  # clamped
    with pytest.raises(ValueError, match="actions must have shape"):
        env.step(np.zeros((8, 2)))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full((8, 3), np.nan))
    with pytest.raises(ValueError, match="reset mask"):
        env.reset(np.ones(7, dtype=bool))


def test_reset_distribution(task):
    state = task.sample_reset(np.random.default_rng(0), 20_000)
    ball = state.qpos[:, task.ball_qpos:task.ball_qpos + 3]
    vel = state.qvel[:, task.ball_dof:task.ball_dof + 3]
    radius = np.hypot(ball[:, 0], ball[:, 1])
    assert radius.min() >= 0.001 and radius.max() <= 0.5
    assert abs(radius.mean() - 0.2505) < 0.005
    assert ball[:, 2].min() >= 1.0 and ball[:, 2].max() <= 2.0
    assert abs(ball[:, 2].mean() - 1.5) < 0.01
    np.testing.assert_array_equal(vel[:, 2], -5.0)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    # Isaac Gym's speed: U(0, 5) m/s times the distance normalised to [0, 1].
    scale = speed / ((radius - 0.001) / 0.499)
    assert scale.min() >= 0 and scale.max() <= 5 and abs(scale.mean() - 2.5) < 0.05
    assert speed.max() > 4.5  # a rim drop comes in fast, not at distance * 5 (<= 2.5)
    # Horizontal velocity points at the centre.
    inward = -(ball[:, 0] * vel[:, 0] + ball[:, 1] * vel[:, 1]) / radius
    np.testing.assert_allclose(inward, speed, rtol=1e-9, atol=1e-12)
    # The robot starts at rest in its default pose with targets at zero.
    np.testing.assert_array_equal(state.qpos[:, :task.ball_qpos], np.tile(
        task.qpos0[:task.ball_qpos], (20_000, 1)))
    np.testing.assert_array_equal(state.ctrl, 0.0)
    # Through the env: the observation shows the drawn ball state.
    env = TaskEnv(task, n=500, seed=3)
    obs = env.reset(None)
    r = np.hypot(obs[:, 6], obs[:, 7])
    assert r.max() <= 0.5 + 1e-6 and obs[:, 8].min() >= 1 - 1e-6
    np.testing.assert_allclose(obs[:, 11], -5.0)


def test_reward_and_violation_on_hand_built_states(task):
    physics = _physics(task, [[0, 0, 0.7], [0.3, 0, 0.7], [0, 0, 0.149], [0, 0, 0.151]],
                       [[0, 0, 0], [0, 0.4, 0], [0, 0, 0], [0, 0, 0]])
    np.testing.assert_allclose(task.reward(physics),
                               [1.0, 1 / 1.3 / 1.4, 1 / (1 + 0.551), 1 / (1 + 0.549)])
    np.testing.assert_array_equal(task.violation(physics), [False, False, True, False])


def test_success_fires_only_at_timeout_without_violation(task):
    threshold = task.config["success_return"]
    physics = _physics(task, np.tile([0, 0, 0.7], (4, 1)), np.zeros((4, 3)))
    ret = np.array([threshold + 1, threshold + 1, threshold - 1, threshold + 1])
    timeout = np.array([True, False, True, True])
    violation = np.array([False, False, False, True])
    np.testing.assert_array_equal(task.success(physics, ret, timeout, violation),
                                  [True, False, False, False])

    env = TaskEnv(task, n=4, seed=0)
    env.backend.reset(np.arange(4), _resting_state(task, 4))
    env.elapsed[:] = [task.episode_length - 1] * 3 + [10]
    env.episode_return[:] = [threshold + 5, threshold - 5, threshold + 5, threshold + 5]
    step = env.step(np.zeros((4, 3)))
    np.testing.assert_array_equal(step.violation, False)
    np.testing.assert_array_equal(step.success, [True, False, True, False])
    np.testing.assert_array_equal(step.done, [True, True, True, False])


def test_violation_is_sticky_until_reset(task):
    env = TaskEnv(task, n=3, seed=0)
    env.backend.reset(np.arange(3), _resting_state(task, 3))
    env.backend.reset(np.array([0]), _resting_state(task, 1, ball_xyz=(2.0, 0.0, 0.1)))
    step = env.step(np.zeros((3, 3)))
    np.testing.assert_array_equal(step.violation, [True, False, False])
    # The ball is put back on the tray without an env reset: still violating, and the
    # episode never ends by itself, not even at its timeout.
    env.backend.reset(np.array([0]), _resting_state(task, 1))
    env.elapsed[0] = task.episode_length - 1
    step = env.step(np.zeros((3, 3)))
    assert step.violation[0] and not step.done[0] and not step.success[0]
    assert not task.violation(env.backend.physics())[0]
    env.reset(np.array([True, False, False]))
    step = env.step(np.zeros((3, 3)))
    assert not step.violation[0] and env.elapsed[0] == 1


def test_masked_reset_touches_only_masked_worlds():
    env = make_task("ball_balance", 6, seed=1)
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step(rng.uniform(-1, 1, (6, 3)))
    before = [np.array(x, copy=True) for x in env.backend.physics()]
    elapsed, ret = env.elapsed.copy(), env.episode_return.copy()
    mask = np.array([True, False, True, False, False, True])
    obs = env.reset(mask)
    after = env.backend.physics()
    for b, a in zip(before, after, strict=True):
        np.testing.assert_array_equal(a[~mask], b[~mask])
        assert not np.array_equal(a[mask], b[mask])
    np.testing.assert_array_equal(env.elapsed, np.where(mask, 0, elapsed))
    np.testing.assert_array_equal(env.episode_return, np.where(mask, 0.0, ret))
    np.testing.assert_array_equal(obs[mask][:, 11], -5.0)  # fresh drops


def test_determinism_per_seed():
    assert_deterministic_per_seed("ball_balance", n=5, steps=120, nthread=None)


def test_batch_engine_matches_a_plain_mjdata_loop(task):
    env = TaskEnv(task, n=3, seed=5)
    data = mujoco.MjData(task.model)
    physics = env.backend.physics()
    data.qpos[:], data.qvel[:] = physics.qpos[1], physics.qvel[1]
    rng = np.random.default_rng(0)
    for _ in range(40):
        env.step(rng.uniform(-1, 1, (3, 3)))
        data.ctrl[:] = env.backend.physics().ctrl[1]
        for _ in range(task.n_substeps):
            mujoco.mj_step(task.model, data)
    np.testing.assert_array_equal(env.backend.physics().qpos[1], data.qpos)
    np.testing.assert_array_equal(env.backend.physics().qvel[1], data.qvel)


def test_rollout_engine_agrees_with_batch_engine(task):
    # mujoco.rollout's state rows carry no solver warmstart, so the engines agree to
    # solver tolerance rather than bit for bit.
    envs = [TaskEnv(task, n=4, seed=2, engine=e) for e in ("batch", "rollout")]
    for e in envs:
        e.step(np.full((4, 3), 0.5))
    np.testing.assert_allclose(envs[0].observe(), envs[1].observe(), atol=1e-6)
    np.testing.assert_allclose(envs[0].backend.physics().qpos,
                               envs[1].backend.physics().qpos, atol=1e-9)


def test_env_state_dict_continues_bit_for_bit(tmp_path):
    import torch

    env = make_task("ball_balance", 4, seed=0, nthread=1)
    rng = np.random.default_rng(0)
    for _ in range(10):
        env.step(rng.uniform(-1, 1, (4, 3)))
    torch.save(env.state_dict(), tmp_path / "env.pt")
    other = make_task("ball_balance", 4, seed=9, nthread=1)
    other.load_state_dict(torch.load(tmp_path / "env.pt", weights_only=True))
    for _ in range(20):
        u = rng.uniform(-1, 1, (4, 3))
        a, b = env.step(u), other.step(u)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
        ended = a.done | a.violation
        np.testing.assert_array_equal(env.reset(ended), other.reset(ended))  # same draws
    with pytest.raises(ValueError, match="cannot load"):
        make_task("ball_balance", 3, seed=0).load_state_dict(env.state_dict())

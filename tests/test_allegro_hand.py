"""The allegro_hand task: the hand's model, the goal logic (a new goal per success), both
backends, PPO and evaluation on it, and an FT fleet job."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from task_checks import assert_deterministic_per_seed, random_trajectory, rollout

import tasks.allegro_hand as ah
from tasks import allegro_hand_model as hm
from tasks import make_task, task_info
from tasks.allegro_hand import AllegroHand, rotation_distance, yaw_quaternions
from tasks.base import Physics, ResetState
from tasks.env import TaskEnv
from tasks.packed_env import PackedTaskEnv
from tasks.quaternions import quat_conjugate, quat_mul, quat_rotate


@pytest.fixture(scope="module")
def task() -> AllegroHand:
    return AllegroHand()


def _state(task: AllegroHand, cube_yaw, goal_yaw, cube_pos=None, cube_vel=None) -> ResetState:
    """Worlds holding the default pose (targets there), the cube at rest on the palm at
    `cube_yaw` (k,) rad, goals `goal_yaw` (k,)."""
    cube_yaw, goal_yaw = np.atleast_1d(cube_yaw), np.atleast_1d(goal_yaw)
    k = cube_yaw.size
    qpos = np.tile(task.qpos0, (k, 1))
    qpos[:, task.joint_qpos] = task.default_pose
    b = task.cube_qpos
    qpos[:, b:b + 3] = task.goal_position if cube_pos is None else cube_pos
    qpos[:, b + 3:b + 7] = yaw_quaternions(cube_yaw)
    qvel = np.zeros((k, task.model.nv))
    if cube_vel is not None:
        qvel[:, task.cube_dof:task.cube_dof + 3] = cube_vel
    ctrl = np.zeros((k, task.model.nu))
    ctrl[:, :16] = task.default_pose
    return ResetState(qpos, qvel, task.with_goals(ctrl, yaw_quaternions(goal_yaw)))


def _physics(state: ResetState, task: AllegroHand) -> Physics:
    k = state.qpos.shape[0]
    return Physics(state.qpos, state.qvel, state.ctrl, np.zeros((k, task.model.nsensordata)))


def _hold(env: TaskEnv) -> np.ndarray:
    """Actions that keep every joint target where it is."""
    return env.task.last_action(env.backend.physics()).copy()


# --- model -------------------------------------------------------------------------------
def test_registered_with_its_declared_sizes(task):
    info = task_info("allegro_hand")
    assert info.module == "tasks.allegro_hand:AllegroHand" and info.goal_conditioned
    assert (task.obs_dim, task.act_dim, task.episode_length) == (88, 16, 600)
    assert task.n_substeps == 4 and task.model.opt.timestep == 1 / 120  # 30 Hz control
    assert not task.success_ends_episode


def test_model_carries_the_allegro_figures(task):
    m = task.model
    np.testing.assert_allclose(m.geom("palm").size, [0.0475, 0.0565, 0.0204])
    for finger, y in zip(hm.FINGERS, (0.0435, 0.0, -0.0435), strict=True):
        np.testing.assert_allclose(m.body(f"{finger}_link0").pos[:2], [0.0475, y])
        lengths = [m.body(f"{finger}_link{k}").pos[0] for k in (1, 2, 3)]
        np.testing.assert_allclose(lengths, [0.0164, 0.054, 0.0384])
        np.testing.assert_allclose(m.geom(f"{finger}_tip").pos[0], 0.0267)
        assert m.geom(f"{finger}_tip").size[0] == 0.012
    ranges = m.jnt_range[[m.joint(n).id for n in hm.joint_names()]]
    np.testing.assert_allclose(ranges[[0, 4, 8]], [[-0.558, 0.558]] * 3)
    np.testing.assert_allclose(ranges[[1, 2, 3, 5, 9, 11]], [[-0.279, 1.728]] * 6)
    np.testing.assert_allclose(ranges[12:], [[0.279, 1.571], [-0.332, 1.152],
                                             [-0.279, 1.728], [-0.279, 1.763]])
    # Position drives kp 3, damping 0.1, +-0.5 N m, ctrl limited to the joint ranges; four
    # inert goal slots.
    np.testing.assert_allclose(m.actuator_gainprm[:16, 0], 3.0)
    np.testing.assert_allclose(m.actuator_biasprm[:16, :3], [[0, -3.0, -0.1]] * 16)
    np.testing.assert_allclose(m.actuator_forcerange[:16], [[-0.5, 0.5]] * 16)
    np.testing.assert_allclose(m.actuator_ctrlrange[:16], ranges)
    np.testing.assert_array_equal(m.actuator_gear[16:], 0.0)
    assert m.nu == 20 and m.nsensordata == 16
    # The cube: 0.065 m edge, 0.11 kg, free; the hand: gravity compensated.
    np.testing.assert_allclose(m.geom("cube").size, [0.0325] * 3)
    np.testing.assert_allclose(m.body("cube").mass, 0.11)
    hand = [b for b in range(m.nbody) if m.body(b).name.split("_")[0] in
            (*hm.FINGERS, "thumb")]
    assert len(hand) == 16 and all(m.body_gravcomp[b] == 1.0 for b in hand)
    np.testing.assert_allclose(m.dof_armature[task.joint_dof], 0.001)
    # Only the cube collides: with the hand and the floor; hand parts never with each other.
    cube, floor = m.geom("cube").id, m.geom("floor").id

    def collide(a, b):
        return bool((m.geom_contype[a] & m.geom_conaffinity[b])
                    or (m.geom_contype[b] & m.geom_conaffinity[a]))

    others = [g for g in range(m.ngeom) if g not in (cube, floor)]
    assert all(collide(cube, g) for g in others) and collide(cube, floor)
    assert not any(collide(a, b) for a in others for b in [*others, floor])


def test_random_actions_stay_stable_within_the_gpu_buffers(task):
    # Targets jumping across the joint ranges every step (fingers hit the cube at up to
    # ~30 rad/s): no solver warnings, bounded speeds, shallow contacts while the cube is
    # held (default_config's figures), and the contact / row counts the MuJoCo Warp
    # buffers are sized from.
    m, data = task.model, mujoco.MjData(task.model)
    rng = np.random.default_rng(0)
    state = task.sample_reset(rng, 3)
    depth, ncon, nefc, speed = [], 0, 0, 0.0
    for w in range(3):
        mujoco.mj_resetData(m, data)
        data.qpos[:], data.ctrl[:] = state.qpos[w], state.ctrl[w]
        for _ in range(200):
            data.ctrl[:] = task.ctrl_from_action(rng.uniform(-1, 1, (1, 16)), data.ctrl[None])[0]
            worst = 0.0
            for _ in range(task.n_substeps):
                mujoco.mj_step(m, data)
                if data.ncon:
                    worst = max(worst, -data.contact.dist[:data.ncon].min())
                ncon, nefc = max(ncon, data.ncon), max(nefc, data.nefc)
            speed = max(speed, np.abs(data.qvel).max())
            p = Physics(data.qpos[None], data.qvel[None], data.ctrl[None], data.sensordata[None])
            if task.violation(p)[0]:
                break
            depth.append(worst)
        assert not any(w.number for w in data.warning)
    depth = np.array(depth)
    assert np.median(depth) < 1e-3 and depth.max() < 0.015
    assert speed < 40.0
    assert 4 <= ncon and 2 * ncon <= task.config["nconmax"] + 4
    assert 2 * nefc <= task.config["njmax"] + 8
    assert (m.nconmax, m.njmax) == (task.config["nconmax"], task.config["njmax"])


def test_cube_rests_in_the_palm_with_the_hand_held_still(task):
    env = TaskEnv(task, 2, seed=0, nthread=1)
    env.backend.reset(np.arange(2), _state(task, [0.3, -2.0], [1.0, 1.0]))
    for _ in range(90):  # 3 s
        step = env.step(_hold(env))
    assert not step.violation.any()
    physics = env.backend.physics()
    np.testing.assert_allclose(task.cube_position(physics), np.tile(task.goal_position, (2, 1)),
                               atol=2e-3)
    np.testing.assert_allclose(task.rotation_distance(physics), [0.7, 3.0], atol=0.01)


# --- task logic --------------------------------------------------------------------------
def test_shapes_targets_and_last_action():
    env = make_task("allegro_hand", 5, seed=0, nthread=1)
    obs = env.reset(None)
    assert obs.shape == (5, 88) and obs.dtype == np.float32
    goals = env.task.goal_orientation(env.backend.physics()).copy()
    action = np.linspace(-1.5, 1.5, 80).reshape(5, 16)  # partly outside the box
    step = env.step(action)
    assert step.obs.shape == (5, 88) and step.obs.dtype == np.float32
    for field in (step.reward, step.violation, step.success, step.done):
        assert field.shape == (5,)
    clipped = action.clip(-1, 1)
    low, high = env.task.joint_low, env.task.joint_high
    ctrl = env.backend.physics().ctrl
    np.testing.assert_allclose(ctrl[:, :16], low + (clipped + 1) / 2 * (high - low))
    if not step.success.any():
        np.testing.assert_array_equal(ctrl[:, 16:], goals)  # the goals ride along
    np.testing.assert_allclose(step.obs[:, 72:88], clipped, atol=1e-6)
    assert np.abs(step.obs[:, 0:16]).max() <= 1 + 1e-3  # scaled joint positions


def test_reset_and_goal_distribution(task):
    k = 20_000
    state = task.sample_reset(np.random.default_rng(0), k)
    goals = task.goal_orientation(_physics(state, task))
    cube = state.qpos[:, task.cube_qpos + 3:task.cube_qpos + 7]
    for q in (goals, cube):
        # Rotations about the palm normal only: (cos, 0, 0, sin) of half the yaw.
        np.testing.assert_array_equal(q[:, 1:3], 0.0)
        np.testing.assert_allclose((q * q).sum(1), 1.0, atol=1e-12)
        yaw = 2 * np.arctan2(q[:, 3], q[:, 0])
        assert yaw.min() >= -np.pi and yaw.max() <= np.pi
        counts = np.histogram(yaw, bins=8, range=(-np.pi, np.pi))[0] / k
        np.testing.assert_allclose(counts, 1 / 8, atol=0.01)  # uniform yaw
    # The palm normal is the world's +z: a goal rotates the cube's x axis in the palm plane.
    x_axis = quat_rotate(goals[:5], np.tile([1.0, 0, 0], (5, 1)))
    np.testing.assert_allclose(x_axis[:, 2], 0.0, atol=1e-12)
    # Cube over the palm within the noise, never inside it; joints within their limits.
    c = state.qpos[:, task.cube_qpos:task.cube_qpos + 3] - task.goal_position
    assert np.abs(c[:, :2]).max() <= 0.01 and c[:, 2].min() >= 0 and c[:, 2].max() <= 0.01
    joints = state.qpos[:, task.joint_qpos]
    assert (joints >= task.joint_low).all() and (joints <= task.joint_high).all()
    np.testing.assert_array_equal(state.ctrl[:, :16], joints)  # targets where the joints are
    np.testing.assert_array_equal(state.qvel, 0.0)
    # New goals are drawn from the same distribution.
    new = task.sample_goals(np.random.default_rng(1), k)
    assert np.abs(new[:, 1:3]).max() == 0 and abs(new[:, 3].mean()) < 0.02


def test_observation_on_a_hand_built_state(task):
    state = _state(task, [0.5], [-0.3], cube_vel=[[0.1, -0.2, 0.3]])
    w_body = np.array([0.0, 1.0, 2.0])  # MuJoCo's free joint: angular velocity, cube frame
    state.qvel[:, task.cube_dof + 3:task.cube_dof + 6] = w_body
    obs = task.observation(_physics(state, task))[0]
    q_cube, q_goal = yaw_quaternions([0.5]), yaw_quaternions([-0.3])
    np.testing.assert_allclose(obs[48:51], task.goal_position)
    np.testing.assert_allclose(obs[51:55], q_cube[0])
    np.testing.assert_allclose(obs[55:58], [0.1, -0.2, 0.3])
    world = np.array([-np.sin(0.5), np.cos(0.5), 2.0])  # rotated by the cube's yaw
    np.testing.assert_allclose(obs[58:61], 0.2 * world, atol=1e-12)
    np.testing.assert_allclose(obs[61:64], task.goal_position)
    np.testing.assert_allclose(obs[64:68], q_goal[0])
    np.testing.assert_allclose(obs[68:72], yaw_quaternions([0.8])[0], atol=1e-12)
    np.testing.assert_allclose(obs[72:88], task.last_action(_physics(state, task))[0])
    # quat_mul and the rotation distance agree with MuJoCo's quaternion algebra.
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(20, 4)), rng.normal(size=(20, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    expected = np.empty((20, 4))
    for i in range(20):
        mujoco.mju_mulQuat(expected[i], a[i], b[i])
    np.testing.assert_allclose(quat_mul(a, b), expected, atol=1e-12)
    diff = quat_mul(a, quat_conjugate(b))
    angle = np.array([2 * np.arccos(min(1.0, abs(d[0]))) for d in diff])
    np.testing.assert_allclose(rotation_distance(a, b), angle, atol=1e-6)


def test_reward_on_hand_built_states(task):
    up = task.goal_position + [0, 0, 0.1]
    state = _state(task, [0.0, 0.5, 0.05, 0.05], [0.0, 0.0, 0.0, 0.0],
                   cube_pos=[task.goal_position, task.goal_position, task.goal_position, up])
    physics = _physics(state, task)
    a = task.last_action(physics)
    penalty = 2e-4 * (a * a).sum(1)
    expected = np.array([1 / 0.1 + 250, 1 / 0.6, 1 / 0.15 + 250, -1.0 + 1 / 0.15 + 250])
    np.testing.assert_allclose(task.reward(physics), expected - penalty, rtol=1e-9)
    np.testing.assert_array_equal(task.goal_reached(physics), [True, False, True, True])


def test_success_within_0_1_rad_counts_and_draws_a_new_goal(task):
    # World 0 is 0.09 rad from its goal, world 1 0.11 rad; world 2 is 0.05 rad away but
    # violated earlier this episode: only world 0 succeeds, gets a new goal from the env's
    # generator in the same step, and its episode goes on.
    env = TaskEnv(task, 3, seed=0, nthread=1)
    env.backend.reset(np.arange(3), _state(task, [0.39, 0.41, 0.35], [0.3, 0.3, 0.3]))
    env.violation[2] = True
    draw = np.random.default_rng()
    draw.bit_generator.state = env.rng.bit_generator.state
    expected_goal = task.sample_goals(draw, 1)[0]
    step = env.step(_hold(env))
    np.testing.assert_array_equal(step.success, [True, False, False])
    np.testing.assert_array_equal(step.done, [False, False, False])
    np.testing.assert_array_equal(env.episode_successes, [1, 0, 0])
    assert step.reward[0] > 250 > step.reward[1]
    physics = env.backend.physics()
    np.testing.assert_array_equal(task.goal_orientation(physics)[0], expected_goal)
    np.testing.assert_allclose(task.goal_orientation(physics)[1:], yaw_quaternions([0.3, 0.3]))
    np.testing.assert_allclose(step.obs[0, 64:68], expected_goal, atol=1e-7)  # seen at once
    # The new goal is far from the cube: no second success on the next step.
    assert task.rotation_distance(physics)[0] > 0.1
    step = env.step(_hold(env))
    assert not step.success.any() and env.elapsed[0] == 2
    # A reset clears the count.
    env.reset(np.array([True, False, False]))
    assert env.episode_successes[0] == 0


def test_violation_on_a_dropped_cube(task):
    # World 0 tossed off the palm sideways at 2 m/s, its goal its own orientation; world 1
    # at rest. The cube falls past 0.24 m from the goal position: a violation, sticky,
    # never done, and no success though the orientation still matches.
    env = TaskEnv(task, 2, seed=0, nthread=1)
    env.backend.reset(np.arange(2), _state(task, [0.2, 1.0], [0.2, -1.0],
                                           cube_vel=[[0.0, -2.0, 0.5], [0, 0, 0]]))
    violated_at = None
    for t in range(40):
        step = env.step(_hold(env))
        if violated_at is None and step.violation[0]:
            violated_at = t
        assert not step.violation[1] and not step.done.any()
        if violated_at is not None:
            assert step.violation[0] and not step.success[0]
    assert violated_at is not None and 3 <= violated_at <= 15
    physics = env.backend.physics()
    assert task.goal_distance(physics)[0] >= 0.24 and task.cube_position(physics)[0, 2] < 0.1
    # A cube 0.24 m from the goal violates; 0.23 m does not.
    far = _state(task, [0.0, 0.0], [0.0, 0.0], cube_pos=[task.goal_position + [0, 0.24, 0],
                                                          task.goal_position + [0, 0.23, 0]])
    np.testing.assert_array_equal(task.violation(_physics(far, task)), [True, False])


def test_determinism_per_seed(monkeypatch):
    # A wide tolerance (2.5 rad: 80% of goals) makes goals come often, so new-goal draws
    # are in the stream.
    monkeypatch.setattr(ah, "SUCCESS_TOLERANCE", 2.5)
    assert_deterministic_per_seed("allegro_hand", n=4, steps=40)
    rewards = [x for x in random_trajectory("allegro_hand", 4, 0, 40) if x.dtype == np.float64]
    assert sum(int((r > 200).sum()) for r in rewards) > 5  # goal bonuses: new goals drawn


def test_packed_env_draws_each_jobs_goals_from_its_own_generator(task, monkeypatch):
    monkeypatch.setattr(ah, "SUCCESS_TOLERANCE", 2.5)
    packed = PackedTaskEnv(task, 3, seeds=[5, 9], nthread=1)
    alone = [TaskEnv(task, 3, seed=s, nthread=1) for s in (5, 9)]
    rng = np.random.default_rng(0)
    goals = 0
    for _ in range(15):
        u = rng.uniform(-1, 1, (6, 16))
        p = packed.step(u)
        for j, env in enumerate(alone):
            s = env.step(u[3 * j:3 * j + 3])
            np.testing.assert_array_equal(p.obs[3 * j:3 * j + 3], s.obs)
            np.testing.assert_array_equal(p.success[3 * j:3 * j + 3], s.success)
        goals += int(p.success.sum())
    assert goals > 0


# --- the GPU backend, on Warp's CPU device ---------------------------------------------------
@pytest.mark.slow
def test_backends_agree_on_an_open_loop_sequence(task):
    pytest.importorskip("mujoco_warp", reason="the GPU backend needs MuJoCo Warp")
    cpu = TaskEnv(task, 4, seed=3, backend="cpu", nthread=1)
    gpu = TaskEnv(task, 4, seed=3, backend="gpu", device="cpu")
    np.testing.assert_allclose(gpu.observe(), cpu.observe(), atol=1e-5)
    t = np.arange(15)[:, None, None] / 30
    wave = 0.3 * np.sin(2 * np.pi * t + np.arange(16)) * np.ones((1, 4, 1))
    close = np.linspace(0, 1, 15)[:, None, None] * np.ones((1, 4, 16))
    for k, a in enumerate(np.concatenate([wave, close])):
        sc, sg = cpu.step(a), gpu.step(a)
        if k < 15:  # a 1 Hz joint wave, the cube resting on the palm: float32 tolerance,
            # and the resting cube's small velocities to contact-solver tolerance
            np.testing.assert_allclose(sg.obs[:, :55], sc.obs[:, :55], atol=2e-3)
            np.testing.assert_allclose(sg.obs[:, 55:61], sc.obs[:, 55:61], atol=0.02)
            np.testing.assert_allclose(sg.obs[:, 61:], sc.obs[:, 61:], atol=2e-3)
        else:  # the fingers close on the cube: the solvers differ within tolerance
            np.testing.assert_allclose(sg.obs[:, :16], sc.obs[:, :16], atol=0.1)
            np.testing.assert_allclose(sg.obs[:, 48:55], sc.obs[:, 48:55], atol=0.01)
            np.testing.assert_allclose(sg.reward, sc.reward, atol=0.1)
        np.testing.assert_array_equal(sg.violation, sc.violation)
    assert gpu.backend.overflow_steps == {}
    # A new goal reaches the device state too (and so the next observation).
    goal = yaw_quaternions([1.0])
    gpu.backend.set_ctrl(np.array([1]), task.with_goals(gpu.backend.physics().ctrl[[1]], goal))
    sg = gpu.step(np.zeros((4, 16)))
    np.testing.assert_allclose(sg.obs[1, 64:68], goal[0], atol=1e-6)


# --- training, evaluation, the fleet -------------------------------------------------------
def test_ppo_logs_goals_per_episode(tmp_path, monkeypatch):
    import json

    # Tolerances that end episodes (a cube lifted > 3 mm at reset counts as dropped) and
    # bring goals within a few steps, so the log has episodes to count.
    monkeypatch.setattr(ah, "FALL_DISTANCE", 0.003)
    monkeypatch.setattr(ah, "SUCCESS_TOLERANCE", 2.5)

    from tasks.experts.ppo import PPOConfig, ppo_config, train_ppo

    cfg = PPOConfig(total_steps=2 * 16 * 8, n_envs=16, horizon=8, epochs=1, minibatches=2,
                    hidden=[8], critic_hidden=[8], log_every=1, physics_threads=1)
    train_ppo("allegro_hand", cfg, tmp_path / "ah.pt", tmp_path / "log.jsonl")
    record = json.loads((tmp_path / "log.jsonl").read_text().splitlines()[-1])
    assert record["episodes"] > 0  # random actions drop cubes within a few seconds
    assert 0 <= record["success_rate"] <= 1 and record["successes_per_episode"] >= 0
    assert ppo_config("allegro_hand").hidden == [512, 256, 128]


def test_expert_eval_reports_goals_per_episode():
    from workers.expert_eval import format_table, random_policy, run_episodes

    row = run_episodes("allegro_hand", random_policy("allegro_hand", 0), 4, seed=0)
    assert row["violation_rate"] == 1.0  # random actions drop the cube
    assert 0 <= row["successes_per_episode"] and "return_quantiles" in row
    table = format_table("allegro_hand", {"expert": row, "random": row, "pretrained": row,
                                          "success_return": None})
    assert "goals/episode" in table.splitlines()[1] and "each goal reached" in table


@pytest.mark.slow
def test_short_ft_fleet_job_end_to_end(tmp_path, monkeypatch):
    # No trained allegro_hand expert is shipped yet: the supervisor here is a small
    # untrained network (this checks the pipeline, not the expert). A 2.5 rad tolerance makes
    # goals frequent, so the success counts and FT's goal critic see events.
    import json

    import pandas as pd
    import torch

    import tasks.demos as demos
    import tasks.experts.policy as policy
    from tasks.experts.policy import Expert, save_expert
    from workers.fleet import run_job

    monkeypatch.setattr(ah, "SUCCESS_TOLERANCE", 2.5)
    monkeypatch.setattr(policy, "experts_dir", lambda: tmp_path / "experts")
    monkeypatch.setattr(demos, "cache_dir", lambda: tmp_path / "cache")
    torch.manual_seed(0)
    t = AllegroHand()
    save_expert(Expert(88, 16, [16], np.zeros(88), np.ones(88), 5.0, t.action_low,
                       t.action_high, task="allegro_hand"),
                tmp_path / "experts" / "allegro_hand.pt")
    spec = {"task": "allegro_hand", "network": "always", "policy": "ft", "seed": 0,
            "n_robots": 4, "n_humans": 2, "steps": 30, "threads": 1, "progress": False,
            "out_dir": str(tmp_path / "job"),
            "overrides": {"learner": {"hidden": 16, "critic_hidden": 16, "batch": 16,
                                      "pretrain_pairs": 100, "pretrain_steps": 10,
                                      "critic_pretrain_steps": 5}}}
    summary = run_job(spec)
    frame = pd.read_parquet(tmp_path / "job" / "timeseries.parquet")
    assert len(frame) == 30 and summary["job_id"].startswith("allegro_hand-always-ft-s0")
    assert frame["successes"].sum() > 0  # goals counted per step, not per episode
    assert np.isfinite(frame["reward"]).all()
    saved = json.loads((tmp_path / "job" / "summary.json").read_text())
    assert saved["final"] == summary["final"]
    assert saved["learner_config"]["critic_pretrain_steps"] == 5


def test_cli_says_when_a_task_has_no_trained_expert(tmp_path, monkeypatch):
    # `fleetpipe job` refuses before any work; a dry run notes the jobs that cannot run.
    from typer.testing import CliRunner

    import tasks.experts.policy as policy
    from pipeline.cli import app

    monkeypatch.setattr(policy, "experts_dir", lambda: tmp_path / "experts")  # none there

    def cli(*args):
        return CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "250"})

    result = cli("job", "--task", "allegro_hand", "--network", "always", "--policy", "ft",
                 "--out", tmp_path / "job")
    text = " ".join(result.output.split())
    assert result.exit_code == 2 and "Traceback" not in text, result.output
    assert "--task: task 'allegro_hand' has no trained expert" in text
    assert "fleetpipe expert train allegro_hand" in text and not (tmp_path / "job").exists()
    result = cli("sweep", "paper", "--dry-run", "--out", tmp_path / "sweep")
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "note: 105 of 390 jobs cannot run here: task 'allegro_hand' has no trained" in text
    flagged = [line for line in result.output.splitlines()
               if line.startswith("allegro_hand") and "cannot run: no trained expert" in line]
    assert len(flagged) == 105


# --- the shipped expert (once trained: artifacts/experts/allegro_hand.pt) ---------------
def _shipped():
    from tasks.experts import expert_path

    path = expert_path("allegro_hand")
    if not path.exists():
        pytest.skip("no shipped allegro_hand expert yet (fleetpipe expert train allegro_hand)")
    return path


@pytest.mark.slow
def test_shipped_expert_reaches_goals_and_beats_random():
    from tasks.experts import load_expert
    from workers.expert_eval import random_policy

    path = _shipped()
    assert path.stat().st_size < 2_000_000  # small
    expert = load_expert("allegro_hand")

    def run(policy):  # 64 worlds, 10 s: share violated, goals reached per world
        violated, _, env = rollout("allegro_hand", policy, n=64, steps=300)
        return violated, env.episode_successes.mean()

    expert_viol, expert_goals = run(expert)
    random_viol, random_goals = run(random_policy("allegro_hand", 0))
    # 10 s: random actions drop the cube; the expert keeps it and turns it to goals. The
    # expert drops it too, at random: 0.37 of its 600-step episodes (committed report, 100
    # episodes); in 300 steps 32 of 128 worlds (p = 0.25, two seeds, AVX2). Drops are
    # Binomial(64, p): mean 16, sd 3.5, so the bound 32 sits 4.6 sd above (3.3 sd at p =
    # 0.3). Another CPU's kernels give other trajectories, i.e. another draw; 8 worlds and
    # a bound of 2 held on one CPU by luck.
    assert random_viol >= 0.75 and expert_viol <= 0.5, (random_viol, expert_viol)
    assert expert_goals >= 2.0 and expert_goals > 5 * random_goals, (expert_goals, random_goals)


def test_committed_report_matches_the_weights():
    import hashlib
    import json

    path = _shipped()
    report = json.loads(path.with_suffix(".json").read_text())
    assert report["weights_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    rows = report["results"]
    # The bar: several goals per episode (thousands of successes in a 10,000-step
    # fleet run), the pretrained robot policy clearly worse, random almost none.
    assert rows["expert"]["successes_per_episode"] >= 3.0
    assert rows["pretrained"]["successes_per_episode"] <= 0.75 * rows["expert"][
        "successes_per_episode"]
    assert rows["random"]["successes_per_episode"] <= 0.5

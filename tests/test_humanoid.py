"""The humanoid task: model figures, observation, reward, reset, violation and success,
determinism, the two physics backends, the shipped expert and a short fleet job."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from task_checks import assert_deterministic_per_seed, rollout

from tasks import make_task, task_info
from tasks.base import Physics
from tasks.env import TaskEnv
from tasks.experts import expert_path
from tasks.humanoid import Humanoid
from tasks.humanoid_model import HINGES

SHIPPED = expert_path("humanoid")
GEARS = {"abdomen": 67.5, "hip_x": 45, "hip_z": 45, "hip_y": 135, "knee": 90, "ankle": 22.5,
         "shoulder": 67.5, "elbow": 45}


@pytest.fixture(scope="module")
def task() -> Humanoid:
    return Humanoid()


def _physics(task: Humanoid, k: int = 1) -> Physics:
    """k copies of a still, upright humanoid with every joint mid-range (scaled position 0)
    and zero ctrl; sensordata from a forward pass."""
    m = task.model
    data = mujoco.MjData(m)
    data.qpos[task.joint_qpos] = (task.joint_low + task.joint_high) / 2
    mujoco.mj_forward(m, data)
    return Physics(np.tile(data.qpos, (k, 1)), np.zeros((k, m.nv)), np.zeros((k, m.nu)),
                   np.tile(data.sensordata, (k, 1)))


def test_registered_with_the_declared_sizes(task):
    info = task_info("humanoid")
    assert info.module == "tasks.humanoid:Humanoid"
    assert (info.obs_dim, info.act_dim, info.episode_length) == (108, 21, 1000)
    assert (task.obs_dim, task.act_dim, task.episode_length) == (108, 21, 1000)
    assert not task.goal_conditioned


def test_model_figures(task):
    m = task.model
    assert (m.nq, m.nv, m.nu) == (28, 27, 21)
    assert m.opt.timestep == pytest.approx(1 / 120) and task.n_substeps == 2
    # Actuators in joint order, nv_humanoid's gears.
    for i, (name, *_) in enumerate(HINGES):
        assert m.actuator(i).name == name
        assert m.actuator_trnid[i, 0] == m.joint(name).id
        gear = next(g for part, g in GEARS.items() if part in name)
        assert m.actuator_gear[i, 0] == gear, name
    np.testing.assert_array_equal(m.actuator_ctrlrange, [[-1, 1]] * 21)
    np.testing.assert_allclose(np.degrees(m.jnt_range[m.joint("right_knee").id]), [-160, 2])
    assert 38 < m.body_subtreemass[m.body("torso").id] < 44  # capsules at 1000 kg/m^3
    assert m.nsensordata == 12 + 21  # two foot force/torque pairs, 21 joint torques
    assert np.all(m.geom_type[1:] != mujoco.mjtGeom.mjGEOM_PLANE)  # one floor
    # The feet start above the floor: the drop at reset is a few centimetres.
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    assert data.ncon == 0 and 0.03 < min(data.geom_xpos[1:, 2] - m.geom_size[1:, 0]) < 0.08


def test_shapes_and_bounds():
    env = make_task("humanoid", 4, seed=0, nthread=1)
    obs = env.reset(None)
    assert obs.shape == (4, 108) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:, 0], 1.34, atol=1e-6)  # torso height
    np.testing.assert_allclose(obs[:, 10:12], 1.0, atol=1e-6)  # upright, facing the target
    np.testing.assert_array_equal(obs[:, 87:], 0.0)  # no action yet
    actions = np.random.default_rng(0).uniform(-3, 3, (4, 21))
    step = env.step(actions)
    assert step.obs.shape == (4, 108) and step.obs.dtype == np.float32
    for field in (step.reward, step.violation, step.success, step.done):
        assert field.shape == (4,)
    np.testing.assert_allclose(step.obs[:, 87:], actions.clip(-1, 1), atol=1e-7)
    # Actuator torques x 0.01 = gear x ctrl x 0.01.
    gear = env.task.model.actuator_gear[:, 0]
    np.testing.assert_allclose(step.obs[:, 54:75], 0.01 * gear * actions.clip(-1, 1),
                               rtol=1e-5)
    assert np.isfinite(step.obs).all() and np.all(np.abs(step.obs[:, 7:12]) <= math.pi)


def test_reset_distribution(task):
    state = task.sample_reset(np.random.default_rng(0), 20_000)
    joints = state.qpos[:, task.joint_qpos]
    assert np.all(joints >= task.joint_low) and np.all(joints <= task.joint_high)
    assert joints.min() >= -0.2 and joints.max() <= 0.2
    # Joints with 0 well inside their limits: U(-0.2, 0.2).
    free = (task.joint_low < -0.2) & (task.joint_high > 0.2)
    assert free.sum() == 19  # the knees' upper limit is 2 degrees
    assert np.abs(joints[:, free].mean(0)).max() < 0.01
    np.testing.assert_allclose(joints[:, free].std(0), 0.4 / math.sqrt(12), rtol=0.03)
    knee = [i for i, h in enumerate(HINGES) if "knee" in h[0]]
    for i in knee:  # clipped at the limit: P(noise > 2 deg) = (0.2 - 0.0349) / 0.4
        at_limit = np.mean(joints[:, i] == task.joint_high[i])
        assert abs(at_limit - (0.2 - math.radians(2)) / 0.4) < 0.015
    vel = state.qvel[:, task.joint_dof]
    assert vel.min() >= -0.1 and vel.max() <= 0.1 and abs(vel.mean()) < 0.002
    # The torso at rest at 1.34 m, upright, facing +x.
    np.testing.assert_array_equal(state.qpos[:, :7], np.tile([0, 0, 1.34, 1, 0, 0, 0],
                                                             (20_000, 1)))
    np.testing.assert_array_equal(state.qvel[:, :6], 0.0)
    np.testing.assert_array_equal(state.ctrl, 0.0)


def test_observation_frame_quantities_match_mujoco(task):
    m, data = task.model, mujoco.MjData(task.model)
    rng = np.random.default_rng(1)
    for _ in range(5):
        data.qpos[:] = task.sample_reset(rng, 1).qpos[0]
        q = rng.normal(size=4)
        data.qpos[3:7] = q / np.linalg.norm(q)
        data.qpos[:2] = rng.uniform(-5, 5, 2)
        data.qvel[:] = rng.normal(size=m.nv)
        mujoco.mj_forward(m, data)
        obs = task.observation(Physics(data.qpos[None], data.qvel[None], data.ctrl[None],
                                       data.sensordata[None]))[0]
        torso = m.body("torso").id
        velocity = np.zeros(6)  # torso-frame (angular, linear) velocity of the body frame
        mujoco.mj_objectVelocity(m, data, mujoco.mjtObj.mjOBJ_XBODY, torso, velocity, 1)
        np.testing.assert_allclose(obs[1:4], velocity[3:], atol=1e-12)
        np.testing.assert_allclose(obs[4:7], 0.25 * velocity[:3], atol=1e-12)
        rot = data.xmat[torso].reshape(3, 3)  # columns: the torso's axes in the world
        to_target = np.array([1000 - data.qpos[0], -data.qpos[1]])
        to_target /= np.linalg.norm(to_target)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        assert obs[7] == pytest.approx(yaw)
        assert obs[8] == pytest.approx(math.atan2(rot[2, 1], rot[2, 2]))  # roll
        turn = math.atan2(to_target[1], to_target[0]) - yaw
        assert obs[9] == pytest.approx(math.atan2(math.sin(turn), math.cos(turn)))
        assert obs[10] == pytest.approx(rot[2, 2])
        assert obs[11] == pytest.approx(rot[:2, 0] @ to_target)
        np.testing.assert_allclose(obs[33:54], 0.1 * data.qvel[task.joint_dof])
        assert obs[0] == data.qpos[2]


def test_reward_on_hand_built_states(task):
    p = _physics(task, 7)
    qpos, qvel, ctrl = p.qpos, p.qvel, p.ctrl
    qvel[1, 0] = 1.5  # running at 1.5 m/s toward the target
    qpos[2, 3:7] = (math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4))  # facing +y
    ctrl[3] = 0.5  # every motor at half ctrl, joints still: action cost only
    ctrl[4] = 1.0
    qvel[4, task.joint_dof] = 2.0  # energy: |1 x 2 x 0.1| x gear / 135 per joint
    hip = task.joint_qpos[[h[0] for h in HINGES].index("right_hip_y")]
    qpos[5, hip] = task.joint_high[5]  # right hip y at its limit: scaled position 1
    qpos[6, 2] = 0.79  # fallen
    ratio = task.effort_ratio
    expected = [
        2.6,  # alive 2 + upright 0.1 + heading 0.5
        2.6 + 1.5,
        2.1,  # heading projection 0: no heading reward
        2.6 - 0.01 * 21 * 0.25,
        2.6 - 0.01 * 21 - 0.05 * (0.2 * ratio).sum(),
        2.6 - 0.25 * (1 - 0.98) / 0.02 * ratio[5],
        -1.0,
    ]
    np.testing.assert_allclose(task.reward(Physics(qpos, qvel, ctrl, p.sensordata)),
                               expected, rtol=1e-9)


def test_violation_and_success_on_hand_built_states(task):
    p = _physics(task, 3)
    p.qpos[:, 2] = [0.79, 0.81, 1.3]
    np.testing.assert_array_equal(task.violation(p), [True, False, False])
    threshold = task.config["success_return"]
    ret = np.array([threshold + 1, threshold + 1, threshold - 1, threshold + 1])
    timeout = np.array([True, False, True, True])
    violation = np.array([False, False, False, True])
    np.testing.assert_array_equal(task.success(_physics(task, 4), ret, timeout, violation),
                                  [True, False, False, False])
    # Through the env: a world lying on its back violates at once, the other does not.
    env = TaskEnv(task, n=2, seed=0, nthread=1)
    state = env.task.sample_reset(np.random.default_rng(0), 2)
    state.qpos[0, 2] = 0.5
    state.qpos[0, 3:7] = (math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0)
    env.backend.reset(np.arange(2), state)
    step = env.step(np.zeros((2, 21)))
    np.testing.assert_array_equal(step.violation, [True, False])
    assert step.reward[0] == -1.0 and not step.done.any()


def test_determinism_per_seed():
    assert_deterministic_per_seed("humanoid", n=3, steps=40)


def test_contacts_stay_within_the_gpu_buffers(task):
    # Random actions until the robot lies on the floor, and on: the contact and row counts
    # the MuJoCo Warp buffers (task config nconmax / njmax) are sized from.
    m, data = task.model, mujoco.MjData(task.model)
    rng = np.random.default_rng(0)
    ncon = nefc = 0
    for _ in range(4):
        mujoco.mj_resetData(m, data)
        data.qpos[:] = task.sample_reset(rng, 1).qpos[0]
        for _ in range(300):
            data.ctrl[:] = rng.uniform(-1, 1, m.nu)
            mujoco.mj_step(m, data, nstep=2)
            ncon, nefc = max(ncon, data.ncon), max(nefc, data.nefc)
    assert data.qpos[2] < 0.5  # it did fall
    assert 4 <= ncon <= 12 and nefc <= 64
    assert task.config["nconmax"] >= 2 * ncon and task.config["njmax"] >= 2 * nefc


@pytest.fixture(scope="module")
def shipped():
    if not SHIPPED.exists():
        pytest.skip("no shipped humanoid expert")
    from tasks.experts import load_expert

    return load_expert("humanoid")


def test_shipped_expert_loads_and_beats_random(shipped):
    from tasks.experts.policy import read_expert_file
    from workers.expert_eval import random_policy

    blob = read_expert_file(SHIPPED)
    assert blob["obs_dim"] == 108 and blob["act_dim"] == 21 and blob["hidden"] == [256, 128]
    assert SHIPPED.stat().st_size < 400_000

    expert_viol, expert_ret, env = rollout("humanoid", shipped, n=6, steps=150)
    expert_x = env.backend.physics().qpos[:, 0].mean()
    random_viol, random_ret, _ = rollout("humanoid", random_policy("humanoid", 0), n=6,
                                         steps=150)
    # The expert fell in none of its 100 1000-step episodes (committed report): one fall of
    # 6 in 150 steps is allowed, two have a chance below 1e-3 even at the report's 95%
    # upper bound. Random actions topple every world within 50 steps (64 measured, AVX2:
    # the last at step 48), so all 6 by step 150 is no luck.
    assert expert_viol <= 1 / 6 and random_viol == 1, (expert_viol, random_viol)
    assert expert_ret > 5 * random_ret
    assert expert_x > 3.0  # 2.5 s: it ran toward the target


def test_short_fleet_job_end_to_end(shipped, tmp_path):
    import json

    from workers.fleet import run_job

    spec = {"task": "humanoid", "network": "always", "policy": "asa", "seed": 0,
            "n_robots": 8, "n_humans": 2, "steps": 60, "threads": 1, "progress": False,
            "out_dir": str(tmp_path),
            "overrides": {"learner": {"hidden": 32, "critic_hidden": 32, "batch": 32,
                                      "pretrain_steps": 20, "critic_pretrain_steps": 20}}}
    summary = run_job(spec)
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["final"] == summary["final"] and saved["spec"]["task"] == "humanoid"
    import pandas as pd

    frame = pd.read_parquet(tmp_path / "timeseries.parquet")
    assert len(frame) == 60 and frame["cum_human_effort"].iat[-1] > 0


def test_backends_agree_on_an_open_loop_sequence(task):
    pytest.importorskip("mujoco_warp", reason="MuJoCo Warp not installed")
    cpu = TaskEnv(task, 4, seed=3, backend="cpu", nthread=1)
    warp = TaskEnv(task, 4, seed=3, backend="gpu", device="cpu")
    u = np.random.default_rng(0).uniform(-1, 1, (30, 4, 21))
    for k in range(30):
        a, b = cpu.step(u[k]), warp.step(u[k])
        if k < 5:  # in the air: float32 tolerance
            np.testing.assert_allclose(b.obs, a.obs, atol=1e-4)
        else:  # feet on the floor: the solvers differ within tolerance
            np.testing.assert_allclose(b.obs[:, :12], a.obs[:, :12], atol=0.05)
            np.testing.assert_allclose(warp.backend.physics().qpos,
                                       cpu.backend.physics().qpos, atol=0.05)
    assert warp.backend.overflow_steps == {}


def test_gpu_buffer_overflow_is_reported(task):
    pytest.importorskip("mujoco_warp", reason="MuJoCo Warp not installed")
    from tasks.backend_gpu import PhysicsOverflowWarning

    small = Humanoid({"njmax": 8})
    env = TaskEnv(small, 2, seed=0, backend="gpu", device="cpu")
    with pytest.warns(PhysicsOverflowWarning, match="nefc overflow"):
        for _ in range(12):  # the feet land after about 6 steps: 4 rows per contact
            env.step(np.zeros((2, 21)))
    assert env.backend.overflow_steps["nefc"] > 0

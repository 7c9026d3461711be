"""The anymal task: ANYmal C's model, the velocity-tracking logic, its expert, its fleet job."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from task_checks import assert_deterministic_per_seed, rollout

from tasks import make_task, task_info
from tasks.anymal import (
    BASE_MASS,
    FOOT_OFFSET,
    HAA_OFFSET,
    HFE_OFFSET,
    KFE_OFFSET,
    LEGS,
    Anymal,
    default_pose,
    quat_rotate_inverse,
)
from tasks.base import Physics, ResetState
from tasks.env import TaskEnv
from tasks.experts import expert_path, load_expert
from workers.expert_eval import random_policy

SHIPPED = expert_path("anymal")


@pytest.fixture(scope="module")
def task() -> Anymal:
    return Anymal()


def _standing_state(task: Anymal, k: int, command=(0.0, 0.0, 0.0), height=0.56,
                    quat=(1.0, 0.0, 0.0, 0.0)) -> ResetState:
    """k worlds in the default pose at `height`, at rest, holding the default targets."""
    qpos = np.tile(task.qpos0, (k, 1))
    qpos[:, 2], qpos[:, 3:7], qpos[:, 7:19] = height, quat, task.default_pose
    ctrl = np.concatenate([np.tile(task.default_pose, (k, 1)), np.tile(command, (k, 1))], 1)
    return ResetState(qpos, np.zeros((k, task.model.nv)), ctrl)


def _physics(task: Anymal, k: int = 1, **fields) -> Physics:
    """A hand-built batch of k states (default pose, upright, at rest) with `fields` set."""
    state = _standing_state(task, k)
    p = Physics(state.qpos, state.qvel, state.ctrl, np.zeros((k, task.model.nsensordata)))
    for name, (cols, value) in fields.items():
        getattr(p, name)[:, cols] = value
    return p


# --- model -------------------------------------------------------------------------------
def test_registered_with_its_declared_sizes(task):
    info = task_info("anymal")
    assert info.module == "tasks.anymal:Anymal"
    assert (task.obs_dim, task.act_dim, task.episode_length) == (info.obs_dim, info.act_dim,
                                                                 info.episode_length)
    assert task.n_substeps == 2 and task.control_dt == 0.02  # 50 Hz in 2 substeps


def test_model_carries_anymal_c_figures(task):
    m = task.model
    np.testing.assert_allclose(m.body_subtreemass[m.body("base").id], 52.13, atol=1e-9)
    assert m.body("base").mass[0] == BASE_MASS
    np.testing.assert_allclose([m.body(f"LF_{b}").mass[0] for b in ("hip", "thigh", "shank")],
                               [2.781, 3.071, 0.588])
    for leg in LEGS:
        sx = 1 if leg[1] == "F" else -1
        sy = 1 if leg[0] == "L" else -1
        mirror = np.array([sx, sy, 1.0])
        np.testing.assert_allclose(m.body(f"{leg}_hip").pos, mirror * HAA_OFFSET)
        np.testing.assert_allclose(m.body(f"{leg}_thigh").pos, mirror * HFE_OFFSET)
        np.testing.assert_allclose(m.body(f"{leg}_shank").pos, mirror * KFE_OFFSET)
        foot = m.geom(f"{leg}_foot")
        np.testing.assert_allclose(foot.pos, mirror * FOOT_OFFSET)
        assert foot.size[0] == 0.03
        haa = m.joint(f"{leg}_HAA")
        np.testing.assert_allclose(haa.range, [-0.72, 0.49] if sy > 0 else [-0.49, 0.72])
        np.testing.assert_allclose(haa.axis, [1, 0, 0])
        np.testing.assert_allclose(m.joint(f"{leg}_HFE").axis, [0, 1, 0])
        np.testing.assert_allclose(m.joint(f"{leg}_KFE").axis, [0, 1, 0])
    np.testing.assert_allclose(2 * m.geom("base").size, [0.58, 0.14, 0.18])
    # Joint actuators: position servos kp 85, kv 2, +-80 N m; three inert command slots.
    np.testing.assert_allclose(m.actuator_gainprm[:12, 0], 85.0)
    np.testing.assert_allclose(m.actuator_biasprm[:12, :3], [[0, -85.0, -2.0]] * 12)
    np.testing.assert_allclose(m.actuator_forcerange[:12], [[-80, 80]] * 12)
    np.testing.assert_array_equal(m.actuator_gainprm[12:], 0.0)
    np.testing.assert_array_equal(m.actuator_gear[12:], 0.0)
    # Default pose: HAA +-0.03 (outward), HFE +-0.4 (front/hind), KFE -+0.8.
    np.testing.assert_allclose(default_pose()[:6], [0.03, 0.4, -0.8, 0.03, -0.4, 0.8])
    np.testing.assert_allclose(default_pose()[6:], [-0.03, 0.4, -0.8, -0.03, -0.4, 0.8])
    # At zero joint angles the foot sits at the sum of the published offsets.
    data = mujoco.MjData(m)
    data.qpos[2] = 1.0
    mujoco.mj_kinematics(m, data)
    np.testing.assert_allclose(data.geom("LF_foot").xpos - data.body("base").xpos,
                               np.sum([HAA_OFFSET, HFE_OFFSET, KFE_OFFSET, FOOT_OFFSET], 0),
                               atol=1e-12)


def test_only_feet_base_and_thighs_touch_only_the_floor(task):
    m = task.model
    floor = m.geom("floor").id
    collides = {g for g in range(m.ngeom) if g != floor and (
        (m.geom_contype[g] & m.geom_conaffinity[floor])
        or (m.geom_contype[floor] & m.geom_conaffinity[g]))}
    names = {m.geom(g).name for g in collides}
    assert names == {"base"} | {f"{leg}_{p}" for leg in LEGS for p in ("foot", "thigh")}
    for a in collides:  # no self-collision
        for b in collides:
            assert not (m.geom_contype[a] & m.geom_conaffinity[b])
    # The buffers the GPU backend allocates hold the worst case: every collider touching.
    worst = 4 + 4 + 4 * 2  # feet (sphere-plane 1), base (box-plane 4), thighs (capsule 2)
    assert m.nconmax >= worst and m.njmax >= 4 * worst + 4


def test_stands_in_the_default_pose(task):
    # With the default targets the robot settles and stays up for 5 s: no violation, the
    # base sinks by the creep the docstring names (soft contacts), not more.
    env = TaskEnv(task, n=2, seed=0, nthread=1)
    env.backend.reset(np.arange(2), _standing_state(task, 2))
    heights = []
    for _ in range(250):
        step = env.step(np.zeros((2, 12)))
        assert not step.violation.any()
        heights.append(env.backend.physics().qpos[:, 2].copy())
    heights = np.array(heights)
    assert 0.48 < heights[-1].min() and heights[-1].max() < 0.56
    assert (heights[50] - heights[-1]).max() < 0.03  # < 3 cm creep over the last 4 s


# --- task logic --------------------------------------------------------------------------
def test_shapes_targets_and_last_action():
    env = make_task("anymal", 6, seed=0, nthread=1)
    obs = env.reset(None)
    assert obs.shape == (6, 48) and obs.dtype == np.float32
    command = env.task.command(env.backend.physics()).copy()
    action = np.linspace(-1.5, 1.5, 72).reshape(6, 12)  # partly outside the box
    step = env.step(action)
    assert step.obs.shape == (6, 48) and step.obs.dtype == np.float32
    for field in (step.reward, step.violation, step.success, step.done):
        assert field.shape == (6,)
    clipped = action.clip(-1, 1)
    ctrl = env.backend.physics().ctrl
    np.testing.assert_allclose(ctrl[:, :12], default_pose() + 0.5 * clipped)
    np.testing.assert_array_equal(ctrl[:, 12:], command)  # the command rides along
    np.testing.assert_allclose(step.obs[:, 36:48], clipped, atol=1e-6)  # last action
    np.testing.assert_allclose(step.obs[:, 9:12], command * (2, 2, 0.25), rtol=1e-6)
    assert np.all(step.reward >= 0) and np.all(step.reward <= 0.03 + 1e-12)


def test_reset_distribution(task):
    state = task.sample_reset(np.random.default_rng(0), 20_000)
    command = state.ctrl[:, 12:]
    for i, bound in enumerate((2.0, 1.0, 1.0)):
        assert command[:, i].min() >= -bound and command[:, i].max() <= bound
        assert command[:, i].min() < -0.99 * bound and command[:, i].max() > 0.99 * bound
        assert abs(command[:, i].mean()) < 0.02 * bound
        assert abs(command[:, i].std() - bound / np.sqrt(3)) < 0.01 * bound
    scale = state.qpos[:, 7:19] / default_pose()
    assert scale.min() >= 0.5 and scale.max() <= 1.5 and abs(scale.mean() - 1) < 0.01
    assert np.abs(state.qvel[:, 6:]).max() <= 0.1 and np.abs(state.qvel[:, 6:]).max() > 0.099
    np.testing.assert_array_equal(state.qvel[:, :6], 0.0)
    np.testing.assert_array_equal(state.qpos[:, :7], [[0, 0, 0.62, 1, 0, 0, 0]] * 20_000)
    np.testing.assert_array_equal(state.ctrl[:, :12], np.tile(default_pose(), (20_000, 1)))
    # Through the env: a fresh episode observes the drawn command and upright gravity.
    env = TaskEnv(task, n=300, seed=4, nthread=1)
    obs = env.reset(None)
    cmd = obs[:, 9:12] / np.array([2, 2, 0.25], dtype=np.float32)
    assert np.abs(cmd).max(0).round(1).tolist() == [2.0, 1.0, 1.0]
    np.testing.assert_allclose(obs[:, 6:9], np.tile([0, 0, -1], (300, 1)), atol=1e-6)
    np.testing.assert_array_equal(obs[:, 36:48], 0.0)  # no last action yet


def test_observation_is_in_the_base_frame(task):
    # Base yawed +90 degrees, moving at 1 m/s along world x, turning at 0.4 rad/s about
    # its own z: in the base frame the velocity points along -y.
    yaw = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    p = _physics(task, qpos=(slice(3, 7), yaw), qvel=(slice(0, 6), [1, 0, 0, 0, 0, 0.4]))
    obs = task.observation(p)[0]
    np.testing.assert_allclose(obs[0:3], [0, -2, 0], atol=1e-12)  # x 2
    np.testing.assert_allclose(obs[3:6], [0, 0, 0.1], atol=1e-12)  # x 0.25
    np.testing.assert_allclose(obs[6:9], [0, 0, -1], atol=1e-12)
    np.testing.assert_array_equal(obs[12:24], 0.0)  # default pose
    # Rolled 90 degrees about x: gravity points along the base's -y.
    roll = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0])
    p = _physics(task, qpos=(slice(3, 7), roll))
    np.testing.assert_allclose(task.observation(p)[0, 6:9], [0, -1, 0], atol=1e-12)
    # quat_rotate_inverse agrees with MuJoCo's own quaternion rotation.
    rng = np.random.default_rng(0)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = rng.normal(size=(20, 3))
    expected = np.empty((20, 3))
    for i in range(20):
        inverse = np.empty(4)
        mujoco.mju_negQuat(inverse, q[i])
        mujoco.mju_rotVecQuat(expected[i], v[i], inverse)
    np.testing.assert_allclose(quat_rotate_inverse(q, v), expected, atol=1e-12)


def test_reward_on_hand_built_states(task):
    ctrl_cmd = slice(12, 15)
    # Tracking exactly, no torque: (1 + 0.5) x dt.
    p = _physics(task, ctrl=(ctrl_cmd, [1.0, 0.5, 0.2]), qvel=(slice(0, 6), [1, .5, 0, 0, 0, .2]))
    np.testing.assert_allclose(task.reward(p), [0.03], rtol=1e-12)
    # Off by (0.5, 0) m/s and 0.5 rad/s; 10 N m on every joint.
    p = _physics(task, ctrl=(ctrl_cmd, [1.0, 0.0, 0.0]), qvel=(slice(0, 6), [.5, 0, 0, 0, 0, .5]),
                 sensordata=(task.torque_index, 10.0))
    expected = 0.02 * (np.exp(-1.0) + 0.5 * np.exp(-1.0) - 2.5e-5 * 12 * 100)
    np.testing.assert_allclose(task.reward(p), [expected], rtol=1e-12)
    # Torques at the limit outweigh the tracking terms: clipped to 0.
    p = _physics(task, sensordata=(task.torque_index, 80.0))
    np.testing.assert_array_equal(task.reward(p), [0.0])


def test_violation_on_contact_forces(task):
    for k in range(5):  # base, then each thigh
        p = _physics(task, sensordata=(task.contact_index[k], 1.5))
        assert task.violation(p)[0]
    p = _physics(task, sensordata=(task.contact_index, 0.9))  # all below 1 N
    assert not task.violation(p)[0]


def test_violation_on_a_hand_built_base_contact(task):
    # World 0 lies upside down on its base; world 1 stands: only world 0 violates, and it
    # stays violating (sticky) until the env resets it.
    env = TaskEnv(task, n=2, seed=0, nthread=1)
    env.backend.reset(np.arange(2), _standing_state(task, 2))
    flipped = _standing_state(task, 1, height=0.085, quat=(0.0, 1.0, 0.0, 0.0))
    env.backend.reset(np.array([0]), flipped)
    step = env.step(np.zeros((2, 12)))
    assert task.contact_forces(env.backend.physics())[0, 0] > 1.0
    np.testing.assert_array_equal(step.violation, [True, False])
    assert not step.done.any()
    env.reset(np.array([True, False]))
    assert not env.step(np.zeros((2, 12))).violation[0]


def test_success_on_a_hand_built_episode(task):
    threshold = task.config["success_return"]
    env = TaskEnv(task, n=4, seed=0, nthread=1)
    env.backend.reset(np.arange(4), _standing_state(task, 4))
    for _ in range(10):  # settle
        env.step(np.zeros((4, 12)))
    # The last step of an episode: returns above, below, above the threshold; world 3 is
    # mid-episode.
    env.elapsed[:] = [task.episode_length - 1] * 3 + [100]
    env.episode_return[:] = [threshold + 1, threshold - 1, threshold + 1, threshold + 1]
    env.violation[2] = True  # world 2 violated earlier in the episode
    step = env.step(np.zeros((4, 12)))
    np.testing.assert_array_equal(step.success, [True, False, False, False])
    np.testing.assert_array_equal(step.done, [True, True, False, False])


def test_determinism_per_seed():
    assert_deterministic_per_seed("anymal", n=4, steps=60)


# --- the GPU backend, on Warp's CPU device ---------------------------------------------------
def test_backends_agree_on_an_open_loop_sequence(task):
    pytest.importorskip("mujoco_warp", reason="the GPU backend needs MuJoCo Warp")
    cpu = TaskEnv(task, 4, seed=3, backend="cpu", nthread=1)
    gpu = TaskEnv(task, 4, seed=3, backend="gpu", device="cpu")
    assert (task.config["nconmax"], task.config["njmax"]) == (task.model.nconmax, task.model.njmax)
    np.testing.assert_allclose(gpu.observe(), cpu.observe(), atol=1e-5)
    t = np.arange(30)[:, None, None] * 0.02
    actions = 0.3 * np.sin(2 * np.pi * 1.5 * t + np.arange(12)) * np.ones((1, 4, 1))
    for a in actions:  # the drop from 0.62 m, landing, then a 1.5 Hz joint wave
        sc, sg = cpu.step(a), gpu.step(a)
    # float32 and another solver: close, not equal.
    np.testing.assert_allclose(gpu.backend.physics().qpos, cpu.backend.physics().qpos,
                               atol=5e-3)
    np.testing.assert_allclose(sg.obs, sc.obs, atol=0.05)
    np.testing.assert_allclose(sg.reward, sc.reward, atol=1e-3)
    np.testing.assert_array_equal(sg.violation, sc.violation)
    assert gpu.backend.overflow_steps == {}


def test_gpu_backend_reports_contact_overflow():
    pytest.importorskip("mujoco_warp", reason="the GPU backend needs MuJoCo Warp")
    small = Anymal({"nconmax": 1})  # 4 feet on the ground need 4 per world
    env = TaskEnv(small, 2, seed=0, backend="gpu", device="cpu")
    with pytest.warns(RuntimeWarning, match="overflow"):
        for _ in range(20):
            env.step(np.zeros((2, 12)))
    assert sum(env.backend.overflow_steps.values()) > 0


# --- the expert ----------------------------------------------------------------------------
@pytest.mark.skipif(not SHIPPED.exists(), reason="no shipped expert yet")
def test_shipped_expert_walks_and_beats_random():
    expert = load_expert("anymal")
    assert expert.obs_dim == 48 and expert.act_dim == 12
    assert SHIPPED.stat().st_size < 300_000  # small

    expert_viol, expert_ret, _ = rollout("anymal", expert, n=8, steps=250)
    random_viol, random_ret, _ = rollout("anymal", random_policy("anymal", 0), n=64, steps=250)
    # 5 s: random actions topple about half of the robots (18 of 32 measured, AVX2), so
    # of 64 Binomial(64, 0.5): mean 32, sd 4, the bound 16 is 4 sd below. The expert falls
    # in 0.01 of its 2500-step episodes (committed report): in 250 steps two of 8 falling
    # has a chance near 1e-4. The expert earns most of the 7.5 available, random a sliver.
    assert expert_viol <= 1 / 8 and random_viol >= 0.25, (expert_viol, random_viol)
    assert expert_ret > 5.0 and expert_ret > 5 * random_ret, (expert_ret, random_ret)


@pytest.mark.skipif(not SHIPPED.exists(), reason="no shipped expert yet")
def test_committed_report_matches_the_weights():
    import hashlib

    report = json.loads(SHIPPED.with_suffix(".json").read_text())
    assert report["weights_sha256"] == hashlib.sha256(SHIPPED.read_bytes()).hexdigest()
    rows = report["results"]
    assert rows["success_return"] == Anymal.default_config()["success_return"]
    assert rows["expert"]["success_rate"] >= 0.8 and rows["expert"]["violation_rate"] <= 0.1
    assert rows["expert"]["success_rate"] - rows["pretrained"]["success_rate"] >= 0.3


@pytest.mark.slow
@pytest.mark.skipif(not SHIPPED.exists(), reason="no shipped expert yet")
def test_short_fleet_job_end_to_end(tmp_path):
    import pandas as pd

    from workers.fleet import run_job

    spec = {"task": "anymal", "network": "always", "policy": "asa", "seed": 0,
            "n_robots": 8, "n_humans": 2, "steps": 40, "threads": 1, "progress": False,
            "out_dir": str(tmp_path / "job"),
            "overrides": {"learner": {"hidden": 32, "critic_hidden": 32, "batch": 32,
                                      "pretrain_steps": 20, "critic_pretrain_steps": 5}}}
    summary = run_job(spec)
    frame = pd.read_parquet(tmp_path / "job" / "timeseries.parquet")
    assert len(frame) == 40 and summary["job_id"].startswith("anymal-always-asa-s0")
    assert frame["cum_human_effort"].iat[-1] > 0  # the humans took robots over
    assert np.isfinite(frame["reward"]).all() and (frame["reward"] >= 0).all()

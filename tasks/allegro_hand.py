"""allegro_hand: a 16-joint four-finger hand turns a cube in its palm to goal orientations.

Port of Isaac Gym's AllegroHand task (rules.md#task-allegro-hand); model in `allegro_hand_model.py`
(palm up, palm normal +z, fingers along +x). Units: metres, radians, seconds.

Goals (the RotateZ variant): Isaac Gym draws goal orientations uniformly over all
rotations; here every goal is a rotation about the palm normal, yaw ~ U(-pi, pi), and the
cube starts at a uniform random yaw too. It is the recognised easier variant of the task
(Gymnasium-Robotics' HandManipulateBlockRotateZ, MuJoCo Playground's LeapCubeRotateZAxis),
chosen because the expert must be trainable with our compute; success is still measured
on the full orientation, so a tilted cube does not count. The goal position is fixed: the
cube's centre resting flat on the palm (`allegro_hand_model.cube_rest_position`).

Observation (88), Isaac Gym's "full_state" in its order:
  0:16   joint positions scaled from their limits to [-1, 1]
  16:32  joint velocities x 0.2 (rad/s)
  32:48  joint drive forces x 10 (N m; the drives saturate at 0.5)
  48:55  cube position (m, world) and orientation (w, x, y, z: MuJoCo's order)
  55:58  cube linear velocity (m/s, world)
  58:61  cube angular velocity x 0.2 (rad/s, world; MuJoCo's free joint gives it in the
         cube's frame and it is rotated here)
  61:68  goal position and orientation
  68:72  q_cube * conj(q_goal): the cube's rotation relative to the goal
  72:88  last action
Action (16) in [-1, 1]: absolute joint targets (Isaac Gym's default, useRelativeControl
False, no moving average): target = low + (a + 1) / 2 * (high - low) over each joint's
range, driven by position actuators (kp 3 N m/rad, damping 0.1 N m s/rad, +-0.5 N m).
Control at 30 Hz: 4 physics substeps of 1/120 s (`default_config` says why).
Reward per step (Isaac Gym's): -10 |cube - goal position| + 1 / (rotation distance + 0.1)
- 2e-4 sum a^2, + 250 when the goal is reached (and the cube is not dropped: no bonus for
a cube on the floor that happens to match); rotation distance = 2 asin(min(1,
|xyz of q_cube * conj(q_goal)|)) (rad, in [0, pi]).
Success (per goal, not per episode): each step the rotation distance is <= 0.1 rad without
a violation counts one success, and a new goal is drawn at once from the env's generator
(the step's observation shows the new goal); the episode goes on. Violation: the cube 0.24
m or more from the goal position (dropped). Episode 600 steps (20 s).

Where the per-world state lives: the task functions see only (qpos, qvel, ctrl,
sensordata), so the goal orientation rides in four inert actuators' ctrl (no force; ctrl
columns 16-19), written at reset and at every new goal and carried by both backends like
any control. The last action is read back from the joint targets (ctrl columns 0-15).
"""

from __future__ import annotations

from typing import Any, ClassVar

import mujoco
import numpy as np

from tasks import allegro_hand_model as hm
from tasks.base import Physics, ResetState, Task
from tasks.quaternions import array_namespace as _xp
from tasks.quaternions import cat, quat_conjugate, quat_mul, quat_rotate

JOINT_VELOCITY_SCALE = 0.2
FORCE_SCALE = 10.0
ANGULAR_VELOCITY_SCALE = 0.2
DISTANCE_WEIGHT = 10.0
ROTATION_EPS = 0.1
ACTION_PENALTY = 2e-4
GOAL_BONUS = 250.0
SUCCESS_TOLERANCE = 0.1  # rad
FALL_DISTANCE = 0.24  # m from the goal position
N_JOINTS, N_GOAL = hm.N_JOINTS, 4


def yaw_quaternions(yaw: np.ndarray) -> np.ndarray:
    """(k, 4) rotations by `yaw` (k,) rad about the palm normal (+z)."""
    half = 0.5 * np.asarray(yaw, dtype=np.float64)
    zero = np.zeros_like(half)
    return np.stack([np.cos(half), zero, zero, np.sin(half)], axis=1)


def rotation_distance(q_cube: Any, q_goal: Any) -> Any:
    """(N,) angle (rad, [0, pi]) of the rotation from the goal to the cube orientation."""
    diff = quat_mul(q_cube, quat_conjugate(q_goal))
    norm = ((diff[:, 1:4] ** 2).sum(1)) ** 0.5
    return 2.0 * _xp(norm).arcsin(norm.clip(max=1.0))


class AllegroHand(Task):
    name = "allegro_hand"
    obs_dim = 88
    act_dim = 16
    episode_length = 600
    goal_conditioned = True  # rules.md#paper-grid: FT runs on it
    success_ends_episode: ClassVar[bool] = False  # each goal reached draws a new one
    control_dt = 1 / 30

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {
            # Physics: 30 Hz control in 4 substeps of 1/120 s (Isaac Gym's 1/60 s in 2
            # PhysX substeps, x 2 control repeats). Measured (2026-12-16, 6 episodes of
            # uniform random actions, targets jumping across the joint ranges every step,
            # fingers hitting the cube at up to 29 rad/s; penetration per control step
            # while the cube is held): 1/60 s in 2 substeps: median 1.3 mm, 99th
            # percentile 17 mm, worst 28 mm; 1/120 s in 4: 0.2, 8.8, 10.5 mm; 1/240 s in
            # 8: 0.4, 9.5, 14 mm at 2.2 x the cost of 1/120 s. No solver warnings, joint
            # speeds below 30 rad/s in all three.
            "timestep": 1 / 120,
            "iterations": 10,
            "ls_iterations": 10,
            "solver": "Newton",
            "integrator": "implicitfast",
            "impratio": 1.0,
            "friction": 1.0,  # sliding friction of every contact (Isaac Gym's default)
            "kp": 3.0,
            "kv": 0.1,
            "force_limit": 0.5,
            "armature": 0.001,
            "joint_friction": 0.01,
            # Constraint buffers per world, for the GPU backend (MuJoCo Warp). Over the
            # random-action episodes above MuJoCo C needed at most 15 contacts and 76 rows
            # (16 joint-friction rows, joint limits, 4 pyramid rows per contact); the
            # buffers hold about twice that (tests/test_allegro_hand.py checks), and an
            # overflow warns.
            "nconmax": 32,
            "njmax": 160,
            # Reset (Isaac Gym's noise): joints at the default pose (0, clipped into the
            # limits) + 0.2 x U(low - default, high - default), at rest, targets there; cube
            # at rest over the palm, x and y +-0.01 m, lifted U(0, 0.01) m (never inside
            # the palm), uniform yaw; goal yaw uniform.
            "joint_noise": 0.2,
            "cube_position_noise": 0.01,
        }

    def build_model(self) -> mujoco.MjModel:
        c = self.config
        model = hm.build_allegro_hand(
            timestep=c["timestep"], iterations=c["iterations"],
            ls_iterations=c["ls_iterations"], solver=c["solver"], integrator=c["integrator"],
            impratio=c["impratio"], friction=c["friction"], kp=c["kp"], kv=c["kv"],
            force_limit=c["force_limit"], armature=c["armature"],
            joint_friction=c["joint_friction"], nconmax=c["nconmax"], njmax=c["njmax"],
            n_goal_slots=N_GOAL)
        self._bind(model)
        return model

    def _bind(self, model: mujoco.MjModel) -> None:
        """Addresses of the quantities the task functions read."""
        names = hm.joint_names()
        self.joint_qpos = np.array([model.jnt_qposadr[model.joint(n).id] for n in names])
        self.joint_dof = np.array([model.jnt_dofadr[model.joint(n).id] for n in names])
        cube = model.joint("cube").id
        self.cube_qpos = int(model.jnt_qposadr[cube])
        self.cube_dof = int(model.jnt_dofadr[cube])
        self.joint_low = model.jnt_range[[model.joint(n).id for n in names], 0].copy()
        self.joint_high = model.jnt_range[[model.joint(n).id for n in names], 1].copy()
        self.force_index = np.array([model.sensor(f"{n}_force").adr[0] for n in names])
        self.default_pose = np.zeros(N_JOINTS).clip(self.joint_low, self.joint_high)
        self.goal_position = hm.cube_rest_position()
        self.qpos0 = model.qpos0.copy()

    # --- batched task functions ------------------------------------------------------------
    def sample_goals(self, rng: np.random.Generator, k: int) -> np.ndarray:
        """(k, 4) goal orientations: uniform yaw about the palm normal."""
        return yaw_quaternions(rng.uniform(-np.pi, np.pi, size=k))

    def with_goals(self, ctrl: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """ctrl rows (k, nu) with the goal slots set to `goals` (k, 4)."""
        ctrl = np.array(ctrl, dtype=np.float64, copy=True)
        ctrl[:, N_JOINTS:N_JOINTS + N_GOAL] = goals
        return ctrl

    def sample_reset(self, rng: np.random.Generator, k: int) -> ResetState:
        c = self.config
        low, high, pose = self.joint_low, self.joint_high, self.default_pose
        delta = rng.uniform(low - pose, high - pose, size=(k, N_JOINTS))
        joints = pose + c["joint_noise"] * delta
        noise = c["cube_position_noise"]
        cube = np.tile(self.goal_position, (k, 1))
        cube[:, 0:2] += rng.uniform(-noise, noise, size=(k, 2))
        cube[:, 2] += rng.uniform(0.0, noise, size=k)
        yaw = rng.uniform(-np.pi, np.pi, size=k)
        goals = self.sample_goals(rng, k)

        qpos = np.tile(self.qpos0, (k, 1))
        qpos[:, self.joint_qpos] = joints
        b = self.cube_qpos
        qpos[:, b:b + 3] = cube
        qpos[:, b + 3:b + 7] = yaw_quaternions(yaw)
        qvel = np.zeros((k, self.model.nv))
        ctrl = np.zeros((k, self.model.nu))
        ctrl[:, :N_JOINTS] = joints
        return ResetState(qpos, qvel, self.with_goals(ctrl, goals))

    def ctrl_from_action(self, action: Any, ctrl: Any) -> Any:
        low, high = self.joint_low, self.joint_high
        target = low + (action + 1.0) * (0.5 * (high - low))
        return cat([target, ctrl[:, N_JOINTS:]])

    # Named views of the state (N rows).
    def last_action(self, physics: Physics) -> Any:
        low, high = self.joint_low, self.joint_high
        return (2.0 * physics.ctrl[:, :N_JOINTS] - (high + low)) / (high - low)

    def goal_orientation(self, physics: Physics) -> Any:
        return physics.ctrl[:, N_JOINTS:N_JOINTS + N_GOAL]

    def cube_position(self, physics: Physics) -> Any:
        return physics.qpos[:, self.cube_qpos:self.cube_qpos + 3]

    def cube_orientation(self, physics: Physics) -> Any:
        return physics.qpos[:, self.cube_qpos + 3:self.cube_qpos + 7]

    def goal_distance(self, physics: Physics) -> Any:
        """(N,) distance of the cube's centre from the goal position, m."""
        d = self.cube_position(physics) - self.goal_position
        return ((d * d).sum(1)) ** 0.5

    def rotation_distance(self, physics: Physics) -> Any:
        return rotation_distance(self.cube_orientation(physics), self.goal_orientation(physics))

    def observation(self, physics: Physics) -> Any:
        lo, hi = self.joint_low, self.joint_high
        q_cube, q_goal = self.cube_orientation(physics), self.goal_orientation(physics)
        v = self.cube_dof
        goal_position = physics.qpos[:, 0:3] * 0.0 + self.goal_position
        return cat([
            (2.0 * physics.qpos[:, self.joint_qpos] - (hi + lo)) / (hi - lo),
            physics.qvel[:, self.joint_dof] * JOINT_VELOCITY_SCALE,
            physics.sensordata[:, self.force_index] * FORCE_SCALE,
            self.cube_position(physics), q_cube,
            physics.qvel[:, v:v + 3],
            quat_rotate(q_cube, physics.qvel[:, v + 3:v + 6]) * ANGULAR_VELOCITY_SCALE,
            goal_position, q_goal,
            quat_mul(q_cube, quat_conjugate(q_goal)),
            self.last_action(physics),
        ])

    def goal_reached(self, physics: Physics) -> Any:
        """(N,) bool: the cube is within the success tolerance of the goal orientation and
        not dropped."""
        return ((self.rotation_distance(physics) <= SUCCESS_TOLERANCE)
                & (self.goal_distance(physics) < FALL_DISTANCE))

    def reward(self, physics: Physics) -> Any:
        a = self.last_action(physics)
        r = (-DISTANCE_WEIGHT * self.goal_distance(physics)
             + 1.0 / (self.rotation_distance(physics) + ROTATION_EPS)
             - ACTION_PENALTY * (a * a).sum(1))
        return r + GOAL_BONUS * self.goal_reached(physics)

    def violation(self, physics: Physics) -> Any:
        return self.goal_distance(physics) >= FALL_DISTANCE

    def success_rule(self) -> str:
        return (f"each goal reached (rotation within {SUCCESS_TOLERANCE} rad, "
                "no violation) is a success and draws a new goal; the episode goes on")

    def success(self, physics: Physics, episode_return: Any, timeout: Any,
                violation: Any) -> Any:
        """Each goal reached is a success event (the env then draws a new goal); never in
        a world that violated this episode."""
        return self.goal_reached(physics) & ~violation

"""humanoid: the 21-actuator humanoid runs toward a target 1000 m away along +x.

Port of Isaac Gym's Humanoid (rules.md#task-humanoid); model in `humanoid_model.py`. Control at
60 Hz: two physics substeps of 1/120 s per step (one 1/60 s step is unstable under random
actions). Action (21) in [-1, 1]: motor ctrl, torque = action * gear.

Observation (108), as Isaac Gym lays it out:
  0      torso height (m)
  1:4    torso linear velocity in the torso frame (m/s; MuJoCo's free-joint linear qvel is
         world-frame and is rotated here)
  4:7    torso angular velocity in the torso frame x 0.25 (rad/s)
  7:10   yaw, roll, angle to the target (yaw of the target direction minus yaw) (rad, in
         [-pi, pi])
  10     up projection: z of the torso's up axis
  11     heading projection: the torso's x axis . the horizontal unit vector to the target
  12:33  joint positions scaled from their limits to [-1, 1]
  33:54  joint velocities x 0.1 (rad/s)
  54:75  actuator torques at the joints x 0.01 (N m)
  75:87  force (N) and torque (N m) at the right then left ankle x 0.01, foot frame
  87:108 last action (the ctrl)
Reward per step (Isaac Gym's terms and weights): progress toward the target (m/s) + 2 alive
+ 0.1 if the up projection > 0.93 + heading 0.5 (heading projection > 0.8, else 0.5 * proj /
0.8) - 0.01 sum a^2 - 0.05 sum |a * joint velocity x 0.1| * gear / max gear - 0.25 sum over
joints within 2% of a limit of (|scaled position| - 0.98) / 0.02 * gear / max gear; -1 in a
state with the torso below 0.8 m. Progress: Isaac Gym takes the potential difference
(distance to the target before minus after the step, / dt); here it is the torso's
horizontal velocity toward the target at the end of the step, the same rate at the step's
end instead of averaged over it (so the reward is a function of the state alone).
Violation: torso below 0.8 m. Episode 1000 steps (16.7 s). Success ("as humanoid",
rules.md#success-thresholds): the episode times out without violation and its return exceeds
`success_return`, set from the expert's return distribution (artifacts/experts/humanoid.md).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from tasks import humanoid_model as hm
from tasks.base import Physics, ResetState, Task
from tasks.quaternions import array_namespace as _xp

TARGET = (1000.0, 0.0)  # m, on the ground plane
VIOLATION_HEIGHT = 0.8
ANGULAR_VELOCITY_SCALE = 0.25
JOINT_VELOCITY_SCALE = 0.1
FORCE_SCALE = 0.01
ALIVE_REWARD = 2.0
UP_REWARD, UP_THRESHOLD = 0.1, 0.93
HEADING_WEIGHT, HEADING_THRESHOLD = 0.5, 0.8
ACTIONS_COST = 0.01
ENERGY_COST = 0.05
JOINT_LIMIT_COST, JOINT_LIMIT_MARGIN = 0.25, 0.98
DEATH_REWARD = -1.0


class Humanoid(Task):
    name = "humanoid"
    obs_dim = 108
    act_dim = 21
    episode_length = 1000
    goal_conditioned = False  # rules.md#paper-grid: FT does not run on it
    control_dt = 1 / 60

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {
            # Physics (humanoid_model.build_humanoid).
            "timestep": 1 / 120,
            "iterations": 10,
            "ls_iterations": 10,
            "solver": "Newton",
            "integrator": "implicitfast",
            # Only the floor touches the robot. Parts touching each other (nv_humanoid's
            # frictionless self-contacts) cost 3% of the physics time (2048 worlds, 16
            # threads: 180,700 vs 185,600 robot-steps/s); the shipped expert was trained
            # without them.
            "self_collision": False,
            # Reset (Isaac Gym's): joints at 0 + U(+-0.2) rad clipped to their limits,
            # joint velocities U(+-0.1) rad/s, torso at rest at 1.34 m, upright, facing +x.
            "joint_noise": 0.2,
            "velocity_noise": 0.1,
            # MuJoCo Warp buffers per world (tasks/backend_gpu.py). With MuJoCo C over
            # random-action episodes that fall and lie on the floor, at most 8 contacts and
            # 33 constraint rows (tests/test_humanoid.py checks 12 and 64); the buffers hold
            # twice and four times that, and an overflow warns.
            "nconmax": 24,
            "njmax": 128,
            # Success: return of a 1000-step episode above this. The expert's returns over
            # 100 evaluation episodes span 7750-8045 (median 7944); standing upright and still
            # earns at most 2.6 a step (alive 2, upright 0.1, heading 0.5), 2600 an episode.
            # 5000 lies between: success means staying up and running toward the target
            # (about 2.4 m/s on average beyond standing), and the expert clears it by 2750
            # (artifacts/experts/humanoid.md lists expert / pretrained / random rates).
            "success_return": 5000.0,
        }

    def build_model(self) -> mujoco.MjModel:
        c = self.config
        model = hm.build_humanoid(timestep=c["timestep"], iterations=c["iterations"],
                                  ls_iterations=c["ls_iterations"], solver=c["solver"],
                                  integrator=c["integrator"],
                                  self_collision=c["self_collision"])
        self._bind(model)
        return model

    def _bind(self, model: mujoco.MjModel) -> None:
        """Addresses of the quantities the task functions read."""
        hinges = [model.joint(h[0]) for h in hm.HINGES]
        self.joint_qpos = np.array([model.jnt_qposadr[j.id] for j in hinges])
        self.joint_dof = np.array([model.jnt_dofadr[j.id] for j in hinges])
        self.joint_low = model.jnt_range[[j.id for j in hinges], 0].copy()
        self.joint_high = model.jnt_range[[j.id for j in hinges], 1].copy()
        gear = model.actuator_gear[:, 0].copy()
        self.effort_ratio = gear / gear.max()  # (21,) Isaac Gym's motor_effort / max
        feet = [model.sensor(f"{f}_{k}") for f in hm.FEET for k in ("force", "torque")]
        self.foot_sensors = np.concatenate([np.arange(s.adr[0], s.adr[0] + 3) for s in feet])
        torques = [model.sensor(f"{h[0]}_torque") for h in hm.HINGES]
        self.torque_sensors = np.array([s.adr[0] for s in torques])
        self.qpos0 = model.qpos0.copy()  # torso at START_HEIGHT, identity orientation

    # --- batched task functions ------------------------------------------------------------
    def sample_reset(self, rng: np.random.Generator, k: int) -> ResetState:
        c = self.config
        qpos = np.tile(self.qpos0, (k, 1))
        noise = rng.uniform(-c["joint_noise"], c["joint_noise"], size=(k, self.act_dim))
        qpos[:, self.joint_qpos] = (self.qpos0[self.joint_qpos] + noise).clip(
            self.joint_low, self.joint_high)
        qvel = np.zeros((k, self.model.nv))
        qvel[:, self.joint_dof] = rng.uniform(-c["velocity_noise"], c["velocity_noise"],
                                              size=(k, self.act_dim))
        return ResetState(qpos, qvel, np.zeros((k, self.model.nu)))

    def ctrl_from_action(self, action: Any, ctrl: Any) -> Any:
        return action  # already clipped to [-1, 1] = the motors' ctrlrange

    def _frame(self, physics: Physics) -> dict[str, Any]:
        """Torso pose quantities shared by the observation and the reward."""
        xp = _xp(physics.qpos)
        q = physics.qpos
        w, x, y, z = q[:, 3], q[:, 4], q[:, 5], q[:, 6]
        # Rotation matrix columns: the torso's axes in the world frame.
        ax = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
        ay = (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x))
        az = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
        v = physics.qvel
        vel_local = xp.stack([a[0] * v[:, 0] + a[1] * v[:, 1] + a[2] * v[:, 2]
                              for a in (ax, ay, az)], 1)
        dx, dy = TARGET[0] - q[:, 0], TARGET[1] - q[:, 1]
        dist = (dx * dx + dy * dy) ** 0.5
        ux, uy = dx / dist, dy / dist  # horizontal unit vector to the target
        yaw = xp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        roll = xp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        turn = xp.arctan2(dy, dx) - yaw
        return {
            "height": q[:, 2], "vel_local": vel_local, "yaw": yaw, "roll": roll,
            "angle_to_target": xp.arctan2(xp.sin(turn), xp.cos(turn)),
            "up_proj": az[2], "heading_proj": ax[0] * ux + ax[1] * uy,
            "progress": v[:, 0] * ux + v[:, 1] * uy,
        }

    def scaled_joint_positions(self, physics: Physics) -> Any:
        lo, hi = self.joint_low, self.joint_high
        return (2 * physics.qpos[:, self.joint_qpos] - (hi + lo)) / (hi - lo)

    def observation(self, physics: Physics) -> Any:
        xp = _xp(physics.qpos)
        f = self._frame(physics)
        s = physics.sensordata
        parts = [
            f["height"][:, None],
            f["vel_local"],
            physics.qvel[:, 3:6] * ANGULAR_VELOCITY_SCALE,  # free joint: torso frame
            xp.stack([f["yaw"], f["roll"], f["angle_to_target"]], 1),
            xp.stack([f["up_proj"], f["heading_proj"]], 1),
            self.scaled_joint_positions(physics),
            physics.qvel[:, self.joint_dof] * JOINT_VELOCITY_SCALE,
            s[:, self.torque_sensors] * FORCE_SCALE,
            s[:, self.foot_sensors] * FORCE_SCALE,
            physics.ctrl,
        ]
        return xp.concatenate(parts, axis=1)

    def reward(self, physics: Physics) -> Any:
        xp = _xp(physics.qpos)
        f = self._frame(physics)
        a = physics.ctrl  # the last action (ctrl = action)
        heading = xp.where(f["heading_proj"] > HEADING_THRESHOLD, HEADING_WEIGHT,
                           HEADING_WEIGHT * f["heading_proj"] / HEADING_THRESHOLD)
        upright = xp.where(f["up_proj"] > UP_THRESHOLD, UP_REWARD, 0.0)
        joint_vel = physics.qvel[:, self.joint_dof] * JOINT_VELOCITY_SCALE
        energy = (abs(a * joint_vel) * self.effort_ratio).sum(1)
        pos = abs(self.scaled_joint_positions(physics))
        at_limit = ((pos > JOINT_LIMIT_MARGIN) * (pos - JOINT_LIMIT_MARGIN)
                    / (1 - JOINT_LIMIT_MARGIN) * self.effort_ratio).sum(1)
        total = (f["progress"] + ALIVE_REWARD + upright + heading
                 - ACTIONS_COST * (a * a).sum(1) - ENERGY_COST * energy
                 - JOINT_LIMIT_COST * at_limit)
        return xp.where(f["height"] < VIOLATION_HEIGHT, DEATH_REWARD, total)

    def violation(self, physics: Physics) -> Any:
        return physics.qpos[:, 2] < VIOLATION_HEIGHT

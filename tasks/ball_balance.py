"""ball_balance: a tray on three actuated legs keeps a dropped ball near its centre.

Port of Isaac Gym's BallBalance (rules.md#task-ball-balance); model in `ball_balance_mjcf.py`.
Observation (24): lower-hinge angles (3, rad) and velocities (3, rad/s), ball position (3, m)
and linear velocity (3, m/s), force at the first leg's tray sensor / 20 (3, N), torques at
the three tray sensors / 20 (9, N m). Action (3) in [-1, 1]: velocity commands for the
lower hinges, target += control_dt * 20 * a, clamped to the joint limits.
Reward per step: 1/(1 + |ball - (0, 0, 0.7)|) * 1/(1 + |v_ball|), at most 1, so an
episode's return is at most 500. Violation: ball centre below 0.15 m. Episode 500 steps of
0.01 s. Success ("as humanoid", rules.md#success-thresholds): the episode times out without
violation and its return exceeds `success_return` (chosen from the expert's and a random
policy's returns: artifacts/experts/ball_balance.md).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from tasks import ball_balance_mjcf as mjcf
from tasks.base import Physics, ResetState, Task

BALL_TARGET = (0.0, 0.0, 0.7)
ACTION_SPEED = 20.0  # rad/s of target motion at |a| = 1
SENSOR_SCALE = 20.0
VIOLATION_HEIGHT = 0.15


def _norm(x: Any) -> Any:
    """Euclidean norm over the last axis (numpy and torch alike)."""
    return ((x * x).sum(-1)) ** 0.5


class BallBalance(Task):
    name = "ball_balance"
    obs_dim = 24
    act_dim = 3
    episode_length = 500
    goal_conditioned = True  # rules.md#paper-grid: FT runs on it
    control_dt = 0.01

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {
            # Physics, tuned for speed at stability (docs/benchmarks.md, "Physics").
            "timestep": 0.005,
            "iterations": 4,
            "ls_iterations": 4,
            "solver": "Newton",
            "integrator": "implicitfast",
            "armature": 0.05,
            "passive_damping": 0.5,
            "force_limit": 100.0,
            # Reset distribution (Isaac Gym's).
            "ball_radius_range": (0.001, 0.5),
            "ball_height_range": (1.0, 2.0),
            "ball_speed_range": (0.0, 5.0),  # m/s at the rim
            "ball_vertical_speed": -5.0,
            # Success: return over a 500-step episode (at most 500). At 350 the expert
            # succeeds in 95% of episodes, uniform random actions never, holding still (zero
            # actions) in 7% (artifacts/experts/ball_balance.md).
            "success_return": 350.0,
        }

    def build_model(self) -> mujoco.MjModel:
        c = self.config
        xml = mjcf.ball_balance_xml(
            timestep=c["timestep"], iterations=c["iterations"],
            ls_iterations=c["ls_iterations"], solver=c["solver"],
            integrator=c["integrator"], armature=c["armature"],
            passive_damping=c["passive_damping"], force_limit=c["force_limit"],
            # The stiffest equality MuJoCo integrates stably: time constant 2 substeps.
            eq_solref=(2 * c["timestep"], 1.0))
        model = mujoco.MjModel.from_xml_string(xml)
        self._bind(model)
        return model

    def _bind(self, model: mujoco.MjModel) -> None:
        """Addresses of the quantities the task functions read."""
        lower = [model.joint(f"lower{i}") for i in range(3)]
        self.lower_qpos = np.array([model.jnt_qposadr[j.id] for j in lower])
        self.lower_dof = np.array([model.jnt_dofadr[j.id] for j in lower])
        ball = model.joint("ball").id
        self.ball_qpos = int(model.jnt_qposadr[ball])
        self.ball_dof = int(model.jnt_dofadr[ball])
        self.ctrl_low = model.actuator_ctrlrange[:, 0].copy()
        self.ctrl_high = model.actuator_ctrlrange[:, 1].copy()
        force = model.sensor("leg_force0")
        torques = [model.sensor(f"tray_torque{i}") for i in range(3)]
        self.sensor_index = np.concatenate(
            [np.arange(force.adr[0], force.adr[0] + 3)]
            + [np.arange(t.adr[0], t.adr[0] + 3) for t in torques])
        self.qpos0 = model.qpos0.copy()

    # --- batched task functions ------------------------------------------------------------
    def sample_reset(self, rng: np.random.Generator, k: int) -> ResetState:
        """Robot at rest in its default pose (targets 0); ball dropped above the tray:
        horizontal distance d ~ U(0.001, 0.5) m at a uniform angle, height U(1, 2) m,
        horizontal speed toward the centre (d - 0.001) / (0.5 - 0.001) * U(0, 5) m/s (Isaac
        Gym scales the speed by the distance normalised to [0, 1], so a ball dropped at the
        rim comes in at up to 5 m/s), vertical velocity -5 m/s."""
        c = self.config
        radius = rng.uniform(*c["ball_radius_range"], size=k)
        angle = rng.uniform(0.0, 2 * np.pi, size=k)
        height = rng.uniform(*c["ball_height_range"], size=k)
        low, high = c["ball_radius_range"]
        share = (radius - low) / (high - low) if high > low else np.ones(k)  # in [0, 1]
        speed = share * rng.uniform(*c["ball_speed_range"], size=k)
        direction = np.stack([np.cos(angle), np.sin(angle)], axis=1)

        qpos = np.tile(self.qpos0, (k, 1))
        b = self.ball_qpos
        qpos[:, b:b + 2] = radius[:, None] * direction
        qpos[:, b + 2] = height
        qpos[:, b + 3:b + 7] = (1.0, 0.0, 0.0, 0.0)
        qvel = np.zeros((k, self.model.nv))
        v = self.ball_dof
        qvel[:, v:v + 2] = -speed[:, None] * direction
        qvel[:, v + 2] = c["ball_vertical_speed"]
        ctrl = np.zeros((k, self.model.nu))
        return ResetState(qpos, qvel, ctrl)

    def ctrl_from_action(self, action: Any, ctrl: Any) -> Any:
        target = ctrl + self.control_dt * ACTION_SPEED * action
        return target.clip(self.ctrl_low, self.ctrl_high)

    def ball_position(self, physics: Physics) -> Any:
        return physics.qpos[:, self.ball_qpos:self.ball_qpos + 3]

    def ball_velocity(self, physics: Physics) -> Any:
        return physics.qvel[:, self.ball_dof:self.ball_dof + 3]

    def observation(self, physics: Physics) -> Any:
        parts = [
            physics.qpos[:, self.lower_qpos],
            physics.qvel[:, self.lower_dof],
            self.ball_position(physics),
            self.ball_velocity(physics),
            physics.sensordata[:, self.sensor_index] / SENSOR_SCALE,
        ]
        return np.concatenate(parts, axis=1)

    def reward(self, physics: Physics) -> Any:
        p = self.ball_position(physics)
        tx, ty, tz = BALL_TARGET
        distance = ((p[:, 0] - tx) ** 2 + (p[:, 1] - ty) ** 2 + (p[:, 2] - tz) ** 2) ** 0.5
        return 1.0 / (1.0 + distance) / (1.0 + _norm(self.ball_velocity(physics)))

    def violation(self, physics: Physics) -> Any:
        return self.ball_position(physics)[:, 2] < VIOLATION_HEIGHT

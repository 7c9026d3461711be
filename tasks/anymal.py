"""anymal: a 12-joint quadruped (ANYmal C) tracks random planar velocity commands.

Port of Isaac Gym's Anymal task (rules.md#task-anymal). The model is built here with
`mujoco.MjSpec` from ANYmal C's published figures (ANYbotics' URDF, BSD-3, as Isaac Gym
ships it); see `build_model` for what is taken over and what is ours.

Joint order (also of actions): LF, LH, RF, RH legs, each HAA (abduction, about the base's
x axis), HFE (hip flexion, about y), KFE (knee, about y). Units: metres, radians, seconds.

Observation (48), all in the base frame: base linear velocity x 2 (3, m/s), base angular
velocity x 0.25 (3, rad/s), projected gravity (3, unit vector), command x (2, 2, 0.25)
(3), joint positions minus the default pose (12, rad), joint velocities x 0.05 (12),
last action (12).
Action (12) in [-1, 1]: PD position targets, target = default pose + 0.5 a, driven by
position actuators (kp 85 N m/rad, kv 2 N m s/rad, torque limit 80 N m).
Command: (vx, vy, yaw rate) drawn at reset, U(-2, 2) m/s, U(-1, 1) m/s, U(-1, 1) rad/s,
constant over the episode.
Reward per step, each term times dt = 0.02 s: exp(-|cmd_xy - v_xy|^2 / 0.25) + 0.5
exp(-(cmd_yaw - w_z)^2 / 0.25) - 2.5e-5 sum tau^2, clipped at >= 0; at most 0.03 a step,
75 an episode. Violation: a contact force above 1 N on the base or a thigh (the only
parts besides the feet that touch the floor). Episode 2500 steps (50 s). Success ("as
humanoid", rules.md#success-thresholds): the episode times out without violation and its return
exceeds `success_return` (chosen from the expert's return distribution:
artifacts/experts/anymal.md).

Where the per-world state lives: the task functions see only (qpos, qvel, ctrl,
sensordata), so the velocity command rides in three inert actuators' ctrl (gain 0, no
force; ctrl columns 12-14), written at reset and carried by both backends like any
control. The last action is read back from the joint targets (ctrl columns 0-11), and the
joint torques from actuator-force sensors; base and thigh contact forces from touch
sensors whose sites enclose those geoms.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from tasks.base import Physics, ResetState, Task
from tasks.quaternions import cat as _cat
from tasks.quaternions import quat_rotate_inverse

LEGS = ("LF", "LH", "RF", "RH")  # left/right, front/hind; Isaac Gym's joint order
JOINTS = ("HAA", "HFE", "KFE")

# ANYmal C's figures (URDF): masses of the links after fixed joints are merged, kg.
BASE_MASS, HIP_MASS, THIGH_MASS, SHANK_MASS = 26.37, 2.781, 3.071, 0.588
# Joint origins, each from its parent's (x forward, y left, z up; signs of a left front
# leg, mirrored for the others): HAA from the base centre, HFE from HAA, KFE from HFE.
HAA_OFFSET = (0.2999, 0.104, 0.0)
HFE_OFFSET = (0.0599, 0.08381, 0.0)
KFE_OFFSET = (0.0, 0.1003, -0.285)
FOOT_OFFSET = (0.08795, 0.01305, -0.31547)  # foot sphere centre from KFE
FOOT_RADIUS = 0.03
BASE_BOX = (0.58, 0.14, 0.18)  # collision box, full lengths
HAA_RANGE_LEFT = (-0.72, 0.49)  # rad; mirrored (-0.49, 0.72) on the right
TORQUE_LIMIT = 80.0  # N m (the URDF's 20 rad/s speed limit has no MuJoCo counterpart)
START_HEIGHT = 0.62  # base height at reset, m
# Default pose (targets at a = 0): HAA +-0.03 (outward), HFE +-0.4 (front/hind), KFE -+0.8.
DEFAULT_HAA, DEFAULT_HFE, DEFAULT_KFE = 0.03, 0.4, -0.8

LIN_VEL_SCALE, ANG_VEL_SCALE, DOF_VEL_SCALE = 2.0, 0.25, 0.05
COMMAND_SCALE = (2.0, 2.0, 0.25)
ACTION_SCALE = 0.5
TRACKING_SIGMA = 0.25  # width of the exp(-error^2 / sigma) tracking terms
YAW_WEIGHT, TORQUE_WEIGHT = 0.5, 2.5e-5
CONTACT_FORCE_LIMIT = 1.0  # N, on base or thighs: a violation
N_JOINTS, N_COMMAND = 12, 3


def _signs(leg: str) -> tuple[float, float]:
    """(x sign, y sign) of a leg: front +1 / hind -1, left +1 / right -1."""
    return (1.0 if leg[1] == "F" else -1.0), (1.0 if leg[0] == "L" else -1.0)


def _mirror(v: tuple[float, float, float], sx: float, sy: float) -> list[float]:
    return [sx * v[0], sy * v[1], v[2]]


def default_pose() -> np.ndarray:
    """(12,) joint angles of the default pose, rad, in joint order."""
    pose = []
    for leg in LEGS:
        sx, sy = _signs(leg)
        pose += [sy * DEFAULT_HAA, sx * DEFAULT_HFE, sx * DEFAULT_KFE]
    return np.array(pose)


def _exp(x: Any) -> Any:
    return x.exp() if hasattr(x, "exp") else np.exp(x)


class Anymal(Task):
    name = "anymal"
    obs_dim = 48
    act_dim = 12
    episode_length = 2500
    goal_conditioned = False
    control_dt = 0.02

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {
            # Physics: 50 Hz control in 2 substeps (Isaac Gym's dt 0.02, 2 substeps).
            "timestep": 0.01,
            # Solver budget: at 4 iterations (ball_balance's) the landing after a reset blew
            # up (joint speeds > 100 rad/s) at impratio 10; at 10 MuJoCo C and MuJoCo Warp
            # agree to 1e-3 over 40 steps of a drop (tests/test_anymal.py).
            "iterations": 10,
            "ls_iterations": 10,
            "solver": "Newton",
            "integrator": "implicitfast",
            # MuJoCo's soft contacts let a loaded foot creep: standing still in the default
            # pose the feet slid out and the base sank 0.56 -> 0.44 m in 5 s at impratio 1,
            # 0.52 -> 0.50 m in 9 s at 10 (tests/test_anymal.py). A noslip pass would stop it at
            # the price of a second solver per substep.
            "impratio": 10.0,
            "armature": 0.0,  # kg m^2 on every joint (Isaac Gym's is 0)
            "friction": 1.0,  # floor-foot sliding friction (Isaac Gym's plane: 1.0)
            "kp": 85.0,
            "kv": 2.0,
            # Constraint buffers per world, for the GPU backend (MuJoCo Warp): 4 feet, base
            # box and 4 thigh capsules on a plane give at most 4 + 4 + 4 * 2 = 16 contacts
            # (the model is checked against this in tests/test_anymal.py); 4 pyramid rows
            # per contact plus 4 HAA limits.
            "nconmax": 24,
            "njmax": 100,
            # Reset distribution (Isaac Gym's).
            "command_x_range": (-2.0, 2.0),  # m/s
            "command_y_range": (-1.0, 1.0),  # m/s
            "command_yaw_range": (-1.0, 1.0),  # rad/s
            "joint_scale_range": (0.5, 1.5),  # joint angle = default * U(range)
            "joint_speed": 0.1,  # joint velocity U(-v, v), rad/s
            # Success: return over a 2500-step episode (at most 75). 60 is the reference's
            # threshold, and our reward is Isaac Gym's term for term (same scales, same dt,
            # same maximum); it lies below the expert's 5th percentile of returns and far
            # above random's and zero actions' best (artifacts/experts/anymal.md, which
            # also gives the rates at the 50 first used).
            "success_return": 60.0,
        }

    # --- model ---------------------------------------------------------------------------
    def build_model(self) -> mujoco.MjModel:
        """ANYmal C from primitives. Taken over: link masses, joint origins and axes, foot
        spheres, the base collision box, HAA limits, drive gains and torque limit, the
        default pose. Ours (the URDF's link inertias are spread over many merged links):
        each link's centre of mass and diagonal inertia, estimated from its shape; thigh
        collision capsules from hip to knee (radius 0.05). Only feet, base and thighs
        collide, and only with the floor."""
        c = self.config
        spec = mujoco.MjSpec()
        spec.modelname = "anymal"
        spec.compiler.degree = False  # joint ranges in radians
        spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
        opt = spec.option
        opt.timestep = c["timestep"]
        opt.iterations = c["iterations"]
        opt.ls_iterations = c["ls_iterations"]
        opt.impratio = c["impratio"]
        opt.solver = getattr(mujoco.mjtSolver, f"mjSOL_{c['solver'].upper()}")
        opt.integrator = getattr(mujoco.mjtIntegrator,
                                 f"mjINT_{c['integrator'].upper()}")
        spec.nconmax, spec.njmax = c["nconmax"], c["njmax"]

        # Collision filter: the floor collides with robot geoms (contype 1 vs affinity 1);
        # robot geoms never with each other (contype 0 & affinity 1 = 0).
        floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                                        size=[0, 0, 1], contype=1, conaffinity=0,
                                        friction=[c["friction"], 0.005, 0.0001])
        floor.rgba = [0.8, 0.8, 0.8, 1]
        robot = {"contype": 0, "conaffinity": 1, "condim": 3}

        base = spec.worldbody.add_body(name="base", pos=[0, 0, START_HEIGHT])
        base.add_freejoint(name="root")
        base.mass = BASE_MASS
        base.ipos = [0, 0, 0]
        # Box of 0.65 x 0.3 x 0.2 m: the shell plus the four HAA drives at the corners.
        base.inertia = _box_inertia(BASE_MASS, (0.65, 0.3, 0.2))
        half = [s / 2 for s in BASE_BOX]
        base.add_geom(name="base", type=mujoco.mjtGeom.mjGEOM_BOX, size=half, **robot)
        base.add_site(name="base_touch", type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[h + 0.02 for h in half])

        for leg in LEGS:
            sx, sy = _signs(leg)
            hip = base.add_body(name=f"{leg}_hip", pos=_mirror(HAA_OFFSET, sx, sy))
            lo, hi = HAA_RANGE_LEFT
            hip.add_joint(name=f"{leg}_HAA", axis=[1, 0, 0], limited=True,
                          range=[lo, hi] if sy > 0 else [-hi, -lo],
                          armature=c["armature"])
            hip.mass = HIP_MASS
            hip.ipos = _mirror((0.05, 0.03, 0.0), sx, sy)  # between HAA and HFE
            hip.inertia = _box_inertia(HIP_MASS, (0.15, 0.12, 0.12))

            thigh = hip.add_body(name=f"{leg}_thigh", pos=_mirror(HFE_OFFSET, sx, sy))
            thigh.add_joint(name=f"{leg}_HFE", axis=[0, 1, 0], limited=False,
                            armature=c["armature"])
            thigh.mass = THIGH_MASS
            thigh.ipos = _mirror((0.0, 0.05, -0.2), sx, sy)  # knee drive side
            thigh.inertia = _box_inertia(THIGH_MASS, (0.08, 0.1, 0.35))
            knee = _mirror(KFE_OFFSET, sx, sy)
            start = [0.0, sy * 0.02, -0.04]
            thigh.add_geom(name=f"{leg}_thigh", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                           fromto=start + knee, size=[0.05, 0, 0], **robot)
            thigh.add_site(name=f"{leg}_thigh_touch", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                           fromto=start + knee, size=[0.07, 0, 0])

            shank = thigh.add_body(name=f"{leg}_shank", pos=knee)
            shank.add_joint(name=f"{leg}_KFE", axis=[0, 1, 0], limited=False,
                            armature=c["armature"])
            shank.mass = SHANK_MASS
            foot = _mirror(FOOT_OFFSET, sx, sy)
            shank.ipos = [0.6 * foot[0], 0.6 * foot[1], 0.6 * foot[2]]  # foot-heavy
            shank.inertia = _box_inertia(SHANK_MASS, (0.05, 0.05, 0.33))
            shank.add_geom(name=f"{leg}_foot", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                           pos=foot, size=[FOOT_RADIUS, 0, 0], **robot)

        pose = default_pose()
        for i, (leg, joint) in enumerate((leg, j) for leg in LEGS for j in JOINTS):
            act = spec.add_actuator(name=f"{leg}_{joint}", target=f"{leg}_{joint}",
                                    trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.set_to_position(kp=c["kp"], kv=c["kv"])
            act.forcelimited = True
            act.forcerange = [-TORQUE_LIMIT, TORQUE_LIMIT]
            act.ctrllimited = False
            assert abs(pose[i]) < 1  # the default pose is well inside the joint range
        for k in ("vx", "vy", "yaw"):  # inert: they only carry the command
            act = spec.add_actuator(name=f"command_{k}", target="LF_HAA",
                                    trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.gainprm = [0.0] * 10
            act.biasprm = [0.0] * 10
            act.gear = [0.0] * 6
            act.ctrllimited = False

        for leg in LEGS:
            for joint in JOINTS:
                spec.add_sensor(name=f"{leg}_{joint}_torque",
                                type=mujoco.mjtSensor.mjSENS_ACTUATORFRC,
                                objtype=mujoco.mjtObj.mjOBJ_ACTUATOR,
                                objname=f"{leg}_{joint}")
        for site in ["base_touch"] + [f"{leg}_thigh_touch" for leg in LEGS]:
            spec.add_sensor(name=site, type=mujoco.mjtSensor.mjSENS_TOUCH,
                            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)

        model = spec.compile()
        self._bind(model)
        return model

    def _bind(self, model: mujoco.MjModel) -> None:
        """Addresses of the quantities the task functions read."""
        names = [f"{leg}_{j}" for leg in LEGS for j in JOINTS]
        self.joint_qpos = np.array([model.jnt_qposadr[model.joint(n).id] for n in names])
        self.joint_dof = np.array([model.jnt_dofadr[model.joint(n).id] for n in names])
        assert list(self.joint_qpos) == list(range(7, 19))  # free joint first, then legs
        self.default_pose = default_pose()
        self.torque_index = np.array([model.sensor(f"{n}_torque").adr[0] for n in names])
        self.contact_index = np.array(
            [model.sensor(s).adr[0]
             for s in ["base_touch"] + [f"{leg}_thigh_touch" for leg in LEGS]])
        self.qpos0 = model.qpos0.copy()

    # --- batched task functions ------------------------------------------------------------
    def sample_reset(self, rng: np.random.Generator, k: int) -> ResetState:
        """Base at rest START_HEIGHT above the floor, upright, facing +x; joints at the
        default pose times U(0.5, 1.5) with velocities U(-0.1, 0.1) rad/s; targets at the
        default pose (action 0); command (vx, vy, yaw) drawn uniformly from its ranges."""
        c = self.config
        qpos = np.tile(self.qpos0, (k, 1))
        qpos[:, 0:3] = (0.0, 0.0, START_HEIGHT)
        qpos[:, 3:7] = (1.0, 0.0, 0.0, 0.0)
        qpos[:, 7:19] = self.default_pose * rng.uniform(*c["joint_scale_range"],
                                                        size=(k, N_JOINTS))
        qvel = np.zeros((k, self.model.nv))
        qvel[:, 6:18] = rng.uniform(-c["joint_speed"], c["joint_speed"], size=(k, N_JOINTS))
        command = np.stack([rng.uniform(*c["command_x_range"], size=k),
                            rng.uniform(*c["command_y_range"], size=k),
                            rng.uniform(*c["command_yaw_range"], size=k)], axis=1)
        ctrl = np.concatenate([np.tile(self.default_pose, (k, 1)), command], axis=1)
        return ResetState(qpos, qvel, ctrl)

    def ctrl_from_action(self, action: Any, ctrl: Any) -> Any:
        return _cat([self.default_pose + ACTION_SCALE * action, ctrl[:, N_JOINTS:]])

    # Named views of the state (N rows).
    def command(self, physics: Physics) -> Any:
        """(N, 3) velocity command: vx, vy (m/s, base frame), yaw rate (rad/s)."""
        return physics.ctrl[:, N_JOINTS:N_JOINTS + N_COMMAND]

    def last_action(self, physics: Physics) -> Any:
        return (physics.ctrl[:, :N_JOINTS] - self.default_pose) / ACTION_SCALE

    def base_linear_velocity(self, physics: Physics) -> Any:
        """(N, 3) in the base frame (the free joint's qvel[0:3] is in the world frame)."""
        return quat_rotate_inverse(physics.qpos[:, 3:7], physics.qvel[:, 0:3])

    def base_angular_velocity(self, physics: Physics) -> Any:
        """(N, 3) in the base frame (the free joint's qvel[3:6] already is)."""
        return physics.qvel[:, 3:6]

    def projected_gravity(self, physics: Physics) -> Any:
        down = physics.qpos[:, 0:3] * 0.0
        down[:, 2] = -1.0
        return quat_rotate_inverse(physics.qpos[:, 3:7], down)

    def joint_torques(self, physics: Physics) -> Any:
        """(N, 12) actuator torques of the last substep, N m."""
        return physics.sensordata[:, self.torque_index]

    def contact_forces(self, physics: Physics) -> Any:
        """(N, 5) normal contact force on the base and the four thighs, N."""
        return physics.sensordata[:, self.contact_index]

    def observation(self, physics: Physics) -> Any:
        return _cat([
            self.base_linear_velocity(physics) * LIN_VEL_SCALE,
            self.base_angular_velocity(physics) * ANG_VEL_SCALE,
            self.projected_gravity(physics),
            self.command(physics) * np.array(COMMAND_SCALE),
            physics.qpos[:, 7:19] - self.default_pose,
            physics.qvel[:, 6:18] * DOF_VEL_SCALE,
            self.last_action(physics),
        ])

    def reward(self, physics: Physics) -> Any:
        cmd = self.command(physics)
        v = self.base_linear_velocity(physics)
        w_z = self.base_angular_velocity(physics)[:, 2]
        lin_error = (cmd[:, 0] - v[:, 0]) ** 2 + (cmd[:, 1] - v[:, 1]) ** 2
        yaw_error = (cmd[:, 2] - w_z) ** 2
        torque = (self.joint_torques(physics) ** 2).sum(1)
        r = self.control_dt * (_exp(-lin_error / TRACKING_SIGMA)
                               + YAW_WEIGHT * _exp(-yaw_error / TRACKING_SIGMA)
                               - TORQUE_WEIGHT * torque)
        return (r + abs(r)) / 2  # clipped at >= 0

    def violation(self, physics: Physics) -> Any:
        return (self.contact_forces(physics) > CONTACT_FORCE_LIMIT).any(1)


def _box_inertia(mass: float, size: tuple[float, float, float]) -> list[float]:
    """Diagonal inertia (kg m^2) of a uniform box of full lengths `size` (m)."""
    x, y, z = size
    return [mass / 12 * (y * y + z * z), mass / 12 * (x * x + z * z),
            mass / 12 * (x * x + y * y)]

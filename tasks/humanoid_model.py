"""The humanoid model, built with `mujoco.MjSpec` from the published figures of the
21-actuator MuJoCo humanoid (capsules and spheres; Isaac Gym's nv_humanoid variant).

A torso on a free joint carries a head, two arms (shoulder with two hinges, elbow) and the
lower body: lower waist (abdomen z and y hinges), pelvis (abdomen x), and two legs (hip x, z,
y; knee; ankle y and x). Every hinge has a torque motor with ctrl in [-1, 1] and nv_humanoid's
gear (N m at |ctrl| = 1): abdomen 67.5, hip x/z 45, hip y 135, knee 90, ankle 22.5, shoulder
67.5, elbow 45. Joints carry nv_humanoid's passive springs, damping and armature. Actuators are
in joint (tree) order, so action i drives hinge i. Sensors: a force and a torque sensor at
each foot body's origin (right, then left: what the ankle transmits, in the foot frame) and
the actuator torque at every hinge (`jointactuatorfrc`). Geoms density 1000 kg/m^3 (total mass
about 40 kg). Units: metres, radians, seconds.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco

START_HEIGHT = 1.34  # torso height at reset (Isaac Gym's start pose); feet 5 cm above ground


class JointClass(NamedTuple):
    """Passive properties of a hinge: damping (N m s/rad), stiffness (N m/rad) toward 0,
    armature (kg m^2)."""

    damping: float
    stiffness: float
    armature: float


DEFAULT = JointClass(0.1, 5.0, 0.007)
SMALL = JointClass(1.0, 2.0, 0.006)
BIG = JointClass(5.0, 10.0, 0.01)
BIGGER_STIFF = JointClass(5.0, 20.0, 0.01)
BIG_STIFF = JointClass(5.0, 20.0, 0.02)

# Hinges in tree order: name, body, position in the body, axis, range (deg), class, gear.
HINGES: tuple[tuple[str, str, tuple, tuple, tuple, JointClass, float], ...] = (
    ("abdomen_z", "lower_waist", (0, 0, 0.065), (0, 0, 1), (-45, 45), BIG_STIFF, 67.5),
    ("abdomen_y", "lower_waist", (0, 0, 0.065), (0, 1, 0), (-75, 30), BIGGER_STIFF, 67.5),
    ("abdomen_x", "pelvis", (0, 0, 0.1), (1, 0, 0), (-35, 35), BIG, 67.5),
    ("right_hip_x", "right_thigh", (0, 0, 0), (1, 0, 0), (-45, 15), BIG, 45.0),
    ("right_hip_z", "right_thigh", (0, 0, 0), (0, 0, 1), (-60, 35), BIG, 45.0),
    ("right_hip_y", "right_thigh", (0, 0, 0), (0, 1, 0), (-120, 45), BIGGER_STIFF, 135.0),
    ("right_knee", "right_shin", (0, 0, 0.02), (0, -1, 0), (-160, 2), DEFAULT, 90.0),
    ("right_ankle_y", "right_foot", (0, 0, 0.08), (0, 1, 0), (-50, 50), SMALL, 22.5),
    ("right_ankle_x", "right_foot", (0, 0, 0.08), (1, 0, 0.5), (-50, 50), SMALL, 22.5),
    ("left_hip_x", "left_thigh", (0, 0, 0), (-1, 0, 0), (-45, 15), BIG, 45.0),
    ("left_hip_z", "left_thigh", (0, 0, 0), (0, 0, -1), (-60, 35), BIG, 45.0),
    ("left_hip_y", "left_thigh", (0, 0, 0), (0, 1, 0), (-120, 45), BIGGER_STIFF, 135.0),
    ("left_knee", "left_shin", (0, 0, 0.02), (0, -1, 0), (-160, 2), DEFAULT, 90.0),
    ("left_ankle_y", "left_foot", (0, 0, 0.08), (0, 1, 0), (-50, 50), SMALL, 22.5),
    ("left_ankle_x", "left_foot", (0, 0, 0.08), (1, 0, 0.5), (-50, 50), SMALL, 22.5),
    ("right_shoulder1", "right_upper_arm", (0, 0, 0), (2, 1, 1), (-90, 70), BIG, 67.5),
    ("right_shoulder2", "right_upper_arm", (0, 0, 0), (0, -1, 1), (-90, 70), BIG, 67.5),
    ("right_elbow", "right_lower_arm", (0, 0, 0), (0, -1, 1), (-90, 50), SMALL, 45.0),
    ("left_shoulder1", "left_upper_arm", (0, 0, 0), (-2, 1, -1), (-90, 70), BIG, 67.5),
    ("left_shoulder2", "left_upper_arm", (0, 0, 0), (0, -1, -1), (-90, 70), BIG, 67.5),
    ("left_elbow", "left_lower_arm", (0, 0, 0), (0, -1, -1), (-90, 50), SMALL, 45.0),
)

# Bodies in tree order: name, parent, position in the parent, geoms. A geom is a capsule
# (from, to, radius) or a sphere (centre, radius).
_TILT = (1.0, 0.0, -0.002, 0.0)  # the waist's slight pitch (quaternion w, x, y, z)
BODIES: tuple[tuple[str, str, tuple, tuple], ...] = (
    ("torso", "world", (0, 0, START_HEIGHT), (
        ("capsule", (0, -0.07, 0), (0, 0.07, 0), 0.07),
        ("capsule", (-0.01, -0.06, -0.12), (-0.01, 0.06, -0.12), 0.06))),
    ("head", "torso", (0, 0, 0.19), (("sphere", (0, 0, 0), 0.09),)),
    ("lower_waist", "torso", (-0.01, 0, -0.26), (
        ("capsule", (0, -0.06, 0), (0, 0.06, 0), 0.06),)),
    ("pelvis", "lower_waist", (0, 0, -0.165), (
        ("capsule", (-0.02, -0.07, 0), (-0.02, 0.07, 0), 0.09),)),
    ("right_thigh", "pelvis", (0, -0.1, -0.04), (
        ("capsule", (0, 0, 0), (0, 0.01, -0.34), 0.06),)),
    ("right_shin", "right_thigh", (0, 0.01, -0.403), (
        ("capsule", (0, 0, 0), (0, 0, -0.3), 0.049),)),
    ("right_foot", "right_shin", (0, 0, -0.39), (
        ("capsule", (-0.07, -0.02, 0), (0.14, -0.04, 0), 0.027),
        ("capsule", (-0.07, 0, 0), (0.14, 0.02, 0), 0.027))),
    ("left_thigh", "pelvis", (0, 0.1, -0.04), (
        ("capsule", (0, 0, 0), (0, -0.01, -0.34), 0.06),)),
    ("left_shin", "left_thigh", (0, -0.01, -0.403), (
        ("capsule", (0, 0, 0), (0, 0, -0.3), 0.049),)),
    ("left_foot", "left_shin", (0, 0, -0.39), (
        ("capsule", (-0.07, 0.02, 0), (0.14, 0.04, 0), 0.027),
        ("capsule", (-0.07, 0, 0), (0.14, -0.02, 0), 0.027))),
    ("right_upper_arm", "torso", (0, -0.17, 0.06), (
        ("capsule", (0, 0, 0), (0.16, -0.16, -0.16), 0.04),)),
    ("right_lower_arm", "right_upper_arm", (0.18, -0.18, -0.18), (
        ("capsule", (0.01, 0.01, 0.01), (0.17, 0.17, 0.17), 0.031),)),
    ("right_hand", "right_lower_arm", (0.18, 0.18, 0.18), (("sphere", (0, 0, 0), 0.04),)),
    ("left_upper_arm", "torso", (0, 0.17, 0.06), (
        ("capsule", (0, 0, 0), (0.16, 0.16, -0.16), 0.04),)),
    ("left_lower_arm", "left_upper_arm", (0.18, 0.18, -0.18), (
        ("capsule", (0.01, -0.01, 0.01), (0.17, -0.17, 0.17), 0.031),)),
    ("left_hand", "left_lower_arm", (0.18, -0.18, 0.18), (("sphere", (0, 0, 0), 0.04),)),
)
FEET = ("right_foot", "left_foot")


def build_humanoid(timestep: float = 1 / 120, iterations: int = 10, ls_iterations: int = 10,
                   solver: str = "Newton", integrator: str = "implicitfast",
                   self_collision: bool = False) -> mujoco.MjModel:
    """The humanoid on a ground plane.

    timestep: physics substep (s); iterations / ls_iterations: constraint solver budget.
    self_collision: let body parts collide with each other (nv_humanoid does, frictionless:
    condim 1); off by default, so that only the floor touches the robot (measured cost in
    tasks/humanoid.py's default_config).
    """
    spec = mujoco.MjSpec()
    spec.modelname = "humanoid"
    spec.compiler.degree = False
    spec.option.timestep = timestep
    spec.option.iterations = iterations
    spec.option.ls_iterations = ls_iterations
    spec.option.solver = getattr(mujoco.mjtSolver, f"mjSOL_{solver.upper()}")
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")

    floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                                    size=[100, 100, 0.2])
    floor.contype, floor.conaffinity = 1, 1  # condim 3: friction on the floor
    bodies: dict[str, mujoco.MjsBody] = {"world": spec.worldbody}
    for name, parent, pos, geoms in BODIES:
        body = bodies[parent].add_body(name=name, pos=list(pos))
        if name in ("lower_waist", "pelvis"):
            body.quat = list(_TILT)
        bodies[name] = body
        if parent == "world":
            body.add_freejoint(name="root")
        for k, geom in enumerate(geoms):
            g = body.add_geom(name=f"{name}{k}" if len(geoms) > 1 else name)
            if geom[0] == "capsule":
                g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
                g.fromto = [*geom[1], *geom[2]]
                g.size = [geom[3], 0, 0]
            else:
                g.type = mujoco.mjtGeom.mjGEOM_SPHERE
                g.pos = list(geom[1])
                g.size = [geom[2], 0, 0]
            g.condim = 1
            g.friction = [1.0, 0.05, 0.05]
            g.solimp = [0.9, 0.99, 0.003, 0.5, 2]
            g.solref = [0.015, 1]
            # contype 2 / conaffinity 1: every part touches the floor (contype 1,
            # conaffinity 1); parts touch each other only with self_collision.
            g.contype = 1 if self_collision else 2
            g.conaffinity = 1
        if name in FEET:
            body.add_site(name=name, pos=[0, 0, 0])

    for name, body, pos, axis, (lo, hi), cls, _ in HINGES:
        j = bodies[body].add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE,
                                   pos=list(pos), axis=list(axis),
                                   range=[math.radians(lo), math.radians(hi)])
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        # damping and stiffness are polynomial coefficients here: linear terms only.
        j.damping, j.stiffness = [cls.damping, 0, 0], [cls.stiffness, 0, 0]
        j.armature = cls.armature
        j.solimp_limit = [0, 0.99, 0.01, 0.5, 2]

    for name, *_, gear in HINGES:
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.gear = [gear, 0, 0, 0, 0, 0]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [-1, 1]

    for foot in FEET:
        for kind in ("force", "torque"):
            s = spec.add_sensor(name=f"{foot}_{kind}", objname=foot,
                                objtype=mujoco.mjtObj.mjOBJ_SITE)
            s.type = getattr(mujoco.mjtSensor, f"mjSENS_{kind.upper()}")
    for name, *_ in HINGES:
        s = spec.add_sensor(name=f"{name}_torque", objname=name,
                            objtype=mujoco.mjtObj.mjOBJ_JOINT)
        s.type = mujoco.mjtSensor.mjSENS_JOINTACTFRC
    return spec.compile()

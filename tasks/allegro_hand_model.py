"""The Allegro hand and its cube, built with `mujoco.MjSpec` from the published figures of
the Wonik Allegro hand (its BSD-2 description, as Isaac Gym's AllegroHand task loads it).

Frame: the palm lies flat and faces up (+z, the palm normal); fingers point along +x; the
index finger is at +y, the thumb on the +y edge. The palm is welded to the world, its top
face at PALM_TOP m above a floor at z = 0 (a dropped cube lands there, about 0.47 m from
its goal). Units: metres, radians, seconds, kilograms.

Taken over: palm box half-sizes 0.0204 (thickness) x 0.0565 (width) x 0.0475 (length);
fingers spaced 0.0435; finger segments 0.0164 (base), 0.054 (proximal), 0.0384 (medial),
0.0267 (distal); thumb segments 0.005, 0.0554, 0.0514, 0.0423; fingertip spheres r 0.012;
joint ranges; link masses; drives kp 3 N m/rad, damping 0.1 N m s/rad, effort limit 0.5
N m, armature 0.001 kg m^2, joint friction 0.01 N m (Isaac Gym sets these for every
joint); the hand is not subject to gravity (Isaac Gym disables it; here gravity
compensation). The cube: 0.065 m edge, 0.11 kg.
Ours: the link shapes (capsules of radius 0.0098 along each segment, the fingers' axes
flush with the palm's top face), the joint axes placed for a palm-up hand (base joints
abduct about the palm normal, the other finger joints flex toward +z; the thumb's first
joint lifts it from the palm's plane, its second swings it toward the fingers, the last two
flex it over the palm), collision only between the cube and the hand or the floor.

Joint (and action) order: index 0-3, middle 4-7, ring 8-11, thumb 12-15, each from the
palm outward.
"""

from __future__ import annotations

import mujoco
import numpy as np

PALM_HALF = (0.0475, 0.0565, 0.0204)  # x (length, along the fingers), y (width), z
PALM_TOP = 0.5  # m above the floor
PALM_MASS = 0.4154
FINGER_SPACING = 0.0435
FINGER_SEGMENTS = (0.0164, 0.054, 0.0384, 0.0267)  # base, proximal, medial, distal
FINGER_MASSES = (0.0119, 0.065, 0.0355, 0.0096)
THUMB_SEGMENTS = (0.005, 0.0554, 0.0514, 0.0423)
THUMB_MASSES = (0.0176, 0.0119, 0.038, 0.0388)
TIP_RADIUS, TIP_MASS = 0.012, 0.0168
LINK_RADIUS = 0.0098
FINGERS = ("index", "middle", "ring")
FINGER_Y = (FINGER_SPACING, 0.0, -FINGER_SPACING)
THUMB_X = 0.0  # thumb base along the palm's +y edge, beside the cube
FINGER_BASE_RANGE = (-0.558, 0.558)
FINGER_FLEX_RANGE = (-0.279, 1.728)
THUMB_RANGES = ((0.279, 1.571), (-0.332, 1.152), (-0.279, 1.728), (-0.279, 1.763))
CUBE_EDGE, CUBE_MASS = 0.065, 0.11
CUBE_X = 0.01  # cube centre over the palm, m along +x from the palm centre
N_JOINTS = 16


def joint_names() -> list[str]:
    """The 16 hand joints in action order."""
    return [f"{f}_{k}" for f in (*FINGERS, "thumb") for k in range(4)]


def joint_ranges() -> np.ndarray:
    """(16, 2) joint limits (rad) in action order."""
    fingers = [FINGER_BASE_RANGE, *[FINGER_FLEX_RANGE] * 3] * 3
    return np.array([*fingers, *THUMB_RANGES])


def cube_rest_position() -> np.ndarray:
    """(3,) the cube's centre resting flat on the palm: the goal position."""
    return np.array([CUBE_X, 0.0, PALM_TOP + CUBE_EDGE / 2])


def build_allegro_hand(*, timestep: float, iterations: int, ls_iterations: int, solver: str,
                       integrator: str, impratio: float, friction: float, kp: float,
                       kv: float, force_limit: float, armature: float,
                       joint_friction: float, nconmax: int, njmax: int,
                       n_goal_slots: int) -> mujoco.MjModel:
    """The hand (16 hinges first in qpos/qvel), then a free cube. Actuators: 16 position
    drives (ctrl = joint target, limited to the joint ranges), then `n_goal_slots` inert ones
    (no force) whose ctrl carries the task's goal. Sensors: the 16 drives' forces."""
    spec = mujoco.MjSpec()
    spec.modelname = "allegro_hand"
    spec.compiler.degree = False
    opt = spec.option
    opt.timestep = timestep
    opt.iterations, opt.ls_iterations = iterations, ls_iterations
    opt.impratio = impratio
    opt.solver = getattr(mujoco.mjtSolver, f"mjSOL_{solver.upper()}")
    opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
    spec.nconmax, spec.njmax = nconmax, njmax

    # Collision filter: the cube (contype 1, conaffinity 3) touches the hand (contype 2) and
    # the floor (contype 1); hand parts never touch each other or the floor (conaffinity 0).
    box, capsule, sphere = (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE,
                            mujoco.mjtGeom.mjGEOM_SPHERE)
    fr = [friction, 0.005, 0.0001]
    hand = {"contype": 2, "conaffinity": 0, "condim": 3, "friction": fr}
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1],
                            contype=1, conaffinity=0, friction=fr)

    palm = spec.worldbody.add_body(name="palm", pos=[0, 0, PALM_TOP - PALM_HALF[2]])
    palm.add_geom(name="palm", type=box, size=list(PALM_HALF), mass=PALM_MASS, **hand)
    axis_z = PALM_HALF[2] - LINK_RADIUS  # finger axes flush with the palm's top face
    joint = {"armature": armature, "frictionloss": joint_friction, "limited": True}

    def chain(parent, prefix, pos, segments, masses, axes, ranges, direction):
        """Four joints along `direction` (unit vector in the parent's frame)."""
        body, offset = parent, pos
        d = np.asarray(direction, dtype=float)
        for k, (length, mass, axis, rng) in enumerate(zip(segments, masses, axes, ranges,
                                                          strict=True)):
            body = body.add_body(name=f"{prefix}_link{k}", pos=list(offset), gravcomp=1.0)
            body.add_joint(name=f"{prefix}_{k}", axis=list(axis), range=list(rng), **joint)
            end = d * length
            if length > 2 * LINK_RADIUS:
                body.add_geom(name=f"{prefix}_link{k}", type=capsule, size=[LINK_RADIUS, 0, 0],
                              fromto=[0, 0, 0, *end], mass=mass, **hand)
            else:  # too short for a capsule: a sphere at the joint
                body.add_geom(name=f"{prefix}_link{k}", type=sphere, size=[LINK_RADIUS, 0, 0],
                              mass=mass, **hand)
            offset = end
        body.add_geom(name=f"{prefix}_tip", type=sphere, size=[TIP_RADIUS, 0, 0],
                      pos=list(offset), mass=TIP_MASS, **hand)

    flex = (0, -1, 0)  # about -y: a finger along +x curls up toward +z
    for name, y in zip(FINGERS, FINGER_Y, strict=True):
        chain(palm, name, (PALM_HALF[0], y, axis_z), FINGER_SEGMENTS, FINGER_MASSES,
              [(0, 0, 1), flex, flex, flex],
              [FINGER_BASE_RANGE, *[FINGER_FLEX_RANGE] * 3], (1, 0, 0))
    # Thumb along +y from the palm's edge: lift about +x (toward +z), swing about -z (toward
    # the fingers), flex about +x (in its lifted frame: back over the palm).
    chain(palm, "thumb", (THUMB_X, PALM_HALF[1], axis_z), THUMB_SEGMENTS, THUMB_MASSES,
          [(1, 0, 0), (0, 0, -1), (1, 0, 0), (1, 0, 0)], THUMB_RANGES, (0, 1, 0))

    cube = spec.worldbody.add_body(name="cube", pos=list(cube_rest_position()))
    cube.add_freejoint(name="cube")
    cube.add_geom(name="cube", type=box, size=[CUBE_EDGE / 2] * 3, mass=CUBE_MASS,
                  contype=1, conaffinity=3, condim=3, friction=fr)

    for name, rng in zip(joint_names(), joint_ranges(), strict=True):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=kv)
        act.forcelimited = True
        act.forcerange = [-force_limit, force_limit]
        act.ctrllimited = True
        act.ctrlrange = list(rng)
    for k in range(n_goal_slots):  # inert: they only carry the goal
        act = spec.add_actuator(name=f"goal_{k}", target=joint_names()[0],
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gainprm = [0.0] * 10
        act.biasprm = [0.0] * 10
        act.gear = [0.0] * 6
        act.ctrllimited = False
    for name in joint_names():
        spec.add_sensor(name=f"{name}_force", type=mujoco.mjtSensor.mjSENS_ACTUATORFRC,
                        objtype=mujoco.mjtObj.mjOBJ_ACTUATOR, objname=name)
    return spec.compile()

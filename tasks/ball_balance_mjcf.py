"""The ball_balance model as MJCF text, built from the Isaac Gym task's geometry.

A tray (cylinder, radius 0.5, thickness 0.02, density 100) on a free joint stands on three
legs at 0, 120 and 240 degrees. Each leg hangs from the tray's underside at radius 0.4:
an upper capsule slopes inward and down to a knee at radius 0.4 - 0.36/sqrt(2), a lower
capsule slopes back out and down to a foot at (0.4 cos a, 0.4 sin a, 0.02), which an
equality `connect` pins to the world. Upper hinges (+-45 deg) are passive; lower hinges
(-70..90 deg) carry position actuators (kp 4000, kv 100). Both hinges turn about the leg's
tangential axis, so each leg moves in its own vertical plane. At all joint angles zero the
feet sit exactly on their world points, so the model's qpos0 satisfies the constraints.

A ball (sphere, radius 0.1, density 200) on a free joint collides with the tray, the legs
and the floor; robot parts never collide with each other or with the floor (contype 0).
Units: metres, radians, seconds.
"""

from __future__ import annotations

import math

TRAY_RADIUS = 0.5
TRAY_THICKNESS = 0.02
LEG_RADIUS = 0.02
LEG_LENGTH = 0.36
LEG_OUTER_OFFSET = 0.4  # radius at which legs meet the tray and the ground
# Tray centre height when all joints are at zero: two 45-degree legs, a leg radius of
# clearance under the tray, half the tray's thickness.
TRAY_HEIGHT = 2 * LEG_LENGTH / math.sqrt(2) + LEG_RADIUS + TRAY_THICKNESS / 2 + LEG_RADIUS
BALL_RADIUS = 0.1
BALL_DENSITY = 200.0
LEG_ANGLES_DEG = (0.0, 120.0, 240.0)
UPPER_RANGE_DEG = (-45.0, 45.0)
LOWER_RANGE_DEG = (-70.0, 90.0)
KP, KV = 4000.0, 100.0


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def ball_balance_xml(timestep: float = 0.005, iterations: int = 4, ls_iterations: int = 4,
                     solver: str = "Newton", integrator: str = "implicitfast",
                     armature: float = 0.01, passive_damping: float = 0.5,
                     eq_solref: tuple[float, float] = (0.01, 1.0),
                     eq_solimp: tuple[float, float, float] = (0.99, 0.999, 0.001),
                     force_limit: float = 100.0) -> str:
    """MJCF of the ball_balance robot and ball.

    timestep: physics substep in seconds; iterations / ls_iterations: constraint solver
    budget; armature (kg m^2) and passive_damping (N m s/rad) on every hinge keep the stiff
    position drives stable at large substeps.
    """
    drop = LEG_LENGTH / math.sqrt(2)  # horizontal and vertical extent of one leg segment
    legs = []
    for i, deg in enumerate(LEG_ANGLES_DEG):
        a = math.radians(deg)
        c, s = math.cos(a), math.sin(a)
        axis = _fmt(-s, c, 0.0)  # tangential: the leg swings in its vertical plane
        hip = _fmt(LEG_OUTER_OFFSET * c, LEG_OUTER_OFFSET * s,
                   -TRAY_THICKNESS / 2 - LEG_RADIUS)
        knee = _fmt(-drop * c, -drop * s, -drop)  # inward and down, in the upper leg's frame
        foot = _fmt(drop * c, drop * s, -drop)  # outward and down, in the lower leg's frame
        legs.append(f"""
      <body name="upper{i}" pos="{hip}">
        <joint name="upper{i}" type="hinge" axis="{axis}" range="{_fmt(*UPPER_RANGE_DEG)}"/>
        <geom type="capsule" fromto="0 0 0 {knee}" size="{LEG_RADIUS}"/>
        <site name="tray_sensor{i}"/>
        <body name="lower{i}" pos="{knee}">
          <joint name="lower{i}" type="hinge" axis="{axis}" range="{_fmt(*LOWER_RANGE_DEG)}"/>
          <geom type="capsule" fromto="0 0 0 {foot}" size="{LEG_RADIUS}"/>
          <site name="foot{i}" pos="{foot}"/>
        </body>
      </body>""")
    connects = "\n".join(
        f'    <connect body1="lower{i}" anchor="{_fmt(drop * math.cos(math.radians(d)), drop * math.sin(math.radians(d)), -drop)}"/>'
        for i, d in enumerate(LEG_ANGLES_DEG))
    lo, hi = (math.radians(v) for v in LOWER_RANGE_DEG)
    actuators = "\n".join(
        f'    <position name="lower{i}" joint="lower{i}" kp="{KP}" kv="{KV}" '
        f'ctrlrange="{_fmt(lo, hi)}" forcerange="{_fmt(-force_limit, force_limit)}"/>' for i in range(3))
    sensors = "\n".join(
        ['    <force name="leg_force0" site="tray_sensor0"/>']
        + [f'    <torque name="tray_torque{i}" site="tray_sensor{i}"/>' for i in range(3)])
    return f"""<mujoco model="ball_balance">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="{timestep:.9g}" iterations="{iterations}" ls_iterations="{ls_iterations}"
          solver="{solver}" integrator="{integrator}">
    <flag warmstart="enable"/>
  </option>
  <default>
    <joint armature="{armature:.9g}" damping="{passive_damping:.9g}"/>
    <geom contype="0" conaffinity="1" density="1000" friction="1 0.005 0.0001"/>
    <equality solref="{_fmt(*eq_solref)}" solimp="{_fmt(*eq_solimp)}"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1"/>
    <body name="tray" pos="0 0 {TRAY_HEIGHT:.9g}">
      <freejoint name="tray"/>
      <geom name="tray" type="cylinder" size="{TRAY_RADIUS} {TRAY_THICKNESS / 2}" density="100"/>
{"".join(legs)}
    </body>
    <body name="ball" pos="0 0 1.5">
      <freejoint name="ball"/>
      <geom name="ball" type="sphere" size="{BALL_RADIUS}" density="{BALL_DENSITY}"
            contype="1" conaffinity="1"/>
    </body>
  </worldbody>
  <equality>
{connects}
  </equality>
  <actuator>
{actuators}
  </actuator>
  <sensor>
{sensors}
  </sensor>
</mujoco>
"""

"""MJCF generation for a scenario: N Iris-class quadrotors, the ground, the targets.

Each rotor is a MuJoCo ``general`` actuator on a site with a first-order
filter (``dyntype="filter"``): ``ctrl`` is the normalised thrust command in
[0, 1], ``act`` the rotor's actual normalised thrust lagging it by the motor
time constant, and the gear turns it into a force along the rotor axis plus
the rotor's drag torque about it (thrust and torque coefficients). The whole
rotor model therefore integrates inside ``mj_step`` at physics rate with no
Python per substep. There are no MuJoCo sensors: the gyro is the free
joint's body-frame angular velocity and the accelerometer the tick-averaged
acceleration (a MuJoCo accelerometer would force an extra pass every step).
Body drag and wind are applied once per tick as
``xfrc_applied`` (their time constants, ~0.5 s, are far above a tick).
"""

from __future__ import annotations

import math

from shared.scenario import Scenario

# ArduCopter quad-X: (name, x forward sign, y left sign, spin); spin +1 = CCW
# seen from above, whose reaction torque on the body is clockwise (-z).
ROTORS = (
    ("m1", +1, -1, +1),  # front-right, CCW
    ("m2", -1, +1, +1),  # back-left, CCW
    ("m3", +1, +1, -1),  # front-left, CW
    ("m4", -1, -1, -1),  # back-right, CW
)

LEG_DROP_M = 0.12  # body origin height above ground when landed


def uav_body(i: int) -> str:
    return f"uav{i}"


def target_body(i: int) -> str:
    return f"target{i}"


def build_mjcf(sc: Scenario) -> str:
    af = sc.uavs.airframe
    dt = 1.0 / sc.timing.physics_rate_hz
    a = af.arm_length_m / math.sqrt(2.0)
    ixx, iyy, izz = af.inertia_kg_m2
    parts: list[str] = []
    parts.append(f"""<mujoco model="{sc.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{dt:.9g}" gravity="0 0 -9.81" integrator="Euler"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="640" offheight="480"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.42 0.25" rgb2="0.36 0.47 0.28" width="512" height="512"/>
    <material name="ground" texture="grid" texrepeat="400 400"/>
  </asset>
  <default>
    <geom friction="0.8 0.02 0.001"/>
  </default>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 100" dir="0.3 0.2 -1" castshadow="false"/>
    <geom name="ground" type="plane" size="2000 2000 0.1" material="ground"/>""")
    for i, (x, y) in enumerate(sc.start_positions(), start=1):
        b = uav_body(i)
        parts.append(f"""    <body name="{b}" pos="{x:.6g} {y:.6g} {LEG_DROP_M}">
      <freejoint name="{b}_free"/>
      <inertial pos="0 0 0" mass="{af.mass_kg:.6g}" diaginertia="{ixx:.6g} {iyy:.6g} {izz:.6g}"/>
      <geom name="{b}_hull" type="box" size="0.09 0.06 0.04" rgba="0.15 0.15 0.18 1" mass="0" contype="2" conaffinity="1"/>""")
        for name, sx, sy, _spin in ROTORS:
            parts.append(
                f'      <geom name="{b}_arm_{name}" type="capsule" fromto="0 0 0 {sx * a:.5g} {sy * a:.5g} 0" '
                f'size="0.012" rgba="0.2 0.2 0.2 1" mass="0" contype="0" conaffinity="0"/>'
            )
            color = "0.9 0.3 0.2 0.6" if sx > 0 else "0.3 0.3 0.9 0.6"
            parts.append(
                f'      <geom name="{b}_prop_{name}" type="cylinder" pos="{sx * a:.5g} {sy * a:.5g} 0.03" '
                f'size="0.127 0.004" rgba="{color}" mass="0" contype="0" conaffinity="0"/>'
            )
            parts.append(f'      <site name="{b}_{name}" pos="{sx * a:.5g} {sy * a:.5g} 0.03"/>')
        for lx, ly in ((0.1, 0.1), (0.1, -0.1), (-0.1, 0.1), (-0.1, -0.1)):
            parts.append(
                f'      <geom name="{b}_leg_{"p" if lx > 0 else "n"}{"p" if ly > 0 else "n"}" type="sphere" '
                f'pos="{lx} {ly} {-(LEG_DROP_M - 0.01):.4g}" size="0.01" mass="0" rgba="0.1 0.1 0.1 1" '
                f'contype="2" conaffinity="1"/>'
            )
        parts.append(f'      <site name="{b}_imu" pos="0 0 0"/>')
        parts.append(f'      <camera name="{b}_gimbal" pos="0 0 -0.08" xyaxes="0 -1 0 1 0 0" fovy="90"/>')
        parts.append("    </body>")
    for j, t in enumerate(sc.targets, start=1):
        tb = target_body(j)
        parts.append(f"""    <body name="{tb}" mocap="true" pos="{t.start_m[0]:.6g} {t.start_m[1]:.6g} 0">
      <geom name="{tb}_body" type="capsule" fromto="0 0 0.25 0 0 1.5" size="0.22" rgba="0.85 0.2 0.2 1" contype="0" conaffinity="0"/>
      <geom name="{tb}_head" type="sphere" pos="0 0 1.63" size="0.12" rgba="0.9 0.75 0.6 1" contype="0" conaffinity="0"/>
    </body>""")
    parts.append("  </worldbody>\n  <actuator>")
    tmax = af.max_thrust_per_rotor_n
    for i in range(1, sc.uavs.count + 1):
        b = uav_body(i)
        for name, _sx, _sy, spin in ROTORS:
            torque = -spin * af.torque_per_thrust_m * tmax
            parts.append(
                f'    <general name="{b}_{name}" site="{b}_{name}" gear="0 0 {tmax:.6g} 0 0 {torque:.6g}" '
                f'dyntype="filter" dynprm="{af.motor_time_constant_s:.6g}" ctrlrange="0 1" actrange="0 1"/>'
            )
    parts.append("  </actuator>\n</mujoco>\n")
    return "\n".join(parts)

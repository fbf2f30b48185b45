"""The scene description the world and the onboard cameras both build from: MJCF generation for a
scenario (N Iris-class quadrotors, the ground, the targets, the scenery).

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

Two models come from one generator:

* the world's physics model (``render=False``, :mod:`services.world.physics`): targets are
  mocap bodies with two or three collision-free geoms, no scenery, a plain checker ground;
* the onboard cameras' render model (``render=True``,
  :mod:`services.tracker.render`): targets are articulated (pedestrian: hinge
  joints at hips, knees and shoulders under a free root; vehicle: a car body
  under a free root), the scene's trees, buildings and ground marks, a seeded
  grass texture (:func:`ground_texture`, written into the compiled model), one
  camera ``render_cam`` with the scenario camera's intrinsics, and no
  actuators. Geom groups: 0 ground and marks, 1 scenery, 2 targets, 3 UAVs.

Target body frame: origin on the ground under the figure, x forward (the
heading), y left, z up.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from shared.camera import Camera, intrinsics
from shared.scenario import Building, Scenario, Target, TargetKind, Tree

# ArduCopter quad-X: (name, x forward sign, y left sign, spin); spin +1 = CCW
# seen from above, whose reaction torque on the body is clockwise (-z).
ROTORS = (
    ("m1", +1, -1, +1),  # front-right, CCW
    ("m2", -1, +1, +1),  # back-left, CCW
    ("m3", +1, +1, -1),  # front-left, CW
    ("m4", -1, -1, -1),  # back-right, CW
)

LEG_DROP_M = 0.12  # body origin height above ground when landed

RENDER_CAMERA = "render_cam"
GROUND_TEXTURE = "ground_tex"
GROUND_TEXTURE_PX = 1024  # texels per side of the tiled ground texture
GROUND_TILE_M = 16.0  # ground covered by one texture tile [m] (1.6 cm per texel)
GROUP_GROUND, GROUP_SCENERY, GROUP_TARGET, GROUP_UAV = 0, 1, 2, 3
RENDER_EXTENT_M = 100.0  # fixed model extent: near / far clip 0.1 m / 5 km
VEHICLE_SIZE_M = (4.5, 1.8, 1.5)  # length, width, height of the car target

# Pedestrian proportions for 1.75 m (scaled by Target.height_m / 1.75) [m].
_HIP_Z, _HIP_Y = 0.92, 0.10
_THIGH, _SHIN = 0.44, 0.42
_SHOULDER_Z, _SHOULDER_Y = 1.44, 0.23
_UPPER_ARM, _FOREARM = 0.28, 0.27
# Gait amplitudes at full walking speed [rad]; speed at which they are reached [m/s].
HIP_SWING_RAD, KNEE_SWING_RAD, KNEE_STANCE_RAD, ARM_SWING_RAD = 0.45, 0.75, 0.1, 0.35
FULL_GAIT_SPEED_M_S = 1.2
PEDESTRIAN_JOINTS = ("hip_l", "hip_r", "knee_l", "knee_r", "shoulder_l", "shoulder_r")


def uav_body(i: int) -> str:
    return f"uav{i}"


def target_body(i: int) -> str:
    return f"target{i}"


def _f(v: float) -> str:
    return f"{v:.6g}"


def _v(*vs: float) -> str:
    return " ".join(_f(v) for v in vs)


def _rgba(rgb, a: float = 1.0) -> str:
    return _v(*rgb, a)


# ----------------------------------------------------------------------------- scenery
@dataclass(frozen=True)
class GroundMark:
    """A flat ground patch: ellipsoid half-axes (a, b) [m] at (x, y) [m, world ENU], yaw [rad]."""

    x: float
    y: float
    a: float
    b: float
    yaw: float
    rgb: tuple[float, float, float]


_MARK_COLOURS = (  # (rgb, size range [m]): dirt, dry grass, dark grass, stone
    ((0.36, 0.31, 0.21), (0.4, 2.5)),
    ((0.42, 0.43, 0.24), (0.5, 3.0)),
    ((0.17, 0.28, 0.11), (0.5, 3.0)),
    ((0.45, 0.44, 0.41), (0.1, 0.4)),
)


def _scene_rng(sc: Scenario, stream: int) -> np.random.Generator:
    """The scenery's random stream ``stream``: seeded with ``seed + scene.seed_offset``, independent of physics."""
    return np.random.Generator(np.random.PCG64([sc.seed + sc.scene.seed_offset, stream]))


def scene_objects(sc: Scenario) -> tuple[list[Tree], list[Building]]:
    """The scene's trees and buildings: the explicit ones, then the seeded random ones.

    Random objects are drawn uniformly in ``scene.area_m`` and rejected within
    ``scene.clear_radius_m`` (plus their own radius) of UAV starts, target starts and
    waypoints, or overlapping an object placed before them. Raises ValueError naming
    ``scene.random_trees`` / ``scene.random_buildings`` when they do not fit.
    """
    s = sc.scene
    rng = _scene_rng(sc, 1)
    keep = [np.array(p) for p in sc.start_positions()]
    for t in sc.targets:
        keep.append(np.array(t.start_m))
        keep.extend(np.array(w) for w in t.waypoints_m)
    placed: list[tuple[np.ndarray, float]] = [(np.array(t.position_m), t.crown_radius_m) for t in s.trees]
    for b in s.buildings:
        placed.append((np.array(b.position_m), 0.5 * math.hypot(b.size_m[0], b.size_m[1])))
    (x0, y0), (x1, y1) = s.area_m

    def place(radius: float, what: str, n: int) -> np.ndarray:
        for _ in range(200):
            p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
            if all(np.linalg.norm(p - k) >= s.clear_radius_m + radius for k in keep) and all(
                    np.linalg.norm(p - q) >= r + radius for q, r in placed):
                placed.append((p, radius))
                return p
        raise ValueError(f"scene.{what}={n}: cannot place that many in scene.area_m {s.area_m} "
                         f"(keeping scene.clear_radius_m={s.clear_radius_m} and no overlaps)")

    trees = list(s.trees)
    for _ in range(s.random_trees):
        h = rng.uniform(*s.tree_height_m)
        r = min(rng.uniform(*s.crown_radius_m), (h - 0.5) / 1.8)
        p = place(r, "random_trees", s.random_trees)
        trees.append(Tree(position_m=(float(p[0]), float(p[1])), height_m=float(h), crown_radius_m=float(r)))
    buildings = list(s.buildings)
    for _ in range(s.random_buildings):
        lx, ly = rng.uniform(*s.building_side_m, size=2)
        hz = rng.uniform(*s.building_height_m)
        yaw = rng.uniform(-math.pi, math.pi)
        p = place(0.5 * math.hypot(lx, ly), "random_buildings", s.random_buildings)
        buildings.append(Building(position_m=(float(p[0]), float(p[1])), size_m=(float(lx), float(ly), float(hz)),
                                  yaw_rad=float(yaw)))
    return trees, buildings


def ground_marks(sc: Scenario) -> list[GroundMark]:
    """``scene.ground_marks`` seeded patches of dirt, dry grass, dark grass and stones in ``scene.area_m``."""
    s = sc.scene
    rng = _scene_rng(sc, 2)
    (x0, y0), (x1, y1) = s.area_m
    out = []
    for _ in range(s.ground_marks):
        rgb, (lo, hi) = _MARK_COLOURS[int(rng.integers(len(_MARK_COLOURS)))]
        a, b = np.exp(rng.uniform(math.log(lo), math.log(hi), size=2))
        jitter = rng.uniform(-0.04, 0.04, size=3)
        out.append(GroundMark(float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)), float(a), float(b),
                              float(rng.uniform(0, math.pi)),
                              tuple(float(c) for c in np.clip(np.array(rgb) + jitter, 0, 1))))
    return out


def _periodic_noise(rng: np.random.Generator, n: int, period: int) -> np.ndarray:
    """(n, n) float32 tileable value noise in [0, 1], ``period`` lattice cells per side (smoothstep)."""
    g = rng.random((period, period), dtype=np.float32)
    u = np.arange(n, dtype=np.float32) * np.float32(period / n)
    i0 = np.floor(u).astype(np.intp) % period
    i1 = (i0 + 1) % period
    f = u - np.floor(u)
    f = f * f * (3 - 2 * f)
    rows = g[i0] * (1 - f)[:, None] + g[i1] * f[:, None]  # (n, period): interpolated along y
    return rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]


@functools.lru_cache(maxsize=4)
def _ground_texture(seed: int, n: int) -> np.ndarray:
    rng = np.random.Generator(np.random.PCG64([seed, 3]))

    def fractal(periods) -> np.ndarray:
        acc = sum(_periodic_noise(rng, n, p) * np.float32(p ** -0.35) for p in periods)
        acc -= acc.min()
        return acc / max(float(acc.max()), 1e-9)

    tone = fractal((4, 8, 16, 32, 64, 128, 256))
    dry = np.clip((fractal((2, 4, 8, 16)) - 0.55) * 3.0, 0, 1)
    base = np.array([0.27, 0.41, 0.17], np.float32)
    dark = np.array([0.14, 0.25, 0.09], np.float32)
    straw = np.array([0.52, 0.50, 0.28], np.float32)
    grain = rng.standard_normal((n, n), dtype=np.float32) * np.float32(0.035)
    rgb = base + (dark - base) * ((1 - tone) * np.float32(0.8))[..., None]
    rgb += (straw - rgb) * (dry * np.float32(0.7))[..., None]
    rgb += grain[..., None]
    out = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
    out.setflags(write=False)
    return out


def ground_texture(sc: Scenario, n: int = GROUND_TEXTURE_PX) -> np.ndarray:
    """(n, n, 3) uint8 RGB tileable grass texture from the scene seed (read-only, cached):
    fractal value noise mixing green, dark and dry grass, plus texel grain."""
    return _ground_texture(sc.seed + sc.scene.seed_offset, n)


# ----------------------------------------------------------------------------- targets
def gait_pose(gait_phase: float, speed_m_s: float, height_m: float = 1.75) -> tuple[dict[str, float], float]:
    """Joint angles [rad] of the walking figure and how far its root sinks [m].

    ``gait_phase`` [cycles]: the left leg swings forward in the first half of the
    cycle; the amplitude grows with the ground speed up to ``FULL_GAIT_SPEED_M_S`` (a
    standing figure stands straight). Hips and shoulders: positive swings the limb
    forward; knees: positive flexes. The root sinks so that the lower foot stays on
    the ground.
    """
    amp = min(1.0, max(0.0, speed_m_s / FULL_GAIT_SPEED_M_S))
    s, c = math.sin(2 * math.pi * gait_phase), math.cos(2 * math.pi * gait_phase)
    q = {
        "hip_l": amp * HIP_SWING_RAD * s,
        "hip_r": -amp * HIP_SWING_RAD * s,
        "knee_l": amp * (KNEE_STANCE_RAD + KNEE_SWING_RAD * max(0.0, c)),
        "knee_r": amp * (KNEE_STANCE_RAD + KNEE_SWING_RAD * max(0.0, -c)),
        "shoulder_l": -amp * ARM_SWING_RAD * s,
        "shoulder_r": amp * ARM_SWING_RAD * s,
    }
    k = height_m / 1.75

    def reach(h: float, kn: float) -> float:
        return _THIGH * math.cos(h) + _SHIN * math.cos(h - kn)

    sink = k * (_THIGH + _SHIN - max(reach(q["hip_l"], q["knee_l"]), reach(q["hip_r"], q["knee_r"])))
    return q, sink


def _geom(name: str, kind: str, rgb, group: int, **attrs: str) -> str:
    extra = " ".join(f'{k}="{v}"' for k, v in attrs.items())
    return (f'<geom name="{name}" type="{kind}" {extra} rgba="{_rgba(rgb)}" group="{group}" '
            f'contype="0" conaffinity="0"/>')


def _pedestrian_render(tb: str, t: Target) -> list[str]:
    k = t.height_m / 1.75
    shirt, trousers, skin, shoe = t.shirt_rgb, t.trousers_rgb, t.skin_rgb, (0.08, 0.07, 0.06)
    g = GROUP_TARGET
    out = [
        _geom(f"{tb}_pelvis", "box", trousers, g, pos=_v(0, 0, 0.95 * k), size=_v(0.1 * k, 0.17 * k, 0.07 * k)),
        _geom(f"{tb}_torso", "box", shirt, g, pos=_v(0, 0, 1.24 * k), size=_v(0.11 * k, 0.19 * k, 0.24 * k)),
        _geom(f"{tb}_neck", "capsule", skin, g, fromto=_v(0, 0, 1.46 * k, 0, 0, 1.55 * k), size=_f(0.05 * k)),
        _geom(f"{tb}_head", "sphere", skin, g, pos=_v(0, 0, 1.635 * k), size=_f(0.115 * k)),
    ]
    for side, sy in (("l", 1.0), ("r", -1.0)):
        out += [
            f'<body name="{tb}_thigh_{side}" pos="{_v(0, sy * _HIP_Y * k, _HIP_Z * k)}">',
            f'  <joint name="{tb}_hip_{side}" type="hinge" axis="0 -1 0"/>',
            "  " + _geom(f"{tb}_thigh_{side}", "capsule", trousers, g,
                         fromto=_v(0, 0, 0, 0, 0, -_THIGH * k), size=_f(0.075 * k)),
            f'  <body name="{tb}_shin_{side}" pos="{_v(0, 0, -_THIGH * k)}">',
            f'    <joint name="{tb}_knee_{side}" type="hinge" axis="0 1 0" range="0 2.5"/>',
            "    " + _geom(f"{tb}_shin_{side}", "capsule", trousers, g,
                           fromto=_v(0, 0, 0, 0, 0, -_SHIN * k), size=_f(0.055 * k)),
            "    " + _geom(f"{tb}_foot_{side}", "box", shoe, g, pos=_v(0.05 * k, 0, -(_SHIN + 0.025) * k),
                           size=_v(0.12 * k, 0.05 * k, 0.035 * k)),
            "  </body>",
            "</body>",
            f'<body name="{tb}_arm_{side}" pos="{_v(0, sy * _SHOULDER_Y * k, _SHOULDER_Z * k)}">',
            f'  <joint name="{tb}_shoulder_{side}" type="hinge" axis="0 -1 0"/>',
            "  " + _geom(f"{tb}_upperarm_{side}", "capsule", shirt, g,
                         fromto=_v(0, 0, 0, 0, 0, -_UPPER_ARM * k), size=_f(0.05 * k)),
            "  " + _geom(f"{tb}_forearm_{side}", "capsule", skin, g,
                         fromto=_v(0, 0, -_UPPER_ARM * k, 0, 0, -(_UPPER_ARM + _FOREARM) * k), size=_f(0.04 * k)),
            "</body>",
        ]
    return out


def _vehicle_geoms(tb: str, t: Target, group: int, wheels: bool) -> list[str]:
    length, width, height = VEHICLE_SIZE_M
    glass = (0.12, 0.14, 0.18)
    out = [
        _geom(f"{tb}_body", "box", t.vehicle_rgb, group, pos=_v(0, 0, 0.65), size=_v(length / 2, width / 2, 0.4)),
        _geom(f"{tb}_cabin", "box", glass, group, pos=_v(-0.25, 0, 1.275),
              size=_v(1.25, 0.8, height - 1.275)),
    ]
    if wheels:
        for i, (wx, wy) in enumerate(((1.45, 0.8), (1.45, -0.8), (-1.45, 0.8), (-1.45, -0.8))):
            out.append(_geom(f"{tb}_wheel{i}", "cylinder", (0.05, 0.05, 0.05), group, pos=_v(wx, wy, 0.33),
                             zaxis="0 1 0", size=_v(0.33, 0.11)))
    return out


def _target_physics(tb: str, t: Target) -> str:
    """The world's target: a mocap body with collision-free stand-in geoms (no joints)."""
    if t.kind == TargetKind.VEHICLE:
        geoms = "\n".join("      " + g for g in _vehicle_geoms(tb, t, 0, wheels=False))
    else:
        k = t.height_m / 1.75
        geoms = (f'      <geom name="{tb}_body" type="capsule" fromto="0 0 {_f(0.25 * k)} 0 0 {_f(1.5 * k)}" '
                 f'size="{_f(0.22 * k)}" rgba="{_rgba(t.shirt_rgb)}" contype="0" conaffinity="0"/>\n'
                 f'      <geom name="{tb}_head" type="sphere" pos="0 0 {_f(1.63 * k)}" size="{_f(0.12 * k)}" '
                 f'rgba="{_rgba(t.skin_rgb)}" contype="0" conaffinity="0"/>')
    return (f'    <body name="{tb}" mocap="true" pos="{_f(t.start_m[0])} {_f(t.start_m[1])} 0">\n'
            f"{geoms}\n    </body>")


def _target_render(tb: str, t: Target) -> str:
    inner = _pedestrian_render(tb, t) if t.kind == TargetKind.PEDESTRIAN else _vehicle_geoms(
        tb, t, GROUP_TARGET, wheels=True)
    lines = [f'    <body name="{tb}" pos="{_f(t.start_m[0])} {_f(t.start_m[1])} 0">',
             f'      <freejoint name="{tb}_free"/>']
    lines += ["      " + x for x in inner]
    lines.append("    </body>")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- the model
def _render_header(sc: Scenario, width_px: int, height_px: int, fast: bool) -> str:
    shadows = 'shadowsize="0" offsamples="0"' if fast else 'shadowsize="4096" offsamples="4"'
    if sc.scene.ground == "grass":
        n = GROUND_TEXTURE_PX
        ground_tex = (f'<texture name="{GROUND_TEXTURE}" type="2d" builtin="flat" width="{n}" height="{n}" '
                      f'rgb1="0.27 0.41 0.17"/>')
        rep = 1.0 / GROUND_TILE_M
        ground_mat = (f'<material name="ground" texture="{GROUND_TEXTURE}" texuniform="true" '
                      f'texrepeat="{_v(rep, rep)}" specular="0" shininess="0" reflectance="0"/>')
    else:
        ground_tex = ('<texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.42 0.25" '
                      'rgb2="0.36 0.47 0.28" width="512" height="512"/>')
        ground_mat = '<material name="ground" texture="grid" texrepeat="400 400" specular="0" shininess="0"/>'
    return f"""<mujoco model="{sc.name}_render">
  <compiler angle="radian" autolimits="true"/>
  <statistic extent="{_f(RENDER_EXTENT_M)}" center="0 0 0"/>
  <visual>
    <quality {shadows}/>
    <global offwidth="{width_px}" offheight="{height_px}"/>
    <map znear="{_f(0.1 / RENDER_EXTENT_M)}" zfar="{_f(5000.0 / RENDER_EXTENT_M)}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.25 0.25 0.25" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.7 0.9" rgb2="0.92 0.94 0.97" width="64" height="64"/>
    {ground_tex}
    {ground_mat}
  </asset>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 100" dir="-0.3 -0.2 -1" diffuse="0.65 0.65 0.62"
           specular="0.1 0.1 0.1" castshadow="{'false' if fast else 'true'}"/>
    <geom name="ground" type="plane" size="2000 2000 0.1" material="ground" group="{GROUP_GROUND}"/>"""


def _render_camera(cam: Camera) -> str:
    """One camera with ``cam``'s pinhole intrinsics (:func:`shared.camera.intrinsics`, principal point
    at the image centre); its pose is written per frame."""
    k = intrinsics(cam)
    return (f'    <camera name="{RENDER_CAMERA}" pos="0 0 10" resolution="{cam.width_px} {cam.height_px}" '
            f'focalpixel="{k[0, 0]:.12g} {k[1, 1]:.12g}" principalpixel="0 0" sensorsize="1 1"/>')


def _scenery(sc: Scenario) -> list[str]:
    out = []
    trees, buildings = scene_objects(sc)
    rng = _scene_rng(sc, 4)
    for i, t in enumerate(trees, start=1):
        x, y = t.position_m
        rz = 0.9 * t.crown_radius_m
        trunk_r = max(0.08, 0.07 * t.crown_radius_m)
        crown = np.clip(np.array([0.16, 0.33, 0.12]) + rng.uniform(-0.05, 0.05, 3), 0, 1)
        out.append("    " + _geom(f"tree{i}_trunk", "cylinder", (0.33, 0.24, 0.16), GROUP_SCENERY,
                                  pos=_v(x, y, (t.height_m - rz) / 2), size=_v(trunk_r, (t.height_m - rz) / 2)))
        out.append("    " + _geom(f"tree{i}_crown", "ellipsoid", crown, GROUP_SCENERY,
                                  pos=_v(x, y, t.height_m - rz), size=_v(t.crown_radius_m, t.crown_radius_m, rz)))
    for i, b in enumerate(buildings, start=1):
        x, y = b.position_m
        lx, ly, hz = b.size_m
        wall = np.clip(np.array([0.72, 0.68, 0.62]) + rng.uniform(-0.12, 0.12, 3), 0, 1)
        roof = np.clip(np.array([0.45, 0.25, 0.2]) + rng.uniform(-0.1, 0.1, 3), 0, 1)
        euler = _v(0, 0, b.yaw_rad)
        out.append("    " + _geom(f"building{i}", "box", wall, GROUP_SCENERY, pos=_v(x, y, hz / 2),
                                  size=_v(lx / 2, ly / 2, hz / 2), euler=euler))
        out.append("    " + _geom(f"building{i}_roof", "box", roof, GROUP_SCENERY, pos=_v(x, y, hz + 0.1),
                                  size=_v(lx / 2 + 0.2, ly / 2 + 0.2, 0.1), euler=euler))
    for i, mk in enumerate(ground_marks(sc), start=1):
        out.append("    " + _geom(f"mark{i}", "ellipsoid", mk.rgb, GROUP_GROUND, pos=_v(mk.x, mk.y, 0.0),
                                  size=_v(mk.a, mk.b, 0.02), euler=_v(0, 0, mk.yaw)))
    return out


def build_mjcf(sc: Scenario, render: bool = False, fast: bool = True, camera: Camera | None = None) -> str:
    """The scenario's MJCF: the world's physics model, or with ``render`` the onboard cameras' model.

    Render model only: ``fast``: no shadows and no multisampling (shadow map 0, offsamples 0,
    the sun casts no shadow); ``camera``: the resolution and intrinsics of ``render_cam`` and the
    offscreen buffer (default: the scenario camera's).
    """
    af = sc.uavs.airframe
    dt = 1.0 / sc.timing.physics_rate_hz
    a = af.arm_length_m / math.sqrt(2.0)
    ixx, iyy, izz = af.inertia_kg_m2
    parts: list[str] = []
    if render:
        cam = camera or sc.camera.model()
        parts.append(_render_header(sc, cam.width_px, cam.height_px, fast))
        parts.append(_render_camera(cam))
        parts += _scenery(sc)
    else:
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
    grp = f' group="{GROUP_UAV}"' if render else ""
    for i, (x, y) in enumerate(sc.start_positions(), start=1):
        b = uav_body(i)
        parts.append(f"""    <body name="{b}" pos="{x:.6g} {y:.6g} {LEG_DROP_M}">
      <freejoint name="{b}_free"/>
      <inertial pos="0 0 0" mass="{af.mass_kg:.6g}" diaginertia="{ixx:.6g} {iyy:.6g} {izz:.6g}"/>
      <geom name="{b}_hull" type="box" size="0.09 0.06 0.04" rgba="0.15 0.15 0.18 1" mass="0" contype="2" conaffinity="1"{grp}/>""")
        for name, sx, sy, _spin in ROTORS:
            if render:  # arms and propellers are only seen: the physics model leaves them out (massless,
                # collision-free: the dynamics are the same without them, and each geom costs every substep)
                parts.append(
                    f'      <geom name="{b}_arm_{name}" type="capsule" fromto="0 0 0 {sx * a:.5g} {sy * a:.5g} 0" '
                    f'size="0.012" rgba="0.2 0.2 0.2 1" mass="0" contype="0" conaffinity="0"{grp}/>'
                )
                color = "0.9 0.3 0.2 0.6" if sx > 0 else "0.3 0.3 0.9 0.6"
                parts.append(
                    f'      <geom name="{b}_prop_{name}" type="cylinder" pos="{sx * a:.5g} {sy * a:.5g} 0.03" '
                    f'size="0.127 0.004" rgba="{color}" mass="0" contype="0" conaffinity="0"{grp}/>'
                )
            parts.append(f'      <site name="{b}_{name}" pos="{sx * a:.5g} {sy * a:.5g} 0.03"/>')
        for lx, ly in ((0.1, 0.1), (0.1, -0.1), (-0.1, 0.1), (-0.1, -0.1)):
            parts.append(
                f'      <geom name="{b}_leg_{"p" if lx > 0 else "n"}{"p" if ly > 0 else "n"}" type="sphere" '
                f'pos="{lx} {ly} {-(LEG_DROP_M - 0.01):.4g}" size="0.01" mass="0" rgba="0.1 0.1 0.1 1" '
                f'contype="2" conaffinity="1"{grp}/>'
            )
        if render:
            parts.append(f'      <site name="{b}_imu" pos="0 0 0"/>')
        parts.append("    </body>")
    for j, t in enumerate(sc.targets, start=1):
        parts.append(_target_render(target_body(j), t) if render else _target_physics(target_body(j), t))
    if render:
        parts.append("  </worldbody>\n</mujoco>\n")
        return "\n".join(parts)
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

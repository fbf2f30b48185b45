"""Camera model and its ground footprint on the flat ground plane z = 0.

Frames: world ENU [m]. ``yaw_rad`` is the camera's horizontal look direction,
measured in the ENU x-y plane from +x (East) counter-clockwise (so yaw 0 looks
East, pi/2 looks North). The gimbal pitch is measured from nadir: 0 looks
straight down, positive values tilt the optical axis towards ``yaw_rad``.
Image width (``width_px``, horizontal field of view) lies across the look
direction, image height (vertical field of view) along it.

Two ways to get footprint sizes:

* :func:`ground_footprint` / :func:`footprint_corners`: exact projection of the
  four corner rays of the frustum onto z = 0. A tilted camera sees a trapezoid.
* :func:`paper_gdx_gdy` / :func:`paper_aov`: the paper's formulas (1)-(4),
  written literally for comparison. They are only meaningful while
  AoG + AoV/2 < 90 degrees and describe a rectangle, not the trapezoid.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon

# Corner order (across, along) in image units: rear-left, rear-right,
# front-right, front-left -> counter-clockwise on the ground.
_CORNERS = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))
_MIN_DOWN = 1e-9  # a ray must point down at least this much (unit-free)


class CameraGeometryError(ValueError):
    """A corner ray of the camera frustum does not reach the ground plane."""


@dataclass(frozen=True)
class Camera:
    """Pinhole camera. Defaults: Gazebo/PX4 "CGO3" model, 2.0 rad HFOV, 640x480, 30 fps.

    ``vfov_rad`` is derived from the horizontal field of view and the pixel
    aspect (square pixels) when not given.
    """

    hfov_rad: float = 2.0
    width_px: int = 640
    height_px: int = 480
    fps: float = 30.0
    vfov_rad: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.hfov_rad < math.pi:
            raise ValueError(f"hfov_rad={self.hfov_rad!r} must be in (0, pi)")
        if self.width_px <= 0 or self.height_px <= 0:
            raise ValueError(f"resolution {self.width_px}x{self.height_px} px must be positive")
        if self.fps <= 0:
            raise ValueError(f"fps={self.fps!r} must be positive")
        if self.vfov_rad is None:
            v = 2.0 * math.atan(math.tan(self.hfov_rad / 2.0) * self.height_px / self.width_px)
            object.__setattr__(self, "vfov_rad", v)
        elif not 0.0 < self.vfov_rad < math.pi:
            raise ValueError(f"vfov_rad={self.vfov_rad!r} must be in (0, pi)")

    @classmethod
    def from_sensor(cls, sensor_width_mm: float, sensor_height_mm: float, focal_length_mm: float,
                    width_px: int = 640, height_px: int = 480, fps: float = 30.0) -> "Camera":
        """Fields of view from the sensor size and focal length (paper eqs. (3), (4))."""
        if min(sensor_width_mm, sensor_height_mm, focal_length_mm) <= 0:
            raise ValueError(
                f"sensor {sensor_width_mm}x{sensor_height_mm} mm and focal_length_mm="
                f"{focal_length_mm} must be positive")
        h, v = paper_aov(sensor_width_mm, sensor_height_mm, focal_length_mm)
        return cls(hfov_rad=h, vfov_rad=v, width_px=width_px, height_px=height_px, fps=fps)


def footprint_corners(position_enu, yaw_rad: float, gimbal_pitch_from_nadir_rad: float,
                      camera: Camera) -> np.ndarray:
    """The four ground points (4, 2) [m, world ENU x/y] hit by the frustum's corner rays.

    Counter-clockwise: rear-left, rear-right, front-right, front-left (front is
    the look direction ``yaw_rad``). Raises :class:`CameraGeometryError` when the
    camera is not above the ground or a corner ray does not point down.
    """
    x0, y0, z0 = (float(c) for c in position_enu)
    pitch = float(gimbal_pitch_from_nadir_rad)
    if not z0 > 0.0:
        raise CameraGeometryError(
            f"camera position_enu z={z0:.3f} m is not above the ground plane z=0; "
            f"no footprint (yaw_rad={yaw_rad:.3f}, gimbal_pitch_from_nadir_rad={pitch:.3f})")
    tx = math.tan(camera.hfov_rad / 2.0)
    ty = math.tan(camera.vfov_rad / 2.0)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch), math.sin(pitch)
    axis = np.array([sp * cy, sp * sy, -cp])       # optical axis
    right = np.array([sy, -cy, 0.0])               # image +x (across the look direction)
    up = np.array([cp * cy, cp * sy, sp])          # image +y (towards the far edge)
    out = np.empty((4, 2))
    for i, (a, b) in enumerate(_CORNERS):
        d = axis + a * tx * right + b * ty * up
        if d[2] >= -_MIN_DOWN:
            raise CameraGeometryError(
                "corner ray does not hit the ground: |gimbal_pitch_from_nadir_rad| "
                f"({math.degrees(abs(pitch)):.2f} deg) + vfov_rad/2 "
                f"({math.degrees(camera.vfov_rad / 2):.2f} deg) >= 90 deg "
                f"(hfov_rad={camera.hfov_rad:.4f}, altitude z={z0:.2f} m)")
        t = -z0 / d[2]
        out[i, 0] = x0 + t * d[0]
        out[i, 1] = y0 + t * d[1]
    return out


def footprint_corners_many(position_enu, yaw_rad, gimbal_pitch_from_nadir_rad,
                           camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """:func:`footprint_corners` for n camera poses at once.

    ``position_enu`` (n, 3) [m, world ENU], ``yaw_rad`` and ``gimbal_pitch_from_nadir_rad`` (n,)
    [rad]. Returns ``(corners, ok)``: corners (n, 4, 2) [m, world ENU x/y] in the same order and
    from the same arithmetic as :func:`footprint_corners`, and ok (n,) bool, False where that
    function raises :class:`CameraGeometryError` (those rows of ``corners`` are NaN).
    """
    p = np.asarray(position_enu, dtype=float).reshape(-1, 3)
    yaw = np.asarray(yaw_rad, dtype=float).reshape(-1)
    pitch = np.asarray(gimbal_pitch_from_nadir_rad, dtype=float).reshape(-1)
    tx = math.tan(camera.hfov_rad / 2.0)
    ty = math.tan(camera.vfov_rad / 2.0)
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    out = np.empty((len(p), 4, 2))
    ok = p[:, 2] > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        for i, (a, b) in enumerate(_CORNERS):
            at, bt = a * tx, b * ty
            dx = sp * cy + at * sy + bt * (cp * cy)
            dy = sp * sy + at * -cy + bt * (cp * sy)
            dz = -cp + at * 0.0 + bt * sp
            ok &= dz < -_MIN_DOWN
            t = -p[:, 2] / dz
            out[:, i, 0] = p[:, 0] + t * dx
            out[:, i, 1] = p[:, 1] + t * dy
    out[~ok] = np.nan
    return out, ok


def ground_footprint(position_enu, yaw_rad: float, gimbal_pitch_from_nadir_rad: float,
                     camera: Camera) -> Polygon:
    """Ground footprint polygon [m, world ENU] of the camera: a rectangle looking
    straight down, a symmetric trapezoid (narrow edge near the UAV) when tilted."""
    return Polygon(footprint_corners(position_enu, yaw_rad, gimbal_pitch_from_nadir_rad, camera))


@dataclass(frozen=True)
class FootprintExtent:
    """Footprint in the travel frame of a UAV at the origin looking along +along.

    ``near_m``/``far_m``: along-track offsets of the rear and front edges [m];
    ``near_width_m``/``far_width_m``: across-track widths of those edges [m].
    """

    near_m: float
    far_m: float
    near_width_m: float
    far_width_m: float

    @property
    def swath_m(self) -> float:
        """Width of the largest rectangle inside the footprint that spans it along track [m]."""
        return min(self.near_width_m, self.far_width_m)


def footprint_extent(camera: Camera, altitude_m: float,
                     gimbal_pitch_from_nadir_rad: float = 0.0) -> FootprintExtent:
    c = footprint_corners((0.0, 0.0, altitude_m), math.pi / 2, gimbal_pitch_from_nadir_rad, camera)
    # yaw pi/2: along = +y, across = +x
    return FootprintExtent(near_m=float(c[0, 1]), far_m=float(c[2, 1]),
                           near_width_m=float(c[1, 0] - c[0, 0]),
                           far_width_m=float(c[2, 0] - c[3, 0]))


def paper_aov(width_mm: float, height_mm: float, focallen_mm: float) -> tuple[float, float]:
    """Angles of view [rad], paper eqs. (3) and (4).

    (3) X_AoV = 2 * atan(width / (2 * focallen));
    (4) Y_AoV = 2 * atan(height / (2 * focallen)).
    """
    return (2.0 * math.atan(width_mm / (2.0 * focallen_mm)),
            2.0 * math.atan(height_mm / (2.0 * focallen_mm)))


def paper_gdx_gdy(alt: float, aog: float, xaov: float, yaov: float) -> tuple[float, float]:
    """Ground distances (GDX, GDY) [m], the paper's eqs. (1) and (2), literally.

    (1) GDX = alt * tan(AoG + 0.5 * X_AoV) - alt * tan(AoG - 0.5 * X_AoV);
    (2) GDY = alt * tan(AoG + 0.5 * Y_AoV) - alt * tan(AoG - 0.5 * Y_AoV).

    ``aog`` is the gimbal angle from nadir [rad]. No validity check: with
    AoG + AoV/2 >= 90 degrees the result is meaningless (possibly negative), and
    for AoG != 0 it is not the footprint (see :func:`ground_footprint`).
    """
    gdx = alt * math.tan(aog + 0.5 * xaov) - alt * math.tan(aog - 0.5 * xaov)
    gdy = alt * math.tan(aog + 0.5 * yaov) - alt * math.tan(aog - 0.5 * yaov)
    return gdx, gdy


# ----------------------------------------------------------------------------- image geometry
# OpenCV's camera frame: x right in the image, y down, z along the optical axis.
# Pixel coordinates are continuous, (0, 0) the top-left corner of the top-left
# pixel, (width_px, height_px) the bottom-right corner; the principal point is
# the image centre. Image "up" is the footprint's far (front) edge, image left
# its left edge when looking along ``yaw_rad``: the same corners as
# :func:`footprint_corners`.

def camera_rotation(yaw_rad: float, gimbal_pitch_from_nadir_rad: float) -> np.ndarray:
    """(3, 3) rotation whose columns are the camera frame's x, y, z axes in world ENU."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(gimbal_pitch_from_nadir_rad), math.sin(gimbal_pitch_from_nadir_rad)
    axis = np.array([sp * cy, sp * sy, -cp])
    right = np.array([sy, -cy, 0.0])
    up = np.array([cp * cy, cp * sy, sp])
    return np.column_stack([right, -up, axis])


def intrinsics(camera: Camera) -> np.ndarray:
    """(3, 3) pinhole matrix K [px]: fx, fy from the fields of view, principal point at the centre."""
    fx = camera.width_px / 2.0 / math.tan(camera.hfov_rad / 2.0)
    fy = camera.height_px / 2.0 / math.tan(camera.vfov_rad / 2.0)
    return np.array([[fx, 0.0, camera.width_px / 2.0], [0.0, fy, camera.height_px / 2.0], [0.0, 0.0, 1.0]])


def project(points_enu, position_enu, yaw_rad: float, gimbal_pitch_from_nadir_rad: float,
            camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World points (k, 3) -> pixel coordinates (k, 2) and depth along the optical axis (k,) [m].
    Points behind the camera have depth <= 0 (their pixels are meaningless)."""
    p = np.atleast_2d(np.asarray(points_enu, dtype=float)) - np.asarray(position_enu, dtype=float)
    pc = p @ camera_rotation(yaw_rad, gimbal_pitch_from_nadir_rad)  # world -> camera: R^T p
    z = pc[:, 2]
    k = intrinsics(camera)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.column_stack([k[0, 0] * pc[:, 0] / z + k[0, 2], k[1, 1] * pc[:, 1] / z + k[1, 2]])
    return uv, z


def pixel_to_ground(uv, position_enu, yaw_rad: float, gimbal_pitch_from_nadir_rad: float, camera: Camera,
                    ground_z_m: float = 0.0) -> np.ndarray:
    """Pixels (k, 2) -> points (k, 3) where their rays meet the plane z = ``ground_z_m`` [m, world ENU].
    Rays that do not go down to the plane give NaN rows."""
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    k = intrinsics(camera)
    rays_c = np.column_stack([(uv[:, 0] - k[0, 2]) / k[0, 0], (uv[:, 1] - k[1, 2]) / k[1, 1], np.ones(len(uv))])
    rays = rays_c @ camera_rotation(yaw_rad, gimbal_pitch_from_nadir_rad).T
    o = np.asarray(position_enu, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ground_z_m - o[2]) / rays[:, 2]
    out = o + t[:, None] * rays
    out[~(t > 0)] = np.nan
    return out


# ----- an upright target in the image -----
# The target is modelled as an upright cylinder standing on the ground (z = 0): two rings of
# CYLINDER_AZIMUTHS points, at the foot and at the head. Its image box is the bounding box of
# their projections; the tracker scores against it and the coverage evaluator asks where a
# target's box would be large enough to detect.

CYLINDER_AZIMUTHS = 8
_MIN_DEPTH_M = 0.05  # a target point closer to the image plane than this gives no box


@functools.lru_cache(maxsize=16)
def cylinder_outline(height_m: float, width_m: float) -> np.ndarray:
    """Outline offsets (m, 3) [m] of an upright cylinder from its ground point: two rings
    (read-only: cached per size, it is on the tracker's per-frame path)."""
    a = np.arange(CYLINDER_AZIMUTHS) * (2.0 * math.pi / CYLINDER_AZIMUTHS)
    r = width_m / 2.0
    ring = np.column_stack([r * np.cos(a), r * np.sin(a)])
    out = np.concatenate([np.column_stack([ring, np.zeros(len(a))]),
                          np.column_stack([ring, np.full(len(a), height_m)])])
    out.flags.writeable = False
    return out


def cylinder_boxes_px(ground_xy, height_m: float, width_m: float, position_enu, yaw_rad: float,
                      gimbal_pitch_from_nadir_rad: float, camera: Camera) -> np.ndarray:
    """Image boxes (k, 4) ``(x, y, w, h)`` [px] of upright cylinders standing at ground points
    (k, 2) [m, world ENU]; NaN rows where part of one is behind (or within 5 cm of) the camera.
    Not clipped to the image."""
    g = np.atleast_2d(np.asarray(ground_xy, dtype=float))
    out_m = cylinder_outline(height_m, width_m)
    pts = np.repeat(out_m[None, :, :], len(g), axis=0)
    pts[:, :, :2] += g[:, None, :2]
    k, m, _ = pts.shape
    uv, depth = project(pts.reshape(-1, 3), position_enu, yaw_rad, gimbal_pitch_from_nadir_rad, camera)
    uv = uv.reshape(k, m, 2)
    bad = (depth.reshape(k, m) <= _MIN_DEPTH_M).any(axis=1)
    lo = uv.min(axis=1)
    hi = uv.max(axis=1)
    out = np.column_stack([lo, hi - lo])
    out[bad] = np.nan
    return out

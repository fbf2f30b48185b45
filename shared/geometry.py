"""Frames and conversions: geodetic <-> local ENU, ENU/FLU <-> NED/FRD, quaternions.

World frame: ENU anchored at the scenario's home (see :mod:`shared.messages`).
MAVLink speaks NED/FRD and geodetic degrees*1e7; the conversions live here.
"""

from __future__ import annotations

import math

import numpy as np

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


def _radii(lat_rad: float) -> tuple[float, float]:
    s = math.sin(lat_rad)
    n = _WGS84_A / math.sqrt(1 - _WGS84_E2 * s * s)  # prime vertical
    m = _WGS84_A * (1 - _WGS84_E2) / (1 - _WGS84_E2 * s * s) ** 1.5  # meridian
    return m, n


def enu_to_geodetic(x_east: float, y_north: float, z_up: float,
                    lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[float, float, float]:
    """Local tangent-plane ENU (m) -> (lat deg, lon deg, alt m AMSL). Accurate to cm over a few km."""
    lat0 = math.radians(lat0_deg)
    m, n = _radii(lat0)
    lat = lat0_deg + math.degrees(y_north / m)
    lon = lon0_deg + math.degrees(x_east / (n * math.cos(lat0)))
    return lat, lon, alt0_m + z_up


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float,
                    lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[float, float, float]:
    lat0 = math.radians(lat0_deg)
    m, n = _radii(lat0)
    y = math.radians(lat_deg - lat0_deg) * m
    x = math.radians(lon_deg - lon0_deg) * n * math.cos(lat0)
    return x, y, alt_m - alt0_m


def enu_to_ned(v) -> tuple[float, float, float]:
    return float(v[1]), float(v[0]), -float(v[2])


def ned_to_enu(v) -> tuple[float, float, float]:
    return float(v[1]), float(v[0]), -float(v[2])


def quat_to_rotmat(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def euler_enu_flu(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of world_from_body in ENU/FLU, ZYX convention, radians.

    Yaw is counter-clockwise from east; pitch positive nose *up*... in FLU a
    positive rotation about +y (left) pitches the nose down, so pitch here is
    the FLU angle: positive = nose down.
    """
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def euler_ned_frd(q_enu_flu) -> tuple[float, float, float]:
    """(roll, pitch, yaw) as MAVLink reports them (NED/FRD): yaw clockwise from north, pitch nose up."""
    roll, pitch, yaw = euler_enu_flu(q_enu_flu)
    yaw_ned = math.pi / 2 - yaw
    yaw_ned = (yaw_ned + math.pi) % (2 * math.pi) - math.pi
    return roll, -pitch, yaw_ned


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def yaw_ned_to_enu(yaw_ned: float) -> float:
    return wrap_pi(math.pi / 2 - yaw_ned)


def yaw_enu_to_ned(yaw_enu: float) -> float:
    return wrap_pi(math.pi / 2 - yaw_enu)

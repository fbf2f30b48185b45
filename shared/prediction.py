"""Target prediction the GCS and the UAVs' cooperative layers share: where a target estimate (its
position and velocity at some time) is later, and how long a helper on the ground needs before it can
fly there. Pure: no bus, no I/O. Positions in the world frame (ENU) [m], velocities [m/s], times [ns].
"""

from __future__ import annotations

import math

from shared.messages import Vec3

_NS = 1_000_000_000
LAUNCH_S = 20.0  # a helper standing on the ground: mode, arming, take-off and climb before it can fly there [s]


def clip_speed(v: Vec3, vmax: float) -> Vec3:
    """``v`` on the ground plane, its horizontal speed capped at ``vmax`` [m/s]."""
    s = math.hypot(v[0], v[1])
    if s <= vmax or s == 0.0:
        return (float(v[0]), float(v[1]), 0.0)
    return (v[0] * vmax / s, v[1] * vmax / s, 0.0)


def predict(position_m: Vec3, velocity_m_s: Vec3, at_ns: int, now_ns: int, max_speed_m_s: float) -> Vec3:
    """Constant-velocity prediction of a target estimate from ``at_ns`` to ``now_ns``, the speed
    capped at ``max_speed_m_s`` (a pedestrian does not keep a filter's transient speed) [m]."""
    v = clip_speed(velocity_m_s, max_speed_m_s)
    dt = max(0, now_ns - at_ns) / _NS
    return (position_m[0] + v[0] * dt, position_m[1] + v[1] * dt, 0.0)

"""Tracking path planning for one UAV: a smooth setpoint that keeps the target at the image centre.

Frames and units: world ENU [m, m/s], yaw CCW from East [rad], gimbal pitch
from nadir [rad] (camera conventions of :mod:`shared.camera`); times integer
``sim_time_ns``. Deterministic, all state in the object.

Each :meth:`TrackingGuidance.step`:

1. Standoff point: ``standoff_m`` horizontally from the target, on the bearing
   (from the target) opposite to its velocity, rotated by
   ``standoff_bearing_rad`` (0 behind, +pi/2 on its left); when the target is
   slow (speed below ``slow_speed_mps``, or not significant against its
   velocity std), on the current bearing from the target to the setpoint, so a
   stopped target is not circled. The bearing turns at most
   ``max_bearing_rate_rad_s``, so the UAV swings round a turning target
   instead of cutting across it. Height ``altitude_m``.
2. Setpoint motion: velocity = target velocity (feed-forward) + ``position_gain_per_s``
   x (standoff point - setpoint), the correction capped at ``max_closing_speed_mps``;
   the setpoint velocity moves towards that by at most ``max_accel_mps2``, its
   speed capped at ``max_speed_mps``; the position is the previous one advanced
   by the previous velocity. Position and velocity are thus continuous.
3. Aim from the setpoint position at the target's mid-height (``aim_height_m``):
   yaw facing it, gimbal pitch from nadir putting it at the image centre
   (clamped to [0, ``max_gimbal_pitch_rad``]); both rate-limited.

Modes: TRACKING (confirmed update within ``lost_after_s``), LOST (no estimate,
or none for ``lost_after_s`` = the paper's P): the setpoint brakes to a hover
and the caller should go back to searching. On entering TRACKING (first call,
after LOST, or after a gap of more than ``reinit_gap_s`` between calls) the
setpoint starts from the UAV's own state, so search -> tracking has no jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from services.tracker.estimator import TrackerOutput

_NS = 1_000_000_000
_MIN_AIM_DIST_M = 0.3  # closer than this horizontally, the yaw is held (the target is below)
_MIN_BEARING_DIST_M = 0.5


class GuidanceMode(str, Enum):
    TRACKING = "tracking"
    LOST = "lost"


@dataclass(frozen=True)
class GuidanceConfig:
    """Tuning of :class:`TrackingGuidance` (module docstring)."""

    altitude_m: float = 10.0
    standoff_m: float = 5.0
    standoff_bearing_rad: float = 0.0
    slow_speed_mps: float = 0.3
    max_bearing_rate_rad_s: float = 0.8
    position_gain_per_s: float = 0.5
    max_closing_speed_mps: float = 3.0
    max_speed_mps: float = 8.0
    max_accel_mps2: float = 2.5
    max_yaw_rate_rad_s: float = math.radians(90.0)
    max_gimbal_rate_rad_s: float = math.radians(60.0)
    max_gimbal_pitch_rad: float = math.radians(70.0)
    aim_height_m: float = 0.875
    lost_after_s: float = 3.0
    reinit_gap_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("altitude_m", "slow_speed_mps", "max_bearing_rate_rad_s", "position_gain_per_s",
                     "max_closing_speed_mps", "max_speed_mps", "max_accel_mps2", "max_yaw_rate_rad_s",
                     "max_gimbal_rate_rad_s", "lost_after_s", "reinit_gap_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}={v!r} must be positive and finite")
        if not (math.isfinite(self.standoff_m) and self.standoff_m >= 0.0):
            raise ValueError(f"standoff_m={self.standoff_m!r} must be >= 0 [m]")
        if not math.isfinite(self.standoff_bearing_rad):
            raise ValueError(f"standoff_bearing_rad={self.standoff_bearing_rad!r} must be finite")
        if not 0.0 < self.max_gimbal_pitch_rad < math.pi / 2:
            raise ValueError(f"max_gimbal_pitch_rad={self.max_gimbal_pitch_rad!r} must be in (0, pi/2)")
        if not 0.0 <= self.aim_height_m < self.altitude_m:
            raise ValueError(f"aim_height_m={self.aim_height_m!r} must be in [0, altitude_m={self.altitude_m!r})")


@dataclass(frozen=True)
class UavState:
    """The UAV's own state: ``position_enu`` [m], ``velocity_enu`` [m/s], heading ``yaw_rad``
    and current ``gimbal_pitch_rad`` (from nadir)."""

    position_enu: tuple[float, float, float]
    velocity_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    gimbal_pitch_rad: float = 0.0


@dataclass(frozen=True)
class TargetEstimate:
    """Target on the ground: ``position_xy_m`` [m], ``velocity_xy_mps`` [m/s] (world ENU),
    optional covariance of the velocity [m^2/s^2], and ``last_update_ns``, the time of
    the latest confirmed measurement update."""

    position_xy_m: tuple[float, float]
    velocity_xy_mps: tuple[float, float]
    last_update_ns: int
    velocity_cov_m2ps2: tuple[tuple[float, float], tuple[float, float]] | None = None

    @classmethod
    def from_tracker(cls, out: TrackerOutput) -> "TargetEstimate | None":
        """From a :class:`services.tracker.estimator.TrackerOutput`; None unless confirmed."""
        if not out.confirmed:
            return None
        return cls((out.position_enu[0], out.position_enu[1]), (out.velocity_enu[0], out.velocity_enu[1]),
                   out.last_update_ns, out.velocity_cov_m2ps2)


@dataclass(frozen=True)
class Setpoint:
    """Guidance output: ``position_enu`` [m], ``velocity_enu`` [m/s] feed-forward, ``yaw_rad``,
    ``gimbal_pitch_rad`` (from nadir), ``mode``; at ``sim_time_ns``."""

    sim_time_ns: int
    position_enu: tuple[float, float, float]
    velocity_enu: tuple[float, float, float]
    yaw_rad: float
    gimbal_pitch_rad: float
    mode: GuidanceMode


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _step_angle(current: float, target: float, max_step: float) -> float:
    d = _wrap(target - current)
    return _wrap(current + max(-max_step, min(max_step, d)))


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= limit else v * (limit / n)


def aim_angles(from_enu, target_xy, aim_height_m: float) -> tuple[float, float, float]:
    """(yaw_rad, gimbal_pitch_from_nadir_rad, horizontal distance [m]) that put the point
    (target_xy, aim_height_m) on the optical axis of a camera at ``from_enu``."""
    dx = float(target_xy[0]) - float(from_enu[0])
    dy = float(target_xy[1]) - float(from_enu[1])
    d = math.hypot(dx, dy)
    return math.atan2(dy, dx), math.atan2(d, float(from_enu[2]) - aim_height_m), d


class TrackingGuidance:
    """Setpoint generator for one UAV tracking the target (module docstring)."""

    def __init__(self, config: GuidanceConfig = GuidanceConfig()):
        self.config = config
        self._time_ns: int | None = None
        self._active = False
        self._pos = np.zeros(3)
        self._vel = np.zeros(3)
        self._yaw = 0.0
        self._pitch = 0.0
        self._bearing: float | None = None
        self._moving = False
        self._has_state = False

    @property
    def mode(self) -> GuidanceMode:
        return GuidanceMode.TRACKING if self._active else GuidanceMode.LOST

    def reset(self) -> None:
        """Forget the setpoint state; the next tracking call starts from the UAV's state."""
        self._time_ns = None
        self._active = False
        self._has_state = False
        self._bearing = None
        self._moving = False

    def _start(self, uav: UavState) -> None:
        self._pos = np.asarray(uav.position_enu, dtype=float).copy()
        self._vel = np.asarray(uav.velocity_enu, dtype=float).copy()
        self._yaw = _wrap(float(uav.yaw_rad))
        self._pitch = float(uav.gimbal_pitch_rad)
        self._bearing = None
        self._moving = False
        self._has_state = True

    def _current_bearing(self, tgt: np.ndarray) -> float:
        """Bearing [rad] from the target to the setpoint (held or from the yaw when above it)."""
        rel = self._pos[:2] - tgt
        if float(np.hypot(*rel)) > _MIN_BEARING_DIST_M:
            return math.atan2(rel[1], rel[0])
        if self._bearing is not None:
            return self._bearing
        return _wrap(self._yaw + math.pi)  # the UAV looks at the target: it lies behind it

    def _desired_bearing(self, tgt: np.ndarray, vel: np.ndarray, est: TargetEstimate) -> float:
        cfg = self.config
        speed = float(np.hypot(*vel))
        vstd = 0.0
        if est.velocity_cov_m2ps2 is not None:
            vstd = math.sqrt(max(float(np.trace(np.asarray(est.velocity_cov_m2ps2))) / 2.0, 0.0))
        if self._moving and speed < cfg.slow_speed_mps:
            self._moving = False
        elif not self._moving and speed > 2.0 * cfg.slow_speed_mps and speed > 2.0 * vstd:
            self._moving = True
        if self._moving:
            return _wrap(math.atan2(-vel[1], -vel[0]) + cfg.standoff_bearing_rad)
        return self._current_bearing(tgt)

    def step(self, sim_time_ns: int, uav: UavState, estimate: TargetEstimate | None) -> Setpoint:
        """Setpoint at ``sim_time_ns`` (non-decreasing) for the UAV state and target estimate."""
        cfg = self.config
        if not isinstance(sim_time_ns, (int, np.integer)) or isinstance(sim_time_ns, bool):
            raise TypeError(f"sim_time_ns={sim_time_ns!r} must be an integer count of nanoseconds")
        if self._time_ns is not None and sim_time_ns < self._time_ns:
            raise ValueError(f"sim_time_ns={sim_time_ns} goes back in time (previous call {self._time_ns})")
        dt = 0.0 if self._time_ns is None else (sim_time_ns - self._time_ns) / _NS
        self._time_ns = int(sim_time_ns)
        fresh = estimate is not None and (sim_time_ns - estimate.last_update_ns) / _NS <= cfg.lost_after_s
        if not fresh:
            if not self._has_state:
                self._start(uav)
            self._pos = self._pos + self._vel * dt
            self._vel = self._vel - _clip_norm(self._vel, cfg.max_accel_mps2 * dt)
            self._active = False
            return self._output(GuidanceMode.LOST)
        if not self._active or dt > cfg.reinit_gap_s:
            self._start(uav)
            self._active = True
            dt = 0.0
        self._pos = self._pos + self._vel * dt  # the setpoint at this call's time
        tgt = np.asarray(estimate.position_xy_m, dtype=float)
        tvel = np.asarray(estimate.velocity_xy_mps, dtype=float)
        if self._bearing is None:
            self._bearing = self._current_bearing(tgt)
        want = self._desired_bearing(tgt, tvel, estimate)
        self._bearing = _step_angle(self._bearing, want, cfg.max_bearing_rate_rad_s * dt)
        goal = np.array([tgt[0] + cfg.standoff_m * math.cos(self._bearing),
                         tgt[1] + cfg.standoff_m * math.sin(self._bearing), cfg.altitude_m])
        ff = np.array([tvel[0], tvel[1], 0.0])
        v_des = ff + _clip_norm(cfg.position_gain_per_s * (goal - self._pos), cfg.max_closing_speed_mps)
        self._vel = _clip_norm(self._vel + _clip_norm(v_des - self._vel, cfg.max_accel_mps2 * dt),
                               cfg.max_speed_mps)
        yaw, pitch, dist = aim_angles(self._pos, tgt, cfg.aim_height_m)
        if dist < _MIN_AIM_DIST_M:
            yaw = self._yaw
        pitch = min(max(pitch, 0.0), cfg.max_gimbal_pitch_rad)
        self._yaw = _step_angle(self._yaw, yaw, cfg.max_yaw_rate_rad_s * dt)
        step = cfg.max_gimbal_rate_rad_s * dt
        self._pitch += max(-step, min(step, pitch - self._pitch))
        return self._output(GuidanceMode.TRACKING)

    def _output(self, mode: GuidanceMode) -> Setpoint:
        return Setpoint(self._time_ns, tuple(float(c) for c in self._pos), tuple(float(c) for c in self._vel),
                        float(self._yaw), float(self._pitch), mode)

"""The UAV autopilot core: modes, arming, take-off, missions, targets, geofence.

Pure: no sockets, no Zenoh, no MAVLink encoding. The MAVLink endpoint
(:mod:`services.uav_agent.mavlink_endpoint`) turns protocol messages into the
calls below and reads the properties for telemetry. The boundary with the
physics is narrow on purpose: :meth:`Autopilot.step` takes one
:class:`Sensors` sample and returns four motor commands and a gimbal command,
once per sync period; a real ArduCopter SITL could replace this class behind
the same boundary through ArduPilot's JSON interface.

Frames: positions and velocities are world ENU (metres, m/s) relative to the
world origin; the autopilot's *home* is where it was armed (ArduCopter
behaviour) and starts at the first sensor sample. Altitudes in commands are
relative to home unless a method says otherwise.

Results of commands are ``(MAV_RESULT, reason)`` pairs; reason is empty on
success and otherwise a short human-readable text the endpoint sends as a
STATUSTEXT (as ArduCopter does for failed arming checks).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

# MAV_RESULT values (kept here so the core does not import pymavlink).
ACCEPTED = 0
TEMPORARILY_REJECTED = 1
DENIED = 2
UNSUPPORTED = 3
FAILED = 4


class Mode(IntEnum):
    """ArduCopter custom_mode numbers."""

    STABILIZE = 0
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9


@dataclass(frozen=True)
class Sensors:
    """One sample from the world (see shared.messages.UavState for units and frames)."""

    sim_time_ns: int
    position_m: np.ndarray  # ENU world
    velocity_m_s: np.ndarray  # ENU world
    quaternion_wxyz: np.ndarray  # world_from_body, body FLU
    angular_velocity_rad_s: np.ndarray  # body FLU
    specific_force_m_s2: np.ndarray  # body FLU
    battery_voltage_v: float
    battery_current_a: float
    battery_remaining: float  # 0..1
    gimbal_pitch_rad: float
    on_ground: bool


@dataclass(frozen=True)
class MissionItem:
    """One mission item in MAVLink MISSION_ITEM_INT terms.

    ``frame`` is a MAV_FRAME value; for global frames x/y are latitude and
    longitude in degrees * 1e7 (int) and z is altitude in metres (relative to
    home for MAV_FRAME_GLOBAL_RELATIVE_ALT*, AMSL for MAV_FRAME_GLOBAL*); for
    MAV_FRAME_LOCAL_ENU / LOCAL_NED x/y are metres as floats. Item 0 is home
    (ArduPilot convention): uploads include it and it is never flown.
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int | float = 0
    y: int | float = 0
    z: float = 0.0
    mission_type: int = 0


@dataclass
class Event:
    """Something the endpoint must tell MAVLink peers about."""

    kind: str  # 'statustext' | 'mission_item_reached' | 'mission_current'
    text: str = ""
    severity: int = 6  # MAV_SEVERITY_INFO
    seq: int = 0


@dataclass
class AutopilotConfig:
    uav_id: int
    home_lat_deg: float  # geodetic origin of the world ENU frame
    home_lon_deg: float
    home_alt_m: float
    period_s: float  # one call of step() per sync period
    mass_kg: float
    max_thrust_per_rotor_n: float
    arm_length_m: float
    torque_per_thrust_m: float
    inertia_kg_m2: tuple[float, float, float]
    motor_time_constant_s: float


class Autopilot:
    """State machine and controllers of one vehicle. See module docstring.

    Parameters live in ``self.params`` (name -> float, ArduCopter names and
    units, e.g. WPNAV_SPEED in cm/s); the endpoint reads and writes them and
    the autopilot must honour the ones it lists in ``PARAM_DEFAULTS``.
    """

    PARAM_DEFAULTS: dict[str, float] = {}

    def __init__(self, cfg: AutopilotConfig):
        self.cfg = cfg
        self.params: dict[str, float] = dict(self.PARAM_DEFAULTS)
        self.mode: Mode = Mode.STABILIZE
        self.armed: bool = False
        self.mission: list[MissionItem] = []  # index == seq, item 0 is home
        self.mission_current: int = 0
        self.events: list[Event] = []  # drained by the endpoint each exchange
        self.sensors: Sensors | None = None
        self.home_enu: np.ndarray | None = None

    # ----- commands (all return (MAV_RESULT, reason)) -----
    def set_mode(self, mode: int) -> tuple[int, str]:
        raise NotImplementedError

    def arm(self, force: bool = False) -> tuple[int, str]:
        raise NotImplementedError

    def disarm(self, force: bool = False) -> tuple[int, str]:
        raise NotImplementedError

    def takeoff(self, alt_rel_m: float) -> tuple[int, str]:
        """NAV_TAKEOFF in GUIDED: climb to alt_rel_m above home."""
        raise NotImplementedError

    def land(self) -> tuple[int, str]:
        raise NotImplementedError

    def rtl(self) -> tuple[int, str]:
        raise NotImplementedError

    def set_target(self, position_enu: np.ndarray | None = None, velocity_enu: np.ndarray | None = None,
                   yaw_enu_rad: float | None = None, yaw_rate_rad_s: float | None = None) -> tuple[int, str]:
        """GUIDED position and/or velocity target (SET_POSITION_TARGET_*); position z is world ENU."""
        raise NotImplementedError

    def reposition(self, position_enu: np.ndarray) -> tuple[int, str]:
        """DO_REPOSITION: fly to a point (world ENU) and hold, switching to GUIDED."""
        raise NotImplementedError

    def set_speed(self, speed_m_s: float) -> tuple[int, str]:
        raise NotImplementedError

    def set_gimbal_pitch(self, pitch_from_nadir_rad: float) -> tuple[int, str]:
        raise NotImplementedError

    def set_mission(self, items: list[MissionItem]) -> tuple[int, str]:
        """Replace the stored mission (a completed upload)."""
        raise NotImplementedError

    def set_mission_current(self, seq: int) -> tuple[int, str]:
        raise NotImplementedError

    def mission_start(self) -> tuple[int, str]:
        """MAV_CMD_MISSION_START: switch to AUTO and run from the current item."""
        raise NotImplementedError

    # ----- the periodic step -----
    def step(self, sensors: Sensors) -> tuple[tuple[float, float, float, float], float]:
        """One sync period: returns (motor commands 0..1 in quad-X order, gimbal pitch command rad)."""
        raise NotImplementedError

    # ----- telemetry the endpoint reads -----
    @property
    def landed(self) -> bool:
        raise NotImplementedError

    @property
    def home_geodetic(self) -> tuple[float, float, float]:
        """Home (lat deg, lon deg, alt m AMSL)."""
        raise NotImplementedError

    @property
    def target_speed_m_s(self) -> float:
        raise NotImplementedError

    def fence_breached(self) -> bool:
        raise NotImplementedError

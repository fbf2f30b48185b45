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

Behaviour (ArduCopter's, where it has one):

* Arming: GUIDED / LOITER / STABILIZE only, after 1 s of sensor samples,
  level (within ANGLE_MAX), battery above BATT_LOW, inside the fence
  (``force`` skips the checks). Home is reset at arming. Disarming in the
  air needs ``force``. Armed and landed without a take-off for
  DISARM_DELAY s disarms; LAND and RTL (and AUTO's LAND/RTL items) disarm
  on touchdown (on the ground, |v_z| < 0.3 m/s for 1 s).
* GUIDED: :meth:`Autopilot.takeoff` climbs vertically at WPNAV_SPEED_UP;
  position targets are flown as straight legs at WPNAV_SPEED, velocity
  targets are jerk/acceleration-shaped and time out after 3 s (hold).
  Targets are refused while landed (take off first), as in ArduCopter.
* AUTO: entered only with a mission; when landed and armed its first NAV
  item must be NAV_TAKEOFF ("Auto: Missing Takeoff Cmd"). DO items between
  two NAV items run when the mission advances past them (AP_Mission order).
  Waypoints with a hold time (and the last one) are stopped at; others are
  passed at a speed set by the turn angle, and no faster than braking over
  the next leg allows for the speed at its end. The nose turns to face each leg
  (WP_YAW_BEHAVIOR, ArduCopter's default 2), which keeps a forward-looking
  camera along the track. MISSION_ITEM_REACHED is emitted
  when a NAV item completes (after its hold), MISSION_CURRENT when one
  starts. At the end the vehicle holds (or is already landed and disarmed).
* Mode changes hold at the stopping point; setting the current mode again
  changes nothing. DO_CHANGE_SPEED lasts until the next mode change.
* Geofence (FENCE_ENABLE; FENCE_TYPE bits 1 altitude FENCE_ALT_MAX, 2 circle
  FENCE_RADIUS around home, 4 polygons): a breach while flying takes
  FENCE_ACTION once per excursion (0 report only, 2 LAND, 4 BRAKE, otherwise
  RTL), with a STATUSTEXT; RTL returns below the altitude fence.
  Polygon fences are uploaded with the mission protocol's fence type
  (:meth:`Autopilot.set_fence`, ArduPilot's items: MAV_CMD_NAV_FENCE_POLYGON_VERTEX_
  INCLUSION/EXCLUSION with the vertex count in param1, CIRCLE_INCLUSION/EXCLUSION
  with the radius in param1, RETURN_POINT kept but unused, as in Copter). Flight
  stays inside every inclusion zone and outside every exclusion zone. A GUIDED
  position target outside the polygon fences is refused (ArduCopter's
  check_destination_within_fence), and so is a position-and-velocity target
  whose straight way there crosses one or that lies within FENCE_MARGIN of one
  and nearer than the vehicle; so is a mission whose NAV items lie there
  (stricter than ArduPilot, which only fails at the breach). GUIDED velocity
  targets stop FENCE_MARGIN short of a polygon fence (ArduCopter's AC_Avoid):
  within the margin they may only take the vehicle away from it.
* Path planning round the fences (OA_TYPE 2, ArduCopter's Dijkstra's object
  avoidance): every straight leg of AUTO, GUIDED, RTL and LAND that would break
  OA_MARGIN_MAX from a polygon fence is flown as the shortest route round them
  (:class:`shared.nofly.NoFly`), through intermediate points.
* Crash check: leaning more than ANGLE_MAX + 30 deg for 2 s disarms.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import math

import numpy as np

from shared.geometry import enu_to_geodetic, geodetic_to_enu
from shared.mission import MissionItem  # noqa: F401 (the autopilot's mission items; re-exported)
from shared.nofly import NoFly, NoFlyError, circle, point as shapely_point
from services.uav_agent.control import JERK_M_S3, CascadedController, Track, shape_accel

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
    BRAKE = 17  # stop and hold (MAVSDK's Hold and pause_mission on ArduCopter); not armable, as in Copter


Vec = tuple[float, ...] | np.ndarray


@dataclass(frozen=True)
class Sensors:
    """One sample from the world (see shared.messages.UavState for units and frames).

    Vectors are tuples of floats (what the agent decodes) or numpy arrays; readers only index them.
    """

    sim_time_ns: int
    position_m: Vec  # ENU world
    velocity_m_s: Vec  # ENU world
    quaternion_wxyz: Vec  # world_from_body, body FLU
    angular_velocity_rad_s: Vec  # body FLU
    specific_force_m_s2: Vec  # body FLU
    battery_voltage_v: float
    battery_current_a: float
    battery_remaining: float  # 0..1
    gimbal_pitch_rad: float
    on_ground: bool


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


# MAV_CMD values used by the mission engine.
CMD_NAV_WAYPOINT = 16
CMD_NAV_LOITER_UNLIM = 17
CMD_NAV_LOITER_TIME = 19
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_NAV_SPLINE_WAYPOINT = 82
CMD_NAV_LAST = 95  # commands below this are navigation commands (MAV_CMD_NAV_LAST)
CMD_DO_JUMP = 177
CMD_DO_CHANGE_SPEED = 178
CMD_DO_MOUNT_CONTROL = 205
CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
CMD_FENCE_RETURN_POINT = 5000
CMD_FENCE_POLYGON_INCLUSION = 5001
CMD_FENCE_POLYGON_EXCLUSION = 5002
CMD_FENCE_CIRCLE_INCLUSION = 5003
CMD_FENCE_CIRCLE_EXCLUSION = 5004
FENCE_COMMANDS = frozenset(range(5000, 5005))
FENCE_TYPE_ALT_MAX, FENCE_TYPE_CIRCLE, FENCE_TYPE_POLYGON = 1, 2, 4
_NAV_WITH_LOCATION = (CMD_NAV_WAYPOINT, CMD_NAV_SPLINE_WAYPOINT, CMD_NAV_LOITER_TIME, CMD_NAV_LOITER_UNLIM,
                      CMD_NAV_LAND)

# MAV_FRAME values.
FRAME_GLOBAL = 0
FRAME_LOCAL_NED = 1
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_LOCAL_ENU = 4
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
FRAME_GLOBAL_TERRAIN_ALT = 10
FRAME_GLOBAL_TERRAIN_ALT_INT = 11
_GLOBAL_AMSL = (FRAME_GLOBAL, FRAME_GLOBAL_INT)
_GLOBAL_REL = (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME_GLOBAL_TERRAIN_ALT,
               FRAME_GLOBAL_TERRAIN_ALT_INT)

# MAV_SEVERITY values.
SEV_CRITICAL = 2
SEV_WARNING = 4
SEV_NOTICE = 5
SEV_INFO = 6

_ARMABLE = (Mode.GUIDED, Mode.LOITER, Mode.STABILIZE)
SPIN_ARMED = 0.05  # normalised thrust of the rotors when armed and idle on the ground
TOUCHDOWN_S = 1.0  # on the ground with low vertical speed this long = landed
LIFTOFF_S = 0.2  # off the ground this long = flying
LAND_ALT_LOW_M = 10.0  # below this height LAND descends at LAND_SPEED, above at WPNAV_SPEED_DN
GUIDED_VEL_TIMEOUT_NS = 3_000_000_000
CRASH_CHECK_NS = 2_000_000_000  # ArduCopter stops after 3 s without a velocity target


def _vec3(v) -> tuple[float, float, float]:
    """A sensor vector as plain floats (numpy scalars make the arithmetic several times slower)."""
    if type(v) is tuple:  # the agent's Sensors hold the decoded message's tuples of floats
        x, y, z = v
    else:
        x, y, z = v.tolist() if hasattr(v, "tolist") else v
    return float(x), float(y), float(z)


class _Nav:
    """The running navigation command of AUTO (or the RTL/LAND sequence of those modes)."""

    __slots__ = ("seq", "cmd", "dest", "hold_s", "radius", "reached_ns", "stage", "track", "rtl_z", "land_xy",
                 "route")

    def __init__(self, seq: int, cmd: int):
        self.seq = seq
        self.cmd = cmd
        self.dest = None
        self.hold_s = 0.0
        self.radius = 2.0
        self.reached_ns = None
        self.stage = ""
        self.track = None
        self.rtl_z = 0.0
        self.land_xy = None
        self.route: list = []  # the rest of a routed leg: (point, end speed) after the current track


class Autopilot:
    """State machine and controllers of one vehicle. See module docstring.

    Parameters live in ``self.params`` (name -> float, ArduCopter names and
    units, e.g. WPNAV_SPEED in cm/s); the endpoint reads and writes them and
    the autopilot must honour the ones it lists in ``PARAM_DEFAULTS``.
    They are read on every step, so a write takes effect at once (a speed
    change in the middle of a leg applies from the next leg, as in
    ArduCopter).

    Control gains (PSC_*, ATC_*) are SI: PSC_* and ATC_ANG_* as in ArduCopter
    (1/s, m/s^2 per m/s ...); ATC_RAT_* here are rad/s^2 per rad/s of rate
    error (ArduCopter's are normalised to its throttle range). See
    :mod:`services.uav_agent.control` for the design.
    """

    PARAM_DEFAULTS: dict[str, float] = {
        "SYSID_THISMAV": 1.0,
        "WPNAV_SPEED": 500.0,  # cm/s horizontal speed in AUTO / GUIDED / RTL
        "WPNAV_SPEED_UP": 250.0,  # cm/s
        "WPNAV_SPEED_DN": 150.0,  # cm/s
        "WPNAV_ACCEL": 250.0,  # cm/s^2 horizontal
        "WPNAV_ACCEL_Z": 100.0,  # cm/s^2 vertical
        "WPNAV_RADIUS": 200.0,  # cm waypoint acceptance radius
        "WP_YAW_BEHAVIOR": 2.0,  # AUTO yaw: 0 keep, 1 face the next waypoint, 2 same except RTL, 3 along the course
        "RTL_ALT": 1500.0,  # cm above home
        "LAND_SPEED": 50.0,  # cm/s final descent
        "LAND_SPEED_HIGH": 0.0,  # cm/s descent above 10 m (0: WPNAV_SPEED_DN)
        "DISARM_DELAY": 10.0,  # s armed on the ground before the auto-disarm (0: never)
        "FENCE_ENABLE": 1.0,
        "FENCE_TYPE": 7.0,  # bitmask: 1 max altitude, 2 circle around home, 4 polygons (and their circles)
        "FENCE_ACTION": 1.0,  # on a breach: 0 report only, 1 RTL, 2 LAND, 3/5 (SmartRTL) RTL, 4 BRAKE
        "FENCE_MARGIN": 2.0,  # m: GUIDED velocity targets stop this far from a polygon fence
        "FENCE_RADIUS": 300.0,  # m around home
        "FENCE_ALT_MAX": 100.0,  # m above home
        "OA_TYPE": 0.0,  # path planning round the polygon fences: 0 off, 2 Dijkstra's (shortest route)
        "OA_MARGIN_MAX": 5.0,  # m: distance routes keep from the polygon fences
        "ANGLE_MAX": 3000.0,  # cdeg lean angle limit
        "BATT_LOW": 20.0,  # pct of capacity: arming refused at or below; in flight the low failsafe
        "BATT_CRT": 10.0,  # pct of capacity: critical failsafe
        "BATT_FS_LOW_ACT": 2.0,  # low-battery action: 0 none, 1 LAND, 2 RTL (ArduCopter's numbering)
        "BATT_FS_CRT_ACT": 1.0,  # critical-battery action: 0 none, 1 LAND, 2 RTL
        "BATT_CAPACITY": 36.6,  # Wh usable when full (for the remaining-time estimate)
        "PSC_POSXY_P": 1.5,
        "PSC_VELXY_P": 4.0,
        "PSC_VELXY_I": 1.0,
        "PSC_POSZ_P": 1.0,
        "PSC_VELZ_P": 4.0,
        "PSC_VELZ_I": 2.0,
        "ATC_ANG_RLL_P": 5.5,
        "ATC_ANG_PIT_P": 5.5,
        "ATC_ANG_YAW_P": 2.0,
        "ATC_RAT_RLL_P": 18.0,
        "ATC_RAT_PIT_P": 18.0,
        "ATC_RAT_YAW_P": 8.0,
    }

    def __init__(self, cfg: AutopilotConfig):
        self.cfg = cfg
        self.params: dict[str, float] = dict(self.PARAM_DEFAULTS)
        self.params["SYSID_THISMAV"] = float(cfg.uav_id)
        self.mode: Mode = Mode.STABILIZE
        self.armed: bool = False
        self.mission: list[MissionItem] = []  # index == seq, item 0 is home
        self.mission_current: int = 0
        self.events: list[Event] = []  # drained by the endpoint each exchange
        self.sensors: Sensors | None = None
        self.home_enu: np.ndarray | None = None
        self.ctrl = CascadedController(cfg.mass_kg, cfg.max_thrust_per_rotor_n, cfg.arm_length_m,
                                       cfg.torque_per_thrust_m, cfg.inertia_kg_m2, cfg.motor_time_constant_s,
                                       cfg.period_s)
        self._dt = float(cfg.period_s)
        self._home = (0.0, 0.0, 0.0)  # home_enu as floats
        self._first_ns: int | None = None
        self._now_ns = 0
        self._pos = (0.0, 0.0, 0.0)
        self._vel = (0.0, 0.0, 0.0)
        self._yaw = 0.0
        self._tilt_cos = 1.0
        self._crash_ns: int | None = None
        self._on_ground = True
        # Flight state.
        self._landed = True  # ArduCopter's land_complete
        self._takeoff_pending = False  # climbing out of the landed state
        self._ground_since_ns: int | None = None  # armed and landed since (auto-disarm)
        self._touch_ns: int | None = None  # touchdown candidate since
        self._air_ns: int | None = None  # lift-off candidate since
        # Targets.
        self._pt = [0.0, 0.0, 0.0]
        self._vff = (0.0, 0.0, 0.0)
        self._aff = (0.0, 0.0, 0.0)
        self._yaw_t = 0.0
        self._yaw_rate = 0.0
        self._track: Track | None = None
        self._carry_speed = 0.0  # target speed handed from one pass-through waypoint to the next leg
        self._guided = "hold"  # 'hold' | 'takeoff' | 'pos' | 'vel' | 'posvel'
        self._guided_vel = (0.0, 0.0, 0.0)  # requested (SET_POSITION_TARGET velocity)
        self._guided_vcmd = (0.0, 0.0, 0.0)  # acceleration-limited velocity being flown
        self._guided_acmd = (0.0, 0.0, 0.0)
        self._guided_vel_ns = 0
        self._guided_yaw_rate_ns = 0
        self._nav: _Nav | None = None  # AUTO nav command, or the RTL / LAND sequence
        self._mission_done = False
        self._speed_override: float | None = None  # DO_CHANGE_SPEED, m/s, until the next mode change
        self._fence_tripped = False
        self.fence_items: list[MissionItem] = []  # as uploaded (MAV_MISSION_TYPE_FENCE)
        self._fence_zones: tuple[list, list] = ([], [])  # (exclusion, inclusion) polygons, world ENU
        self._nofly: NoFly | None = None  # the zones with OA_MARGIN_MAX as clearance
        self._nofly_key: tuple | None = None
        self._guided_route: list = []  # the rest of a routed GUIDED position target
        self._batt_failsafe: set[str] = set()  # failsafes taken this flight
        self._gimbal = 0.0
        self._last_motors = (0.0, 0.0, 0.0, 0.0)

    # ----- helpers -----
    def _p(self, name: str) -> float:
        v = self.params.get(name)
        return float(self.PARAM_DEFAULTS[name] if v is None else v)

    def _text(self, text: str, severity: int = SEV_INFO) -> None:
        self.events.append(Event("statustext", text=text, severity=severity))

    def _set_home(self, pos) -> None:
        self._home = (float(pos[0]), float(pos[1]), float(pos[2]))
        self.home_enu = np.array(self._home)

    def _speed_xy(self) -> float:
        if self._speed_override is not None:
            return self._speed_override
        return max(0.1, self._p("WPNAV_SPEED") / 100.0)

    def _new_track(self, dest, v_end: float = 0.0, origin=None, v_start: float = 0.0) -> Track:
        if origin is None:
            origin = self._track_origin()
        return Track(origin, dest, self._speed_xy(), max(0.1, self._p("WPNAV_SPEED_UP") / 100.0),
                     max(0.1, self._p("WPNAV_SPEED_DN") / 100.0), max(0.2, self._p("WPNAV_ACCEL") / 100.0),
                     max(0.2, self._p("WPNAV_ACCEL_Z") / 100.0), v_start, v_end)

    def _track_origin(self):
        """Where a new leg starts: the current target (its stopping point if it is moving) if the
        vehicle is near it, else the vehicle."""
        p, t = self._pos, self._stopping_point()
        if (p[0] - t[0]) ** 2 + (p[1] - t[1]) ** 2 + (p[2] - t[2]) ** 2 < 9.0:
            return t
        return p

    def _stopping_point(self) -> tuple[float, float, float]:
        """Where the target point comes to rest braking at WPNAV_ACCEL(_Z) from its current velocity."""
        t, v = self._pt, self._vff
        ah = max(0.2, self._p("WPNAV_ACCEL") / 100.0)
        az = max(0.2, self._p("WPNAV_ACCEL_Z") / 100.0)
        sh = math.sqrt(v[0] * v[0] + v[1] * v[1]) / (2.0 * ah)
        return (t[0] + v[0] * sh, t[1] + v[1] * sh, t[2] + v[2] * abs(v[2]) / (2.0 * az))

    def _hold_here(self) -> None:
        self._pt = [self._pos[0], self._pos[1], self._pos[2]]
        self._vff = (0.0, 0.0, 0.0)
        self._aff = (0.0, 0.0, 0.0)
        self._track = None

    def _hold_target(self) -> None:
        """Hold at the target's stopping point (LOITER, a mode change, the end of a leg)."""
        if self._flying():
            self._pt = list(self._stopping_point())
        self._track = None
        self._vff = (0.0, 0.0, 0.0)
        self._aff = (0.0, 0.0, 0.0)

    def _vel_target_now(self) -> tuple[float, float, float]:
        """The velocity the position controller is flying now (start of a shaped velocity request)."""
        if self._track is not None and not self._track.done:
            return self._vff
        return (0.0, 0.0, 0.0)

    def _flying(self) -> bool:
        return self.armed and not self._landed

    def _height(self) -> float:
        return self._pos[2] - self._home[2]

    # ----- commands (all return (MAV_RESULT, reason)) -----
    def set_mode(self, mode: int) -> tuple[int, str]:
        try:
            new = Mode(int(mode))
        except ValueError:
            return UNSUPPORTED, f"Mode {int(mode)} not supported"
        if new == self.mode:
            return ACCEPTED, ""  # ArduCopter: no re-initialisation
        if new == Mode.AUTO:
            if len(self.mission) <= 1:
                return DENIED, "Mode change to AUTO failed: no mission"
            if self.armed and self._landed and not self._starts_with_takeoff():
                return DENIED, "Auto: Missing Takeoff Cmd"
        if new == Mode.RTL and self.sensors is None:
            return DENIED, "Mode change to RTL failed: no home"
        self.mode = new
        self._speed_override = None
        self._enter_mode(new)
        return ACCEPTED, ""

    def _enter_mode(self, mode: Mode) -> None:
        self._nav = None
        self._guided = "hold"
        if self._flying():
            self._hold_target()
        else:
            self._hold_here()
            self._track = None
        if mode == Mode.AUTO:
            self._auto_start()
        elif mode == Mode.RTL:
            self._nav = self._make_rtl(-1)
        elif mode == Mode.LAND:
            self._nav = _Nav(-1, CMD_NAV_LAND)
            self._nav.stage = "descend"

    def arm(self, force: bool = False) -> tuple[int, str]:
        if self.armed:
            return ACCEPTED, ""
        if not force:
            reason = self.prearm_failure()
            if reason:
                return FAILED, reason
        s = self.sensors
        self.armed = True
        self._landed = True
        self._takeoff_pending = False
        self._ground_since_ns = self._now_ns
        self._touch_ns = self._air_ns = None
        self._fence_tripped = False
        self._batt_failsafe: set[str] = set()  # failsafes taken this flight
        self.ctrl.reset()
        if s is not None:
            self._set_home(self._pos)
            self._yaw_t = self._yaw
        self._hold_here()
        self._nav = None
        if self.mode == Mode.AUTO:
            self._auto_start()
        elif self.mode == Mode.RTL:
            self._nav = self._make_rtl(-1)
        elif self.mode == Mode.LAND:
            self._nav = _Nav(-1, CMD_NAV_LAND)
            self._nav.stage = "descend"
        return ACCEPTED, ""

    def prearm_failure(self) -> str:
        """The first failing arming check as ArduCopter words it ("PreArm: ..."), or ''."""
        if self.mode not in _ARMABLE:
            return "PreArm: Mode not armable"
        s = self.sensors
        if s is None or self._first_ns is None or s.sim_time_ns - self._first_ns < 1_000_000_000:
            return "PreArm: waiting for position estimate"
        if self._tilt_cos < math.cos(math.radians(self._p("ANGLE_MAX") / 100.0)):
            return "PreArm: Leaning"
        if s.battery_remaining * 100.0 <= self._p("BATT_LOW"):
            return f"PreArm: Battery below {self._p('BATT_LOW'):.0f}% ({s.battery_remaining * 100.0:.0f}%)"
        if self._p("FENCE_ENABLE") > 0.0 and self.sensors is not None and self._breach_kind(
                self._home if self.home_enu is not None else self._pos):
            return "PreArm: vehicle outside fence"
        return ""

    def disarm(self, force: bool = False) -> tuple[int, str]:
        if not self.armed:
            return ACCEPTED, ""
        if not force and not self._landed:
            return FAILED, "Disarm: vehicle is flying (use force)"
        self._disarm()
        return ACCEPTED, ""

    def _disarm(self, text: str = "", severity: int = SEV_NOTICE) -> None:
        self.armed = False
        self._landed = True
        self._takeoff_pending = False
        self._ground_since_ns = None
        self._guided = "hold"
        self._track = None
        self.ctrl.reset()
        if text:
            self._text(text, severity)

    def takeoff(self, alt_rel_m: float) -> tuple[int, str]:
        """NAV_TAKEOFF in GUIDED: climb to alt_rel_m above home."""
        if self.mode != Mode.GUIDED:
            return FAILED, "Takeoff: mode must be GUIDED"
        if not self.armed:
            return FAILED, "Takeoff: vehicle not armed"
        if not self._landed:
            return FAILED, "Takeoff: already flying"
        alt = float(alt_rel_m)
        if not alt > 0.0 or not math.isfinite(alt):
            return DENIED, "Takeoff: altitude must be above 0"
        p = self._pos
        self._track = self._new_track((p[0], p[1], self._home[2] + alt), origin=p)
        self._guided = "takeoff"
        self._takeoff_pending = True
        self._ground_since_ns = None
        return ACCEPTED, ""

    def land(self) -> tuple[int, str]:
        return self.set_mode(Mode.LAND)

    def rtl(self) -> tuple[int, str]:
        return self.set_mode(Mode.RTL)

    def set_target(self, position_enu: np.ndarray | None = None, velocity_enu: np.ndarray | None = None,
                   yaw_enu_rad: float | None = None, yaw_rate_rad_s: float | None = None) -> tuple[int, str]:
        """GUIDED position and/or velocity target (SET_POSITION_TARGET_*); position z is world ENU."""
        if self.mode != Mode.GUIDED:
            return DENIED, "Guided target ignored: mode is not GUIDED"
        if not self.armed or (self._landed and not self._takeoff_pending):
            return FAILED, "Guided target ignored: not flying (arm and take off first)"
        if yaw_enu_rad is not None and math.isfinite(yaw_enu_rad):
            self._yaw_t = float(yaw_enu_rad)
            self._yaw_rate = 0.0
        if yaw_rate_rad_s is not None and math.isfinite(yaw_rate_rad_s):
            self._yaw_rate = float(yaw_rate_rad_s)
            self._guided_yaw_rate_ns = self._now_ns
        if position_enu is not None:
            dest = _vec3(np.asarray(position_enu, dtype=float))
            breach = self._destination_breach(dest)
            if breach:
                return DENIED, f"Guided target outside the fence ({breach})"
            if velocity_enu is not None and self._polygon_fence_on():
                # A position-and-velocity target is flown straight (no route): refused when the way
                # there crosses a polygon fence (e.g. a tracked target that walked through a keep-out)
                # or when it lies within FENCE_MARGIN of one (the vehicle waits at the margin).
                nf = self._fence_nofly()
                if nf is not None and nf.crosses((self._pos[0], self._pos[1]), (dest[0], dest[1])):
                    return DENIED, "Guided target across the fence"
                if nf is not None:
                    g = nf.gap((dest[0], dest[1]))
                    if g < self._p("FENCE_MARGIN") and g < nf.gap((self._pos[0], self._pos[1])):
                        return DENIED, "Guided target within FENCE_MARGIN of the fence"
            if velocity_enu is not None:
                self._guided_vel = _vec3(np.asarray(velocity_enu, dtype=float))
                self._guided_vel_ns = self._now_ns
                self._pt = list(dest)
                self._track = None
                self._guided = "posvel"
            else:
                self._track, self._guided_route = self._routed_track(dest)
                self._guided = "pos"
        elif velocity_enu is not None:
            if self._guided != "vel":
                self._guided_vcmd = self._vff if self._guided == "posvel" else self._vel_target_now()
                self._guided_acmd = (0.0, 0.0, 0.0)
                self._track = None  # continue from the current target point and velocity
            self._guided_vel = _vec3(np.asarray(velocity_enu, dtype=float))
            self._guided_vel_ns = self._now_ns
            self._guided = "vel"
        return ACCEPTED, ""

    def reposition(self, position_enu: np.ndarray) -> tuple[int, str]:
        """DO_REPOSITION: fly to a point (world ENU) and hold, switching to GUIDED."""
        if not self.armed or (self._landed and not self._takeoff_pending):
            return FAILED, "Reposition: not flying"
        if self.mode != Mode.GUIDED:
            res, reason = self.set_mode(Mode.GUIDED)
            if res != ACCEPTED:
                return res, reason
        return self.set_target(position_enu=position_enu)

    def set_speed(self, speed_m_s: float) -> tuple[int, str]:
        """DO_CHANGE_SPEED: horizontal speed for the following legs, until the next mode change."""
        v = float(speed_m_s)
        if not math.isfinite(v) or v <= 0.0:
            return DENIED, "Change speed: speed must be above 0"
        self._speed_override = min(v, 30.0)
        return ACCEPTED, ""

    def set_gimbal_pitch(self, pitch_from_nadir_rad: float) -> tuple[int, str]:
        v = float(pitch_from_nadir_rad)
        if not math.isfinite(v):
            return DENIED, "Gimbal: invalid pitch"
        self._gimbal = min(math.pi / 2, max(0.0, v))
        return ACCEPTED, ""

    def set_mission(self, items: list[MissionItem]) -> tuple[int, str]:
        """Replace the stored mission (a completed upload)."""
        items = list(items)
        for i, it in enumerate(items):
            if it.seq != i:
                return FAILED, f"Mission: item {i} has seq {it.seq}"
        for it in items[1:]:
            if it.command in _NAV_WITH_LOCATION and self._has_location(it):
                x, y, _ = self._item_location(it)
                breach = self._zone_breach((x, y))
                if breach:
                    return FAILED, f"Mission: item {it.seq} is {breach}"
        running = self._nav is not None
        self.mission = items
        self._mission_done = False
        if self.mode == Mode.AUTO and self.armed and (running or self._flying()) and len(items) > 1:
            # A new mission in AUTO flies at once: from the current item if one was running (AP_Mission
            # reloads it), else from item 1 (a finished or stopped mission; MAVSDK's upload + start_mission).
            seq = min(max(1, self.mission_current), len(items) - 1) if running else 1
            self._auto_start(seq)
        else:
            if self.mode == Mode.AUTO and len(items) <= 1:
                self._nav = None
                self._hold_target()
            self.mission_current = 0
        return ACCEPTED, ""

    def set_mission_current(self, seq: int) -> tuple[int, str]:
        seq = int(seq)
        if seq < 0 or seq >= max(1, len(self.mission)):
            return DENIED, f"Mission: no item {seq}"
        seq = max(1, seq) if len(self.mission) > 1 else 0
        self._mission_done = False
        if self.mode == Mode.AUTO and self.armed and len(self.mission) > 1:
            self._auto_start(seq)
        else:
            self.mission_current = seq
            self.events.append(Event("mission_current", seq=seq))
        return ACCEPTED, ""

    def mission_start(self) -> tuple[int, str]:
        """MAV_CMD_MISSION_START: switch to AUTO and run from the current item."""
        if len(self.mission) <= 1:
            return DENIED, "Mission start failed: no mission"
        if self.mode != Mode.AUTO:
            return self.set_mode(Mode.AUTO)
        if self._mission_done:
            self.mission_current = 0
        self._auto_start()
        return ACCEPTED, ""

    # ----- fences -----
    def set_fence(self, items: list[MissionItem]) -> tuple[int, str]:
        """Replace the stored fence (a completed MAV_MISSION_TYPE_FENCE upload; see the module
        docstring for the items). Positions are global (degE7); altitudes are ignored."""
        items = list(items)
        excl: list = []
        incl: list = []
        i = 0
        while i < len(items):
            it = items[i]
            if it.seq != i:
                return FAILED, f"Fence: item {i} has seq {it.seq}"
            c = it.command
            if c in FENCE_COMMANDS and it.frame not in _GLOBAL_AMSL + _GLOBAL_REL:
                return FAILED, f"Fence: item {i} must be in a global frame (latitude, longitude), not frame {it.frame}"
            if c in (CMD_FENCE_POLYGON_INCLUSION, CMD_FENCE_POLYGON_EXCLUSION):
                n = int(it.param1)
                group = items[i:i + n]
                if n < 3 or len(group) < n or any(g.command != c or int(g.param1) != n for g in group):
                    return FAILED, f"Fence: polygon at item {i} needs {max(n, 3)} vertices of the same kind"
                from shapely.geometry import Polygon

                poly = Polygon([self._fence_xy(g) for g in group])
                if not poly.is_valid or poly.area <= 0:
                    return FAILED, f"Fence: polygon at item {i} is not a simple polygon"
                (incl if c == CMD_FENCE_POLYGON_INCLUSION else excl).append(poly)
                i += n
                continue
            if c in (CMD_FENCE_CIRCLE_INCLUSION, CMD_FENCE_CIRCLE_EXCLUSION):
                if not it.param1 > 0 or not math.isfinite(it.param1):
                    return FAILED, f"Fence: circle at item {i} needs a radius above 0 (param1)"
                (incl if c == CMD_FENCE_CIRCLE_INCLUSION else excl).append(circle(self._fence_xy(it), it.param1))
            elif c != CMD_FENCE_RETURN_POINT:
                return FAILED, f"Fence: item {i} (command {c}) is not a fence item"
            i += 1
        try:
            NoFly(excl, incl, 0.0)
        except NoFlyError as exc:
            return FAILED, f"Fence: {exc}"
        self.fence_items = items
        self._fence_zones = (excl, incl)
        self._nofly = None
        self._nofly_key = None
        return ACCEPTED, ""

    def _fence_xy(self, it: MissionItem) -> tuple[float, float]:
        cfg = self.cfg
        x, y, _ = geodetic_to_enu(it.x / 1e7, it.y / 1e7, cfg.home_alt_m, cfg.home_lat_deg, cfg.home_lon_deg,
                                  cfg.home_alt_m)
        return float(x), float(y)

    def _polygon_fence_on(self) -> bool:
        return self._p("FENCE_ENABLE") > 0.0 and bool(int(self._p("FENCE_TYPE")) & FENCE_TYPE_POLYGON)

    def _fence_nofly(self) -> NoFly | None:
        """The polygon fences as a :class:`NoFly` with OA_MARGIN_MAX as clearance (None: no zones)."""
        excl, incl = self._fence_zones
        if not excl and not incl:
            return None
        key = (self._p("OA_MARGIN_MAX"),)
        if self._nofly is None or self._nofly_key != key:
            self._nofly = NoFly(excl, incl, max(0.0, key[0]))
            self._nofly_key = key
        return self._nofly

    def _zone_breach(self, xy) -> str:
        """'inside a fence exclusion zone', 'outside the fence inclusion zones' or '' (polygon fences on)."""
        if not self._polygon_fence_on():
            return ""
        nf = self._fence_nofly()
        if nf is None or not nf.violates(xy):
            return ""
        inside_excl = not nf.blocked.is_empty and nf.blocked.contains(shapely_point(xy))
        return "inside a fence exclusion zone" if inside_excl else "outside the fence inclusion zones"

    def _oa_route(self, origin, dest) -> list:
        """Points (world ENU) to fly from ``origin`` to ``dest``, ``dest`` last: the route round the
        polygon fences with OA_TYPE 2, else ``[dest]``. Heights change linearly along the route."""
        if int(self._p("OA_TYPE")) != 2 or not self._polygon_fence_on():
            return [dest]
        nf = self._fence_nofly()
        if nf is None:
            return [dest]
        try:
            path = nf.route((origin[0], origin[1]), (dest[0], dest[1]))
        except NoFlyError as exc:
            self._text(f"OA: {exc}"[:50], SEV_WARNING)
            return [dest]
        if len(path) <= 2:
            return [dest]
        seg = [math.dist(a, b) for a, b in zip(path[:-1], path[1:])]
        total = sum(seg) or 1.0
        out, run = [], 0.0
        for (x, y), d in zip(path[1:-1], seg):
            run += d
            out.append((x, y, origin[2] + (dest[2] - origin[2]) * run / total))
        return out + [tuple(dest)]

    def _routed_track(self, dest, v_end: float = 0.0, origin=None, v_start: float = 0.0) -> tuple[Track, list]:
        """The first track of the way to ``dest`` and the rest as (point, end speed) pairs."""
        if origin is None:
            origin = self._track_origin()
        pts = self._oa_route(origin, dest)
        if len(pts) == 1:
            return self._new_track(dest, v_end=v_end, origin=origin, v_start=v_start), []
        legs = []
        prev = origin
        for k, q in enumerate(pts):
            ve = v_end if k == len(pts) - 1 else self._corner_speed(prev, q, pts[k + 1])
            legs.append((q, ve))
            prev = q
        q, ve = legs.pop(0)
        return self._new_track(q, v_end=ve, origin=origin, v_start=v_start), legs

    def _next_part(self, done: Track, route: list) -> Track:
        """The next part of a routed leg, from where the finished one ended."""
        q, ve = route.pop(0)
        return self._new_track(q, v_end=ve, origin=(done.dx, done.dy, done.dz), v_start=done.v_end)

    # ----- mission engine -----
    def _starts_with_takeoff(self) -> bool:
        idx = self._first_nav_index(max(1, self.mission_current) if not self._mission_done else 1)
        return idx is not None and self.mission[idx].command == CMD_NAV_TAKEOFF

    def _first_nav_index(self, start: int) -> int | None:
        for i in range(start, len(self.mission)):
            if self.mission[i].command < CMD_NAV_LAST:
                return i
        return None

    def _auto_start(self, seq: int | None = None) -> None:
        """Run the mission from ``seq`` (default: the current item; after completion: item 1)."""
        if seq is None:
            seq = 1 if self._mission_done or self.mission_current < 1 else self.mission_current
            self._mission_done = False
        self._carry_speed = 0.0
        self._nav = None
        if self._flying():
            self._hold_target()
        self._advance_to(seq)

    def _advance_to(self, seq: int) -> None:
        """Execute DO items from ``seq`` on and start the next NAV item (ArduPilot's AP_Mission order)."""
        n = len(self.mission)
        i = seq
        while i < n:
            it = self.mission[i]
            if it.command < CMD_NAV_LAST:
                self._start_nav(it)
                return
            self._do_command(it)
            i += 1
        self._mission_complete()

    def _mission_complete(self) -> None:
        """End of the item list: hold where the last item left the vehicle (landed ones are disarmed)."""
        self._nav = None
        self._mission_done = True
        self._text("Mission complete", SEV_INFO)
        if self._flying():
            self._hold_target()

    def _do_command(self, it: MissionItem) -> None:
        c = it.command
        if c == CMD_DO_CHANGE_SPEED:
            # param1 speed type (0 air, 1 ground: horizontal; 2 climb, 3 descent: not supported), param2 m/s.
            if int(it.param1) in (0, 1) and it.param2 > 0.0:
                self._speed_override = min(float(it.param2), 30.0)
            elif it.param2 > 0.0:
                self._text("Mission: climb/descent speed change not supported", SEV_WARNING)
        elif c == CMD_DO_MOUNT_CONTROL:
            # param1 pitch [deg], 0 = horizon, -90 = straight down (MAV_MOUNT_MODE_MAVLINK_TARGETING).
            self.set_gimbal_pitch(math.radians(90.0 + float(it.param1)))
        elif c == CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            if math.isfinite(it.param1):
                self.set_gimbal_pitch(math.radians(90.0 + float(it.param1)))
        else:
            self._text(f"Mission: command {c} not supported, skipped", SEV_WARNING)

    def _item_location(self, it: MissionItem) -> tuple[float, float, float]:
        """World ENU of a nav item; lat/lon 0 means here, altitude 0 means the current altitude."""
        cfg = self.cfg
        f = it.frame
        p = self._pt if self._flying() else self._pos
        if f in _GLOBAL_AMSL or f in _GLOBAL_REL:
            if int(it.x) == 0 and int(it.y) == 0:
                x, y = p[0], p[1]
            else:
                x, y, _ = geodetic_to_enu(it.x / 1e7, it.y / 1e7, cfg.home_alt_m,
                                          cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
            if it.z == 0.0:
                z = p[2]
            elif f in _GLOBAL_AMSL:
                z = float(it.z) - cfg.home_alt_m
            else:
                z = self._home[2] + float(it.z)
        elif f == FRAME_LOCAL_NED:
            x, y, z = float(it.y), float(it.x), -float(it.z)
        elif f == FRAME_LOCAL_ENU:
            x, y, z = float(it.x), float(it.y), float(it.z)
        else:  # MAV_FRAME_MISSION or unknown: no location
            x, y, z = p[0], p[1], p[2]
        return x, y, z

    def _has_location(self, it: MissionItem) -> bool:
        if it.frame in _GLOBAL_AMSL or it.frame in _GLOBAL_REL:
            return not (int(it.x) == 0 and int(it.y) == 0)
        return it.frame in (FRAME_LOCAL_NED, FRAME_LOCAL_ENU)

    def _next_nav_item(self, after: int) -> MissionItem | None:
        idx = self._first_nav_index(after + 1)
        return None if idx is None else self.mission[idx]

    def _start_nav(self, it: MissionItem) -> None:
        nav = _Nav(it.seq, it.command)
        self.mission_current = it.seq
        self.events.append(Event("mission_current", seq=it.seq))
        c = it.command
        if c in (CMD_NAV_WAYPOINT, CMD_NAV_SPLINE_WAYPOINT, CMD_NAV_LOITER_TIME, CMD_NAV_LOITER_UNLIM):
            dest = self._item_location(it)
            nav.dest = dest
            nav.hold_s = max(0.0, float(it.param1)) if c != CMD_NAV_LOITER_UNLIM else math.inf
            nav.radius = float(it.param2) if c != CMD_NAV_LOITER_TIME and it.param2 > 0.0 \
                else self._p("WPNAV_RADIUS") / 100.0
            origin = self._track_origin()
            v_end = 0.0
            if c in (CMD_NAV_WAYPOINT, CMD_NAV_SPLINE_WAYPOINT) and nav.hold_s == 0.0:
                nxt = self._next_nav_item(it.seq)
                if nxt is not None and nxt.command in (CMD_NAV_WAYPOINT, CMD_NAV_SPLINE_WAYPOINT):
                    there = self._item_location(nxt)
                    v_end = self._corner_speed(origin, dest, there)
                    # Look one leg further: pass this waypoint no faster than braking at WPNAV_ACCEL
                    # over the next leg allows for the speed at its end (a short leg into a sharp
                    # corner, e.g. the stop before a keep-out, is entered slowly, as S-curves do).
                    v_next = 0.0
                    nxt2 = self._next_nav_item(nxt.seq)
                    if nxt.param1 <= 0.0 and nxt2 is not None and nxt2.command in (CMD_NAV_WAYPOINT,
                                                                                   CMD_NAV_SPLINE_WAYPOINT):
                        v_next = self._corner_speed(dest, there, self._item_location(nxt2))
                    a = max(0.2, self._p("WPNAV_ACCEL") / 100.0)
                    v_end = min(v_end, math.sqrt(v_next * v_next + 2.0 * a * math.dist(dest[:2], there[:2])))
            nav.track, nav.route = self._routed_track(dest, v_end=v_end, origin=origin, v_start=self._carry_speed)
            self._carry_speed = 0.0
            nav.stage = "fly"
            self._face(origin, (nav.track.dx, nav.track.dy))
        elif c == CMD_NAV_TAKEOFF:
            x, y, _ = self._pos
            alt = float(it.z)
            z = alt - self.cfg.home_alt_m if it.frame in _GLOBAL_AMSL else self._home[2] + alt
            if it.frame in (FRAME_LOCAL_ENU,):
                z = alt
            elif it.frame == FRAME_LOCAL_NED:
                z = -alt
            nav.dest = (x, y, z)
            nav.stage = "climb"
            if self._landed:
                nav.track = self._new_track((x, y, z), origin=self._pos)
                self._takeoff_pending = True
                self._ground_since_ns = None
            else:
                o = self._track_origin()
                nav.track = self._new_track((o[0], o[1], max(z, o[2])), origin=o)
        elif c == CMD_NAV_LAND:
            if self._has_location(it) and self._flying():
                x, y, _ = self._item_location(it)
                nav.land_xy = (x, y)
                o = self._track_origin()
                nav.track, nav.route = self._routed_track((x, y, o[2]), origin=o)
                nav.stage = "fly"
            else:
                nav.stage = "descend"
        elif c == CMD_NAV_RETURN_TO_LAUNCH:
            nav = self._make_rtl(it.seq)
        else:
            self._text(f"Mission: nav command {c} not supported, skipped", SEV_WARNING)
            self._advance_to(it.seq + 1)
            return
        self._nav = nav
        self._track = None

    def _face(self, origin, dest) -> None:
        """WP_YAW_BEHAVIOR 1-3: point the nose (and the camera) along a leg longer than 2 m
        (ArduCopter turns to face the next waypoint; short hops keep the heading)."""
        if self._p("WP_YAW_BEHAVIOR") < 1.0:
            return
        dx, dy = dest[0] - origin[0], dest[1] - origin[1]
        if dx * dx + dy * dy < 4.0:
            return
        self._yaw_t = math.atan2(dy, dx)
        self._yaw_rate = 0.0

    def _corner_speed(self, t, here, nxt) -> float:
        """Speed to pass a waypoint at, from the turn angle onto the next leg (0 for >= 90 deg)."""
        ax, ay, az = here[0] - t[0], here[1] - t[1], here[2] - t[2]
        bx, by, bz = nxt[0] - here[0], nxt[1] - here[1], nxt[2] - here[2]
        na = math.sqrt(ax * ax + ay * ay + az * az)
        nb = math.sqrt(bx * bx + by * by + bz * bz)
        if na < 1e-6 or nb < 1e-6:
            return 0.0
        cos_t = (ax * bx + ay * by + az * bz) / (na * nb)
        return self._speed_xy() * max(0.0, cos_t) ** 2

    def _make_rtl(self, seq: int) -> _Nav:
        nav = _Nav(seq, CMD_NAV_RETURN_TO_LAUNCH)
        p = self._track_origin() if self._flying() else self._pos
        z = max(p[2], self._home[2] + self._p("RTL_ALT") / 100.0)
        if self._p("FENCE_ENABLE") > 0.0:
            # Never return above the altitude fence (ArduCopter keeps a margin below it).
            z = min(z, self._home[2] + max(self._p("FENCE_ALT_MAX") - 2.0, 1.0))
        nav.rtl_z = z
        nav.stage = "climb"
        nav.track = self._new_track((p[0], p[1], z), origin=p) if abs(z - p[2]) > 0.05 else None
        nav.land_xy = (self._home[0], self._home[1])
        return nav

    def _nav_complete(self, nav: _Nav) -> None:
        """A mission nav item is done: tell the GCS and go on with the next item."""
        if nav.seq < 0:
            return
        self._text(f"Reached command #{nav.seq}", SEV_INFO)
        self.events.append(Event("mission_item_reached", seq=nav.seq))
        if self.mode == Mode.AUTO:
            if self.armed:
                self._advance_to(nav.seq + 1)
            else:  # landed and disarmed: the mission ends here
                self._mission_complete()

    # ----- the periodic step -----
    def step(self, sensors: Sensors) -> tuple[tuple[float, float, float, float], float]:
        """One sync period: returns (motor commands 0..1 in quad-X order, gimbal pitch command rad)."""
        self.sensors = sensors
        now = sensors.sim_time_ns
        self._now_ns = now
        pos = _vec3(sensors.position_m)
        vel = _vec3(sensors.velocity_m_s)
        self._pos = pos
        self._vel = vel
        q = sensors.quaternion_wxyz
        if type(q) is tuple:
            qw, qx, qy, qz = q
        else:
            qw, qx, qy, qz = (float(v) for v in (q.tolist() if hasattr(q, "tolist") else q))
        self._yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        self._tilt_cos = 1.0 - 2.0 * (qx * qx + qy * qy)  # cosine of the angle between body z and up
        on_ground = bool(sensors.on_ground)
        self._on_ground = on_ground
        if self._first_ns is None:
            self._first_ns = now
            self._set_home(pos)
            self._yaw_t = self._yaw
            self._hold_here()
        if not self.armed:
            self._last_motors = self.ctrl.idle(0.0)
            return self._last_motors, self._gimbal

        self._land_detector(on_ground, vel, now)
        self._crash_check(now)
        if not self.armed:  # landed in LAND / RTL, or crashed
            self._last_motors = self.ctrl.idle(0.0)
            return self._last_motors, self._gimbal
        if self._flying():
            self._fence_check()
            self._battery_check()

        mode = self.mode
        if mode == Mode.GUIDED:
            self._run_guided()
        elif mode == Mode.AUTO:
            self._run_auto()
        elif mode == Mode.RTL or mode == Mode.LAND:
            self._run_nav_sequence()
        elif mode == Mode.LOITER or mode == Mode.BRAKE:
            self._run_hold()
        else:  # STABILIZE without a pilot: level, hold altitude
            self._pt[0], self._pt[1] = pos[0], pos[1]
            self._vff = (vel[0], vel[1], 0.0)
            self._aff = (0.0, 0.0, 0.0)
            c = self.ctrl
            c.i_x = c.i_y = c.d_x = c.d_y = 0.0
        if not self.armed:
            self._last_motors = self.ctrl.idle(0.0)
            return self._last_motors, self._gimbal

        if self._landed and not self._takeoff_pending:
            # Ground idle; ArduCopter's auto-disarm after DISARM_DELAY.
            if self._ground_since_ns is None:
                self._ground_since_ns = now
            nav = self._nav
            if mode == Mode.LAND or mode == Mode.RTL or (
                    mode == Mode.AUTO and nav is not None and nav.cmd in (CMD_NAV_LAND, CMD_NAV_RETURN_TO_LAUNCH)):
                self._disarm("Disarming motors: landed")
                if mode == Mode.AUTO:
                    self._nav = None
                    self._nav_complete(nav)
                self._last_motors = self.ctrl.idle(0.0)
                return self._last_motors, self._gimbal
            delay = self._p("DISARM_DELAY")
            if delay > 0.0 and now - self._ground_since_ns >= delay * 1e9:
                self._disarm("Disarming motors: auto disarm")
                self._last_motors = self.ctrl.idle(0.0)
                return self._last_motors, self._gimbal
            self._hold_here()
            self._yaw_t = self._yaw
            self.ctrl.reset()
            self._last_motors = self.ctrl.idle(SPIN_ARMED)
            return self._last_motors, self._gimbal
        self._ground_since_ns = None

        p = self.params
        sp = self._speed_xy()
        up = p.get("WPNAV_SPEED_UP", 250.0) / 100.0
        dn = max(p.get("WPNAV_SPEED_DN", 150.0) / 100.0, p.get("LAND_SPEED_HIGH", 0.0) / 100.0)
        gn = self.ctrl.gains
        gn.pos_xy_p = p.get("PSC_POSXY_P", 1.5)
        gn.vel_xy_p = p.get("PSC_VELXY_P", 4.0)
        gn.vel_xy_i = p.get("PSC_VELXY_I", 1.0)
        gn.pos_z_p = p.get("PSC_POSZ_P", 1.0)
        gn.vel_z_p = p.get("PSC_VELZ_P", 4.0)
        gn.vel_z_i = p.get("PSC_VELZ_I", 2.0)
        gn.ang_roll_p = p.get("ATC_ANG_RLL_P", 5.5)
        gn.ang_pitch_p = p.get("ATC_ANG_PIT_P", 5.5)
        gn.ang_yaw_p = p.get("ATC_ANG_YAW_P", 2.0)
        gn.rate_roll_p = p.get("ATC_RAT_RLL_P", 18.0)
        gn.rate_pitch_p = p.get("ATC_RAT_PIT_P", 18.0)
        gn.rate_yaw_p = p.get("ATC_RAT_YAW_P", 8.0)
        gn.accel_xy_max = max(0.5, p.get("WPNAV_ACCEL", 250.0) / 100.0) * 2.0
        angle_max = math.radians(min(max(p.get("ANGLE_MAX", 3000.0), 1000.0), 8000.0) / 100.0)
        if self._yaw_rate != 0.0:
            self._yaw_t = (self._yaw_t + self._yaw_rate * self._dt + math.pi) % (2.0 * math.pi) - math.pi
        integrate = not on_ground
        motors = self.ctrl.update(pos, vel, (qw, qx, qy, qz), _vec3(sensors.angular_velocity_rad_s),
                                  self._pt, self._vff, self._aff, self._yaw_t, self._yaw_rate,
                                  1.5 * sp + 1.0, 1.5 * up + 0.5, 1.5 * dn + 0.5, angle_max, integrate,
                                  _vec3(sensors.specific_force_m_s2))
        self._last_motors = motors
        return motors, self._gimbal

    # ----- flight state -----
    def _land_detector(self, on_ground: bool, vel, now: int) -> None:
        if self._landed:
            if self._takeoff_pending:
                if not on_ground:
                    if self._air_ns is None:
                        self._air_ns = now
                    if now - self._air_ns >= LIFTOFF_S * 1e9:
                        self._landed = False
                        self._takeoff_pending = False
                        self._air_ns = None
                        self._touch_ns = None
                else:
                    self._air_ns = None
            return
        if on_ground and abs(vel[2]) < 0.3 and vel[0] * vel[0] + vel[1] * vel[1] < 0.5:
            if self._touch_ns is None:
                self._touch_ns = now
            if now - self._touch_ns >= TOUCHDOWN_S * 1e9:
                self._touchdown()
        else:
            self._touch_ns = None

    def _crash_check(self, now: int) -> None:
        """ArduCopter's crash check: leaning far beyond ANGLE_MAX for 2 s disarms."""
        limit = math.cos(min(math.radians(self._p("ANGLE_MAX") / 100.0 + 30.0), math.pi * 0.75))
        if self._tilt_cos >= limit:
            self._crash_ns = None
            return
        if self._crash_ns is None:
            self._crash_ns = now
        elif now - self._crash_ns >= CRASH_CHECK_NS:
            self._crash_ns = None
            self._disarm("Crash: Disarming", SEV_CRITICAL)

    def _touchdown(self) -> None:
        self._landed = True
        self._touch_ns = None
        self._ground_since_ns = self._now_ns
        self._track = None
        self.ctrl.reset()
        nav = self._nav
        landing = nav is not None and (nav.cmd == CMD_NAV_LAND or nav.cmd == CMD_NAV_RETURN_TO_LAUNCH)
        if self.mode == Mode.LAND or self.mode == Mode.RTL or (self.mode == Mode.AUTO and landing):
            self._text("Land complete", SEV_INFO)
            self._disarm("Disarming motors: landed")
            if self.mode == Mode.AUTO and nav is not None:
                self._nav = None
                self._nav_complete(nav)

    def _breach_kind(self, home, p=None) -> str:
        """The fence ``p`` (default: the vehicle's position, world ENU) breaches: 'circle',
        'altitude', 'polygon' or ''."""
        p = self._pos if p is None else p
        kinds = int(self._p("FENCE_TYPE"))
        dx = p[0] - home[0]
        dy = p[1] - home[1]
        r = self._p("FENCE_RADIUS")
        if kinds & FENCE_TYPE_CIRCLE and dx * dx + dy * dy > r * r:
            return "circle"
        if kinds & FENCE_TYPE_ALT_MAX and p[2] - home[2] > self._p("FENCE_ALT_MAX"):
            return "altitude"
        if self._zone_breach((p[0], p[1])):
            return "polygon"
        return ""

    def _destination_breach(self, dest) -> str:
        """Why a GUIDED destination (world ENU) is outside the polygon fences, or '' (ArduCopter's
        check_destination_within_fence, for the polygon fences only: a target beyond the circle or
        altitude fence is still flown, and its breach takes FENCE_ACTION)."""
        return self._zone_breach((dest[0], dest[1]))

    def _fence_check(self) -> None:
        if self._p("FENCE_ENABLE") <= 0.0:
            self._fence_tripped = False
            return
        kind = self._breach_kind(self._home)
        if not kind:
            self._fence_tripped = False
            return
        if self._fence_tripped:
            return
        self._fence_tripped = True
        action = int(self._p("FENCE_ACTION"))
        new = None if action == 0 else {2: Mode.LAND, 4: Mode.BRAKE}.get(action, Mode.RTL)
        self._text(f"Fence Breach: {kind}" + (f", {new.name}" if new else ""), SEV_CRITICAL)
        if new is not None and self.mode not in (Mode.RTL, Mode.LAND) and self.mode != new:
            self.mode = new
            self._speed_override = None
            self._enter_mode(new)

    def _battery_check(self) -> None:
        """Low and critical battery failsafes, once each per flight (ArduCopter's BATT_FS_*_ACT)."""
        s = self.sensors
        if s is None:
            return
        pct = s.battery_remaining * 100.0
        for level, threshold, act in (("critical", "BATT_CRT", "BATT_FS_CRT_ACT"), ("low", "BATT_LOW", "BATT_FS_LOW_ACT")):
            if pct > self._p(threshold) or level in self._batt_failsafe:
                continue
            self._batt_failsafe.add(level)
            if level == "critical":
                self._batt_failsafe.add("low")
            action = int(self._p(act))
            new = {1: Mode.LAND, 2: Mode.RTL}.get(action)
            self._text(f"Battery {level} ({pct:.0f}%)" + (f", {new.name}" if new else ""), SEV_CRITICAL)
            if new is not None and self.mode != new and not (new == Mode.RTL and self.mode == Mode.LAND):
                self.mode = new
                self._speed_override = None
                self._enter_mode(new)
            return

    @property
    def battery_time_remaining_s(self) -> float | None:
        """Flight time left at the present power draw [s] (None before the first sample or at zero power)."""
        s = self.sensors
        if s is None:
            return None
        power_w = s.battery_voltage_v * s.battery_current_a
        if power_w <= 1.0:
            return None
        return s.battery_remaining * self._p("BATT_CAPACITY") * 3600.0 / power_w

    @property
    def battery_range_m(self) -> float | None:
        """Distance left at the present power draw and cruise speed [m]."""
        t = self.battery_time_remaining_s
        return None if t is None else t * self._speed_xy()

    # ----- mode runners (set the position target / feed-forward) -----
    def _follow(self, track: Track) -> None:
        # The track scaler waits for a lagging vehicle, but not for one still on the ground.
        vel = None if self._landed else self._vel
        pt, vff, aff = track.advance(self._dt, self._pos, vel, self.ctrl.gains.pos_xy_p)
        self._pt = [pt[0], pt[1], pt[2]]
        self._vff = vff
        self._aff = aff

    def _run_hold(self) -> None:
        if self._track is not None:
            self._follow(self._track)
            if self._track.done:
                self._hold_target()
        else:
            self._vff = (0.0, 0.0, 0.0)
            self._aff = (0.0, 0.0, 0.0)

    def _run_guided(self) -> None:
        g = self._guided
        now = self._now_ns
        if self._yaw_rate != 0.0 and now - self._guided_yaw_rate_ns > GUIDED_VEL_TIMEOUT_NS:
            self._yaw_rate = 0.0
        if g == "vel" or g == "posvel":
            if now - self._guided_vel_ns > GUIDED_VEL_TIMEOUT_NS:
                self._guided = "hold"
                self._hold_target()
                return
            dt = self._dt
            aff = (0.0, 0.0, 0.0)
            if g == "vel":
                # Shape the velocity request with the acceleration and jerk limits (as ArduCopter does).
                want = self._guided_vel
                v0 = self._guided_vcmd
                a0 = self._guided_acmd
                ah = max(0.2, self._p("WPNAV_ACCEL") / 100.0) / math.sqrt(2.0)
                az = max(0.2, self._p("WPNAV_ACCEL_Z") / 100.0)
                v = [0.0, 0.0, 0.0]
                a = [0.0, 0.0, 0.0]
                for i in range(3):
                    amax = ah if i < 2 else az
                    ai = shape_accel(want[i] - v0[i], a0[i], amax, JERK_M_S3, dt)
                    a[i] = ai
                    v[i] = v0[i] + ai * dt
                v = tuple(v)
                aff = tuple(a)
                self._guided_vcmd = v
                self._guided_acmd = aff
            else:
                v = self._guided_vel
            pt = self._pt
            if self._fence_zones[0] or self._fence_zones[1]:
                nxt = (pt[0] + v[0] * dt, pt[1] + v[1] * dt)
                nf = self._fence_nofly()
                if nf is not None and self._polygon_fence_on():
                    gap = nf.gap(nxt)  # (not ``g``: that is the guided kind, tested below)
                    if gap < self._p("FENCE_MARGIN") and gap < nf.gap((pt[0], pt[1])):
                        v = (0.0, 0.0, v[2])  # AC_Avoid: no closer than the margin (moving away is allowed)
                    if g == "vel":
                        self._guided_vcmd = v
            pt[0] += v[0] * dt
            pt[1] += v[1] * dt
            pt[2] += v[2] * dt
            if g == "vel":
                # Keep the integrated target within a leash of the vehicle.
                p = self._pos
                for i in range(3):
                    lim = 2.0 if i < 2 else 1.0
                    d = pt[i] - p[i]
                    if d > lim:
                        pt[i] = p[i] + lim
                    elif d < -lim:
                        pt[i] = p[i] - lim
            self._vff = v
            self._aff = aff
            return
        if self._track is not None:
            self._follow(self._track)
            if self._track.done and g == "pos" and self._guided_route:
                self._track = self._next_part(self._track, self._guided_route)
            elif self._track.done and (g != "takeoff" or self._pos[2] > self._track.dz - 0.5):
                self._hold_target()
                self._guided = "hold"
        else:
            self._vff = (0.0, 0.0, 0.0)
            self._aff = (0.0, 0.0, 0.0)

    def _run_auto(self) -> None:
        nav = self._nav
        if nav is None:  # mission complete (or none): hold
            self._run_hold()
            return
        c = nav.cmd
        if c == CMD_NAV_LAND or c == CMD_NAV_RETURN_TO_LAUNCH:
            self._run_nav_sequence()
            return
        if c == CMD_NAV_TAKEOFF:
            if nav.track is not None:
                self._follow(nav.track)
            if (nav.track is None or nav.track.done) and not self._landed and self._pos[2] > nav.dest[2] - 0.5:
                self._nav = None
                self._hold_target()
                self._nav_complete(nav)
            return
        # Waypoint-like: fly the leg (each part of a routed one), then hold the time at the point.
        tr = nav.track
        self._follow(tr)
        if not tr.done:
            return
        if nav.route:
            nav.track = self._next_part(tr, nav.route)
            self._face((tr.dx, tr.dy), (nav.track.dx, nav.track.dy))
            return
        if nav.reached_ns is None:
            p, d = self._pos, nav.dest
            if (p[0] - d[0]) ** 2 + (p[1] - d[1]) ** 2 + (p[2] - d[2]) ** 2 > nav.radius * nav.radius:
                return
            nav.reached_ns = self._now_ns
        if self._now_ns - nav.reached_ns >= nav.hold_s * 1e9:
            self._carry_speed = tr.v_end
            self._track = None
            self._pt = [nav.dest[0], nav.dest[1], nav.dest[2]]
            self._vff = (0.0, 0.0, 0.0)
            self._aff = (0.0, 0.0, 0.0)
            self._nav = None
            self._nav_complete(nav)

    def _fly_to_land_point(self, nav) -> None:
        """Follow the track; within 1 m of the landing point at its end, start the descent."""
        self._follow(nav.track)
        if nav.track.done and nav.route:
            nav.track = self._next_part(nav.track, nav.route)
            return
        p = self._pos
        dx, dy = p[0] - nav.land_xy[0], p[1] - nav.land_xy[1]
        if nav.track.done and dx * dx + dy * dy < 1.0:
            nav.stage = "descend"
            nav.track = None

    def _run_nav_sequence(self) -> None:
        """RTL (climb, return, land) and LAND (optionally fly to the point first, then descend)."""
        nav = self._nav
        if nav is None:
            self._run_hold()
            return
        if nav.cmd == CMD_NAV_RETURN_TO_LAUNCH:
            if nav.stage == "climb":
                if nav.track is not None:
                    self._follow(nav.track)
                if nav.track is None or (nav.track.done and abs(self._pos[2] - nav.rtl_z) < 1.0):
                    o = self._track_origin()
                    nav.track, nav.route = self._routed_track((nav.land_xy[0], nav.land_xy[1], nav.rtl_z), origin=o)
                    nav.stage = "return"
                return
            if nav.stage == "return":
                self._fly_to_land_point(nav)
                return
        elif nav.stage == "fly":
            self._fly_to_land_point(nav)
            return
        # Descend: hold the horizontal point, integrate the vertical target down.
        if nav.land_xy is None:
            nav.land_xy = (self._pt[0], self._pt[1])
        h = self._height()
        if h > LAND_ALT_LOW_M:
            high = self._p("LAND_SPEED_HIGH")
            v = (high if high > 0.0 else self._p("WPNAV_SPEED_DN")) / 100.0
        else:
            v = self._p("LAND_SPEED") / 100.0
        v = max(v, 0.1)
        pt = self._pt
        pt[0], pt[1] = nav.land_xy
        z = pt[2] - v * self._dt
        zmin = self._pos[2] - 1.0
        pt[2] = z if z > zmin else zmin
        self._vff = (0.0, 0.0, -v)
        self._aff = (0.0, 0.0, 0.0)

    # ----- telemetry the endpoint reads -----
    @property
    def landed(self) -> bool:
        return (not self.armed) or self._landed

    @property
    def mission_complete(self) -> bool:
        """The mission ran to its end (AP_Mission's MISSION_COMPLETE) and has not been restarted."""
        return self._mission_done

    @property
    def mission_running(self) -> bool:
        """AUTO is flying the mission (AP_Mission's MISSION_RUNNING)."""
        return self.mode == Mode.AUTO and self._nav is not None

    @property
    def home_geodetic(self) -> tuple[float, float, float]:
        """Home (lat deg, lon deg, alt m AMSL)."""
        c = self.cfg
        h = self._home
        return enu_to_geodetic(h[0], h[1], h[2], c.home_lat_deg, c.home_lon_deg, c.home_alt_m)

    @property
    def target_speed_m_s(self) -> float:
        return self._speed_xy()

    @property
    def motors(self) -> tuple[float, float, float, float]:
        """The last motor commands step() returned."""
        return self._last_motors

    @property
    def gimbal_pitch_cmd_rad(self) -> float:
        return self._gimbal

    @property
    def position_target_enu(self) -> tuple[float, float, float]:
        """The position controller's current target (world ENU)."""
        return (self._pt[0], self._pt[1], self._pt[2])

    @property
    def flying(self) -> bool:
        return self._flying()

    @property
    def homeward(self) -> bool:
        """Armed and on the way home or down: RTL or LAND, or an AUTO mission at its RTL or LAND item."""
        if not self.armed:
            return False
        if self.mode in (Mode.RTL, Mode.LAND):
            return True
        return (self.mode == Mode.AUTO and self._nav is not None
                and self._nav.cmd in (CMD_NAV_RETURN_TO_LAUNCH, CMD_NAV_LAND))

    def fence_breached(self) -> bool:
        if self._p("FENCE_ENABLE") <= 0.0 or self.sensors is None:
            return False
        return bool(self._breach_kind(self._home))

"""The companion-computer mission layer: flies one UAV through MAVLink only (the paper's DroneKit layer).

It owns a pymavlink connection (``udpin:127.0.0.1:<mission_port>``, system =
UAV number, component 191 = MAV_COMP_ID_ONBOARD_COMPUTER) and never touches
the autopilot object. One :meth:`MissionLayer.step` is one deterministic
exchange with the autopilot's MAVLink endpoint (see
:mod:`services.uav_agent.mavlink_endpoint`):

1. read, blocking, every message up to the autopilot's marker
   TIMESYNC(tc1=0, ts1=sim_time_ns) and update the vehicle view (mode and
   armed state from HEARTBEAT only, as every real GCS does; position from
   GLOBAL_POSITION_INT; home from HOME_POSITION; mission progress; ACKs);
2. advance the plan by at most one protocol step (send a command, answer a
   mission request...);
3. end its own batch with the same marker.

Plans are the swappable part: :class:`IdlePlan` (only the exchange) and
:class:`SquarePlan` (take off, fly a square as an AUTO mission, land). Their
timeouts and hold times count simulation time (``sim_time_ns`` of the step).

The vehicle view, the plans' base class and the vehicle link (shared with the GCS) are in
:mod:`shared.vehicle_link`; mission items, modes and QGC WPL 110 files in :mod:`shared.mission`.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import time

from shared import geometry
from shared.nofly import track_setpoint
# The mission vocabulary and the vehicle link are shared with the GCS (shared/); their names stay
# importable here for the agent's modules.
from shared.mission import (  # noqa: F401
    MODE_AUTO, MODE_GUIDED, MODE_LAND, MODE_RTL, MissionItem, load_qgc_wpl, write_qgc_wpl,
)
from shared.vehicle_link import (  # noqa: F401
    AUTOPILOT_COMPONENT, COMMAND_RETRY_NS, RETRY_AFTER_DENIAL_NS, STATE_TIMEOUT_NS, UPLOAD_MAX_TRIES,
    UPLOAD_TIMEOUT_NS, Plan, VehicleLink, VehicleView,
)
from services.uav_agent.mavlink_endpoint import RCVBUF_BYTES

# pymavlink picks MAVLink 2 from this variable (and sets it itself when it first hears MAVLink 2).
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

log = logging.getLogger("mtst.uav_agent.mission_layer")

COMPONENT_ID = mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
ALTITUDE_TOLERANCE_M = 0.3



class MissionLayerError(RuntimeError):
    """The exchange with the autopilot broke down (no marker in time, out of step)."""


class IdlePlan(Plan):
    """Does nothing but the exchange (the vehicle is left to external MAVLink tools)."""

    phase = "idle"

    def advance(self, layer: "MissionLayer", now_ns: int) -> None:
        return


class EnergyReturnPlan(Plan):
    """Wraps another plan: the energy-aware return of a searching UAV (``search.return_reserve``).

    While the vehicle flies its mission in AUTO, each exchange estimates the energy to fly home
    from what MAVLink shows: SYS_STATUS's charge and draw (voltage x current), the distance from
    GLOBAL_POSITION_INT to HOME_POSITION at the cruise speed (round the keep-outs, with ``nofly``),
    then the RTL climb and the descent.
    When the charge less ``MARGIN`` times that energy would fall below the reserve, it commands
    RTL (MAV_CMD_NAV_RETURN_TO_LAUNCH): the UAV leaves its sweep at the current item and lands
    home with the reserve left, before the autopilot's fixed BATT_LOW failsafe would have sent it
    home from wherever it was (possibly too far to make it). The GCS sees it leave AUTO and land,
    and re-plans the rest of the sweep. Once per flight: re-armed (a new sortie), it watches again.
    ``returns`` records (sim_time_ns, charge, distance home [m], energy home [Wh]).
    """

    MARGIN = 1.2  # on the estimated energy home (wind, the draw varying along the way)

    def __init__(self, inner: Plan, reserve: float, capacity_wh: float, speed_m_s: float,
                 rtl_alt_m: float = 15.0, descent_m_s: float = 1.0, nofly=None,
                 origin: tuple[float, float, float] | None = None):
        self.inner = inner
        # Keep-outs (shared.nofly.NoFly in the world frame, whose geodetic origin is ``origin``):
        # the way home is the route round them, as the autopilot's RTL flies it.
        self.nofly = nofly if nofly is not None and not nofly.empty and origin is not None else None
        self.origin = origin
        self.reserve = float(reserve)
        self.capacity_j = float(capacity_wh) * 3600.0
        self.speed_m_s = max(0.5, float(speed_m_s))
        self.rtl_alt_m = float(rtl_alt_m)
        self.descent_m_s = float(descent_m_s)
        self.phase = inner.phase
        self.finished = False
        self.error = None
        self.returning = False  # RTL commanded this flight
        self.returns: list[tuple[int, float, float, float]] = []

    def energy_home_j(self, v: VehicleView) -> tuple[float, float] | None:
        """(distance home [m], energy to get there and land [J]) from the vehicle view, or None."""
        if (v.home is None or not v.has_position or v.battery_power_w is None or v.battery_power_w <= 1.0
                or v.rel_alt_m is None):
            return None
        e, n, _ = geometry.geodetic_to_enu(v.lat_deg, v.lon_deg, v.home[2], *v.home)
        dist = math.hypot(e, n)
        if self.nofly is not None:
            o = self.origin
            px, py, _ = geometry.geodetic_to_enu(v.lat_deg, v.lon_deg, o[2], *o)
            hx, hy, _ = geometry.geodetic_to_enu(v.home[0], v.home[1], o[2], *o)
            try:
                dist = max(dist, self.nofly.route_length((px, py), (hx, hy)))
            except ValueError:  # no route (NoFlyError): the straight distance
                pass
        alt = max(v.rel_alt_m, self.rtl_alt_m)
        t = dist / self.speed_m_s + (alt - v.rel_alt_m) / self.descent_m_s + alt / self.descent_m_s
        return dist, v.battery_power_w * t

    def advance(self, layer: "VehicleLink", now_ns: int) -> None:
        v = layer.vehicle
        if not v.armed:
            self.returning = False
        elif (not self.returning and v.mode == MODE_AUTO and (v.rel_alt_m or 0.0) > 2.0
              and v.battery_remaining is not None):
            est = self.energy_home_j(v)
            if est is not None and v.battery_remaining - self.MARGIN * est[1] / self.capacity_j <= self.reserve:
                self.returning = True
                self._goto("energy_return")
                self.returns.append((now_ns, v.battery_remaining, est[0], est[1] / 3600.0))
                log.warning("UAV %d: %.0f %% left, %.0f m from home (%.1f Wh to get there): energy-aware "
                            "return (RTL) at mission item %d", layer.uav_id, 100 * v.battery_remaining, est[0],
                            est[1] / 3600.0, v.mission_seq)
        if self.returning and v.armed and v.mode == MODE_AUTO:
            self._command_step(layer, now_ns, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, (),
                               lambda: v.mode in (MODE_RTL, MODE_LAND))
            return
        self.inner.advance(layer, now_ns)
        self.phase, self.finished, self.error = self.inner.phase, self.inner.finished, self.inner.error
        if self.returning:
            self.phase = "energy_return"


class SquarePlan(Plan):
    """GUIDED, arm, take off, hover, then an AUTO mission around a square, land, done when disarmed.

    The square's corners are (+side, 0), (+side, +side), (0, +side), (0, 0) in
    ENU metres from the take-off point (home), each with a hold of ``hover_s``;
    a DO_CHANGE_SPEED sets the cruise speed and the last item lands.
    """

    def __init__(self, altitude_m: float, side_m: float, speed_m_s: float, hover_s: float):
        self.altitude_m = float(altitude_m)
        self.side_m = float(side_m)
        self.speed_m_s = float(speed_m_s)
        self.hover_s = float(hover_s)
        self.phase = "wait_vehicle"
        self.finished = False
        self.error = None
        self._hover_start_ns: int | None = None

    def mission_items(self, home: tuple[float, float, float]) -> list[MissionItem]:
        lat0, lon0, alt0 = home
        items = [MissionItem(seq=0, frame=mav.MAV_FRAME_GLOBAL, command=mav.MAV_CMD_NAV_WAYPOINT,
                             x=int(round(lat0 * 1e7)), y=int(round(lon0 * 1e7)), z=alt0),
                 MissionItem(seq=1, frame=mav.MAV_FRAME_MISSION, command=mav.MAV_CMD_DO_CHANGE_SPEED,
                             param1=1.0, param2=self.speed_m_s, param3=-1.0)]
        s = self.side_m
        for east, north in ((s, 0.0), (s, s), (0.0, s), (0.0, 0.0)):
            lat, lon, _ = geometry.enu_to_geodetic(east, north, 0.0, lat0, lon0, alt0)
            items.append(MissionItem(seq=len(items), frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                     command=mav.MAV_CMD_NAV_WAYPOINT, param1=self.hover_s,
                                     x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=self.altitude_m))
        items.append(MissionItem(seq=len(items), frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                 command=mav.MAV_CMD_NAV_LAND, x=int(round(lat0 * 1e7)),
                                 y=int(round(lon0 * 1e7)), z=0.0))
        return items

    def advance(self, layer: "MissionLayer", now_ns: int) -> None:
        v = layer.vehicle
        if self.phase == "wait_vehicle":
            if v.heartbeat and v.has_position and v.home is not None:
                self._goto("guided")
        elif self.phase == "guided":
            if self._command_step(layer, now_ns, mav.MAV_CMD_DO_SET_MODE,
                                  (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED),
                                  lambda: v.mode == MODE_GUIDED):
                self._goto("arm")
        elif self.phase == "arm":
            if v.mode != MODE_GUIDED:
                self._goto("guided")
            elif self._command_step(layer, now_ns, mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), lambda: v.armed):
                self._goto("takeoff")
        elif self.phase == "takeoff":
            if not v.armed:
                self._goto("arm")  # e.g. disarmed again before the take-off command arrived
            elif v.mode != MODE_GUIDED:
                self._goto("guided")
            elif self._command_step(layer, now_ns, mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, self.altitude_m),
                                    lambda: self._accepted):
                self._goto("climb")
        elif self.phase == "climb":
            if not v.armed:
                self._goto("arm")
            elif v.rel_alt_m is not None and abs(v.rel_alt_m - self.altitude_m) < ALTITUDE_TOLERANCE_M:
                self._hover_start_ns = now_ns
                self._goto("hover")
        elif self.phase == "hover":
            if now_ns - self._hover_start_ns >= int(self.hover_s * 1e9):
                layer.start_upload(self.mission_items(v.home))
                self._goto("upload")
        elif self.phase == "upload":
            up = layer.upload
            if up is not None and up.state == "accepted":
                self._goto("auto")
            elif up is not None and up.state == "failed":
                self.error = f"mission upload failed: {up.detail}"
                self._goto("failed")
        elif self.phase == "auto":
            if self._command_step(layer, now_ns, mav.MAV_CMD_DO_SET_MODE,
                                  (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_AUTO), lambda: v.mode == MODE_AUTO):
                self._goto("mission")
        elif self.phase == "mission":
            if not v.armed:
                self.finished = True
                self._goto("done")


class TrackingPlan(Plan):
    """Wraps another plan: on a track from the onboard tracker, take the vehicle (GUIDED) and fly the
    tracker's setpoints; when the tracker gives up, hand it back (AUTO resumes the search mission
    at its current item) and let the wrapped plan go on.

    ``layer.tracker`` holds the latest :class:`shared.messages.TrackerReport` (the agent sets it
    before each exchange), ``layer.coop`` the cooperative layer's
    :class:`services.uav_agent.coop.Command` (or None): 'guided' (an assist search or a handover
    approach, flown when the tracker has no track of its own), 'rtl' (the track was handed
    over: return home and land, ending this sortie) or 'search' (another UAV holds the target: ignore the
    tracker's setpoints and search on). A UAV on the ground after its sortie takes off again for a
    'guided' task (launch_*); when that task ends it returns home and lands (return) instead of
    resuming a mission that is over, and can be launched again. Phases: the wrapped plan's, or
    launch_* / engage / track / resume / return / reengage / home. ``engagements`` counts take-overs; ``events`` records (sim_time_ns, what).

    ``sorties``: the vehicle is flown by others (the GCS's search sorties, external tools), so
    landing after 'home' is not the end: the plan hands the vehicle back to the wrapped one (its
    energy-aware return watches the next sortie, and a track takes it over again). Without it
    (the mission layer's own mission, e.g. the square) 'home' ends the plan.

    ``nofly`` (a :class:`shared.nofly.NoFly` in the world frame, whose geodetic origin is
    ``origin``): the tracker's setpoints are flown round the keep-outs
    (:func:`shared.nofly.track_setpoint`, at up to ``speed_m_s`` [m/s]): a setpoint nearer to one
    than its clearance is held at the clearance, and one on its far side is reached by the
    shortest route round it. ``steered`` counts the setpoints held and routed.
    """

    SETPOINT_MASK = 0b0000_1001_1100_0000  # position + velocity + yaw: ignore acceleration and yaw rate
    GIMBAL_STEP_RAD = math.radians(0.5)

    def __init__(self, inner: Plan, sorties: bool = False, nofly=None,
                 origin: tuple[float, float, float] | None = None, speed_m_s: float = 8.0):
        self.inner = inner
        self.sorties = bool(sorties)
        self.nofly = nofly if nofly is not None and not nofly.empty and origin is not None else None
        self.origin = origin
        self.speed_m_s = float(speed_m_s)
        self.steered = {"held": 0, "routed": 0}
        self.phase = inner.phase
        self.finished = False
        self.error = None
        self.mode: str = "inner"  # inner | launch_* | engage | track | resume | return | reengage | home
        self._relaunched = False  # took off again, from the ground, for a cooperative task
        self.engagements = 0
        self.events: list[tuple[int, str]] = []
        self._gimbal_sent: float | None = None

    def _set(self, mode: str, now_ns: int) -> None:
        self.mode = mode
        self.events.append((now_ns, mode))
        self._goto(mode)

    def advance(self, layer: "VehicleLink", now_ns: int) -> None:
        rep = getattr(layer, "tracker", None)
        coop = getattr(layer, "coop", None)
        # 'search': another UAV holds the target this tracker sees; do not follow it. An 'override'
        # guided command is flown even while the tracker tracks (the fleet gave that track to another UAV).
        release = coop is not None and (coop.kind == "search" or getattr(coop, "override", False))
        track = rep is not None and rep.guidance == "track" and rep.setpoint_position_m is not None and not release
        v = layer.vehicle
        if coop is not None and coop.kind == "rtl" and self.mode != "home":
            self._set("home", now_ns)
        elif self.mode in ("engage", "track", "resume") and v.mode in (MODE_RTL, MODE_LAND):
            # The autopilot went home on its own (battery failsafe, geofence): do not fight it.
            self._set("home", now_ns)
        guided = coop is not None and coop.kind == "guided"
        want = track or guided
        if self.mode == "inner":
            if want and v.armed and (v.rel_alt_m or 0.0) > 2.0 and v.mode not in (MODE_RTL, MODE_LAND):
                # (Not on the way home: a battery failsafe or the energy-aware return stands.)
                self.engagements += 1
                self._set("engage", now_ns)
            elif guided and not v.armed:
                # Landed (its search flown): take off again for the cooperative task.
                self.engagements += 1
                self._relaunched = True
                self._set("launch_mode", now_ns)
            else:
                self.inner.advance(layer, now_ns)
                self.phase, self.finished, self.error = self.inner.phase, self.inner.finished, self.inner.error
                return
        if self.mode in ("launch_mode", "launch_arm", "launch_takeoff", "launch_climb"):
            if not guided:
                self._set("resume" if v.armed else "inner", now_ns)
            elif self.mode == "launch_mode":
                if self._command_step(layer, now_ns, mav.MAV_CMD_DO_SET_MODE,
                                      (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED),
                                      lambda: v.mode == MODE_GUIDED):
                    self._set("launch_arm", now_ns)
            elif self.mode == "launch_arm":
                if self._command_step(layer, now_ns, mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), lambda: v.armed):
                    self._set("launch_takeoff", now_ns)
            elif self.mode == "launch_takeoff":
                alt = coop.position_m[2]
                if self._command_step(layer, now_ns, mav.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, alt),
                                      lambda: (v.rel_alt_m or 0.0) > 1.0):
                    self._set("launch_climb", now_ns)
            elif (v.rel_alt_m or 0.0) > coop.position_m[2] - 1.5:
                self._set("track", now_ns)
        elif self.mode == "engage":
            if not want:
                self._set("resume", now_ns)
            elif self._command_step(layer, now_ns, mav.MAV_CMD_DO_SET_MODE,
                                    (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED),
                                    lambda: v.mode == MODE_GUIDED):
                self._set("track", now_ns)
        elif self.mode == "track":
            if not want or v.mode != MODE_GUIDED:
                self._set("resume", now_ns)
            elif track:
                pos, vel = rep.setpoint_position_m, rep.setpoint_velocity_m_s
                if self.nofly is not None and v.has_position:
                    o = self.origin
                    x, y, _ = geometry.geodetic_to_enu(v.lat_deg, v.lon_deg, o[2], *o)
                    pos, vel, how = track_setpoint(self.nofly, (x, y), pos, vel, self.speed_m_s)
                    if how in self.steered:
                        self.steered[how] += 1
                self._send_setpoint(layer, pos, vel, rep.setpoint_yaw_rad, rep.gimbal_pitch_rad)
            else:
                self._send_setpoint(layer, coop.position_m, coop.velocity_m_s, coop.yaw_rad, coop.gimbal_pitch_rad)
        elif self.mode == "resume":
            if want:
                self._set("engage", now_ns)
            elif self._relaunched:
                # Launched from the ground after its sortie: there is no search to resume (AUTO would fly
                # the finished mission again from its first item). Go home, land, and wait there.
                self._set("return", now_ns)
            elif self._command_step(layer, now_ns, mav.MAV_CMD_DO_SET_MODE,
                                    (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_AUTO), lambda: v.mode == MODE_AUTO):
                self._set("inner", now_ns)
        elif self.mode == "return":
            if want and v.armed and v.mode != MODE_LAND:
                # Wanted again on the way home. (Not through 'engage': that takes RTL for a failsafe.)
                self.engagements += 1
                self._set("reengage", now_ns)
            elif v.armed and v.mode not in (MODE_RTL, MODE_LAND):
                self._command_step(layer, now_ns, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, (),
                                   lambda: v.mode in (MODE_RTL, MODE_LAND))
            elif not v.armed and (v.rel_alt_m or 0.0) < 1.0:
                self._relaunched = False  # on the ground again: ready for another launch
                self._set("inner", now_ns)
        elif self.mode == "reengage":
            if not want:
                self._set("return", now_ns)
            elif self._command_step(layer, now_ns, mav.MAV_CMD_DO_SET_MODE,
                                    (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED),
                                    lambda: self._accepted and v.mode == MODE_GUIDED):
                # (Its own ACK first: the heartbeat may still show GUIDED from before the RTL.)
                self._set("track", now_ns)
        elif self.mode == "home":
            if v.mode not in (MODE_RTL, MODE_LAND) and v.armed:
                self._command_step(layer, now_ns, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, (),
                                   lambda: v.mode in (MODE_RTL, MODE_LAND))
            elif not v.armed and (v.rel_alt_m or 0.0) < 1.0:
                if self.sorties:
                    self._relaunched = False
                    self._set("inner", now_ns)  # landed: the next sortie is the wrapped plan's again
                else:
                    self.finished = True
        self.phase = f"tracking:{self.mode}"

    def _send_setpoint(self, layer: "VehicleLink", position_m, velocity_m_s, yaw_rad, pitch) -> None:
        x, y, z = position_m
        vx, vy, vz = velocity_m_s or (0.0, 0.0, 0.0)
        yaw_enu = yaw_rad if yaw_rad is not None else 0.0
        yaw_ned = math.pi / 2.0 - yaw_enu  # NED yaw is clockwise from north
        layer.mav.set_position_target_local_ned_send(
            0, layer.target_system, AUTOPILOT_COMPONENT, mav.MAV_FRAME_LOCAL_NED, self.SETPOINT_MASK,
            y, x, -z, vy, vx, -vz, 0.0, 0.0, 0.0, yaw_ned, 0.0)
        if pitch is not None and (self._gimbal_sent is None or abs(pitch - self._gimbal_sent) > self.GIMBAL_STEP_RAD):
            self._gimbal_sent = pitch
            # MAV_CMD_DO_MOUNT_CONTROL param1: pitch [deg], -90 = straight down.
            layer.command_long(mav.MAV_CMD_DO_MOUNT_CONTROL, math.degrees(pitch) - 90.0, 0, 0, 0, 0, 0,
                               mav.MAV_MOUNT_MODE_MAVLINK_TARGETING)


# ---------------------------------------------------------------------- the layer
class MissionLayer(VehicleLink):
    """One UAV's mission layer; see the module docstring. Bind happens here: create it before the first marker."""

    def __init__(self, uav_id: int, mission_port: int, plan: Plan, timeout_s: float = 10.0):
        super().__init__(uav_id, plan, COMPONENT_ID)
        self.mission_port = int(mission_port)
        self.timeout_s = float(timeout_s)
        try:
            self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.mission_port}",
                                                   source_system=self.uav_id, source_component=COMPONENT_ID,
                                                   dialect="ardupilotmega")
        except OSError as exc:
            raise OSError(exc.errno, f"UAV {self.uav_id}: mission layer cannot bind 127.0.0.1:"
                                     f"{self.mission_port}: {exc.strerror}") from None
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        self.mav = self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "MissionLayer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----- the exchange -----
    def step(self, sim_time_ns: int) -> None:
        self.begin_batch(sim_time_ns)
        self._read_until_marker(self._now_ns)
        self.end_batch()
        self.conn.mav.timesync_send(0, self._now_ns)

    def _read_until_marker(self, marker_ns: int) -> None:
        deadline = time.monotonic() + self.timeout_s  # liveness timeout only
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise MissionLayerError(
                        f"UAV {self.uav_id}: mission layer got no autopilot marker (TIMESYNC ts1={marker_ns}) "
                        f"on 127.0.0.1:{self.mission_port} within {self.timeout_s:g} s")
                self.conn.select(remaining)
                continue
            mtype = msg.get_type()
            if mtype == "TIMESYNC" and msg.tc1 == 0:
                if msg.ts1 == marker_ns:
                    return
                if msg.ts1 > marker_ns:
                    raise MissionLayerError(f"UAV {self.uav_id}: autopilot marker ts1={msg.ts1} is ahead of "
                                            f"this step ({marker_ns}): the exchange is out of step")
                continue  # a marker of an exchange this layer skipped
            self._on_message(msg)


"""The controlling side of one vehicle's MAVLink, shared by the onboard mission layer
(services/uav_agent/mission_layer.py) and the GCS (services/gcs/service.py): the vehicle as its
messages show it (:class:`VehicleView`), the plans' base class (:class:`Plan`: one protocol step per
exchange) and :class:`VehicleLink` (commands, the mission protocol's sending side). It owns no
socket: a subclass decides where the packed bytes go. Timeouts count simulated time [ns].
"""

from __future__ import annotations

import logging
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from shared.mission import MissionItem, mission_item_int_fields

# pymavlink picks MAVLink 2 from this variable (and sets it itself when it first hears MAVLink 2).
os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

log = logging.getLogger("mtst.shared.vehicle_link")

AUTOPILOT_COMPONENT = mav.MAV_COMP_ID_AUTOPILOT1
COMMAND_RETRY_NS = 1_000_000_000  # resend a command that got no COMMAND_ACK
RETRY_AFTER_DENIAL_NS = 1_000_000_000  # wait this long after a refusal (e.g. PreArm) before trying again
STATE_TIMEOUT_NS = 3_000_000_000  # an accepted command whose effect the heartbeat does not show: resend
UPLOAD_TIMEOUT_NS = 3_000_000_000
UPLOAD_MAX_TRIES = 3


# ---------------------------------------------------------------------- the vehicle as MAVLink shows it
@dataclass
class VehicleView:
    """What the mission layer knows, only from MAVLink messages."""

    heartbeat: bool = False
    mode: int | None = None  # ArduCopter custom_mode from HEARTBEAT
    armed: bool = False
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_amsl_m: float | None = None
    rel_alt_m: float | None = None
    home: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m AMSL (HOME_POSITION)
    landed_state: int = mav.MAV_LANDED_STATE_UNDEFINED
    mission_seq: int = 0
    battery_remaining: float | None = None  # 0..1, SYS_STATUS (whole per cent)
    battery_power_w: float | None = None  # voltage x current, SYS_STATUS
    battery_time_remaining_s: float | None = None  # flight time left at the draw then, BATTERY_STATUS
    last_heard_ns: int | None = None  # simulated time of the latest message from the autopilot
    reached: list[int] = field(default_factory=list)
    acks: dict[int, int] = field(default_factory=dict)  # command -> result, from COMMAND_ACKs of this batch
    texts: list[str] = field(default_factory=list)  # STATUSTEXTs of this batch

    @property
    def has_position(self) -> bool:
        return self.lat_deg is not None


class _Uploader:
    """The sending side of the MAVLink mission protocol (MISSION_COUNT, then one item per request)."""

    def __init__(self, items: list[MissionItem], mission_type: int = 0):
        self.items = items
        self.mission_type = int(mission_type)  # MAV_MISSION_TYPE: 0 the mission, 1 the fence
        self.state = "start"  # start | sending | accepted | failed
        self.detail = ""
        self.requests: list[tuple[int, bool]] = []  # (seq, as MISSION_ITEM_INT) received this batch
        self.last_activity_ns = 0
        self.tries = 0


# ---------------------------------------------------------------------- plans
class Plan(ABC):
    """What a mission layer (or the GCS) does with a vehicle; one protocol step per :meth:`advance` at most."""

    phase: str = "idle"
    finished: bool = False
    error: str | None = None
    _sent_ns: int | None = None  # when the command of this phase was last sent
    _retry_at_ns: int = 0
    _accepted: bool = False
    _refusals: int = 0  # of the current phase's command

    @abstractmethod
    def advance(self, layer: "VehicleLink", now_ns: int) -> None:
        """Called once per exchange, after the vehicle view is up to date."""

    def _goto(self, phase: str) -> None:
        log.debug("%s: %s -> %s", type(self).__name__, self.phase, phase)
        self.phase = phase
        self._sent_ns = None
        self._accepted = False
        self._retry_at_ns = 0
        self._refusals = 0

    def _command_step(self, layer: "VehicleLink", now_ns: int, command: int, params: tuple, done) -> bool:
        """Send ``command`` until it is ACCEPTED and ``done()`` (what the telemetry shows) holds.

        A refusal (e.g. PreArm) waits RETRY_AFTER_DENIAL_NS and tries again; an
        ACCEPTED command whose effect does not show within STATE_TIMEOUT_NS is
        sent again; no ACK at all within COMMAND_RETRY_NS: sent again.
        Returns True when done.
        """
        v = layer.vehicle
        if self._sent_ns is not None and command in v.acks:
            result = v.acks[command]
            if result == mav.MAV_RESULT_ACCEPTED:
                self._accepted = True
            else:
                self._refusals += 1
                log.log(logging.INFO if self._refusals == 1 else logging.DEBUG,
                        "UAV %d: command %d refused (result %d)%s; retrying every %.1f s", layer.uav_id, command,
                        result, ": " + "; ".join(v.texts) if v.texts else "", RETRY_AFTER_DENIAL_NS / 1e9)
                self._sent_ns = None
                self._retry_at_ns = now_ns + RETRY_AFTER_DENIAL_NS
                return False
        if done():
            return True
        if now_ns < self._retry_at_ns:
            return False
        timeout = STATE_TIMEOUT_NS if self._accepted else COMMAND_RETRY_NS
        if self._sent_ns is None or now_ns - self._sent_ns >= timeout:
            layer.command_long(command, *params)
            self._sent_ns = now_ns
            self._accepted = False
            layer.commands_sent += 1
        return False


# ---------------------------------------------------------------------- the vehicle link
class VehicleLink:
    """The controlling side of one vehicle's MAVLink: the vehicle view, commands and mission upload.

    Shared by the onboard mission layer and the GCS. Subclasses set ``self.mav``
    (a pymavlink ``MAVLink`` whose file takes the packed bytes), feed received
    messages to :meth:`_on_message` between :meth:`begin_batch` and
    :meth:`end_batch`, and decide where the bytes go.
    """

    def __init__(self, uav_id: int, plan: Plan, component_id: int, own_sysid: int | None = None):
        self.uav_id = int(uav_id)
        self.own_sysid = self.uav_id if own_sysid is None else int(own_sysid)  # ours, as messages address us
        self.plan = plan
        self.component_id = int(component_id)
        self.vehicle = VehicleView()
        self.upload: _Uploader | None = None
        self.errors: dict[str, int] = {}
        self.target_system = self.uav_id
        self.commands_sent = 0
        self.uploads = 0
        self._now_ns = 0
        self.mav: mav.MAVLink | None = None
        self.upload_max_tries = UPLOAD_MAX_TRIES
        self.tracker = None  # latest TrackerReport from the onboard tracker (TrackingPlan reads it)
        self.coop = None  # the cooperative layer's Command of this tick (TrackingPlan reads it)

    # ----- public state -----
    @property
    def phase(self) -> str:
        return self.plan.phase

    @property
    def finished(self) -> bool:
        return bool(self.plan.finished)

    @property
    def error(self) -> str | None:
        return self.plan.error

    def begin_batch(self, sim_time_ns: int) -> None:
        self._now_ns = int(sim_time_ns)
        v = self.vehicle
        v.acks.clear()
        v.texts.clear()
        if self.upload is not None:
            self.upload.requests.clear()

    def end_batch(self) -> None:
        """Advance the plan by one protocol step and answer mission requests."""
        if not self.plan.finished and self.plan.error is None:
            self.plan.advance(self, self._now_ns)
        self._service_upload()

    def _count(self, key: str) -> None:
        if key not in self.errors:
            log.warning("UAV %d: %s: %s (further ones are only counted)", self.uav_id, type(self).__name__, key)
        self.errors[key] = self.errors.get(key, 0) + 1

    def _on_message(self, msg) -> None:
        mtype = msg.get_type()
        v = self.vehicle
        if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
            self._count("bad message from the autopilot: %s" % mtype)
            return
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT:
            return
        target_system = getattr(msg, "target_system", None)
        if target_system not in (None, 0, self.own_sysid):
            return
        v.last_heard_ns = self._now_ns
        if mtype == "HEARTBEAT":
            v.heartbeat = True
            v.mode = int(msg.custom_mode)
            v.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self.target_system = msg.get_srcSystem()
        elif mtype == "GLOBAL_POSITION_INT":
            v.lat_deg, v.lon_deg = msg.lat / 1e7, msg.lon / 1e7
            v.alt_amsl_m, v.rel_alt_m = msg.alt / 1000.0, msg.relative_alt / 1000.0
        elif mtype == "HOME_POSITION":
            v.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif mtype == "EXTENDED_SYS_STATE":
            v.landed_state = msg.landed_state
        elif mtype == "SYS_STATUS":
            if msg.battery_remaining >= 0:
                v.battery_remaining = msg.battery_remaining / 100.0
            if msg.current_battery >= 0 and msg.voltage_battery != 65535:
                v.battery_power_w = msg.voltage_battery / 1000.0 * msg.current_battery / 100.0
        elif mtype == "BATTERY_STATUS":
            if msg.time_remaining > 0:
                v.battery_time_remaining_s = float(msg.time_remaining)
        elif mtype == "MISSION_CURRENT":
            v.mission_seq = msg.seq
        elif mtype == "MISSION_ITEM_REACHED":
            v.reached.append(msg.seq)
        elif mtype == "COMMAND_ACK":
            v.acks[msg.command] = msg.result
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", errors="replace")
            v.texts.append(text)
            log.info("UAV %d autopilot: %s", self.uav_id, text)
        elif mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if self.upload is not None and msg.target_component in (0, self.component_id) \
                    and msg.mission_type == self.upload.mission_type:
                self.upload.requests.append((msg.seq, mtype == "MISSION_REQUEST_INT"))
        elif mtype == "MISSION_ACK":
            up = self.upload
            if up is not None and up.state == "sending" and msg.mission_type == up.mission_type:
                if msg.type == mav.MAV_MISSION_ACCEPTED:
                    up.state = "accepted"
                else:
                    up.state = "failed"
                    up.detail = "MISSION_ACK %d%s" % (msg.type, ": " + "; ".join(v.texts) if v.texts else "")

    # ----- what plans may send -----
    def command_long(self, command: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target_system, AUTOPILOT_COMPONENT, command, 0, *p)

    def start_upload(self, items: list[MissionItem], mission_type: int = mav.MAV_MISSION_TYPE_MISSION) -> None:
        """Upload a mission (item 0 = home), or with ``mission_type`` MAV_MISSION_TYPE_FENCE the
        fence; progress in ``self.upload.state``."""
        self.upload = _Uploader(list(items), mission_type)

    def _service_upload(self) -> None:
        up = self.upload
        if up is None or up.state in ("accepted", "failed"):
            return
        now = self._now_ns
        if up.state == "start" or (not up.requests and now - up.last_activity_ns >= UPLOAD_TIMEOUT_NS):
            if up.tries >= self.upload_max_tries:
                up.state, up.detail = "failed", "no answer from the autopilot"
                return
            up.tries += 1
            up.state = "sending"
            up.last_activity_ns = now
            self.mav.mission_count_send(self.target_system, AUTOPILOT_COMPONENT, len(up.items), up.mission_type)
            return
        # Every request, MISSION_REQUEST_INT or the deprecated MISSION_REQUEST (which ArduCopter still
        # sends), is answered with MISSION_ITEM_INT: exact degE7 coordinates (a float MISSION_ITEM
        # rounds a latitude of 47 deg to 0.4 m, and ArduPilot warns "GCS should send MISSION_ITEM_INT").
        for seq, _as_int in up.requests:
            if not 0 <= seq < len(up.items):
                self._count("request for mission item %d of %d" % (seq, len(up.items)))
                continue
            up.last_activity_ns = now
            it = up.items[seq]
            x, y = mission_item_int_fields(it)
            self.mav.mission_item_int_send(
                self.target_system, AUTOPILOT_COMPONENT, seq, it.frame, it.command, it.current,
                it.autocontinue, it.param1, it.param2, it.param3, it.param4, x, y, it.z, up.mission_type)

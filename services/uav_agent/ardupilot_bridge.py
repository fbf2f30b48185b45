"""An ArduCopter SITL UAV on the bus: SITL's MAVLink bridged to the UAV's links, in lockstep with the world.

:class:`ArduPilotVehicle` stands where the builtin autopilot and its
:class:`~services.uav_agent.mavlink_endpoint.MavlinkEndpoint` stand in the agent
(:class:`services.uav_agent.agent.Agent`): it has the endpoint's methods
(``publish_telemetry``, ``send_marker``, ``read_mission_link``, ``poll_external``,
``feed_radio``, ``take_radio_output``) and, as ``.autopilot``, the few autopilot
properties the agent reads (mode and armed state from SITL's HEARTBEAT) and its
``step``. Nothing in the mission layer or the GCS changes: they talk to real ArduPilot.

One SITL serial port per link (each an ArduPilot channel with its own stream rates),
all TCP on 127.0.0.1 (``5760 + 10 * instance`` and +2, +3):

* SERIAL0 <-> the UAV's public UDP port (MAVProxy, QGroundControl, MAVSDK): datagrams
  from a peer go to SITL as they are; SITL's frames go to every peer heard from and to
  ``outputs``. (ArduPilot's own MAVLink signing applies, not the endpoint's.)
* SERIAL1 <-> the mission layer's UDP port, with the endpoint's deterministic exchange:
  SITL's frames as they come, then on mission ticks the marker TIMESYNC(tc1=0,
  ts1=sim_time_ns); the mission layer's batch up to its marker goes to SITL.
* SERIAL2 <-> the GCS's radio link (network packets of whole frames), when the scenario
  has one (search missions).

What SITL sends goes on only if it is SITL's own (system = UAV number, component 1):
ArduPilot routes other systems' messages between its channels, and the bridge's own
requests are answered on the channel they came in on. SITL's stream rates on SERIAL1 and
SERIAL2 are all 0 (``MAV2_*``, ``MAV3_*``: this build's names for the older
``SRn_*``); the bridge asks, with MAV_CMD_SET_MESSAGE_INTERVAL, for the
builtin endpoint's streams on each (``MISSION_LINK_INTERVALS_NS``, ``RADIO_INTERVALS_NS``),
so the mission layer and the GCS see the same messages at the same rates as from the
builtin autopilot. On SERIAL0 the ``MAV1_*`` groups stream what the builtin streams unasked
(this build's defaults stream nothing, so MAVSDK, which asks for none of them, never saw a
healthy GPS), plus HOME_POSITION and EXTENDED_SYS_STATE asked for by the bridge. ArduPilot's TIMESYNC requests are not passed to the mission layer
(they would read as markers).

Lockstep and order (per tick): :meth:`publish_telemetry` takes SITL's first servo packet
of the tick (SITL then waits for its reply) and reads everything SITL wrote to its serial
ports before it; the agent's exchange, the radio and external tools follow; the
autopilot's ``step`` writes what they sent to SITL's serial ports and runs the tick's
SITL frames against the world's state. SITL reads its serial ports only as its own
(simulated) clock advances, so a run sees the same bytes at the same SITL times, as far
as the operating system delivers loopback TCP within the system call (docs/ardupilot.md:
what we measured).

The world's battery goes to ArduPilot as its battery monitor 1 (``BATT_MONITOR 29``, a Lua
script, :data:`BATTERY_LUA`): once per simulated second the bridge sends NAMED_VALUE_FLOAT
MTST_V [V], MTST_A [A] and MTST_SOC [%] on SERIAL1, which the script hands to
``battery:handle_scripting``; SYS_STATUS and BATTERY_STATUS then carry the world's charge,
which the mission layer's energy-aware return and the GCS read.

The gimbal is not ArduPilot's (no mount is configured): it points at
``camera.gimbal_pitch_deg`` from the start and follows DO_MOUNT_CONTROL commands (COMMAND_LONG)
that pass through the bridge; mount items inside an AUTO mission do not move it.
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from shared import geometry
from shared.scenario import Scenario
from services.uav_agent.ardupilot import ArduPilotError, ArduPilotSitl, resolve_binary
from services.uav_agent.autopilot import Autopilot, Mode
from services.uav_agent.mavlink_endpoint import (
    DEFAULT_INTERVALS_NS, MAX_PEERS, MISSION_LINK_HOST, MISSION_LINK_INTERVALS_NS, RADIO_INTERVALS_NS, RCVBUF_BYTES, UDP_MAX,
)

log = logging.getLogger("mtst.uav_agent.ardupilot_bridge")

AUTOPILOT_COMPONENT = 1
BRIDGE_COMPONENT = mav.MAV_COMP_ID_USER1  # the bridge's own requests (message intervals, the battery)
REQUEST_RETRY_NS = 1_000_000_000  # a message-interval request without an ACK is sent again
BATTERY_PERIOD_NS = 1_000_000_000
BOOT_MIN_S = 5.0  # SITL's own time before the world starts: at least this (the same in every run when it is up by then)
BOOT_MAX_S = 120.0  # and at most this, to come up (_boot)
TCP_CHUNK = 1 << 16
LINKS = ("external", "mission", "radio")  # SITL's SERIAL0, SERIAL1, SERIAL2
# On SERIAL0, on top of MAV1_*: what the builtin streams there and ArduPilot has in no stream group.
EXTERNAL_REQUESTS = (mav.MAVLINK_MSG_ID_HOME_POSITION, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)

_HEARTBEAT = struct.Struct("<IBBBB")  # custom_mode, type, autopilot, base_mode, system_status
_COMMAND_ACK = struct.Struct("<HBBiBB")  # command, result, progress, result_param2, target sys, target comp
_TIMESYNC = struct.Struct("<qq")  # tc1, ts1
_COMMAND_LONG = struct.Struct("<7fHBBB")  # param1..7, command, target sys, target comp, confirmation

BATTERY_LUA = """\
-- mtst: the world's battery as ArduPilot's battery monitor 1 (BATT_MONITOR 29, scripting).
-- The agent (services/uav_agent/ardupilot_bridge.py) sends NAMED_VALUE_FLOAT MTST_V (terminal
-- voltage, V), MTST_A (current, A) and MTST_SOC (state of charge, %) once per simulated second.
local NVF_ID = 251
mavlink:init(8, 8)
mavlink:register_rx_msgid(NVF_ID)
local volt, amp, soc = nil, nil, nil

local function read()
  for _ = 1, 16 do
    local msg = mavlink:receive_chan()
    if not msg then return end
    -- mavlink_message_t: checksum(2) magic len incompat compat seq sysid compid msgid(3), payload
    local len = string.byte(msg, 4)
    if string.unpack("<I3", msg, 10) == NVF_ID then
      local payload = string.sub(msg, 13, 12 + len) .. string.rep("\\0", 18)
      local _, value, name = string.unpack("<I4fc10", payload)
      name = string.gsub(name, "\\0", "")
      if name == "MTST_V" then volt = value
      elseif name == "MTST_A" then amp = value
      elseif name == "MTST_SOC" then soc = value end
    end
  end
end

local function update()
  read()
  if volt then
    local s = BattMonitorScript_State()
    s:healthy(true)
    s:voltage(volt)
    if amp then s:current_amps(amp) end
    if soc then s:capacity_remaining_pct(math.max(0, math.min(100, math.floor(soc + 0.5)))) end
    battery:handle_scripting(0, s)
  end
  return update, 100
end

return update, 100
"""


def split_frames(buf: bytes) -> tuple[list[bytes], bytes, int]:
    """Whole MAVLink 1 and 2 frames from the start of ``buf``: (frames, the incomplete rest, bytes skipped
    before a start marker). Framing only (length fields); the checksum is the receiver's business."""
    frames: list[bytes] = []
    i, n, junk = 0, len(buf), 0
    while i < n:
        b = buf[i]
        if b == 0xFD:
            if n - i < 3:
                break
            size = 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
        elif b == 0xFE:
            if n - i < 2:
                break
            size = 8 + buf[i + 1]
        else:
            i += 1
            junk += 1
            continue
        if n - i < size:
            break
        frames.append(bytes(buf[i:i + size]))
        i += size
    return frames, bytes(buf[i:]), junk


def frame_fields(frame: bytes) -> tuple[int, int, int, bytes]:
    """(system id, component id, message id, payload) of one whole frame (MAVLink 2 payloads come
    without their trailing zero bytes: pad before unpacking)."""
    if frame[0] == 0xFD:
        return frame[5], frame[6], frame[7] | frame[8] << 8 | frame[9] << 16, frame[10:10 + frame[1]]
    return frame[3], frame[4], frame[5], frame[6:6 + frame[1]]


def _unpack(st: struct.Struct, payload: bytes) -> tuple:
    return st.unpack_from(payload.ljust(st.size, b"\0"))


def _booted(frame: bytes) -> bool:
    """A HEARTBEAT of an autopilot past its set-up (system_status neither UNINIT nor BOOT)."""
    _, compid, msgid, payload = frame_fields(frame)
    if msgid != mav.MAVLINK_MSG_ID_HEARTBEAT or compid != AUTOPILOT_COMPONENT:
        return False
    return _unpack(_HEARTBEAT, payload)[4] not in (mav.MAV_STATE_UNINIT, mav.MAV_STATE_BOOT)


def mount_pitch_rad(frame: bytes) -> float | None:
    """The gimbal pitch from nadir [rad] a COMMAND_LONG DO_MOUNT_CONTROL asks for (param1: pitch in
    degrees, -90 = straight down), as the builtin autopilot reads it; None for any other frame."""
    _, _, msgid, payload = frame_fields(frame)
    if msgid != mav.MAVLINK_MSG_ID_COMMAND_LONG:
        return None
    f = _unpack(_COMMAND_LONG, payload)
    if f[7] != mav.MAV_CMD_DO_MOUNT_CONTROL or not math.isfinite(f[0]):
        return None
    return min(math.pi / 2, max(0.0, math.radians(90.0 + f[0])))


def sitl_params(sc: Scenario, uav_id: int, battery: bool, radio: bool) -> dict[str, float]:
    """ArduCopter parameters for UAV ``uav_id`` of ``sc`` on the bus, on top of
    :data:`services.uav_agent.ardupilot.JSON_PARAMS`: the scenario's fence and cruise speed (as
    :func:`services.uav_agent.agent.configure_autopilot` sets them on the builtin), RTL at the
    builtin's altitude, AUTO take-off without a throttle stick (the GCS starts missions on the
    ground), no voltage compensation of thrust (the world's rotors do not sag), SERIAL1/2 streams
    off (the bridge asks for its own), and with ``battery`` the scripted battery monitor."""
    p = {
        "FENCE_ENABLE": 1.0 if sc.geofence.enabled else 0.0,
        "FENCE_RADIUS": float(sc.geofence.radius_m),
        "FENCE_ALT_MAX": float(sc.geofence.alt_max_m),
        "WPNAV_SPEED": float(sc.mission.speed_m_s * 100.0),
        "RTL_ALT": float(Autopilot.PARAM_DEFAULTS["RTL_ALT"]),
        "AUTO_OPTIONS": 2.0,  # AllowTakeOffWithoutRaisingThrottle
        "MOT_BAT_VOLT_MAX": 0.0,
    }
    # Stream rates per MAVLink channel: MAV1_* is SERIAL0, MAV2_* SERIAL1, MAV3_* SERIAL2 (this build's
    # names; older ArduPilot called them SR0_*, SR1_*, SR2_*). SERIAL1 and SERIAL2: none (the bridge asks
    # for its own). SERIAL0 (external tools): this build streams nothing there unasked, and MAVSDK asks
    # for nothing it reads for its health (SYS_STATUS, GPS_RAW_INT); these are the builtin's default
    # streams by group (MAVProxy and QGC set their own).
    for n in (2, 3):
        for group in ("RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3",
                      "PARAMS"):
            p[f"MAV{n}_{group}"] = 0.0
    p.update({"MAV1_EXT_STAT": 2.0, "MAV1_POSITION": 10.0, "MAV1_EXTRA1": 10.0, "MAV1_EXTRA2": 4.0,
              "MAV1_EXTRA3": 1.0})
    if battery:
        af = sc.uavs.airframe
        p.update({"SCR_ENABLE": 1.0, "BATT_MONITOR": 29.0,
                  "BATT_CAPACITY": round(af.battery_capacity_wh / (3.7 * af.battery_cells) * 1000.0)})
    return p


@dataclass(frozen=True)
class _Rest:
    """A UAV at rest, level, nose east (the world's start), for SITL's boot."""

    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    angular_velocity_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    specific_force_m_s2: tuple[float, float, float] = (0.0, 0.0, 9.81)


class _SerialLink:
    """One SITL serial port (TCP client side): bytes in both directions, whole frames out."""

    def __init__(self, name: str, port: int):
        self.name = name
        self.port = port
        self.sock: socket.socket | None = None
        self.rx = b""
        self.tx = bytearray()

    def connect(self) -> bool:
        """Try once (SITL is waiting for a reply, so whether it listens yet is decided by its own clock)."""
        if self.sock is not None:
            return True
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.connect(("127.0.0.1", self.port))
        except OSError:
            s.close()
            return False
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.setblocking(False)
        self.sock = s
        log.info("SITL %s link on tcp:127.0.0.1:%d connected", self.name, self.port)
        return True

    def drain(self) -> list[bytes]:
        if self.sock is None:
            return []
        chunks = [self.rx]
        while True:
            try:
                data = self.sock.recv(TCP_CHUNK)
            except BlockingIOError:
                break
            if not data:
                raise ArduPilotError(f"SITL closed its {self.name} link (tcp:127.0.0.1:{self.port})")
            chunks.append(data)
        frames, self.rx, _ = split_frames(b"".join(chunks))
        return frames

    def flush(self) -> None:
        """Write what is queued (non-blocking; what the socket does not take waits for the next tick)."""
        if self.sock is None or not self.tx:
            return
        try:
            n = self.sock.send(self.tx)
        except BlockingIOError:
            n = 0
        del self.tx[:n]

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


class ArduPilotView:
    """What the agent reads of an autopilot, for a UAV flown by ArduPilot (see the module docstring)."""

    def __init__(self, vehicle: "ArduPilotVehicle"):
        self._v = vehicle
        self.params: dict[str, float] = {}  # ArduPilot's own live on SITL (read them over MAVLink)
        self.sensors = None

    @property
    def mode(self) -> int:
        return self._v.mode

    @property
    def armed(self) -> bool:
        return self._v.armed

    @property
    def homeward(self) -> bool:
        return self._v.armed and self._v.mode in (Mode.RTL, Mode.LAND)

    @property
    def battery_time_remaining_s(self) -> float | None:
        return None

    def step(self, sensors) -> tuple[tuple[float, float, float, float], float]:
        self.sensors = sensors
        return self._v.step(sensors)


class ArduPilotVehicle:
    """One UAV flown by ArduCopter SITL, bridged to its links; see the module docstring.

    ``instance`` is SITL's ``-I`` (ports shift by 10 per instance); ``workdir`` gets SITL's files
    (eeprom.bin, logs/, scripts/, arducopter.log). ``battery``: report the world's battery to
    ArduPilot (the scripted battery monitor); else ArduPilot's SITL battery model runs.
    """

    def __init__(self, sc: Scenario, uav_id: int, workdir: str | Path, instance: int, public_port: int,
                 mission_port: int, outputs: tuple[tuple[str, int], ...] = (), bind_host: str = "0.0.0.0",
                 radio: bool = False, battery: bool = True, binary: str | None = None):
        self.sc = sc
        self.uav_id = int(uav_id)
        self.public_port = int(public_port)
        self.mission_port = int(mission_port)
        self.outputs = tuple((str(h), int(p)) for h, p in outputs)
        self.bind_host = bind_host
        self.radio = bool(radio)
        self.battery = bool(battery)
        self.period_ns = sc.period_ns
        path = resolve_binary(binary or sc.uavs.ardupilot_binary, os.environ.get("ARDUPILOT_SITL"))
        x, y = sc.start_positions()[uav_id - 1]
        lat, lon, alt = geometry.enu_to_geodetic(x, y, 0.0, sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m)
        # Yaw 90: the world's UAVs start with the nose east.
        self.sitl = ArduPilotSitl(path, Path(workdir), instance, (lat, lon, alt, 90.0), (x, y, 0.0), sysid=uav_id,
                                  start_epoch_s=sc.timing.start_epoch_s,
                                  params=sitl_params(sc, uav_id, self.battery, self.radio))
        if self.battery:
            self.sitl.scripts["mtst_battery.lua"] = BATTERY_LUA
        ports = self.sitl.serial_ports
        self.links = [_SerialLink(name, port) for name, port in zip(LINKS, ports)]
        self._mav = mav.MAVLink(None, srcSystem=self.uav_id, srcComponent=BRIDGE_COMPONENT)
        self._marker_mav = mav.MAVLink(None, srcSystem=self.uav_id, srcComponent=AUTOPILOT_COMPONENT)
        # Message intervals to ask for, per link: {msgid: interval us}; acknowledged ones are removed.
        self._requests: list[dict[int, int]] = [
            {k: v // 1000 for k, v in DEFAULT_INTERVALS_NS.items() if k in EXTERNAL_REQUESTS},
            {k: v // 1000 for k, v in MISSION_LINK_INTERVALS_NS.items() if k != mav.MAVLINK_MSG_ID_HEARTBEAT},
            {k: v // 1000 for k, v in RADIO_INTERVALS_NS.items() if k != mav.MAVLINK_MSG_ID_HEARTBEAT}
            if self.radio else {}]
        self._requested_ns = [None, None, None]
        self.mode = int(Mode.STABILIZE)
        self.armed = False
        self.heartbeats = 0
        self.gimbal = min(math.pi / 2, max(0.0, math.radians(sc.camera.gimbal_pitch_deg)))
        self.errors: dict[str, int] = {}
        self.forwarded = [0, 0, 0]  # SITL frames passed on, per link
        self.dropped = 0  # SITL frames not passed on (other systems', answers to the bridge, TIMESYNC)
        self._now_ns = 0
        self._marker_ns: int | None = None
        self._next_battery_ns = 0
        self._public: socket.socket | None = None
        self._mission: socket.socket | None = None
        self._peers: dict[tuple[str, int], int] = {}  # external peer -> datagrams heard (for eviction)
        self._radio_out: list[bytes] = []
        self.autopilot = ArduPilotView(self)
        self.boot_s = 0.0  # SITL's time before the world's first tick (_boot)

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Start SITL and wait (wall clock, up to the SITL timeout) for its first servo packet, then bind
        the UAV's UDP ports. The world's first tick may come any time after this."""
        try:
            self.sitl.start()
            self.sitl.begin_tick()
            self._boot()
            pub = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._public = pub
            try:
                pub.bind((self.bind_host, self.public_port))
            except OSError as exc:
                raise OSError(exc.errno, f"UAV {self.uav_id}: cannot bind MAVLink UDP port "
                                         f"{self.bind_host}:{self.public_port}: {exc.strerror}") from None
            pub.setblocking(False)
            ms = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._mission = ms
            ms.bind((MISSION_LINK_HOST, 0))
            for s in (pub, ms):
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            self._public_poll = select.poll()
            self._public_poll.register(pub, select.POLLIN)
            for host, port in self.outputs:
                self._peers[(socket.gethostbyname(host), port)] = 0
        except Exception:
            self.close()
            raise
        log.info("UAV %d: ArduCopter SITL instance %d, MAVLink on udp %s:%d (SITL's SERIAL0), mission link to "
                 "127.0.0.1:%d (SERIAL1)%s", self.uav_id, self.sitl.instance, self.bind_host, self.public_port,
                 self.mission_port, ", radio (SERIAL2)" if self.radio else "")

    def _boot(self) -> None:
        """Run SITL on its own for BOOT_MIN_S of its time, and on until it is up (a HEARTBEAT on SERIAL0
        past MAV_STATE_BOOT: its set-up has finished, "ArduPilot Ready"), at most
        BOOT_MAX_S of its time, from the state the world starts the UAV in (at rest on the ground at its
        start point, level, nose east). SITL's start-up partly waits on its own threads, which run on
        the wall clock: booted in the world's time, a loaded machine made it take a minute of
        simulated time and more (the GCS gave the UAV up), so it boots before the world's first tick.
        Its clock then leads the world's by ``boot_s`` (the timestamps start again at 0 with the
        world's, which SITL takes as a physics reset that does not move its clock)."""
        x, y = self.sitl.home_enu[:2]
        rest = _Rest(position_m=(x, y, 0.0))
        link = self.links[0]
        period = self.period_ns
        t = 0
        up = False
        while t < BOOT_MAX_S * 1e9:
            self.sitl.finish_tick(rest, t, period)
            t += period
            self.sitl.begin_tick()
            if link.sock is None and not link.connect():
                continue
            up = up or any(_booted(f) for f in link.drain())
            if up and t >= BOOT_MIN_S * 1e9:
                break
        else:
            raise ArduPilotError(f"UAV {self.uav_id}: ArduCopter SITL did not finish its set-up within {BOOT_MAX_S:g} s of "
                                 f"its time (see {self.sitl.workdir / 'arducopter.log'})")
        self.boot_s = t / 1e9
        log.info("UAV %d: ArduCopter SITL up after %.2f s of its time, before the world's first tick",
                 self.uav_id, self.boot_s)

    def close(self) -> None:
        for link in self.links:
            link.close()
        for s in (self._public, self._mission):
            if s is not None:
                s.close()
        self._public = self._mission = None
        self.sitl.close()

    def __enter__(self) -> "ArduPilotVehicle":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def fileno(self) -> int:
        if self._public is None:
            raise RuntimeError("ArduPilotVehicle is not open")
        return self._public.fileno()

    # ------------------------------------------------------------------ the tick
    def _count(self, key: str, detail: str = "") -> None:
        if key not in self.errors:
            log.warning("UAV %d (ArduPilot): %s%s (further ones are only counted)", self.uav_id, key,
                        f": {detail}" if detail else "")
        self.errors[key] = self.errors.get(key, 0) + 1

    def publish_telemetry(self, sim_time_ns: int) -> None:
        """Hold SITL at the start of this tick and pass on what it sent since the last one."""
        self._now_ns = int(sim_time_ns)
        self.sitl.begin_tick()
        for k, link in enumerate(self.links):
            if k == 2 and not self.radio:
                continue
            if link.sock is None and not link.connect():
                continue
            for frame in link.drain():
                self._route(k, frame)
            self._request_intervals(k)

    def _route(self, k: int, frame: bytes) -> None:
        sysid, compid, msgid, payload = frame_fields(frame)
        if sysid != self.uav_id or compid != AUTOPILOT_COMPONENT:
            self.dropped += 1
            return
        if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            custom_mode, _type, _ap, base_mode, _st = _unpack(_HEARTBEAT, payload)
            self.mode = int(custom_mode)
            self.armed = bool(base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            self.heartbeats += 1
        elif msgid == mav.MAVLINK_MSG_ID_COMMAND_ACK:
            command, result, _p, _p2, tsys, tcomp = _unpack(_COMMAND_ACK, payload)
            if tsys == self.uav_id and tcomp == BRIDGE_COMPONENT:
                self.dropped += 1
                if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and self._requests[k]:
                    msgid_done = next(iter(self._requests[k]))
                    if result != mav.MAV_RESULT_ACCEPTED:
                        self._count("message interval refused", f"message {msgid_done} on the {LINKS[k]} link: "
                                    f"result {result}")
                    self._requests[k].pop(msgid_done)
                    self._requested_ns[k] = None
                return
        elif msgid == mav.MAVLINK_MSG_ID_TIMESYNC and k == 1:
            self.dropped += 1
            return
        self.forwarded[k] += 1
        if k == 0:
            for addr in self._peers:
                try:
                    self._public.sendto(frame, addr)
                except OSError as exc:
                    self._count("send_error", f"{addr}: {exc}")
        elif k == 1:
            self._mission.sendto(frame, (MISSION_LINK_HOST, self.mission_port))
        else:
            self._radio_out.append(frame)

    def _request_intervals(self, k: int) -> None:
        """Ask for the link's next message interval (one request in flight per link, sent again
        after REQUEST_RETRY_NS of simulated time without an answer)."""
        req = self._requests[k]
        if not req:
            return
        last = self._requested_ns[k]
        if last is not None and self._now_ns - last < REQUEST_RETRY_NS:
            return
        msgid, interval_us = next(iter(req.items()))
        self._requested_ns[k] = self._now_ns
        self.links[k].tx += self._mav.command_long_encode(
            self.uav_id, AUTOPILOT_COMPONENT, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(msgid), float(interval_us),
            0, 0, 0, 0, 0).pack(self._mav)

    def send_marker(self, sim_time_ns: int) -> None:
        """End the batch to the mission layer (the endpoint's TIMESYNC marker, as from the autopilot)."""
        self._now_ns = int(sim_time_ns)
        self._marker_ns = self._now_ns
        self._mission.sendto(self._marker_mav.timesync_encode(0, self._now_ns).pack(self._marker_mav),
                             (MISSION_LINK_HOST, self.mission_port))

    def _from_tool(self, link: _SerialLink, data: bytes) -> None:
        """Bytes for SITL from the mission layer, the GCS or an external tool (the gimbal is ours)."""
        link.tx += data
        if b"\xfd" in data or b"\xfe" in data:
            for frame in split_frames(data)[0]:
                p = mount_pitch_rad(frame)
                if p is not None:
                    self.gimbal = p

    def read_mission_link(self, timeout_s: float = 10.0) -> None:
        """The mission layer's batch up to its marker, for SITL's SERIAL1 (blocking; the timeout is
        the wall-clock liveness check only)."""
        marker = self._marker_ns
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ArduPilotError(f"UAV {self.uav_id}: no marker (TIMESYNC ts1={marker}) from the mission layer "
                                     f"on 127.0.0.1:{self.mission_port} within {timeout_s:g} s")
            readable, _, _ = select.select([self._mission], [], [], remaining)
            if not readable:
                continue
            data, addr = self._mission.recvfrom(UDP_MAX)
            if addr != (MISSION_LINK_HOST, self.mission_port):
                self._count("foreign_sender", f"datagram on the mission link from {addr}")
                continue
            frames, _, _ = split_frames(data)
            done = False
            rest = []
            for frame in frames:
                _, _, msgid, payload = frame_fields(frame)
                if msgid == mav.MAVLINK_MSG_ID_TIMESYNC:
                    tc1, ts1 = _unpack(_TIMESYNC, payload)
                    if tc1 == 0 and ts1 == marker:
                        done = True
                        continue
                rest.append(frame)
            if rest:
                self._from_tool(self.links[1], b"".join(rest))
            if done:
                return

    def poll_external(self) -> None:
        """Datagrams from external tools, for SITL's SERIAL0 (non-blocking)."""
        if self._public is None:
            return
        handled = 0
        while handled < 64 and self._public_poll.poll(0):
            try:
                data, addr = self._public.recvfrom(UDP_MAX)
            except BlockingIOError:
                break
            except (ConnectionResetError, ConnectionRefusedError):
                continue
            handled += 1
            if addr not in self._peers:
                if len(self._peers) >= MAX_PEERS + len(self.outputs):
                    del self._peers[min(self._peers, key=self._peers.get)]
                log.info("UAV %d: MAVLink peer %s:%d (to ArduPilot's SERIAL0)", self.uav_id, *addr)
            self._peers[addr] = self._peers.get(addr, 0) + 1
            self._from_tool(self.links[0], data)

    def feed_radio(self, data: bytes) -> None:
        """Bytes the telemetry radio received from the GCS, for SITL's SERIAL2."""
        if not self.radio:
            self._count("no_radio", "MAVLink bytes from the network, but the radio link is off")
            return
        self._from_tool(self.links[2], bytes(data))

    def take_radio_output(self, max_bytes: int) -> list[bytes]:
        """SITL's SERIAL2 frames since the last call, in chunks of whole frames of at most ``max_bytes``."""
        out: list[bytes] = []
        cur = b""
        for frame in self._radio_out:
            if cur and len(cur) + len(frame) > max_bytes:
                out.append(cur)
                cur = b""
            cur += frame
        if cur:
            out.append(cur)
        self._radio_out = []
        return out

    def _battery(self, sensors) -> None:
        if not self.battery or self._now_ns < self._next_battery_ns or self.links[1].sock is None:
            return
        self._next_battery_ns = self._now_ns + BATTERY_PERIOD_NS
        ms = (self._now_ns // 1_000_000) & 0xFFFFFFFF
        for name, value in ((b"MTST_V", sensors.battery_voltage_v), (b"MTST_A", sensors.battery_current_a),
                            (b"MTST_SOC", 100.0 * sensors.battery_remaining)):
            self.links[1].tx += self._mav.named_value_float_encode(ms, name, float(value)).pack(self._mav)

    def step(self, sensors) -> tuple[tuple[float, float, float, float], float]:
        """Write what the links sent to SITL, then run SITL's frames of this tick from ``sensors`` (the
        world's state at the tick's start); returns (motor commands, gimbal pitch from nadir [rad])."""
        self._battery(sensors)
        for link in self.links:
            if link.sock is None and link.tx:
                self._count(f"{link.name} link not connected yet", f"{len(link.tx)} bytes for SITL dropped")
                link.tx.clear()
            link.flush()
        motors = self.sitl.finish_tick(sensors, sensors.sim_time_ns, self.period_ns)
        return motors, self.gimbal

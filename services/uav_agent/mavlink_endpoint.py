"""The vehicle side of MAVLink: one UAV's autopilot as MAVProxy, pymavlink and MAVSDK see it.

Two links, both MAVLink 2 over plain UDP (``pymavlink.dialects.v20.ardupilotmega``
for encoding and parsing only; the sockets are ours):

* the **public** socket, bound to ``(bind_host, public_port)``: external tools
  (MAVProxy, QGroundControl, MAVSDK, pymavlink scripts). Every peer it has
  heard a valid MAVLink message from gets telemetry and its replies, like an
  ArduPilot UDP server port; ``outputs`` are destinations that always get
  telemetry. External tools are the one allowed source of nondeterminism.
* the **radio link** (optional, ``radio=True``): the telemetry radio to the
  GCS. It has no socket: the agent hands received bytes to
  :meth:`MavlinkEndpoint.feed_radio` at a fixed point of the tick and sends
  what :meth:`MavlinkEndpoint.take_radio_output` returns as network packets,
  so the GCS's traffic goes through the network phase (range, loss, latency)
  and stays deterministic. Its streams are thin (``RADIO_INTERVALS_NS``).
* the **mission link**, an ephemeral socket on 127.0.0.1 sending to the
  in-process mission layer on ``127.0.0.1:mission_port``. Exchanges on it are
  deterministic: the endpoint's batch ends with a TIMESYNC(tc1=0,
  ts1=sim_time_ns) marker (:meth:`MavlinkEndpoint.send_marker`), the mission
  layer reads up to it, acts and ends its batch with the same marker, and
  :meth:`MavlinkEndpoint.read_mission_link` blocks until it has handled that
  marker. Both sides block on their reads, so OS scheduling cannot reorder
  anything.

Each link is an ArduPilot-style *channel* with its own sequence numbers and
message rates, so an external tool asking for other rates never changes what
the mission layer receives.

Conventions (ArduCopter's, as MAVProxy, pymavlink and MAVSDK expect them): system
id = UAV number, component 1; HEARTBEAT carries the ArduCopter mode number as
custom_mode and SAFETY_ARMED while armed; mission item 0 is home; LOCAL_NED
is relative to the world origin (the scenario's geodetic home, announced as
GPS_GLOBAL_ORIGIN). All times in messages (time_boot_ms, time_usec) are
simulation time; nothing here reads the wall clock except the liveness timeout
of :meth:`read_mission_link`.

Mission protocol per peer, for the mission and the fence (MAV_MISSION_TYPE_FENCE, as
MAVProxy's ``fence load`` and QGroundControl upload it; rally points are refused): uploads
are driven by MISSION_REQUEST_INT addressed
to the uploader's system/component (MISSION_REQUEST once a peer answers with
MISSION_ITEM), re-requested after MISSION_RETRY_NS of *simulated* time on both
links, and end with MISSION_ACK; downloads answer MISSION_REQUEST_LIST from a
snapshot whose item 0 is the current home. Parameters stream PARAM_BURST per
peer and tick; MAVFTP requests get a NAK (no FTP server) so that MAVProxy falls
back to PARAM_REQUEST_LIST at once. Malformed or unknown input is counted in
``errors`` (by reason) and logged once per sender; refused requests in
``rejected``; valid messages in ``received`` (by type).

MAVLink 2 signing (optional, ``signing_key``; ArduPilot's GCS_Signing): with a
32-byte key every frame on the external channel is signed, and external peers'
frames must be signed with that key, except RADIO_STATUS and RADIO, which
ArduPilot accepts unsigned from radios. Refused frames are counted in
``errors`` as ``unsigned``, ``bad_signature`` (wrong key or corrupted) or
``old_timestamp`` (a replay, or a sender whose timestamp is over a minute
behind ours); their sender never becomes a peer, so it gets no telemetry and
no replies. The signature is checked before the timestamp, so frames signed
with a wrong key cannot poison the replay table. All peers share one signing
state, as ArduPilot's links do: one replay table keyed by (link id, system,
component) and one timestamp. Outgoing frames carry the fixed link id
:data:`SIGNING_LINK_ID` (each frame is packed once for all external peers).
Timestamps follow *simulation* time, never the wall clock: simulation time 0
is 2015-01-01 00:00:00 UTC, so a frame packed at simulation time t carries at
least t in MAVLink's 10 us units; on top of that the timestamp grows by one
per frame and jumps forward to any newer timestamp a correctly signed peer
sent (the MAVLink rule), so it never goes backwards and never repeats. A tool
whose own timestamp is the wall clock therefore rejects our frames as a stale
"new stream" until we have received one signed frame from it (after that our
timestamp is past its own); peers are only served after they sent something,
so only ``outputs`` see this, for their first frames. A SETUP_SIGNING signed
with the current key replaces the key (all zero key and timestamp: signing
off, as ArduPilot does); not saved, the key file applies again at the next
start. Without a key nothing is signed or checked and SETUP_SIGNING is
refused. The mission link is never signed.

Mission items travel as :class:`MissionItem`: for commands with a location in
a global frame x/y are degE7 integers, in a local frame metres; for commands
without a location x/y are param5/param6 as given.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import math
import select
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from shared import geometry
from shared.mission import (  # noqa: F401 (re-exported to the agent's modules)
    AMSL_FRAMES, GLOBAL_FRAMES, LOCAL_FRAMES, RELATIVE_FRAMES, has_location, item_from_mission_item,
    item_from_mission_item_int, mission_item_float_fields, mission_item_int_fields,
)
from shared.signing import SIGNING_KEY_LEN, load_signing_key  # noqa: F401 (re-exported to the agent)
from services.uav_agent.autopilot import (
    ACCEPTED, DENIED, FAILED, UNSUPPORTED, Autopilot, Event, MissionItem, Mode,
)

log = logging.getLogger("mtst.uav_agent.mavlink_endpoint")

COMPONENT_ID = mav.MAV_COMP_ID_AUTOPILOT1
MISSION_LINK_HOST = "127.0.0.1"
FORCE_MAGIC = (2989.0, 21196.0)  # COMPONENT_ARM_DISARM param2 values that force the action
MAX_PEERS = 16
# External MAVLink per call of poll_external (once per tick): at most this many datagrams are
# parsed and handled (at 50 Hz, 1600 a second: far beyond what a GCS or MAVProxy sends); up to
# MAX_EXTERNAL_DISCARD more are read and dropped unparsed (counted as ``flood_dropped``), so a
# flood costs each tick a bounded time; what is left waits in the socket or the kernel drops it.
MAX_EXTERNAL_PER_POLL = 32
MAX_EXTERNAL_DISCARD = 4096
PARAM_BURST = 20  # PARAM_VALUEs sent per peer and publish_telemetry() call
MISSION_RETRY_NS = 2_000_000_000  # re-request a missing upload item after this much simulated time
MISSION_MAX_RETRIES = 5
RCVBUF_BYTES = 1 << 21
STATUSTEXT_LEN = 50
UDP_MAX = 65535

# MAVLink 2 signing (see the module docstring).
SIGNING_LINK_ID = 1  # the link id of our signed frames: one external channel, one id (ArduPilot: the channel number)
SIGNING_NS_PER_TICK = 10_000  # signing timestamps count 10 us; simulation time 0 = 2015-01-01 00:00:00 UTC
SIGNING_NEW_STREAM_WINDOW = 60 * 100_000  # a new stream may start at most 1 min behind our timestamp (MAVLink)
# What ArduPilot accepts unsigned (or wrongly signed) on a link with signing (GCS_Signing.cpp accept_list);
# it also accepts everything on its USB channel, which has no counterpart here.
UNSIGNED_ACCEPTED = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_RADIO})

# ArduCopter 4.5.0, official release: what tools use to pick ArduCopter conventions.
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | 255
CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

SENSORS_PRESENT = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_BATTERY | mav.MAV_SYS_STATUS_PREARM_CHECK
)

# Mission types the autopilot stores (uploads, downloads, clears); rally points are refused.
STORED_TYPES = frozenset({mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE})


def _hz(rate: float) -> int:
    return int(round(1e9 / rate))


# Streams sent without any request (MAVSDK never asks), per channel; intervals in ns.
DEFAULT_INTERVALS_NS: dict[int, int] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: _hz(1),
    mav.MAVLINK_MSG_ID_SYS_STATUS: _hz(1),
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: _hz(1),
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: _hz(2),
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _hz(10),
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _hz(10),
    mav.MAVLINK_MSG_ID_ATTITUDE: _hz(10),
    mav.MAVLINK_MSG_ID_VFR_HUD: _hz(4),
    mav.MAVLINK_MSG_ID_HOME_POSITION: _hz(1),
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _hz(1),
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: _hz(1),
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: _hz(1),
}

# The mission layer's link streams what the mission layer reads; it can ask for
# more with SET_MESSAGE_INTERVAL. (Every stream costs the agent packing here and
# parsing there, inside the tick.)
MISSION_LINK_INTERVALS_NS: dict[int, int] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: _hz(1),
    mav.MAVLINK_MSG_ID_SYS_STATUS: _hz(1),
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _hz(10),
    mav.MAVLINK_MSG_ID_HOME_POSITION: _hz(1),
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _hz(1),
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: _hz(1),
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: _hz(1),
}

# The telemetry radio to the GCS (through the network emulator): what a GCS needs
# to follow a mission at a few hundred bytes per second, as on an SiK radio.
RADIO_INTERVALS_NS: dict[int, int] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: _hz(1),
    mav.MAVLINK_MSG_ID_SYS_STATUS: _hz(0.5),
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _hz(2),
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: _hz(1),
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: _hz(0.2),
}
RADIO_ADDR = ("radio", 0)  # the radio peer's pseudo address (it has no socket)

# REQUEST_DATA_STREAM groups (after ArduPilot's GCS_MAVLINK stream tables, coarse).
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_GPS_RAW_INT, mav.MAVLINK_MSG_ID_MISSION_CURRENT),
    mav.MAV_DATA_STREAM_POSITION: (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE,),
    mav.MAV_DATA_STREAM_EXTRA2: (mav.MAVLINK_MSG_ID_VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (
        mav.MAVLINK_MSG_ID_SYSTEM_TIME, mav.MAVLINK_MSG_ID_BATTERY_STATUS, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
}
STREAM_GROUPS[mav.MAV_DATA_STREAM_ALL] = tuple(m for g in STREAM_GROUPS.values() for m in g)

# MAVFTP (FILE_TRANSFER_PROTOCOL payload) opcodes and errors we use.
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_OP_TERMINATE_SESSION = 1
FTP_OP_RESET_SESSIONS = 2
FTP_OP_OPEN_FILE_RO = 4
FTP_OP_ACK = 128
FTP_OP_NAK = 129
FTP_ERR_FAIL = 1
FTP_ERR_FILE_NOT_FOUND = 10


class MissionLinkError(RuntimeError):
    """The mission layer did not complete its half of an exchange."""


class _Outcome(NamedTuple):
    result: int
    reason: str = ""
    follow: tuple = ()  # messages sent to the requester after the COMMAND_ACK


@dataclass
class _Command:
    """COMMAND_LONG and COMMAND_INT in one shape: p1..p4, x, y, z (p5..p7) and the frame."""

    command: int
    p: tuple[float, float, float, float]
    x: float
    y: float
    z: float
    frame: int | None  # None for COMMAND_LONG
    src: tuple[int, int]


class _Channel:
    """One output channel: its own MAVLink sequence numbers and message intervals."""

    def __init__(self, name: str, sysid: int, defaults: dict[int, int] = DEFAULT_INTERVALS_NS,
                 signing_floor: Callable[[], int] | None = None):
        self.name = name
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=COMPONENT_ID)
        self.signing_floor = signing_floor  # the least signing timestamp for the next frame (simulation time)
        self.defaults = defaults
        self.intervals_ns: dict[int, int] = dict(defaults)
        self.next_due_ns: dict[int, int] = {}
        self._next_any_ns = -1  # nothing is due before this (-1: look)
        self.statustext_id = 0

    def pack(self, msg) -> bytes:
        signing = self.mav.signing
        if signing.sign_outgoing and self.signing_floor is not None:
            signing.timestamp = max(signing.timestamp, self.signing_floor())  # pymavlink adds 1 per frame
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(buf)

    def set_interval(self, msgid: int, interval_ns: int | None, now_ns: int) -> None:
        """None or a negative interval disables; 0 restores the default."""
        if interval_ns is None or interval_ns < 0:
            self.intervals_ns.pop(msgid, None)
            return
        if interval_ns == 0:
            default = self.defaults.get(msgid)
            if default is None:
                self.intervals_ns.pop(msgid, None)
                return
            interval_ns = default
        self.intervals_ns[msgid] = interval_ns
        self.next_due_ns[msgid] = now_ns
        self._next_any_ns = -1

    def due(self, now_ns: int) -> list[int]:
        if now_ns < self._next_any_ns:  # most ticks: nothing due
            return []
        out = []
        first = None
        due_ns = self.next_due_ns
        for msgid, interval in self.intervals_ns.items():
            nxt = due_ns.get(msgid, now_ns)
            if now_ns >= nxt:
                nxt += interval
                if nxt <= now_ns:
                    nxt = now_ns + interval
                due_ns[msgid] = nxt
                out.append(msgid)
            if first is None or nxt < first:
                first = nxt
        self._next_any_ns = -1 if first is None else first
        return out


@dataclass
class _Upload:
    """A mission upload in progress from one peer (the vehicle requests each item)."""

    sysid: int
    compid: int
    mission_type: int
    count: int
    use_int: bool = True
    items: list[MissionItem] = field(default_factory=list)
    last_request_ns: int = 0
    retries: int = 0


@dataclass
class _Peer:
    """Someone we talk to: the mission layer, or one external UDP address."""

    name: str
    addr: tuple[str, int]
    channel: _Channel
    parser: mav.MAVLink
    valid: bool = False  # has sent at least one valid MAVLink message
    permanent: bool = False  # the mission layer and configured outputs are never evicted
    last_heard: int = 0  # datagram counter value when last heard from (no clock needed)
    sysid: int = 0
    compid: int = 0
    upload: _Upload | None = None
    last_upload_ack: tuple[int, int, int] | None = None  # (mission_type, count, result)
    downloads: dict[int, list[MissionItem]] = field(default_factory=dict)
    param_queue: deque = field(default_factory=deque)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _msgid_of(frame: bytes) -> int:
    if frame[:1] == bytes([mav.PROTOCOL_MARKER_V2]) and len(frame) >= mav.HEADER_LEN_V2:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5] if len(frame) > 5 else -1


def _bad_data_reason(msg) -> str:
    text = str(getattr(msg, "reason", ""))
    if "CRC" in text:
        return "bad_crc"
    if "prefix" in text:
        return "bad_prefix"
    if "length" in text:
        return "bad_length"
    if "signature" in text:
        return "bad_signature"
    return "bad_data"


def _signature(key: bytes, signed_part: bytes) -> bytes:
    """MAVLink 2's 48-bit signature: SHA-256(key + frame up to and including link id and timestamp)[:6]."""
    return hashlib.sha256(key + bytes(signed_part)).digest()[:6]


def _accept_unsigned(_mav, msgid: int) -> bool:
    return msgid in UNSIGNED_ACCEPTED


class _Parser(mav.MAVLink):
    """pymavlink's parser with the signature check in MAVLink's C order: the signature first, then the
    timestamp. (pymavlink records a stream's timestamp before comparing signatures, so a frame signed with
    a wrong key could make a real peer's next frames look like replays.)"""

    def check_signature(self, msgbuf, srcSystem: int, srcComponent: int) -> bool:
        s = self.signing
        if not hmac.compare_digest(_signature(s.secret_key, msgbuf[:-6]), bytes(msgbuf[-6:])):
            return False
        link_id = msgbuf[-13]
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream = (link_id, srcSystem, srcComponent)
        last = s.stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False  # a replay, or the same frame twice
        elif timestamp + SIGNING_NEW_STREAM_WINDOW < s.timestamp:
            return False  # a new stream more than a minute in the past
        s.stream_timestamps[stream] = timestamp
        s.timestamp = max(s.timestamp, timestamp)
        return True


class MavlinkEndpoint:
    """See the module docstring. Call :meth:`open` before anything else, :meth:`close` at the end."""

    def __init__(self, autopilot: Autopilot, sysid: int, public_port: int, mission_port: int,
                 outputs: tuple[tuple[str, int], ...] | list = (), bind_host: str = "0.0.0.0",
                 signing_key: bytes | None = None, radio: bool = False, start_epoch_s: int = 0):
        self.ap = autopilot
        self.start_epoch_us = int(start_epoch_s) * 1_000_000  # calendar time at simulated time 0 (SYSTEM_TIME)
        self.sysid = int(sysid)
        self.public_port = int(public_port)
        self.mission_port = int(mission_port)
        self.outputs = tuple((str(h), int(p)) for h, p in outputs)
        self.bind_host = bind_host
        self.errors: dict[str, int] = {}  # malformed / unknown / refused input, by reason
        self.received: dict[str, int] = {}  # valid messages handled or ignored, by type
        self.ignored: dict[str, int] = {}  # valid messages we have no use for, by type
        self.rejected: dict[str, int] = {}  # valid requests refused (not for us, wrong mode...), by reason
        self._logged: set[tuple[str, str]] = set()
        self._public: socket.socket | None = None
        self._mission: socket.socket | None = None
        # One signing state for the external channel and every external peer's parser (see the docstring).
        self._signing = mav.MAVLinkSigning()
        self._ext_channel = _Channel("external", self.sysid, signing_floor=self._signing_floor)
        self._ext_channel.mav.signing = self._signing
        self._mission_channel = _Channel("mission", self.sysid, MISSION_LINK_INTERVALS_NS)
        self._mission_peer: _Peer | None = None
        self._radio_channel: _Channel | None = None
        self._radio_peer: _Peer | None = None
        self._radio_out: list[bytes] = []
        if radio:
            self._radio_channel = _Channel("radio", self.sysid, RADIO_INTERVALS_NS)
            self._radio_peer = self._new_peer("radio", RADIO_ADDR, self._radio_channel)
            self._radio_peer.valid = self._radio_peer.permanent = True
        self._peers: dict[tuple[str, int], _Peer] = {}
        self._now_ns = 0
        self._datagrams = 0
        self._marker_ns: int | None = None
        self._param_names: list[str] = []
        self._handlers: dict[str, Callable] = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_target_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_target_global,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_ACK": self._on_mission_ack,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "TIMESYNC": self._on_timesync,
            "SETUP_SIGNING": self._on_setup_signing,
        }
        self._commands: dict[int, Callable[[_Peer, _Command], _Outcome]] = {
            mav.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mav.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mav.MAV_CMD_NAV_LAND: lambda peer, c: _Outcome(*self.ap.land()),
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda peer, c: _Outcome(*self.ap.rtl()),
            mav.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mav.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mav.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            mav.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            mav.MAV_CMD_DO_MOUNT_CONTROL: self._cmd_mount_control,
            mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: self._cmd_gimbal_pitchyaw,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            mav.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
        }
        self._builders: dict[int, Callable[[], object | None]] = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mav.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mav.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            mav.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            mav.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mav.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            mav.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mav.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            mav.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._gps_global_origin,
        }
        self.set_signing_key(signing_key)

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        pub = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            pub.bind((self.bind_host, self.public_port))
        except OSError as exc:
            pub.close()
            raise OSError(exc.errno, f"UAV {self.sysid}: cannot bind MAVLink UDP port "
                                     f"{self.bind_host}:{self.public_port}: {exc.strerror}") from None
        pub.setblocking(False)
        ms = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            ms.bind((MISSION_LINK_HOST, 0))
        except OSError as exc:
            pub.close()
            ms.close()
            raise OSError(exc.errno, f"UAV {self.sysid}: cannot open the mission-link socket "
                                     f"(mission port {self.mission_port}): {exc.strerror}") from None
        for s in (pub, ms):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        self._public, self._mission = pub, ms
        self._public_poll = select.poll()
        self._public_poll.register(pub, select.POLLIN)
        self._mission_peer = self._new_peer("mission-layer", (MISSION_LINK_HOST, self.mission_port),
                                            self._mission_channel)
        self._mission_peer.valid = self._mission_peer.permanent = True
        for host, port in self.outputs:
            addr = (socket.gethostbyname(host), port)
            peer = self._new_peer(f"output {host}:{port}", addr, self._ext_channel)
            peer.valid = peer.permanent = True
            self._peers[addr] = peer
        self._param_names = sorted(self.ap.params)
        log.info("UAV %d: MAVLink on udp %s:%d, mission link to 127.0.0.1:%d", self.sysid, self.bind_host,
                 self.public_port, self.mission_port)

    def close(self) -> None:
        for s in (self._public, self._mission):
            if s is not None:
                s.close()
        self._public = self._mission = None

    def __enter__(self) -> "MavlinkEndpoint":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def fileno(self) -> int:
        """The public socket, for callers that wait on external tools with select()."""
        if self._public is None:
            raise RuntimeError("MavlinkEndpoint is not open")
        return self._public.fileno()

    @property
    def peers(self) -> list[tuple[tuple[str, int], int, int]]:
        """External peers heard so far: (address, system id, component id)."""
        return [(p.addr, p.sysid, p.compid) for p in self._peers.values() if p.valid and p.sysid]

    # ------------------------------------------------------------------ signing
    @property
    def signing(self) -> bool:
        """Whether the external link is signed (and requires signatures)."""
        return self._signing.secret_key is not None

    def set_signing_key(self, key: bytes | None) -> None:
        """Sign the external link with this 32-byte key and require it from external peers; None: neither.

        Takes effect on the next frame; may be called before or after :meth:`open`. The replay table and the
        timestamp are kept, so timestamps never go backwards.
        """
        s = self._signing
        if key is None:
            s.secret_key = None
            s.sign_outgoing = False
            s.allow_unsigned_callback = None
            return
        key = bytes(key)
        if len(key) != SIGNING_KEY_LEN:
            raise ValueError(f"MAVLink signing key must be {SIGNING_KEY_LEN} bytes, got {len(key)}")
        s.secret_key = key
        s.sign_outgoing = True
        s.link_id = SIGNING_LINK_ID
        s.allow_unsigned_callback = _accept_unsigned

    def _signing_floor(self) -> int:
        return self._now_ns // SIGNING_NS_PER_TICK

    def _signature_failure(self, frame: bytes) -> str:
        """Why pymavlink refused a frame's signature: unsigned, bad_signature or old_timestamp."""
        signed = (len(frame) > mav.HEADER_LEN_V2 + 2 + mav.MAVLINK_SIGNATURE_BLOCK_LEN
                  and frame[0] == mav.PROTOCOL_MARKER_V2 and frame[2] & mav.MAVLINK_IFLAG_SIGNED)
        if not signed:
            return "unsigned"
        key = self._signing.secret_key
        if key is not None and hmac.compare_digest(_signature(key, frame[:-6]), frame[-6:]):
            return "old_timestamp"
        return "bad_signature"

    def _on_setup_signing(self, peer: _Peer, msg) -> None:
        """A new key from a peer that signs with the current one (ArduPilot's handle_setup_signing)."""
        if not self.signing:
            self._reject("setup_signing_refused", peer,
                         "SETUP_SIGNING while signing is off (the key comes from --mavlink-signing-key-file)")
            return
        if peer is self._mission_peer or not msg.get_signed():
            self._reject("setup_signing_refused", peer, "SETUP_SIGNING not signed with the current key")
            return
        if msg.initial_timestamp >= 1 << 48:  # signing timestamps have 48 bits
            self._reject("setup_signing_refused", peer, "SETUP_SIGNING initial_timestamp beyond 48 bits")
            return
        key = bytes(msg.secret_key)
        if not any(key):
            if msg.initial_timestamp != 0:
                self._reject("setup_signing_refused", peer, "SETUP_SIGNING with an all-zero key")
                return
            log.warning("UAV %d: MAVLink signing switched off by %s (system %d): SETUP_SIGNING with an "
                        "all-zero key", self.sysid, peer.name, msg.get_srcSystem())
            self.set_signing_key(None)
            return
        self.set_signing_key(key)
        self._signing.timestamp = max(self._signing.timestamp, int(msg.initial_timestamp))
        log.warning("UAV %d: MAVLink signing key replaced by %s (system %d) until the agent restarts",
                    self.sysid, peer.name, msg.get_srcSystem())

    # ------------------------------------------------------------------ periodic
    def publish_telemetry(self, sim_time_ns: int) -> None:
        """Send what is due at this simulation time on both channels (and pending events, params, retries)."""
        self._now_ns = int(sim_time_ns)
        if len(self._param_names) != len(self.ap.params):  # (names are only ever added)
            self._param_names = sorted(self.ap.params)
        self._drain_events()
        self._check_upload_timeouts()
        channels = [self._mission_channel]
        if self._radio_channel is not None:
            channels.append(self._radio_channel)
        if self.outputs or any(p.valid for p in self._peers.values()):
            channels.append(self._ext_channel)
        for channel in channels:
            for msgid in channel.due(self._now_ns):
                msg = self._builders[msgid]()
                if msg is not None:
                    self._send_channel(channel, msg)
        for peer in self._all_peers():
            self._flush_params(peer)

    def send_marker(self, sim_time_ns: int) -> None:
        """End the endpoint's batch on the mission link."""
        self._now_ns = int(sim_time_ns)
        self._drain_events()
        self._marker_ns = self._now_ns
        self._send_to(self._mission_peer, mav.MAVLink_timesync_message(0, self._now_ns))

    def read_mission_link(self, timeout_s: float = 10.0) -> None:
        """Handle the mission layer's batch, blocking until its marker for the last send_marker()."""
        if self._mission is None or self._marker_ns is None:
            raise MissionLinkError(f"UAV {self.sysid}: read_mission_link() before open()/send_marker()")
        marker = self._marker_ns
        deadline = time.monotonic() + timeout_s  # liveness timeout only; never affects simulated behaviour
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise MissionLinkError(
                    f"UAV {self.sysid}: no marker (TIMESYNC ts1={marker}) from the mission layer on "
                    f"127.0.0.1:{self.mission_port} within {timeout_s:g} s")
            readable, _, _ = select.select([self._mission], [], [], remaining)
            if not readable:
                continue
            data, addr = self._mission.recvfrom(UDP_MAX)
            if addr != self._mission_peer.addr:
                self._error("foreign_sender", f"{addr[0]}:{addr[1]}", "datagram on the mission link from %s"
                            % (addr,))
                continue
            for msg in self._parse(self._mission_peer, data):
                if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                    if msg.ts1 == marker:
                        self._drain_events()
                        return
                    self._error("stale_marker", self._mission_peer.name,
                                "mission-layer marker ts1=%d while waiting for %d" % (msg.ts1, marker))
                    continue
                self._handle(self._mission_peer, msg)

    def poll_external(self) -> None:
        """Handle everything external tools have sent so far (non-blocking)."""
        if self._public is None:
            return
        poll = self._public_poll.poll
        handled = 0
        while poll(0):  # (cheaper than a recvfrom that raises on the usual empty socket)
            if handled >= MAX_EXTERNAL_PER_POLL:
                self._discard_flood()
                break
            try:
                data, addr = self._public.recvfrom(UDP_MAX)
            except BlockingIOError:
                break
            except (ConnectionResetError, ConnectionRefusedError):
                continue
            handled += 1
            peer = self._peers.get(addr) or self._admit(addr)
            self._datagrams += 1
            peer.last_heard = self._datagrams
            for msg in self._parse(peer, data):
                self._handle(peer, msg)
        self._drain_events()

    def _discard_flood(self) -> None:
        """Read and drop (counted) what is queued beyond this poll's share, up to MAX_EXTERNAL_DISCARD."""
        sock, n = self._public, 0
        while n < MAX_EXTERNAL_DISCARD:
            try:
                sock.recv(1)  # (a datagram is consumed whole, whatever the buffer size)
            except BlockingIOError:
                break
            except (ConnectionResetError, ConnectionRefusedError):
                continue
            n += 1
        if n:
            self._count(self.errors, "flood_dropped", n)

    # ------------------------------------------------------------------ peers and sending
    def _new_peer(self, name: str, addr: tuple[str, int], channel: _Channel) -> _Peer:
        parser = _Parser(None, srcSystem=self.sysid, srcComponent=COMPONENT_ID)
        parser.robust_parsing = True
        if channel is self._ext_channel:
            parser.signing = self._signing
        return _Peer(name=name, addr=addr, channel=channel, parser=parser)

    def _admit(self, addr: tuple[str, int]) -> _Peer:
        """A new external address; beyond MAX_PEERS one is forgotten (junk senders first, then the stalest)."""
        transient = [p for p in self._peers.values() if not p.permanent]
        if len(transient) >= MAX_PEERS:
            old = min(transient, key=lambda p: (p.valid, p.last_heard))
            del self._peers[old.addr]
            log.info("UAV %d: forgetting MAVLink peer %s (more than %d peers)", self.sysid, old.name, MAX_PEERS)
        peer = self._new_peer(f"{addr[0]}:{addr[1]}", addr, self._ext_channel)
        self._peers[addr] = peer
        return peer

    def _all_peers(self) -> list[_Peer]:
        radio = [self._radio_peer] if self._radio_peer is not None else []
        return [self._mission_peer, *radio, *self._peers.values()]

    def _socket_of(self, channel: _Channel) -> socket.socket | None:
        return self._mission if channel is self._mission_channel else self._public

    def _sendto(self, channel: _Channel, buf: bytes, addrs) -> None:
        if channel is self._radio_channel:
            self._radio_out.append(buf)
            return
        sock = self._socket_of(channel)
        if sock is None:
            return
        for addr in addrs:
            try:
                sock.sendto(buf, addr)
            except OSError as exc:
                self._error("send_error", f"{addr[0]}:{addr[1]}", "send failed: %s" % exc)

    def _send_channel(self, channel: _Channel, msg) -> None:
        """Telemetry: to everyone on the channel."""
        if channel is self._mission_channel:
            addrs = [self._mission_peer.addr]
        elif channel is self._radio_channel:
            addrs = [RADIO_ADDR]
        else:
            addrs = [p.addr for p in self._peers.values() if p.valid]
            if not addrs:
                return
        buf = self._pack(channel, msg)
        if buf is not None:
            self._sendto(channel, buf, addrs)

    def _send_to(self, peer: _Peer, msg) -> None:
        buf = self._pack(peer.channel, msg)
        if buf is not None:
            self._sendto(peer.channel, buf, [peer.addr])

    def _pack(self, channel: _Channel, msg) -> bytes | None:
        """The frame, or None (counted as ``unpackable``) for a value outside its MAVLink field's range
        (a state beyond what the protocol can carry must not stop the agent)."""
        try:
            return channel.pack(msg)
        except (struct.error, ValueError, OverflowError, TypeError) as exc:
            self._error("unpackable", msg.get_type(), f"{msg.get_type()} not sent: {exc}")
            return None

    def _broadcast(self, msg) -> None:
        """Both channels (STATUSTEXT, MISSION_ITEM_REACHED...), as ArduPilot sends to every link."""
        self._send_channel(self._mission_channel, msg)
        if self._radio_channel is not None:
            self._send_channel(self._radio_channel, msg)
        self._send_channel(self._ext_channel, msg)

    def statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        """Send a STATUSTEXT on both channels (chunked with an id when longer than 50 characters)."""
        raw = text.encode("utf-8", errors="replace")
        for channel in self._channels():
            if len(raw) <= STATUSTEXT_LEN:
                self._send_channel(channel, mav.MAVLink_statustext_message(severity, raw, 0, 0))
                continue
            channel.statustext_id = channel.statustext_id % 65535 + 1
            chunks = [raw[i:i + STATUSTEXT_LEN] for i in range(0, len(raw), STATUSTEXT_LEN)]
            for n, chunk in enumerate(chunks):
                self._send_channel(channel, mav.MAVLink_statustext_message(severity, chunk, channel.statustext_id, n))

    def _channels(self) -> list[_Channel]:
        radio = [self._radio_channel] if self._radio_channel is not None else []
        return [self._mission_channel, *radio, self._ext_channel]

    # ------------------------------------------------------------------ radio link
    def feed_radio(self, data: bytes) -> None:
        """Handle bytes the telemetry radio received (one network packet: whole MAVLink frames)."""
        if self._radio_peer is None:
            self._error("no_radio", "network", "MAVLink bytes from the network, but the radio link is off")
            return
        for msg in self._parse(self._radio_peer, bytes(data)):
            self._handle(self._radio_peer, msg)
        self._drain_events()

    def take_radio_output(self, max_bytes: int) -> list[bytes]:
        """What the radio link sent since the last call, packed into chunks of whole frames of at
        most ``max_bytes`` each (one network packet per chunk)."""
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

    # ------------------------------------------------------------------ diagnostics
    def _count(self, table: dict[str, int], key: str, n: int = 1) -> None:
        table[key] = table.get(key, 0) + n

    def _error(self, reason: str, sender: str, detail: str) -> None:
        """Malformed or refused input: counted per reason, logged once per (reason, sender)."""
        self._count(self.errors, reason)
        if (reason, sender) not in self._logged:
            self._logged.add((reason, sender))
            log.warning("UAV %d: %s from %s: %s (further ones are only counted)", self.sysid, reason, sender,
                        detail)

    def _reject(self, reason: str, peer: _Peer, detail: str) -> None:
        self._count(self.rejected, reason)
        if (reason, peer.name) not in self._logged:
            self._logged.add((reason, peer.name))
            log.info("UAV %d: %s from %s: %s", self.sysid, reason, peer.name, detail)

    # ------------------------------------------------------------------ receiving
    def _parse(self, peer: _Peer, data: bytes) -> list:
        """One datagram -> valid messages; anything else is counted."""
        p = peer.parser
        try:
            msgs = p.parse_buffer(data) or []
        except mav.MAVError as exc:  # only raised with robust_parsing off; kept for safety
            msgs = []
            self._error("bad_data", peer.name, str(exc))
        if p.buf_len() > 0:  # a datagram holds whole messages: a remainder is a truncated one
            self._error("truncated", peer.name, "%d trailing bytes" % p.buf_len())
            p.buf = bytearray()
            p.buf_index = 0
            p.expected_length = mav.HEADER_LEN_V1 + 2
        good = []
        for msg in msgs:
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                reason = _bad_data_reason(msg)
                detail = str(getattr(msg, "reason", ""))
                if reason == "bad_signature" and self.signing and peer.channel is self._ext_channel:
                    frame = bytes(msg.data)
                    reason = self._signature_failure(frame)
                    detail = "%s frame (message id %d) refused: MAVLink 2 signing is required" % (
                        reason.replace("_", " "), _msgid_of(frame))
                self._error(reason, peer.name, detail)
            elif mtype.startswith("UNKNOWN"):
                self._error("unknown_msgid", peer.name, mtype)
            else:
                good.append(msg)
        if good and not peer.valid:
            peer.valid = True
            log.info("UAV %d: MAVLink peer %s (system %d, component %d)", self.sysid, peer.name,
                     good[0].get_srcSystem(), good[0].get_srcComponent())
        return good

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", None)
        if ts is not None and ts not in (0, self.sysid):
            return False
        tc = getattr(msg, "target_component", None)
        return tc is None or tc in (0, COMPONENT_ID)

    def _handle(self, peer: _Peer, msg) -> None:
        mtype = msg.get_type()
        self._count(self.received, mtype)
        peer.sysid, peer.compid = msg.get_srcSystem(), msg.get_srcComponent()
        handler = self._handlers.get(mtype)
        if handler is None:
            self._count(self.ignored, mtype)
            return
        if not self._for_us(msg):
            self._count(self.rejected, "other_target")
            return
        try:
            handler(peer, msg)
        except (ValueError, OverflowError, TypeError, struct.error) as exc:
            self._error("bad_field", peer.name, "%s: %s" % (mtype, exc))

    def _on_timesync(self, peer: _Peer, msg) -> None:
        if msg.tc1 == 0:  # a timesync request (on the mission link, markers are taken out before this)
            self._send_to(peer, mav.MAVLink_timesync_message(self._now_ns, msg.ts1))

    # ------------------------------------------------------------------ commands
    def _on_command_long(self, peer: _Peer, msg) -> None:
        cmd = _Command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4),
                       msg.param5, msg.param6, msg.param7, None, (msg.get_srcSystem(), msg.get_srcComponent()))
        self._run_command(peer, cmd)

    def _on_command_int(self, peer: _Peer, msg) -> None:
        cmd = _Command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4),
                       msg.x, msg.y, msg.z, msg.frame, (msg.get_srcSystem(), msg.get_srcComponent()))
        self._run_command(peer, cmd)

    def _run_command(self, peer: _Peer, cmd: _Command) -> None:
        handler = self._commands.get(cmd.command)
        if handler is None:
            self._reject("unsupported_command", peer, "MAV_CMD %d" % cmd.command)
            out = _Outcome(UNSUPPORTED)
        else:
            out = handler(peer, cmd)
        self._send_to(peer, mav.MAVLink_command_ack_message(cmd.command, out.result, 0, 0, cmd.src[0], cmd.src[1]))
        if out.reason:
            sev = mav.MAV_SEVERITY_INFO if out.result == ACCEPTED else mav.MAV_SEVERITY_WARNING
            self.statustext(out.reason, sev)
        for m in out.follow:
            self._send_to(peer, m)

    def _cmd_set_mode(self, peer: _Peer, c: _Command) -> _Outcome:
        base = c.p[0]
        if not _finite(base) or not (int(base) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) or not _finite(c.p[1]):
            return _Outcome(UNSUPPORTED, "Mode change needs a custom mode")
        return _Outcome(*self.ap.set_mode(int(c.p[1])))

    def _on_set_mode(self, peer: _Peer, msg) -> None:
        if not msg.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result, reason = UNSUPPORTED, "Mode change needs a custom mode"
        else:
            result, reason = self.ap.set_mode(int(msg.custom_mode))
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self._send_to(peer, mav.MAVLink_command_ack_message(mav.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, *src))
        if reason:
            self.statustext(reason, mav.MAV_SEVERITY_WARNING if result != ACCEPTED else mav.MAV_SEVERITY_INFO)

    def _cmd_arm_disarm(self, peer: _Peer, c: _Command) -> _Outcome:
        force = _finite(c.p[1]) and float(c.p[1]) in FORCE_MAGIC
        if c.p[0] == 1.0:
            return _Outcome(*self.ap.arm(force=force))
        if c.p[0] == 0.0:
            return _Outcome(*self.ap.disarm(force=force))
        return _Outcome(DENIED, "Arm/disarm: param1 must be 0 or 1")

    def _home_alt_amsl(self) -> float:
        return float(self.ap.home_geodetic[2])

    def _cmd_takeoff(self, peer: _Peer, c: _Command) -> _Outcome:
        if not _finite(c.z):
            return _Outcome(DENIED, "Takeoff: altitude missing")
        alt = float(c.z)
        if c.frame is not None and c.frame in AMSL_FRAMES:
            alt -= self._home_alt_amsl()
        elif c.frame is not None and c.frame not in RELATIVE_FRAMES and c.frame != mav.MAV_FRAME_MISSION:
            return _Outcome(UNSUPPORTED, "Takeoff: frame %d not supported" % c.frame)
        return _Outcome(*self.ap.takeoff(alt))

    def _current_enu(self) -> np.ndarray | None:
        s = self.ap.sensors
        return None if s is None else np.asarray(s.position_m, dtype=float)

    def _global_to_enu(self, lat_deg: float, lon_deg: float, alt_m: float, frame: int) -> np.ndarray:
        cfg = self.ap.cfg
        if frame in RELATIVE_FRAMES:
            alt_m += self._home_alt_amsl()
        x, y, z = geometry.geodetic_to_enu(lat_deg, lon_deg, alt_m, cfg.home_lat_deg, cfg.home_lon_deg,
                                           cfg.home_alt_m)
        return np.array([x, y, z])

    def _cmd_reposition(self, peer: _Peer, c: _Command) -> _Outcome:
        frame = mav.MAV_FRAME_GLOBAL if c.frame is None else c.frame
        if frame not in AMSL_FRAMES | RELATIVE_FRAMES:
            return _Outcome(UNSUPPORTED, "Reposition: frame %d not supported" % frame)
        cur = self._current_enu()
        if cur is None:
            return _Outcome(FAILED, "Reposition: no position yet")
        if self.ap.mode != Mode.GUIDED and not (_finite(c.p[1]) and int(c.p[1]) & 1):
            return _Outcome(FAILED, "Reposition: not in GUIDED (set param2 bit 0 to switch)")
        if c.frame is None:  # COMMAND_LONG: degrees
            lat, lon = c.x, c.y
        else:
            lat = c.x / 1e7 if _finite(c.x) else float("nan")
            lon = c.y / 1e7 if _finite(c.y) else float("nan")
        target = self._global_to_enu(lat if _finite(lat) else 0.0, lon if _finite(lon) else 0.0,
                                     float(c.z) if _finite(c.z) else 0.0, frame)
        if not (_finite(lat) and _finite(lon)) or (lat == 0 and lon == 0):
            target[0:2] = cur[0:2]
        if not _finite(c.z):
            target[2] = cur[2]
        if _finite(c.p[0]) and c.p[0] > 0:
            result, reason = self.ap.set_speed(float(c.p[0]))
            if result != ACCEPTED:
                return _Outcome(result, reason)
        return _Outcome(*self.ap.reposition(target))

    def _cmd_mission_start(self, peer: _Peer, c: _Command) -> _Outcome:
        if _finite(c.p[0]) and int(c.p[0]) >= 1:
            result, reason = self.ap.set_mission_current(int(c.p[0]))
            if result != ACCEPTED:
                return _Outcome(result, reason)
        return _Outcome(*self.ap.mission_start())

    def _cmd_set_mission_current(self, peer: _Peer, c: _Command) -> _Outcome:
        if not _finite(c.p[0]):
            return _Outcome(DENIED, "Set mission current: no item given")
        return _Outcome(*self.ap.set_mission_current(int(c.p[0])))

    def _cmd_change_speed(self, peer: _Peer, c: _Command) -> _Outcome:
        kind, speed = c.p[0], c.p[1]
        if _finite(kind) and int(kind) not in (0, 1):
            return _Outcome(UNSUPPORTED, "Change speed: only air/ground speed supported")
        if not _finite(speed) or speed < 0:
            return _Outcome(ACCEPTED)  # -1: no change
        return _Outcome(*self.ap.set_speed(float(speed)))

    def _gimbal(self, pitch_deg: float) -> _Outcome:
        if not _finite(pitch_deg):
            return _Outcome(ACCEPTED)  # NaN: no change
        return _Outcome(*self.ap.set_gimbal_pitch(max(0.0, math.radians(90.0 + float(pitch_deg)))))

    def _cmd_mount_control(self, peer: _Peer, c: _Command) -> _Outcome:
        return self._gimbal(c.p[0])  # param1: pitch [deg], -90 = straight down

    def _cmd_gimbal_pitchyaw(self, peer: _Peer, c: _Command) -> _Outcome:
        return self._gimbal(c.p[0])  # param1: pitch [deg], positive up

    def _cmd_set_message_interval(self, peer: _Peer, c: _Command) -> _Outcome:
        if not (_finite(c.p[0]) and _finite(c.p[1])):
            return _Outcome(DENIED)
        msgid, interval_us = int(c.p[0]), float(c.p[1])
        if msgid not in self._builders:
            return _Outcome(UNSUPPORTED)
        peer.channel.set_interval(msgid, None if interval_us < 0 else int(interval_us * 1000), self._now_ns)
        return _Outcome(ACCEPTED)

    def _cmd_get_message_interval(self, peer: _Peer, c: _Command) -> _Outcome:
        if not _finite(c.p[0]):
            return _Outcome(DENIED)
        msgid = int(c.p[0])
        if msgid not in self._builders:
            return _Outcome(UNSUPPORTED)
        interval = peer.channel.intervals_ns.get(msgid)
        us = -1 if interval is None else interval // 1000
        return _Outcome(ACCEPTED, follow=(mav.MAVLink_message_interval_message(msgid, us),))

    def _cmd_request_message(self, peer: _Peer, c: _Command) -> _Outcome:
        if not _finite(c.p[0]):
            return _Outcome(DENIED)
        builder = self._builders.get(int(c.p[0]))
        if builder is None:
            return _Outcome(UNSUPPORTED)
        msg = builder()
        if msg is None:
            return _Outcome(FAILED)
        return _Outcome(ACCEPTED, follow=(msg,))

    def _cmd_request_capabilities(self, peer: _Peer, c: _Command) -> _Outcome:
        return _Outcome(ACCEPTED, follow=(self._autopilot_version(),))

    # ------------------------------------------------------------------ guided targets
    def _on_target_local(self, peer: _Peer, msg) -> None:
        if self.ap.mode != Mode.GUIDED:
            self._reject("target_not_guided", peer, "SET_POSITION_TARGET_LOCAL_NED outside GUIDED")
            return
        cur = self._current_enu()
        if cur is None:
            return
        frame, mask = msg.coordinate_frame, msg.type_mask
        pos = vel = None
        if frame == mav.MAV_FRAME_LOCAL_NED:
            pos_off = None
            rot = None
        elif frame == mav.MAV_FRAME_LOCAL_OFFSET_NED:
            pos_off, rot = cur, None
        elif frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED, mav.MAV_FRAME_BODY_FRD):
            pos_off = cur
            rot = geometry.euler_ned_frd(self.ap.sensors.quaternion_wxyz)[2]  # yaw NED
        else:
            self._reject("target_frame", peer, "SET_POSITION_TARGET_LOCAL_NED frame %d" % frame)
            return

        def to_enu(n, e, d):
            if rot is not None:  # body-yaw-aligned (forward, right, down) -> NED
                n, e = n * math.cos(rot) - e * math.sin(rot), n * math.sin(rot) + e * math.cos(rot)
            return np.array(geometry.ned_to_enu((n, e, d)))

        if not mask & 0b111:
            pos = to_enu(msg.x, msg.y, msg.z)
            if pos_off is not None:
                pos = pos + pos_off
        if not mask & 0b111000:
            vel = to_enu(msg.vx, msg.vy, msg.vz)
        self._apply_target(peer, pos, vel, msg)

    def _on_target_global(self, peer: _Peer, msg) -> None:
        if self.ap.mode != Mode.GUIDED:
            self._reject("target_not_guided", peer, "SET_POSITION_TARGET_GLOBAL_INT outside GUIDED")
            return
        frame, mask = msg.coordinate_frame, msg.type_mask
        if frame not in AMSL_FRAMES | RELATIVE_FRAMES:
            self._reject("target_frame", peer, "SET_POSITION_TARGET_GLOBAL_INT frame %d" % frame)
            return
        pos = vel = None
        if not mask & 0b111:
            pos = self._global_to_enu(msg.lat_int / 1e7, msg.lon_int / 1e7, float(msg.alt), frame)
        if not mask & 0b111000:
            vel = np.array(geometry.ned_to_enu((msg.vx, msg.vy, msg.vz)))
        self._apply_target(peer, pos, vel, msg)

    def _apply_target(self, peer: _Peer, pos, vel, msg) -> None:
        mask = msg.type_mask
        yaw = None if mask & 1024 or not _finite(msg.yaw) else geometry.yaw_ned_to_enu(msg.yaw)
        yaw_rate = None if mask & 2048 or not _finite(msg.yaw_rate) else -float(msg.yaw_rate)
        if pos is None and vel is None and yaw is None and yaw_rate is None:
            self._reject("target_empty", peer, "%s with nothing usable in type_mask %#x" % (msg.get_type(), mask))
            return
        result, reason = self.ap.set_target(position_enu=pos, velocity_enu=vel, yaw_enu_rad=yaw,
                                            yaw_rate_rad_s=yaw_rate)
        if result != ACCEPTED:
            self._reject("target_refused", peer, reason or "result %d" % result)

    # ------------------------------------------------------------------ streams
    def _on_request_data_stream(self, peer: _Peer, msg) -> None:
        group = STREAM_GROUPS.get(msg.req_stream_id)
        if group is None:
            self._count(self.ignored, "REQUEST_DATA_STREAM_%d" % msg.req_stream_id)
            return
        rate = msg.req_message_rate
        for msgid in group:
            if msg.start_stop == 0 or rate <= 0:
                peer.channel.set_interval(msgid, None, self._now_ns)
            else:
                peer.channel.set_interval(msgid, int(round(1e9 / rate)), self._now_ns)

    # ------------------------------------------------------------------ parameters
    def _param_value(self, index: int):
        name = self._param_names[index]
        return mav.MAVLink_param_value_message(name.encode("ascii"), float(self.ap.params[name]),
                                               mav.MAV_PARAM_TYPE_REAL32, len(self._param_names), index)

    def _flush_params(self, peer: _Peer) -> None:
        for _ in range(min(PARAM_BURST, len(peer.param_queue))):
            index = peer.param_queue.popleft()
            if index < len(self._param_names):
                self._send_to(peer, self._param_value(index))

    def _on_param_request_list(self, peer: _Peer, msg) -> None:
        peer.param_queue = deque(range(len(self._param_names)))

    def _on_param_request_read(self, peer: _Peer, msg) -> None:
        if msg.param_index >= 0:
            if msg.param_index >= len(self._param_names):
                self._reject("unknown_param", peer, "index %d" % msg.param_index)
                return
            self._send_to(peer, self._param_value(msg.param_index))
            return
        name = msg.param_id
        if name not in self.ap.params:
            self._reject("unknown_param", peer, name)
            return
        self._send_to(peer, self._param_value(self._param_names.index(name)))

    def _on_param_set(self, peer: _Peer, msg) -> None:
        name = msg.param_id
        if name not in self.ap.params:
            self._reject("unknown_param", peer, name)
            self.statustext("Unknown parameter %s" % name, mav.MAV_SEVERITY_WARNING)
            return
        if not _finite(msg.param_value):
            self._reject("bad_param_value", peer, "%s=%r" % (name, msg.param_value))
            self.statustext("Parameter %s: value must be finite" % name, mav.MAV_SEVERITY_WARNING)
            return
        self.ap.params[name] = float(msg.param_value)
        self._send_to(peer, self._param_value(self._param_names.index(name)))

    # ------------------------------------------------------------------ missions
    def _mission_ack(self, peer: _Peer, src: tuple[int, int], result: int, mission_type: int) -> None:
        self._send_to(peer, mav.MAVLink_mission_ack_message(src[0], src[1], result, mission_type))

    def _request_item(self, peer: _Peer, up: _Upload) -> None:
        seq = len(up.items)
        if up.use_int:
            msg = mav.MAVLink_mission_request_int_message(up.sysid, up.compid, seq, up.mission_type)
        else:
            msg = mav.MAVLink_mission_request_message(up.sysid, up.compid, seq, up.mission_type)
        up.last_request_ns = self._now_ns
        self._send_to(peer, msg)

    def _on_mission_count(self, peer: _Peer, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = msg.mission_type
        if mtype not in STORED_TYPES:
            result = mav.MAV_MISSION_ACCEPTED if msg.count == 0 else mav.MAV_MISSION_UNSUPPORTED
            self._mission_ack(peer, src, result, mtype)
            return
        peer.upload = None
        if msg.count == 0:
            result, reason = self._store(mtype, [])
            self._finish_upload(peer, src, mtype, 0, result, reason)
            return
        peer.upload = _Upload(sysid=src[0], compid=src[1], mission_type=mtype, count=msg.count)
        self._request_item(peer, peer.upload)

    def _finish_upload(self, peer: _Peer, src, mtype: int, count: int, result: int, reason: str) -> None:
        ack = mav.MAV_MISSION_ACCEPTED if result == ACCEPTED else mav.MAV_MISSION_ERROR
        peer.last_upload_ack = (mtype, count, ack)
        self._mission_ack(peer, src, ack, mtype)
        if result == ACCEPTED:
            log.info("UAV %d: mission of %d items from %s", self.sysid, count, peer.name)
        else:
            self.statustext(reason or "Mission rejected", mav.MAV_SEVERITY_WARNING)

    def _on_mission_item(self, peer: _Peer, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        is_int = msg.get_type() == "MISSION_ITEM_INT"
        up = peer.upload
        if up is None or msg.mission_type != up.mission_type:
            if msg.current == 2:
                self._guided_goto(peer, msg, src, is_int)
            elif peer.last_upload_ack and peer.last_upload_ack[:2] == (msg.mission_type, msg.seq + 1):
                self._mission_ack(peer, src, peer.last_upload_ack[2], msg.mission_type)  # our ACK was lost
            else:
                self._reject("mission_item_unexpected", peer, "item %d without an upload" % msg.seq)
            return
        if msg.seq != len(up.items):
            if msg.seq > len(up.items):
                self._request_item(peer, up)
            return  # a duplicate
        if not is_int:
            up.use_int = False  # the peer speaks MISSION_ITEM: ask with MISSION_REQUEST from now on
        up.items.append(item_from_mission_item_int(msg) if is_int else item_from_mission_item(msg))
        up.retries = 0
        if len(up.items) < up.count:
            self._request_item(peer, up)
            return
        peer.upload = None
        result, reason = self._store(up.mission_type, up.items)
        self._finish_upload(peer, src, up.mission_type, up.count, result, reason)

    def _store(self, mission_type: int, items: list[MissionItem]) -> tuple[int, str]:
        """Hand a completed upload to the autopilot: the mission, or the fence."""
        if mission_type == mav.MAV_MISSION_TYPE_FENCE:
            return self.ap.set_fence(items)
        return self.ap.set_mission(items)

    def _stored(self, mission_type: int) -> list[MissionItem]:
        """What a download of ``mission_type`` returns (mission: item 0 is the current home)."""
        if mission_type == mav.MAV_MISSION_TYPE_MISSION:
            return self._mission_snapshot()
        if mission_type == mav.MAV_MISSION_TYPE_FENCE:
            return list(self.ap.fence_items)
        return []

    def _guided_goto(self, peer: _Peer, msg, src, is_int: bool) -> None:
        """MISSION_ITEM(_INT) with current=2: ArduPilot's guided-mode waypoint (MAVProxy 'guided')."""
        it = item_from_mission_item_int(msg) if is_int else item_from_mission_item(msg)
        if self.ap.mode != Mode.GUIDED or it.frame not in AMSL_FRAMES | RELATIVE_FRAMES:
            self._mission_ack(peer, src, mav.MAV_MISSION_ERROR, msg.mission_type)
            return
        result, reason = self.ap.reposition(self._global_to_enu(it.x / 1e7, it.y / 1e7, it.z, it.frame))
        self._mission_ack(peer, src, mav.MAV_MISSION_ACCEPTED if result == ACCEPTED else mav.MAV_MISSION_ERROR,
                          msg.mission_type)
        if reason:
            self.statustext(reason, mav.MAV_SEVERITY_WARNING)

    def _check_upload_timeouts(self) -> None:
        for peer in self._all_peers():
            up = peer.upload
            if up is None or self._now_ns - up.last_request_ns < MISSION_RETRY_NS:
                continue
            if up.retries >= MISSION_MAX_RETRIES:
                peer.upload = None
                self._mission_ack(peer, (up.sysid, up.compid), mav.MAV_MISSION_OPERATION_CANCELLED,
                                  up.mission_type)
                self.statustext("Mission upload timed out", mav.MAV_SEVERITY_WARNING)
                continue
            up.retries += 1
            self._request_item(peer, up)

    def _mission_snapshot(self) -> list[MissionItem]:
        """The stored mission as we report it: item 0 is the current home (ArduPilot)."""
        items = list(self.ap.mission)
        home = self._home_item()
        if home is not None:
            if items:
                items[0] = home
            else:
                items = [home]
        return items

    def _home_item(self) -> MissionItem | None:
        """Item 0 as a download returns it: home, at 0 m relative to itself (MAV_FRAME_GLOBAL_RELATIVE_ALT).

        ArduPilot sends home in MAV_FRAME_GLOBAL at its AMSL altitude, which MAVSDK's mission download
        refuses ("Waypoint frame not supported"); the same point in the relative frame is accepted by
        MAVSDK, MAVProxy and QGroundControl alike (the latter two take item 0 as home whatever its frame).
        """
        if self.ap.home_enu is None:
            return None
        lat, lon, _alt = self.ap.home_geodetic
        return MissionItem(seq=0, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, command=mav.MAV_CMD_NAV_WAYPOINT,
                           x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=0.0)

    def _on_mission_request_list(self, peer: _Peer, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = msg.mission_type
        items = self._stored(mtype)
        peer.downloads[mtype] = items
        self._send_to(peer, mav.MAVLink_mission_count_message(src[0], src[1], len(items), mtype))

    def _on_mission_request(self, peer: _Peer, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = msg.mission_type
        items = peer.downloads.get(mtype)
        if items is None:
            items = self._stored(mtype)
            peer.downloads[mtype] = items
        if msg.seq >= len(items):
            self._mission_ack(peer, src, mav.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[msg.seq]
        current = 1 if mtype == mav.MAV_MISSION_TYPE_MISSION and it.seq == self.ap.mission_current else 0
        if msg.get_type() == "MISSION_REQUEST_INT":
            x, y = mission_item_int_fields(it)
            out = mav.MAVLink_mission_item_int_message(
                src[0], src[1], msg.seq, it.frame, it.command, current, it.autocontinue, it.param1, it.param2,
                it.param3, it.param4, x, y, it.z, mtype)
        else:
            x, y = mission_item_float_fields(it)
            out = mav.MAVLink_mission_item_message(
                src[0], src[1], msg.seq, it.frame, it.command, current, it.autocontinue, it.param1, it.param2,
                it.param3, it.param4, x, y, it.z, mtype)
        self._send_to(peer, out)

    def _on_mission_ack(self, peer: _Peer, msg) -> None:
        peer.downloads.pop(msg.mission_type, None)  # the end of a download

    def _on_mission_clear_all(self, peer: _Peer, msg) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type not in STORED_TYPES:
            self._mission_ack(peer, src, mav.MAV_MISSION_ACCEPTED, msg.mission_type)
            return
        peer.upload = None
        result, reason = self._store(msg.mission_type, [])
        self._mission_ack(peer, src, mav.MAV_MISSION_ACCEPTED if result == ACCEPTED else mav.MAV_MISSION_ERROR,
                          msg.mission_type)
        if reason:
            self.statustext(reason, mav.MAV_SEVERITY_WARNING)

    def _on_mission_set_current(self, peer: _Peer, msg) -> None:
        result, reason = self.ap.set_mission_current(int(msg.seq))
        if reason:
            self.statustext(reason, mav.MAV_SEVERITY_WARNING)
        self._send_to(peer, self._mission_current())

    # ------------------------------------------------------------------ MAVFTP
    def _on_ftp(self, peer: _Peer, msg) -> None:
        """We have no MAVFTP server: NAK every request so that MAVProxy falls back to PARAM_REQUEST_LIST."""
        payload = bytes(msg.payload)
        if len(payload) < FTP_HEADER.size:
            self._error("bad_ftp", peer.name, "FILE_TRANSFER_PROTOCOL payload of %d bytes" % len(payload))
            return
        seq, session, opcode, _size, _req, _burst, _pad, offset = FTP_HEADER.unpack_from(payload)
        if opcode in (FTP_OP_TERMINATE_SESSION, FTP_OP_RESET_SESSIONS):
            reply_op, data = FTP_OP_ACK, b""
        else:
            err = FTP_ERR_FILE_NOT_FOUND if opcode == FTP_OP_OPEN_FILE_RO else FTP_ERR_FAIL
            reply_op, data = FTP_OP_NAK, bytes([err])
        body = FTP_HEADER.pack((seq + 1) % 65536, session, reply_op, len(data), opcode, 0, 0, offset) + data
        body = body.ljust(251, b"\0")
        self._send_to(peer, mav.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(body)))

    # ------------------------------------------------------------------ events
    def _drain_events(self) -> None:
        events: list[Event] = self.ap.events
        while events:
            ev = events.pop(0)
            if ev.kind == "statustext":
                self.statustext(ev.text, ev.severity)
            elif ev.kind == "mission_item_reached":
                self._broadcast(mav.MAVLink_mission_item_reached_message(ev.seq))
            elif ev.kind == "mission_current":
                msg = self._mission_current()
                if msg is not None:
                    self._broadcast(msg)
            else:
                log.warning("UAV %d: unknown autopilot event kind %r", self.sysid, ev.kind)

    # ------------------------------------------------------------------ telemetry builders
    def _time_boot_ms(self) -> int:
        return (self._now_ns // 1_000_000) % (1 << 32)

    def _time_usec(self) -> int:
        return self._now_ns // 1000

    def _geodetic(self, pos) -> tuple[float, float, float]:
        cfg = self.ap.cfg
        return geometry.enu_to_geodetic(float(pos[0]), float(pos[1]), float(pos[2]), cfg.home_lat_deg,
                                        cfg.home_lon_deg, cfg.home_alt_m)

    def _heartbeat(self):
        armed = bool(self.ap.armed)
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        status = mav.MAV_STATE_ACTIVE if armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                             int(self.ap.mode), status, 3)

    def _sys_status(self):
        s = self.ap.sensors
        present = SENSORS_PRESENT | mav.MAV_SYS_STATUS_GEOFENCE
        enabled = present
        if self.ap.params.get("FENCE_ENABLE", 1.0) == 0:
            enabled &= ~mav.MAV_SYS_STATUS_GEOFENCE
        health = present
        if s is None:
            health &= ~(mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_PREARM_CHECK)
        if self.ap.fence_breached():
            health &= ~mav.MAV_SYS_STATUS_GEOFENCE
        if not self.ap.armed and self.ap.prearm_failure():
            health &= ~mav.MAV_SYS_STATUS_PREARM_CHECK
        volt_mv = int(round(s.battery_voltage_v * 1000)) if s is not None else 65535
        curr_ca = int(round(s.battery_current_a * 100)) if s is not None else -1
        remaining = int(round(s.battery_remaining * 100)) if s is not None else -1
        return mav.MAVLink_sys_status_message(present, enabled, health, 0, min(volt_mv, 65535),
                                              max(-1, min(curr_ca, 32767)), remaining, 0, 0, 0, 0, 0, 0)

    def _system_time(self):
        # The scenario's start epoch plus simulated time (timing.start_epoch_s): a clock for
        # QGroundControl and log tools that never reads the wall clock.
        return mav.MAVLink_system_time_message(self.start_epoch_us + self._now_ns // 1000, self._time_boot_ms())

    def _gps_raw_int(self):
        s = self.ap.sensors
        if s is None:
            return mav.MAVLink_gps_raw_int_message(self._time_usec(), mav.GPS_FIX_TYPE_NO_FIX, 0, 0, 0,
                                                   65535, 65535, 65535, 65535, 0)
        lat, lon, alt = self._geodetic(s.position_m)
        vx, vy = float(s.velocity_m_s[0]), float(s.velocity_m_s[1])
        speed = math.hypot(vx, vy)
        cog = int(round(math.degrees(math.atan2(vx, vy)) % 360.0 * 100)) % 36000
        return mav.MAVLink_gps_raw_int_message(
            self._time_usec(), mav.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000)), 80, 120, min(int(round(speed * 100)), 65534), cog, 12,
            int(round(alt * 1000)), 300, 500, 100, 0, 0)

    def _global_position_int(self):
        s = self.ap.sensors
        if s is None:
            return None
        lat, lon, alt = self._geodetic(s.position_m)
        home = self.ap.home_enu
        rel = float(s.position_m[2]) - (float(home[2]) if home is not None else 0.0)
        vn, ve, vd = geometry.enu_to_ned(s.velocity_m_s)
        yaw = geometry.euler_ned_frd(s.quaternion_wxyz)[2]
        hdg = int(round(math.degrees(yaw) % 360.0 * 100)) % 36000
        return mav.MAVLink_global_position_int_message(
            self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(round(rel * 1000)), int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)), hdg)

    def _local_position_ned(self):
        s = self.ap.sensors
        if s is None:
            return None
        n, e, d = geometry.enu_to_ned(s.position_m)
        vn, ve, vd = geometry.enu_to_ned(s.velocity_m_s)
        return mav.MAVLink_local_position_ned_message(self._time_boot_ms(), n, e, d, vn, ve, vd)

    def _attitude(self):
        s = self.ap.sensors
        if s is None:
            return None
        roll, pitch, yaw = geometry.euler_ned_frd(s.quaternion_wxyz)
        w = s.angular_velocity_rad_s  # body FLU -> FRD
        return mav.MAVLink_attitude_message(self._time_boot_ms(), roll, pitch, yaw, float(w[0]), -float(w[1]),
                                            -float(w[2]))

    def _vfr_hud(self):
        s = self.ap.sensors
        if s is None:
            return None
        speed = math.hypot(float(s.velocity_m_s[0]), float(s.velocity_m_s[1]))
        yaw = geometry.euler_ned_frd(s.quaternion_wxyz)[2]
        alt = self._geodetic(s.position_m)[2]
        motors = self.ap.motors if self.ap.armed else (0.0,)
        throttle = int(round(100.0 * min(1.0, max(0.0, sum(motors) / len(motors)))))
        return mav.MAVLink_vfr_hud_message(speed, speed, int(round(math.degrees(yaw))) % 360, throttle, alt,
                                           float(s.velocity_m_s[2]))

    def _home_position(self):
        home = self.ap.home_enu
        if home is None:
            return None
        lat, lon, alt = self.ap.home_geodetic
        n, e, d = geometry.enu_to_ned(home)
        return mav.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                 int(round(alt * 1000)), n, e, d, [1.0, 0.0, 0.0, 0.0],
                                                 0.0, 0.0, 0.0, self._time_usec())

    def _gps_global_origin(self):
        cfg = self.ap.cfg
        return mav.MAVLink_gps_global_origin_message(int(round(cfg.home_lat_deg * 1e7)),
                                                     int(round(cfg.home_lon_deg * 1e7)),
                                                     int(round(cfg.home_alt_m * 1000)), self._time_usec())

    def _extended_sys_state(self):
        if self.ap.sensors is None:
            landed = mav.MAV_LANDED_STATE_UNDEFINED
        elif self.ap.landed:
            landed = mav.MAV_LANDED_STATE_ON_GROUND
        elif self.ap.mode == Mode.LAND:
            landed = mav.MAV_LANDED_STATE_LANDING
        else:
            landed = mav.MAV_LANDED_STATE_IN_AIR
        return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, landed)

    def _mission_current(self):
        """ArduPilot's MISSION_CURRENT (GCS_MAVLINK::send_mission_current): total excludes home; the
        state is NO_MISSION with home alone, COMPLETE once the mission ran to its end (MAVSDK's
        is_mission_finished reads it), ACTIVE while AUTO flies it, NOT_STARTED otherwise (stopped,
        as ArduPilot reports a paused mission); mission_mode is 1 in AUTO, else 0."""
        ap = self.ap
        n = len(ap.mission)
        total = max(0, n - 1)
        if n <= 1:
            state = mav.MISSION_STATE_NO_MISSION
        elif ap.mission_complete:
            state = mav.MISSION_STATE_COMPLETE
        elif ap.mission_running:
            state = mav.MISSION_STATE_ACTIVE
        else:
            state = mav.MISSION_STATE_NOT_STARTED
        mode = 1 if ap.mode == Mode.AUTO else 0
        return mav.MAVLink_mission_current_message(int(ap.mission_current), total, state, mode)

    def _battery_status(self):
        s = self.ap.sensors
        if s is None:
            return None
        volt_mv = min(int(round(s.battery_voltage_v * 1000)), 65534)
        voltages = [volt_mv] + [65535] * 9
        return mav.MAVLink_battery_status_message(
            0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 32767, voltages,
            max(-1, min(int(round(s.battery_current_a * 100)), 32767)), -1, -1,
            int(round(s.battery_remaining * 100)), int(round(self.ap.battery_time_remaining_s or 0)),
            self._charge_state(s.battery_remaining), [0] * 4, 0, 0)

    def _charge_state(self, remaining: float) -> int:
        pct = remaining * 100.0
        if pct <= self.ap.params.get("BATT_CRT", 10.0):
            return mav.MAV_BATTERY_CHARGE_STATE_CRITICAL
        if pct <= self.ap.params.get("BATT_LOW", 20.0):
            return mav.MAV_BATTERY_CHARGE_STATE_LOW
        return mav.MAV_BATTERY_CHARGE_STATE_OK

    def _autopilot_version(self):
        return mav.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, self.sysid, [0] * 18)

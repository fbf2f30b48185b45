"""MAVLink 2 signing on the UAVs' public MAVLink port, against real pymavlink peers over UDP on 127.0.0.1.

The vehicle is the in-process SITL (:class:`services.sitl.Sitl`) with a signing key set on its
endpoint; peers are ``mavutil.mavlink_connection("udpout:...")`` with ``setup_signing`` (timestamps from the
wall clock, as MAVProxy's), or raw sockets for frames a tool would not send.
"""

from __future__ import annotations

import hashlib
import logging
import socket
import struct
from typing import TYPE_CHECKING

import pytest

from tests.helpers import MavProxy, free_udp_port

if TYPE_CHECKING:  # annotations only; imported where used, not at collection
    from services.sitl import Sitl

KEY = hashlib.sha256(b"correct horse battery staple").digest()  # MAVProxy's 'signing key <passphrase>'
OTHER_KEY = hashlib.sha256(b"wrong").digest()
NEW_KEY = hashlib.sha256(b"rotated").digest()
GUIDED, LOITER = 4, 5


def scenario():
    from shared.scenario import parse_scenario

    return parse_scenario({"uavs": {"count": 1}, "mission": {"kind": "idle"}, "wind": {"gust_std_m_s": 0.1}})


def make_sitl(key: bytes | None, outputs=()) -> Sitl:
    from services.uav_agent.mission_layer import IdlePlan
    from services.sitl import Sitl

    s = Sitl(scenario(), plans={1: IdlePlan()}, ports={1: (free_udp_port(), free_udp_port())}, outputs=outputs,
             bind_host="127.0.0.1")
    s.endpoints[1].set_signing_key(key)
    return s


@pytest.fixture
def signed():
    with make_sitl(KEY) as s:
        yield s


def signing_timestamp(frame: bytes) -> int:
    lo, hi = struct.unpack("<IH", bytes(frame[-12:-6]))
    return lo | hi << 32


def is_signed(frame: bytes) -> bool:
    from pymavlink.dialects.v20 import ardupilotmega as mav

    return frame[0] == mav.PROTOCOL_MARKER_V2 and bool(frame[2] & mav.MAVLINK_IFLAG_SIGNED)


class Peer:
    """A pymavlink tool (system 255, component 190) on the UAV's public port; signing with ``key`` if given."""

    def __init__(self, sitl: Sitl, key: bytes | None = None, **signing):
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import ardupilotmega as mav

        self.sitl = sitl
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.ports[1][0]}", source_system=255,
                                               source_component=190, dialect="ardupilotmega")
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, **signing)
        self.mav = self.conn.mav
        self.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    @property
    def address(self) -> str:
        return "127.0.0.1:%d" % self.conn.port.getsockname()[1]

    def _drain(self, into: list) -> None:
        while (m := self.conn.recv_msg()) is not None:
            into.append(m)

    def run(self, sim_s: float) -> list:
        got: list = []
        end = self.sitl.sim_time_ns + int(sim_s * 1e9)
        while self.sitl.sim_time_ns < end:
            self.sitl.step()
            self._drain(got)
        self._drain(got)
        return got

    def set_mode(self, custom_mode: int, sim_s: float = 0.3):
        """DO_SET_MODE; the COMMAND_ACK for it, or None if none came within sim_s of simulated time."""
        from pymavlink.dialects.v20 import ardupilotmega as mav

        self.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                   custom_mode, 0, 0, 0, 0, 0)
        acks = [m for m in self.run(sim_s)
                if m.get_type() == "COMMAND_ACK" and m.command == mav.MAV_CMD_DO_SET_MODE]
        return acks[0] if acks else None


def raw_frames(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except BlockingIOError:
            return out


# ---------------------------------------------------------------------- with a key
def test_signed_peer_gets_signed_telemetry_and_its_commands_are_obeyed(signed):
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from services.uav_agent.autopilot import Mode
    from services.uav_agent.mavlink_endpoint import SIGNING_LINK_ID

    ap, ep = signed.autopilots[1], signed.endpoints[1]
    peer = Peer(signed, KEY)
    got = peer.run(1.5)
    assert [m for m in got if m.get_type() == "BAD_DATA"] == []
    hb = [m for m in got if m.get_type() == "HEARTBEAT"]
    assert len(hb) >= 1 and all(m.get_signed() and m.get_link_id() == SIGNING_LINK_ID for m in got)
    stamps = [signing_timestamp(m.get_msgbuf()) for m in got]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))  # never repeats, never goes back
    assert peer.mav.signing.goodsig_count == len(got) and peer.mav.signing.badsig_count == 0
    ack = peer.set_mode(GUIDED)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED and ack.get_signed()
    assert ap.mode == Mode.GUIDED
    assert ep.errors == {} and [p[0][1] for p in ep.peers] == [peer.conn.port.getsockname()[1]]
    # The mission link stays unsigned, and the mission layer is still served.
    ml = signed.missions[1].conn
    before = ml.messages["GLOBAL_POSITION_INT"].time_boot_ms
    peer.run(0.5)
    assert ml.messages["GLOBAL_POSITION_INT"].time_boot_ms > before
    assert not is_signed(ml.messages["HEARTBEAT"].get_msgbuf())


def test_unsigned_wrong_key_and_replayed_frames_are_refused_and_counted(signed, caplog):
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from services.uav_agent.autopilot import Mode

    caplog.set_level(logging.WARNING, logger="services.uav_agent.mavlink_endpoint")
    ap, ep = signed.autopilots[1], signed.endpoints[1]
    mode0 = ap.mode
    unsigned, wrong = Peer(signed), Peer(signed, OTHER_KEY)
    assert unsigned.set_mode(GUIDED) is None and wrong.set_mode(GUIDED) is None
    assert unsigned.run(1.2) == [] and wrong.run(0.1) == []  # not even telemetry: neither became a peer
    assert ap.mode == mode0 and ep.peers == []
    assert ep.errors == {"unsigned": 2, "bad_signature": 2}  # heartbeat and command each
    assert sum(f"unsigned from {unsigned.address}" in r.getMessage() for r in caplog.records) == 1
    assert sum(f"bad_signature from {wrong.address}" in r.getMessage() for r in caplog.records) == 1
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with raw:
        enc = mav.MAVLink(None, srcSystem=200, srcComponent=1)
        target = ("127.0.0.1", signed.ports[1][0])
        # MAVLink 1 cannot be signed: refused too.
        raw.sendto(enc.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
                   .pack(enc, force_mavlink1=True), target)
        # ArduPilot accepts RADIO_STATUS (and RADIO) unsigned, from the telemetry radios.
        raw.sendto(enc.radio_status_encode(200, 190, 50, 40, 100, 0, 0).pack(enc), target)
        signed.step()
        assert ep.errors["unsigned"] == 3 and ep.received["RADIO_STATUS"] == 1 and ap.mode == mode0
        # A frame with the wrong key cannot poison the replay table: a far-future timestamp claimed for the
        # real peer's stream (link id, system 255, component 190) changes nothing.
        peer = Peer(signed, KEY)
        forger = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        forger.signing.secret_key, forger.signing.sign_outgoing = OTHER_KEY, True
        forger.signing.link_id, forger.signing.timestamp = peer.mav.signing.link_id, 1 << 47
        raw.sendto(forger.heartbeat_encode(6, 8, 0, 0, 0).pack(forger), target)
        # A replay of a correctly signed command is refused, from the peer's address or any other.
        loiter = peer.mav.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0)
        frame = loiter.pack(peer.mav)
        peer.conn.write(frame)
        peer.run(0.1)
        assert ap.mode == Mode.LOITER
        assert peer.set_mode(GUIDED).result == mav.MAV_RESULT_ACCEPTED and ap.mode == Mode.GUIDED
        raw.sendto(frame, target)
        peer.conn.write(frame)
        got = peer.run(0.2)
    assert ap.mode == Mode.GUIDED and ep.errors["old_timestamp"] == 2 and ep.errors["bad_signature"] == 3
    assert not [m for m in got if m.get_type() == "COMMAND_ACK"]


def test_setup_signing_from_a_signed_peer_replaces_the_key(signed):
    from services.uav_agent.autopilot import Mode

    ap, ep = signed.autopilots[1], signed.endpoints[1]
    peer = Peer(signed, KEY)
    peer.run(0.2)
    # Unsigned, it is refused like any unsigned frame.
    Peer(signed).mav.setup_signing_send(1, 1, list(NEW_KEY), 1)
    peer.run(0.1)
    assert ep.errors["unsigned"] == 2 and peer.set_mode(LOITER).result == 0  # the old key still works
    # Signed with the current key, it takes effect (MAVProxy 'signing setup' sends it, then switches).
    peer.mav.setup_signing_send(1, 1, list(NEW_KEY), peer.mav.signing.timestamp)
    peer.conn.setup_signing(NEW_KEY, sign_outgoing=True)
    ack = peer.set_mode(GUIDED)
    assert ack is not None and ack.result == 0 and ap.mode == Mode.GUIDED
    assert ack.get_signed() and peer.mav.signing.badsig_count == 0  # all signed with the new key
    old = Peer(signed, KEY)
    assert old.set_mode(LOITER) is None and ap.mode == Mode.GUIDED and ep.errors["bad_signature"] == 2
    # An all-zero key and timestamp switches signing off (MAVProxy 'signing remove').
    peer.mav.setup_signing_send(1, 1, [0] * 32, 0)
    peer.run(0.1)
    assert not ep.signing
    ack = Peer(signed).set_mode(LOITER)
    assert ack is not None and ack.result == 0 and not is_signed(ack.get_msgbuf()) and ap.mode == Mode.LOITER


def test_signed_output_stream_follows_simulation_time_and_is_reproducible():
    from pymavlink.dialects.v20 import ardupilotmega as mav

    def run() -> list[bytes]:
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        out.bind(("127.0.0.1", 0))
        out.setblocking(False)
        with out, make_sitl(KEY, outputs=(("127.0.0.1", out.getsockname()[1]),)) as s:
            s.run(max_sim_s=1.5)
            return raw_frames(out)

    frames = run()
    assert frames == run()  # a pure function of the scenario: nothing comes from the wall clock
    parser = mav.MAVLink(None)
    parser.signing.secret_key = KEY  # its own timestamp 0: any new stream is fresh enough
    msgs = [m for f in frames for m in parser.parse_buffer(f) or []]
    assert len(msgs) > 50 and all(m.get_type() != "BAD_DATA" and m.get_signed() for m in msgs)
    stamps = [signing_timestamp(m.get_msgbuf()) for m in msgs]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    for m, ts in zip(msgs, stamps):
        if m.get_type() == "GLOBAL_POSITION_INT":  # 10 us units since simulation time 0 (= 2015-01-01)
            assert m.time_boot_ms * 100 <= ts < m.time_boot_ms * 100 + 200


# ---------------------------------------------------------------------- without a key
def test_without_a_key_nothing_is_signed_or_required():
    from services.uav_agent.autopilot import Mode

    with make_sitl(None) as s:
        ap, ep = s.autopilots[1], s.endpoints[1]
        peer = Peer(s)
        got = peer.run(1.2)
        assert got and not any(is_signed(m.get_msgbuf()) for m in got)
        ack = peer.set_mode(GUIDED)
        assert ack is not None and ack.result == 0 and ap.mode == Mode.GUIDED
        # A signing tool is obeyed too (signatures are not checked), as by ArduPilot without a key.
        tool = Peer(s, KEY, allow_unsigned_callback=lambda *_: True)
        ack = tool.set_mode(LOITER)
        assert ack is not None and ack.result == 0 and ap.mode == Mode.LOITER
        # The first key comes from the key file, not from the network.
        tool.mav.setup_signing_send(1, 1, list(KEY), 1)
        tool.run(0.1)
        assert not ep.signing and ep.rejected["setup_signing_refused"] == 1
        assert peer.set_mode(GUIDED).result == 0 and ep.errors == {}


# ---------------------------------------------------------------------- the key file
def test_load_signing_key_and_the_agent_flag(tmp_path):
    from services.cli import build_parser
    from services.uav_agent.agent import autopilot_config
    from services.uav_agent.autopilot import Autopilot
    from services.uav_agent.mavlink_endpoint import MavlinkEndpoint, load_signing_key

    hexfile = tmp_path / "key.hex"
    hexfile.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(hexfile) == KEY
    rawfile = tmp_path / "key.bin"
    rawfile.write_bytes(KEY)
    assert load_signing_key(rawfile) == KEY
    for name, content in [("short", KEY.hex()[:-1]), ("nothex", "zz" * 32), ("long", KEY + b"\0"),
                          ("zero", "00" * 32), ("empty", "")]:
        bad = tmp_path / name
        bad.write_bytes(content if isinstance(content, bytes) else content.encode())
        with pytest.raises(ValueError, match=str(bad)):
            load_signing_key(bad)
    with pytest.raises(ValueError, match="missing"):
        load_signing_key(tmp_path / "missing")
    args = build_parser().parse_args(["agent", "s.yaml", "--uav-id", "1", "--mavlink-signing-key-file",
                                      str(hexfile)])
    assert args.mavlink_signing_key_file == str(hexfile)
    assert build_parser().parse_args(["agent", "s.yaml", "--uav-id", "1"]).mavlink_signing_key_file is None
    ap = Autopilot(autopilot_config(scenario(), 1))
    with pytest.raises(ValueError, match="32 bytes"):
        MavlinkEndpoint(ap, 1, free_udp_port(), free_udp_port(), signing_key=b"short")
    assert MavlinkEndpoint(ap, 1, free_udp_port(), free_udp_port(), signing_key=KEY).signing


# ---------------------------------------------------------------------- a real MAVProxy
@pytest.mark.slow
def test_real_mavproxy_with_a_signing_keys_file(tmp_path):
    """MAVProxy 1.8.75 signs from its first frame with ~/.mavproxy/signing.keys ("HOST:PORT passphrase",
    the key is sha256(passphrase)), accepts only signed frames with 'set allow_unsigned 0', and is obeyed."""
    from services.uav_agent.mission_layer import IdlePlan
    from services.uav_agent.autopilot import Mode
    from services.sitl import Sitl

    pub = free_udp_port()
    (tmp_path / ".mavproxy").mkdir()
    (tmp_path / ".mavproxy" / "signing.keys").write_text(f"127.0.0.1:{pub} correct-horse\n")
    s = Sitl(scenario(), plans={1: IdlePlan()}, ports={1: (pub, free_udp_port())}, realtime_factor=1.0,
             bind_host="127.0.0.1")
    s.endpoints[1].set_signing_key(hashlib.sha256(b"correct-horse").digest())
    mp = MavProxy(pub, tmp_path)
    sent = []

    def until(sitl: Sitl) -> bool:
        if not sent and mp.saw("online system 1"):
            mp.send("set allow_unsigned 0")
            mp.send("mode GUIDED")
            sent.append(sitl.sim_time_ns)
        return sitl.autopilots[1].mode == Mode.GUIDED and mp.saw("DO_SET_MODE: ACCEPTED")

    try:
        with s:
            ok = s.run(until, max_sim_s=15)
    finally:
        mp.close()
    assert ok, "\n".join(mp.collect())
    assert s.endpoints[1].errors == {} and s.endpoints[1].received["HEARTBEAT"] >= 1

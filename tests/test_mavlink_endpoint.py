"""The MAVLink endpoint against real peers: pymavlink over UDP on 127.0.0.1, and a real MAVProxy.

Every test runs the real Autopilot on the in-process MuJoCo physics
(:class:`services.sitl.Sitl`); ports are ephemeral. The conformance
list these tests follow is what real MAVLink peers need from an autopilot, as measured for this
project against MAVProxy 1.8.75, pymavlink 2.4.50 and MAVSDK-Python by removing one vehicle message
at a time, and checked against a real ArduCopter SITL.
"""

from __future__ import annotations

import math
import socket
import struct
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from tests.helpers import MavProxy, free_udp_port

if TYPE_CHECKING:  # annotations only; imported where used, not at collection
    from services.sitl import Sitl




WPL_MISSION = """QGC WPL 110
0\t0\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.0\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t10.0\t1
2\t0\t3\t178\t1\t4\t-1\t0\t0\t0\t0\t1
3\t0\t3\t16\t1\t0\t0\t0\t47.39783183\t8.545594\t10.0\t1
4\t0\t3\t16\t0\t0\t0\t0\t47.39783183\t8.54572644\t12.0\t1
5\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""


def scenario(**mission):
    from shared.scenario import parse_scenario

    return parse_scenario({
        "uavs": {"count": 1},
        "mission": {"kind": "idle", **mission},
        "wind": {"gust_std_m_s": 0.1},
    })


@pytest.fixture
def sitl():
    from services.uav_agent.mission_layer import IdlePlan
    from services.sitl import Sitl

    s = Sitl(scenario(), plans={1: IdlePlan()}, ports={1: (free_udp_port(), free_udp_port())},
             bind_host="127.0.0.1")
    with s:
        yield s


class Gcs:
    """A pymavlink ground station (system 255, component 190) on the UAV's public port."""

    def __init__(self, sitl: Sitl, source_component: int = 190):
        from pymavlink import mavutil

        self.sitl = sitl
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.ports[1][0]}", source_system=255,
                                               source_component=source_component, dialect="ardupilotmega")
        self.mav = self.conn.mav
        self.log: list = []
        self.inbox: deque = deque()
        self.heartbeat()

    def heartbeat(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mav

        self.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def drain(self) -> None:
        while True:
            m = self.conn.recv_msg()
            if m is None:
                return
            self.inbox.append(m)
            self.log.append(m)

    def wait(self, pred, max_sim_s: float = 5.0):
        """Step the simulation until a received message satisfies pred; return it (earlier ones are dropped)."""
        end = self.sitl.sim_time_ns + int(max_sim_s * 1e9)
        while True:
            self.drain()
            while self.inbox:
                m = self.inbox.popleft()
                if pred(m):
                    return m
            if self.sitl.sim_time_ns >= end:
                raise AssertionError(f"no matching message within {max_sim_s} s of simulated time")
            self.sitl.step()

    def wait_type(self, mtype: str, max_sim_s: float = 5.0, **fields):
        return self.wait(lambda m: m.get_type() == mtype and all(getattr(m, k) == v for k, v in fields.items()),
                         max_sim_s)

    def run(self, sim_s: float) -> list:
        """Step sim_s of simulated time, collecting what arrives."""
        end = self.sitl.sim_time_ns + int(sim_s * 1e9)
        while self.sitl.sim_time_ns < end:
            self.sitl.step()
            self.drain()
        self.drain()
        got = list(self.inbox)
        self.inbox.clear()
        return got

    def command(self, command: int, *params: float, target_component: int = 1):
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.drain()
        self.inbox.clear()
        self.mav.command_long_send(1, target_component, command, 0, *p)
        return self.wait_type("COMMAND_ACK", command=command)

    def until(self, cond, max_sim_s: float) -> None:
        end = self.sitl.sim_time_ns + int(max_sim_s * 1e9)
        while self.sitl.sim_time_ns < end:
            self.sitl.step()
            self.drain()
            self.inbox.clear()
            if cond():
                return
        raise AssertionError(f"condition not met within {max_sim_s} s of simulated time")


def fly_to_altitude(gcs: Gcs, alt: float) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav

    ap = gcs.sitl.autopilots[1]
    gcs.run(1.5)  # the autopilot wants a position estimate for 1 s before arming
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).result == 0
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt).result == 0
    gcs.until(lambda: abs(ap.sensors.position_m[2] - ap.home_enu[2] - alt) < 0.3, 30)


# ---------------------------------------------------------------------- telemetry
def test_default_streams_without_any_request(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    got = gcs.run(3.0)
    types = {m.get_type() for m in got}
    for t in ("HEARTBEAT", "SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD",
              "LOCAL_POSITION_NED", "HOME_POSITION", "EXTENDED_SYS_STATE", "MISSION_CURRENT", "BATTERY_STATUS",
              "SYSTEM_TIME"):
        assert t in types, t
    hb = [m for m in got if m.get_type() == "HEARTBEAT"]
    assert 2 <= len(hb) <= 4  # 1 Hz of simulated time
    h = hb[-1]
    assert (h.type, h.autopilot, h.custom_mode) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)
    assert h.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not h.base_mode & 128
    assert h.system_status == mav.MAV_STATE_STANDBY
    assert h.get_srcSystem() == 1 and h.get_srcComponent() == 1
    assert h.get_msgbuf()[0] == 0xFD  # MAVLink 2
    gpi = [m for m in got if m.get_type() == "GLOBAL_POSITION_INT"]
    assert 20 <= len(gpi) <= 32  # 10 Hz
    last = gpi[-1]
    assert last.time_boot_ms <= sitl.sim_time_ns // 1_000_000
    assert last.time_boot_ms >= sitl.sim_time_ns // 1_000_000 - 150  # simulated, not wall, time
    assert abs(last.lat / 1e7 - 47.397742) < 1e-6 and abs(last.lon / 1e7 - 8.545594) < 1e-6
    assert abs(last.relative_alt) < 50  # mm, on the ground at home
    ss = [m for m in got if m.get_type() == "SYS_STATUS"][-1]
    fence = mav.MAV_SYS_STATUS_GEOFENCE
    assert ss.onboard_control_sensors_present & fence and ss.onboard_control_sensors_health & fence
    assert ss.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_GPS
    assert 12000 < ss.voltage_battery < 12700 and ss.battery_remaining == 100
    landed = [m for m in got if m.get_type() == "EXTENDED_SYS_STATE"][-1]
    assert landed.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    home = [m for m in got if m.get_type() == "HOME_POSITION"][-1]
    assert abs(home.latitude / 1e7 - 47.397742) < 1e-6
    st = [m for m in got if m.get_type() == "SYSTEM_TIME"][-1]
    # The scenario's start epoch plus simulated time, never the wall clock.
    assert st.time_unix_usec == sitl.sc.timing.start_epoch_s * 1_000_000 + st.time_boot_ms * 1000
    assert st.time_boot_ms <= sitl.sim_time_ns // 1_000_000


def test_outputs_get_telemetry_without_sending_anything():
    from services.uav_agent.mission_layer import IdlePlan
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from services.sitl import Sitl

    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.bind(("127.0.0.1", 0))
    out.settimeout(0.0)
    s = Sitl(scenario(), plans={1: IdlePlan()}, ports={1: (free_udp_port(), free_udp_port())},
             outputs=(("127.0.0.1", out.getsockname()[1]),), bind_host="127.0.0.1")
    with s, out:
        s.run(max_sim_s=1.5)
        parser = mav.MAVLink(None)
        types = set()
        while True:
            try:
                data = out.recv(65535)
            except BlockingIOError:
                break
            types |= {m.get_type() for m in parser.parse_buffer(data) or []}
        assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE"} <= types


def test_message_interval_request_message_and_data_streams(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    gcs.run(1.2)
    # SET_MESSAGE_INTERVAL: ATTITUDE at 25 Hz (interval in microseconds), simulated time.
    ack = gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 40000)
    assert ack.result == mav.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    att = [m for m in gcs.run(2.0) if m.get_type() == "ATTITUDE"]
    assert 45 <= len(att) <= 55
    # GET_MESSAGE_INTERVAL reports it.
    gcs.mav.command_long_send(1, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, mav.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0,
                              0, 0)
    assert gcs.wait_type("MESSAGE_INTERVAL").interval_us == 40000
    # Disable it; the mission link keeps its own rates.
    assert gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1).result == 0
    assert gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, -1).result == 0
    before = sitl.missions[1].conn.messages["GLOBAL_POSITION_INT"].time_boot_ms
    got = gcs.run(1.0)
    assert not [m for m in got if m.get_type() in ("ATTITUDE", "GLOBAL_POSITION_INT")]
    assert sitl.missions[1].conn.messages["GLOBAL_POSITION_INT"].time_boot_ms > before
    # REQUEST_MESSAGE (MAVSDK on connect): AUTOPILOT_VERSION and HOME_POSITION, after the ACK.
    gcs.mav.command_long_send(1, 0, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    got = gcs.run(0.1)
    types = [m.get_type() for m in got]
    assert types.index("AUTOPILOT_VERSION") > types.index("COMMAND_ACK")
    ver = next(m for m in got if m.get_type() == "AUTOPILOT_VERSION")
    assert ver.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert ver.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert ver.flight_sw_version >> 24 == 4
    assert gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, 242).result == 0
    assert gcs.wait_type("HOME_POSITION", max_sim_s=0.1)
    assert gcs.command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == 0
    assert gcs.wait_type("AUTOPILOT_VERSION", max_sim_s=0.1)
    # REQUEST_DATA_STREAM (MAVProxy): stop everything, then POSITION at 2 Hz.
    gcs.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_ALL, 0, 0)
    gcs.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_POSITION, 2, 1)
    got = gcs.run(2.0)
    counts = {t: sum(1 for m in got if m.get_type() == t) for t in ("GLOBAL_POSITION_INT", "VFR_HUD", "HEARTBEAT")}
    assert 3 <= counts["GLOBAL_POSITION_INT"] <= 5 and counts["VFR_HUD"] == 0 and counts["HEARTBEAT"] >= 2


def test_timesync_request_is_answered_in_simulated_time(sitl):
    gcs = Gcs(sitl)
    gcs.run(0.5)
    gcs.mav.timesync_send(0, 123456789)
    m = gcs.wait_type("TIMESYNC", max_sim_s=0.1)
    assert m.ts1 == 123456789 and 0 < m.tc1 <= sitl.sim_time_ns


# ---------------------------------------------------------------------- commands
def test_unknown_command_gets_unsupported(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    gcs.run(0.2)
    ack = gcs.command(mav.MAV_CMD_USER_1, 1, 2, 3)
    assert ack.result == mav.MAV_RESULT_UNSUPPORTED and (ack.target_system, ack.target_component) == (255, 190)
    gcs.mav.command_int_send(1, 1, 0, mav.MAV_CMD_USER_2, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert gcs.wait_type("COMMAND_ACK", command=mav.MAV_CMD_USER_2).result == mav.MAV_RESULT_UNSUPPORTED
    assert sitl.endpoints[1].rejected["unsupported_command"] == 2


def test_commands_to_component_0_nan_params_and_other_targets(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from services.uav_agent.autopilot import Mode

    gcs = Gcs(sitl)
    gcs.run(1.2)
    ap = sitl.autopilots[1]
    # pymavlink sends to component 0 after wait_heartbeat; MAVSDK 4.x sets mode with base mode 129.
    ack = gcs.command(mav.MAV_CMD_DO_SET_MODE, 129, 4, target_component=0)
    assert ack.result == 0 and ap.mode == Mode.GUIDED
    hb = gcs.wait_type("HEARTBEAT")
    assert hb.custom_mode == 4
    # NaN parameters (MAVSDK land() sends param4 = NaN).
    nan = float("nan")
    ack = gcs.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan)
    assert ack.result == mav.MAV_RESULT_ACCEPTED and ap.mode == Mode.LAND
    # A command for another system is not ours: no ACK, counted.
    gcs.mav.command_long_send(7, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
    assert not [m for m in gcs.run(0.2) if m.get_type() == "COMMAND_ACK"]
    assert ap.mode == Mode.LAND and sitl.endpoints[1].rejected["other_target"] == 1
    # SET_MODE (message 11), as older tools send it.
    gcs.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)
    assert gcs.wait_type("COMMAND_ACK", command=11).result == 0 and ap.mode == Mode.LOITER


def test_refused_arming_and_mode_change_explain_themselves(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    gcs.run(0.2)  # the autopilot has no position estimate for a second
    ack = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mav.MAV_RESULT_FAILED and not sitl.autopilots[1].armed
    text = gcs.wait_type("STATUSTEXT", max_sim_s=0.1)
    assert text.text.startswith("PreArm") and text.severity == mav.MAV_SEVERITY_WARNING
    assert not gcs.wait_type("HEARTBEAT").base_mode & 128
    ack = gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 3)  # AUTO without a mission
    assert ack.result == mav.MAV_RESULT_DENIED
    assert "mission" in gcs.wait_type("STATUSTEXT", max_sim_s=0.1).text
    gcs.run(1.0)
    ack = gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)  # force
    assert ack.result == 0 and gcs.wait_type("HEARTBEAT").base_mode & 128
    assert gcs.wait_type("HEARTBEAT").system_status == mav.MAV_STATE_ACTIVE
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == 0
    assert not gcs.wait_type("HEARTBEAT").base_mode & 128


def test_guided_flight_takeoff_reposition_and_position_targets(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from shared import geometry

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    fly_to_altitude(gcs, 10.0)
    gpi = gcs.wait_type("GLOBAL_POSITION_INT")
    assert abs(gpi.relative_alt / 1000 - 10.0) < 0.5
    assert gcs.wait_type("EXTENDED_SYS_STATE").landed_state == mav.MAV_LANDED_STATE_IN_AIR
    assert gcs.wait_type("VFR_HUD").throttle > 20
    # DO_REPOSITION as MAVSDK goto_location sends it: COMMAND_INT, frame 0 (AMSL), param2 = 1.
    lat0, lon0, alt0 = ap.home_geodetic
    lat, lon, _ = geometry.enu_to_geodetic(8.0, 6.0, 0.0, lat0, lon0, alt0)
    gcs.mav.command_int_send(1, 0, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, float("nan"),
                             int(round(lat * 1e7)), int(round(lon * 1e7)), alt0 + 12.0)
    assert gcs.wait_type("COMMAND_ACK", command=mav.MAV_CMD_DO_REPOSITION).result == 0
    target = ap.home_enu + [8.0, 6.0, 12.0]
    gcs.until(lambda: math.dist(ap.sensors.position_m, target) < 0.5, 30)
    # Relative-altitude frame.
    gcs.mav.command_int_send(1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1,
                             0, 0, int(round(lat0 * 1e7)), int(round(lon0 * 1e7)), 9.0)
    assert gcs.wait_type("COMMAND_ACK", command=mav.MAV_CMD_DO_REPOSITION).result == 0
    target = ap.home_enu + [0.0, 0.0, 9.0]
    gcs.until(lambda: math.dist(ap.sensors.position_m, target) < 0.5, 30)
    # SET_POSITION_TARGET_LOCAL_NED (position only), NED relative to the world origin.
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, 5.0, -4.0, -11.0,
                                               0, 0, 0, 0, 0, 0, 0, 0)
    gcs.until(lambda: math.dist(ap.sensors.position_m, (-4.0, 5.0, 11.0)) < 0.5, 30)
    # SET_POSITION_TARGET_GLOBAL_INT, relative altitude.
    lat, lon, _ = geometry.enu_to_geodetic(3.0, -2.0, 0.0, lat0, lon0, alt0)
    gcs.mav.set_position_target_global_int_send(0, 1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
                                                int(round(lat * 1e7)), int(round(lon * 1e7)), 8.0, 0, 0, 0, 0, 0,
                                                0, 0, 0)
    target = ap.home_enu + [3.0, -2.0, 8.0]
    gcs.until(lambda: math.dist(ap.sensors.position_m, target) < 0.5, 30)
    # Velocity target: 1 m/s north (NED vx).
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0,
                                               1.0, 0, 0, 0, 0, 0, 0, 0)
    gcs.run(2.0)
    assert abs(ap.sensors.velocity_m_s[1] - 1.0) < 0.2 and abs(ap.sensors.velocity_m_s[0]) < 0.2
    # Speed, gimbal.
    assert gcs.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1, 7.5, -1).result == 0 and ap.target_speed_m_s == 7.5
    assert gcs.command(mav.MAV_CMD_DO_MOUNT_CONTROL, -60, 0, 0, 0, 0, 0, 2).result == 0
    assert abs(ap.gimbal_pitch_cmd_rad - math.radians(30)) < 1e-9
    assert gcs.command(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -90, float("nan")).result == 0
    assert ap.gimbal_pitch_cmd_rad == 0.0
    # Outside GUIDED, position targets are ignored (ArduCopter).
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 5).result == 0
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, 50, 50, -10,
                                               0, 0, 0, 0, 0, 0, 0, 0)
    gcs.run(0.2)
    assert sitl.endpoints[1].rejected["target_not_guided"] == 1
    # RTL brings it home and it disarms there.
    assert gcs.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == 0
    gcs.until(lambda: not ap.armed, 90)
    assert math.dist(ap.sensors.position_m[:2], ap.home_enu[:2]) < 1.0


# ---------------------------------------------------------------------- parameters and MAVFTP
def test_parameter_list_read_and_set(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    gcs.run(0.1)
    gcs.mav.param_request_list_send(1, 1)
    got = [m for m in gcs.run(0.5) if m.get_type() == "PARAM_VALUE"]
    names = sorted(ap.params)
    assert [m.param_id for m in got] == names
    assert [m.param_index for m in got] == list(range(len(names)))
    assert all(m.param_count == len(names) for m in got)
    assert {m.param_id: m.param_value for m in got}["WPNAV_SPEED"] == pytest.approx(ap.params["WPNAV_SPEED"])
    gcs.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)
    m = gcs.wait_type("PARAM_VALUE", max_sim_s=0.1)
    assert m.param_id == "RTL_ALT" and m.param_index == names.index("RTL_ALT")
    gcs.mav.param_request_read_send(1, 1, b"", 3)
    assert gcs.wait_type("PARAM_VALUE", max_sim_s=0.1).param_id == names[3]
    gcs.mav.param_set_send(1, 1, b"WPNAV_SPEED", 750.0, mav.MAV_PARAM_TYPE_REAL32)
    m = gcs.wait_type("PARAM_VALUE", max_sim_s=0.1)
    assert (m.param_id, m.param_value) == ("WPNAV_SPEED", 750.0) and ap.params["WPNAV_SPEED"] == 750.0
    assert ap.target_speed_m_s == 7.5  # the autopilot honours it
    gcs.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32)
    text = gcs.wait_type("STATUSTEXT", max_sim_s=0.1)
    assert "NO_SUCH_PARAM" in text.text and "NO_SUCH_PARAM" not in ap.params
    assert sitl.endpoints[1].rejected["unknown_param"] == 1
    # The mission layer can read parameters too, on its own link.
    ml = sitl.missions[1]
    ml.conn.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
    sitl.run(max_sim_s=0.3)
    assert ml.conn.messages["PARAM_VALUE"].param_value == 750.0


def test_mavftp_is_answered_with_a_nak(sitl):
    gcs = Gcs(sitl)
    gcs.run(0.1)
    name = b"@PARAM/param.pck?withdefaults=1"
    payload = struct.pack("<HBBBBBBI", 7, 0, 4, len(name), 0, 0, 0, 0) + name  # OpenFileRO, session 0
    gcs.mav.file_transfer_protocol_send(0, 1, 1, list(payload.ljust(251, b"\0")))
    m = gcs.wait_type("FILE_TRANSFER_PROTOCOL", max_sim_s=0.1)
    seq, session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(m.payload))
    assert (seq, session, opcode, size, req_opcode) == (8, 0, 129, 1, 4)
    assert m.payload[12] == 10  # FileNotFound
    assert (m.target_system, m.target_component) == (255, 190)


# ---------------------------------------------------------------------- missions
def upload(gcs: Gcs, items, use_int: bool = True) -> int:
    """Upload like MAVProxy's 'wp load': MISSION_COUNT, then one item per vehicle request; returns the ACK type."""
    gcs.mav.mission_count_send(1, 1, len(items), 0)
    while True:
        m = gcs.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
        if m.get_type() == "MISSION_ACK":
            assert (m.target_system, m.target_component) == (255, 190)
            return m.type
        assert (m.target_system, m.target_component) == (255, 190)  # addressed to the sender, not 0/0
        w = items[m.seq]
        if use_int:
            x, y = int(round(w.x * 1e7)), int(round(w.y * 1e7))
            gcs.mav.mission_item_int_send(1, 1, m.seq, w.frame, w.command, w.current, w.autocontinue, w.param1,
                                          w.param2, w.param3, w.param4, x, y, w.z, 0)
        else:
            gcs.mav.send(w)


def wpl_file(tmp_path) -> Path:
    p = tmp_path / "mission.waypoints"
    p.write_text(WPL_MISSION)
    return p


def test_qgc_wpl_mission_upload_and_auto_flight(sitl, tmp_path):
    """pymavlink loads a QGC WPL 110 file and uploads it; the vehicle flies it in AUTO and lands."""
    from services.uav_agent.mission_layer import load_qgc_wpl
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from shared import geometry

    from pymavlink import mavwp
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(wpl_file(tmp_path))) == 6
    items = [loader.wp(i) for i in range(loader.count())]
    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    gcs.run(0.5)
    assert upload(gcs, items) == mav.MAV_MISSION_ACCEPTED
    assert len(ap.mission) == 6 and ap.mission[3].x == 473978318 and ap.mission[4].z == 12.0
    assert ap.mission == load_qgc_wpl(wpl_file(tmp_path))
    fly_to_altitude(gcs, 5.0)
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 3).result == 0
    gcs.log.clear()
    gcs.until(lambda: not ap.armed, 120)
    gcs.run(0.1)
    reached = [m.seq for m in gcs.log if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [1, 3, 4, 5]  # take-off, two waypoints, land (the DO item is not a NAV item)
    lat0, lon0, alt0 = ap.home_geodetic
    east, north, _ = geometry.geodetic_to_enu(47.39783183, 8.54572644, alt0, lat0, lon0, alt0)
    assert math.dist(ap.sensors.position_m[:2], ap.home_enu[:2] + [east, north]) < 1.0  # item 5 lands at item 4
    assert ap.sensors.on_ground


def test_mission_upload_falls_back_to_mission_item_and_times_out_to_rerequest(sitl, tmp_path):
    from services.uav_agent.mission_layer import load_qgc_wpl
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from pymavlink import mavwp
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    loader.load(str(wpl_file(tmp_path)))
    items = [loader.wp(i) for i in range(loader.count())]
    gcs = Gcs(sitl)
    gcs.run(0.1)
    assert upload(gcs, items, use_int=False) == mav.MAV_MISSION_ACCEPTED
    assert sum(1 for m in gcs.log if m.get_type() == "MISSION_REQUEST") == 5  # after the first MISSION_ITEM
    stored, expected = sitl.autopilots[1].mission, load_qgc_wpl(wpl_file(tmp_path))
    assert [(i.command, i.frame, i.z) for i in stored] == [(i.command, i.frame, i.z) for i in expected]
    assert all(abs(a.x - b.x) <= 40 and abs(a.y - b.y) <= 40 for a, b in zip(stored, expected))  # float32 degrees
    # A request that goes unanswered is repeated after 2 s of simulated time.
    gcs.mav.mission_count_send(1, 1, 2, 0)
    first = gcs.wait_type("MISSION_REQUEST_INT")
    t0 = sitl.sim_time_ns
    again = gcs.wait_type("MISSION_REQUEST_INT", max_sim_s=3)
    assert first.seq == again.seq == 0 and 1.9e9 <= sitl.sim_time_ns - t0 <= 2.1e9


def test_mission_download_clear_and_set_current(sitl, tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    gcs.run(0.2)
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert gcs.wait_type("MISSION_COUNT").count == 1  # home only (ArduPilot)
    from pymavlink import mavwp
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    loader.load(str(wpl_file(tmp_path)))
    assert upload(gcs, [loader.wp(i) for i in range(loader.count())]) == 0
    gcs.mav.mission_request_list_send(1, 1, 0)
    count = gcs.wait_type("MISSION_COUNT")
    assert count.count == 6 and (count.target_system, count.target_component) == (255, 190)
    lat0, lon0, alt0 = ap.home_geodetic
    for seq in range(6):
        gcs.mav.mission_request_int_send(1, 1, seq, 0)
        m = gcs.wait_type("MISSION_ITEM_INT", seq=seq)
        w = loader.wp(seq)
        assert m.command == w.command
        if seq == 0:  # item 0 is the vehicle's home, 0 m above itself (a frame MAVSDK accepts)
            assert (m.x, m.y, m.frame, m.z) == (int(round(lat0 * 1e7)), int(round(lon0 * 1e7)),
                                                mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0.0)
        else:
            assert m.frame == w.frame
        if seq > 0 and w.command == 16:
            assert (m.x, m.y, m.z) == (int(round(w.x * 1e7)), int(round(w.y * 1e7)), w.z)
    gcs.mav.mission_request_send(1, 1, 3, 0)  # the float flavour
    m = gcs.wait_type("MISSION_ITEM", seq=3)
    assert m.x == pytest.approx(47.39783183, abs=4e-6) and m.z == 10.0  # float32
    gcs.mav.mission_request_int_send(1, 1, 6, 0)
    assert gcs.wait_type("MISSION_ACK").type == mav.MAV_MISSION_INVALID_SEQUENCE
    gcs.mav.mission_ack_send(1, 1, 0, 0)
    # MISSION_SET_CURRENT answers with MISSION_CURRENT.
    gcs.mav.mission_set_current_send(1, 1, 4)
    assert gcs.wait_type("MISSION_CURRENT", seq=4, max_sim_s=0.1).total == 5
    # MISSION_CLEAR_ALL.
    gcs.mav.mission_clear_all_send(1, 1, 0)
    assert gcs.wait_type("MISSION_ACK").type == mav.MAV_MISSION_ACCEPTED and ap.mission == []
    gcs.mav.mission_request_list_send(1, 1, 0)
    assert gcs.wait_type("MISSION_COUNT").count == 1
    # Fence and rally lists are empty.
    gcs.mav.mission_request_list_send(1, 1, mav.MAV_MISSION_TYPE_FENCE)
    m = gcs.wait_type("MISSION_COUNT", mission_type=mav.MAV_MISSION_TYPE_FENCE)
    assert m.count == 0


# ---------------------------------------------------------------------- robustness
def test_malformed_and_unknown_input_is_counted_and_the_endpoint_carries_on(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    gcs.run(0.1)
    port = sitl.ports[1][0]
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    enc = mav.MAVLink(None, srcSystem=200, srcComponent=1)
    hb = bytearray(enc.heartbeat_encode(6, 8, 0, 0, 0).pack(enc))
    bad_crc = bytes(hb[:-1]) + bytes([hb[-1] ^ 0xFF])
    unknown = bytearray(hb)
    unknown[7:10] = b"\xf0\xf0\x00"  # message id 61680: not in the dialect
    with raw:
        raw.sendto(b"this is not MAVLink at all", ("127.0.0.1", port))
        raw.sendto(bad_crc, ("127.0.0.1", port))
        raw.sendto(bytes(unknown), ("127.0.0.1", port))
        raw.sendto(bytes(hb[:12]), ("127.0.0.1", port))  # truncated
        gcs.run(0.1)
    errors = sitl.endpoints[1].errors
    assert errors["bad_prefix"] == 1 and errors["bad_crc"] == 1 and errors["unknown_msgid"] == 1
    assert errors["truncated"] == 1
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 4).result == 0  # still serving
    # The junk sender never became a peer: no telemetry goes to it.
    assert [p for p in sitl.endpoints[1].peers if p[1] == 200] == []


def test_peers_beyond_the_limit_evict_the_stalest(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from services.uav_agent.mavlink_endpoint import MAX_PEERS
    gcs = Gcs(sitl)
    gcs.run(0.1)
    others = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(MAX_PEERS)]
    enc = mav.MAVLink(None, srcSystem=250, srcComponent=190)
    try:
        for s in others:
            s.bind(("127.0.0.1", 0))
            s.sendto(enc.heartbeat_encode(6, 8, 0, 0, 0).pack(enc), ("127.0.0.1", sitl.ports[1][0]))
            gcs.run(0.02)
        ports = {p[0][1] for p in sitl.endpoints[1].peers}
        assert len(ports) == MAX_PEERS and gcs.conn.port.getsockname()[1] not in ports  # the stalest went
        assert others[0].getsockname()[1] in ports and others[-1].getsockname()[1] in ports
    finally:
        for s in others:
            s.close()


def test_open_names_the_port_in_use():
    from services.uav_agent.autopilot import Autopilot
    from services.uav_agent.agent import autopilot_config
    from services.uav_agent.mavlink_endpoint import MavlinkEndpoint

    ap = Autopilot(autopilot_config(scenario(), 1))
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    with busy:
        port = busy.getsockname()[1]
        ep = MavlinkEndpoint(ap, 1, port, free_udp_port(), bind_host="127.0.0.1")
        with pytest.raises(OSError, match=str(port)):
            ep.open()


def test_read_mission_link_times_out_with_a_clear_error():
    from services.uav_agent.autopilot import Autopilot
    from services.uav_agent.agent import autopilot_config
    from services.uav_agent.mavlink_endpoint import MavlinkEndpoint, MissionLinkError

    ap = Autopilot(autopilot_config(scenario(), 1))
    mission_port = free_udp_port()
    with MavlinkEndpoint(ap, 1, free_udp_port(), mission_port, bind_host="127.0.0.1") as ep:
        ep.send_marker(20_000_000)
        with pytest.raises(MissionLinkError, match=f"mission layer on 127.0.0.1:{mission_port}"):
            ep.read_mission_link(timeout_s=0.2)


# ---------------------------------------------------------------------- a real MAVProxy
@pytest.mark.slow
def test_real_mavproxy_guided_takeoff_and_mission_load(tmp_path):
    """Real MAVProxy against the SITL paced at real time: params, wp load, mode GUIDED, arm, takeoff 15, wp list."""
    from services.uav_agent.mission_layer import IdlePlan, load_qgc_wpl
    from services.uav_agent.autopilot import Mode
    from services.sitl import Sitl

    wpl = wpl_file(tmp_path)
    pub = free_udp_port()
    s = Sitl(scenario(), plans={1: IdlePlan()}, ports={1: (pub, free_udp_port())}, realtime_factor=1.0,
             bind_host="127.0.0.1")
    mp = MavProxy(pub, tmp_path)
    ap = s.autopilots[1]
    ep = s.endpoints[1]
    steps = [
        (lambda: mp.saw("Received ") and mp.saw("parameters"), f"wp load {wpl}"),
        (lambda: len(ap.mission) == 6, "mode GUIDED"),
        (lambda: ap.mode == Mode.GUIDED, "arm throttle"),
        (lambda: ap.armed, "takeoff 15"),
        (lambda: abs(ap.sensors.position_m[2] - ap.home_enu[2] - 15.0) < 0.5, "wp list"),
    ]
    done = []

    def until(sitl: Sitl) -> bool:
        mp.collect()
        if steps and steps[0][0]():
            cmd = steps.pop(0)[1]
            done.append((round(sitl.sim_time_ns / 1e9, 2), cmd))
            mp.send(cmd)
        return not steps and mp.saw("Requesting 6 waypoints") and mp.saw("cur=")

    try:
        with s:
            ok = s.run(until, max_sim_s=45)
            altitude = ap.sensors.position_m[2] - ap.home_enu[2]
    finally:
        mp.close()
    out = "\n".join(mp.collect())
    assert ok, f"steps done: {done}\nMAVProxy said:\n{out}"
    assert "Got COMMAND_ACK: DO_SET_MODE: ACCEPTED" in out
    assert "Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED" in out
    assert "Got COMMAND_ACK: NAV_TAKEOFF: ACCEPTED" in out
    assert "fence breach" not in out.lower()
    assert abs(altitude - 15.0) < 0.5
    assert ap.mission == load_qgc_wpl(wpl)
    assert ep.received.get("FILE_TRANSFER_PROTOCOL", 0) >= 1  # it asked over MAVFTP first, then fell back
    assert ep.received.get("PARAM_REQUEST_LIST", 0) >= 1
    assert ep.errors == {}


def test_a_datagram_flood_costs_each_tick_a_bounded_share_and_is_counted(sitl):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from services.uav_agent.mavlink_endpoint import MAX_EXTERNAL_DISCARD, MAX_EXTERNAL_PER_POLL

    gcs = Gcs(sitl)
    gcs.run(0.1)
    ep = sitl.endpoints[1]
    port = sitl.ports[1][0]
    n = 3000
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
        for i in range(n):
            raw.sendto(b"\xfd" + bytes([i % 256]) * 20, ("127.0.0.1", port))
    before = ep._datagrams
    sitl.step()  # one tick: at most MAX_EXTERNAL_PER_POLL parsed, the rest of the queue dropped unparsed
    parsed = ep._datagrams - before
    assert 0 < parsed <= MAX_EXTERNAL_PER_POLL
    dropped = ep.errors.get("flood_dropped", 0)
    assert 0 < dropped <= MAX_EXTERNAL_DISCARD and parsed + dropped <= n
    # The autopilot still answers its ground station once the flood is over.
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 4).result == 0


def test_random_and_mutated_datagrams_are_counted_and_the_endpoint_carries_on(sitl):
    # 3000 datagrams: random bytes, and real MAVLink 1 and 2 frames (commands, mission and
    # parameter messages) with random bytes flipped, cut or appended, from 40 senders.
    import random

    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    gcs.run(0.1)
    ep = sitl.endpoints[1]
    port = sitl.ports[1][0]
    rng = random.Random(27)
    enc = mav.MAVLink(None, srcSystem=201, srcComponent=1)
    frames = [bytes(m.pack(enc)) for m in (
        enc.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        enc.command_long_encode(1, 1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 20),
        enc.mission_count_encode(1, 1, 5, 0), enc.mission_item_int_encode(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0,
                                                                            473977420, 85455940, 10.0, 0),
        enc.param_set_encode(1, 1, b"WPNAV_SPEED", 1e30, 9), enc.set_mode_encode(1, 1, 4),
        enc.heartbeat_encode(6, 8, 0, 0, 0))]
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(40)]
    try:
        for i in range(3000):
            kind = rng.random()
            if kind < 0.3:
                data = rng.randbytes(rng.randint(0, 300))
            else:
                data = bytearray(rng.choice(frames))
                for _ in range(rng.randint(1, 4)):
                    op = rng.random()
                    if op < 0.5 and data:
                        data[rng.randrange(len(data))] = rng.randrange(256)
                    elif op < 0.75:
                        data = data[:rng.randint(0, len(data))]
                    else:
                        data += rng.randbytes(rng.randint(1, 40))
                data = bytes(data)
            rng.choice(socks).sendto(data, ("127.0.0.1", port))
            if i % 50 == 49:
                sitl.step()
    finally:
        for s in socks:
            s.close()
    for _ in range(20):
        sitl.step()
    assert sum(ep.errors.values()) > 500, ep.errors  # counted, by reason
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 4).result == 0  # still serving its ground station

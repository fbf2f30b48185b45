"""ArduCopter SITL as a UAV's autopilot (services/uav_agent/ardupilot.py).

The protocol tests run everywhere: the pure conversions, and a stand-in speaking SITL's side
of the JSON interface (servo packets out, one JSON reply per packet in) against the real
backend. The flight test needs the ArduCopter SITL binary (ARDUPILOT_SITL, or the prebuilt one
in ../shared/ardupilot) and skips, naming it, where it is absent.
"""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import time

import pytest


def test_servo_packet_round_trip_and_bad_packets():
    from services.uav_agent.ardupilot import parse_servo_packet, servo_packet

    f = parse_servo_packet(servo_packet(1200, 7, [1100, 1200, 1300, 1400]))
    assert (f.frame_rate_hz, f.frame_count, f.pwm_us[:5]) == (1200, 7, (1100, 1200, 1300, 1400, 0))
    with pytest.raises(ValueError, match="magic 1234"):
        parse_servo_packet(b"\xd2\x04" + servo_packet(1200, 0, [])[2:])
    with pytest.raises(ValueError, match="expected 40"):
        parse_servo_packet(servo_packet(1200, 0, [])[:30])
    with pytest.raises(ValueError, match="shorter"):
        parse_servo_packet(b"\x00")


def test_motors_from_pwm_order_and_scaling():
    from services.uav_agent.ardupilot import motors_from_pwm

    assert motors_from_pwm((1000, 1500, 2000, 2500, 1700)) == (0.0, 0.5, 1.0, 1.0)
    assert motors_from_pwm((0, 0, 0, 0)) == (0.0, 0.0, 0.0, 0.0)  # channels not yet output


def test_fdm_json_frames():
    """ENU/FLU in, NED/FRD out: a UAV 3 m east, 4 m north, 5 m up of its home, nose north, level."""
    from services.uav_agent.ardupilot import fdm_json

    half = math.sqrt(0.5)
    q_north = (half, 0.0, 0.0, half)  # world_from_body: body x (forward) along world y (north)
    d = json.loads(fdm_json(1.25, (13.0, 24.0, 5.0), (1.0, 2.0, 3.0), q_north, (0.1, 0.2, 0.3), (0.0, 0.0, 9.81),
                            (10.0, 20.0, 0.0)))
    assert d["timestamp"] == 1.25
    assert d["position"] == pytest.approx([4.0, 3.0, -5.0])  # north, east, down
    assert d["velocity"] == pytest.approx([2.0, 1.0, -3.0])
    assert d["attitude"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)  # yaw 0 = north
    assert d["imu"]["gyro"] == pytest.approx([0.1, -0.2, -0.3])
    assert d["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -9.81])  # at rest, FRD
    d = json.loads(fdm_json(0.0, (0, 0, 0), (0, 0, 0), (1.0, 0.0, 0.0, 0.0), (0, 0, 0), (0, 0, 9.81), (0, 0, 0)))
    assert d["attitude"] == pytest.approx([0.0, 0.0, math.pi / 2])  # nose east: yaw 90 deg
    # Rolled right 10 deg (right-handed about the forward axis: the left side up) reads roll +10 deg in FRD.
    a = math.radians(10.0) / 2
    d = json.loads(fdm_json(0.0, (0, 0, 0), (0, 0, 0), (math.cos(a), math.sin(a), 0.0, 0.0), (0, 0, 0), (0, 0, 9.81),
                            (0, 0, 0)))
    assert d["attitude"][0] == pytest.approx(math.radians(10.0))


def test_resolve_binary_names_the_missing_path(tmp_path):
    from services.uav_agent.ardupilot import ArduPilotError, resolve_binary

    with pytest.raises(ArduPilotError, match=r"nope.*uavs\.ardupilot_binary"):
        resolve_binary(str(tmp_path / "nope"), None)
    with pytest.raises(ArduPilotError, match="ARDUPILOT_SITL"):
        resolve_binary(None, str(tmp_path / "nope"))


def test_an_instance_sitl_cannot_take_is_refused_by_name(tmp_path):
    """SITL keeps -I in one byte (-I 257 runs on instance 1's ports): such an instance is an error."""
    from services.uav_agent.ardupilot import ArduPilotError, ArduPilotSitl

    for instance in (256, 300, -1):
        with pytest.raises(ArduPilotError, match=f"instance {instance} is outside 0-255"):
            ArduPilotSitl(tmp_path / "arducopter", tmp_path, instance=instance, home=(47.0, 8.0, 488.0, 90.0),
                          home_enu=(0.0, 0.0, 0.0), sysid=1)
    assert ArduPilotSitl(tmp_path / "arducopter", tmp_path, instance=255, home=(47.0, 8.0, 488.0, 90.0),
                         home_enu=(0.0, 0.0, 0.0), sysid=1).json_port == 9002 + 2550


def test_lockstep_tick_against_a_sitl_stand_in(tmp_path):
    """A stand-in for SITL's side: one servo packet per frame from its own UDP port, one JSON reply per
    packet back to that port. A 20 ms tick at 1200 Hz is 24 frames, stamped 1/1200 s apart from the
    tick's start, with the position advanced by the velocity; the tick's command is the mean of the
    frames' outputs."""
    from shared import messages as m
    from services.uav_agent.ardupilot import ArduPilotSitl, servo_packet

    link = ArduPilotSitl(tmp_path / "arducopter", tmp_path, instance=40 + os.getpid() % 200,
                         home=(47.0, 8.0, 488.0, 90.0), home_enu=(0.0, 0.0, 0.0), sysid=1)
    link.bind()
    replies: list[dict] = []

    def stand_in():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(10)
            for k in range(24):
                pwm = [1000 + 40 * k, 1500, 2000, 1000]
                s.sendto(servo_packet(1200, k, pwm), ("127.0.0.1", link.json_port))
                data, _ = s.recvfrom(4096)
                assert data.endswith(b"\n") and data.count(b"\n") == 1
                replies.append(json.loads(data))

    th = threading.Thread(target=stand_in)
    th.start()
    state = m.UavState.model_construct(
        uav_id=1, tick=50, sim_time_ns=1_000_000_000, position_m=(1.0, 2.0, 10.0), velocity_m_s=(1.2, 0.0, 0.0),
        quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), angular_velocity_rad_s=(0.0, 0.0, 0.0),
        specific_force_m_s2=(0.0, 0.0, 9.81), battery_voltage_v=12.4, battery_current_a=10.0,
        battery_remaining=0.9, gimbal_pitch_rad=0.0, on_ground=False, rx_pending=False)
    try:
        motors = link.step_tick(state, 1_000_000_000, 20_000_000)
    finally:
        th.join(10)
        link.close()
    assert len(replies) == 24
    assert [r["timestamp"] for r in replies] == pytest.approx([1.0 + j / 1200 for j in range(24)], abs=1e-9)
    assert replies[0]["position"] == pytest.approx([2.0, 1.0, -10.0])
    assert replies[-1]["position"] == pytest.approx([2.0, 1.0 + 1.2 * 23 / 1200, -10.0])
    assert motors == pytest.approx((sum(40 * k for k in range(24)) / 24 / 1000, 0.5, 1.0, 0.0))
    with pytest.raises(Exception, match="20000001 ns is not a whole number"):
        link.step_tick(state, 0, 20_000_001)


@pytest.mark.slow
def test_arducopter_flies_the_world_quadrotor(tmp_path):
    """Real ArduCopter SITL, in lockstep with the world's physics: GUIDED, arm, take off to 10 m,
    hold, land and disarm, commanded with pymavlink over SITL's own MAVLink port."""
    from pymavlink import mavutil

    from services.uav_agent.ardupilot import ArduPilotError, resolve_binary
    from services.sitl import Sitl
    from shared.scenario import parse_scenario

    try:
        resolve_binary(None, os.environ.get("ARDUPILOT_SITL"))
    except ArduPilotError as exc:
        pytest.skip(f"needs the ArduCopter SITL binary: {exc}")
    sc = parse_scenario({"uavs": {"count": 1, "autopilot": "ardupilot"}, "mission": {"kind": "idle"},
                         "wind": {"gust_std_m_s": 0.1}})
    sitl = Sitl(sc, workdir=tmp_path, ardupilot_instance_base=40 + os.getpid() % 200)
    with sitl:
        sitl.step()
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sitl.ardupilot[1].mavlink_port}", source_system=255)

        def truth():
            return sitl.physics.uav_state(1, sitl.tick, sitl.sim_time_ns)

        def step_until(cond, max_sim_s: float, what: str, every_s: float = 0.0, action=None):
            end, last = sitl.sim_time_ns + int(max_sim_s * 1e9), -math.inf
            while sitl.sim_time_ns < end:
                sitl.step()
                while conn.recv_msg() is not None:
                    pass
                if action is not None and sitl.sim_time_ns / 1e9 - last >= every_s:
                    last = sitl.sim_time_ns / 1e9
                    action()
                if cond():
                    return
            raise AssertionError(f"{what}: not within {max_sim_s} s of simulated time")

        def armed():
            hb = conn.messages.get("HEARTBEAT")
            return hb is not None and hb.get_srcSystem() == 1 and bool(hb.base_mode & 128)

        def arm():
            conn.mav.command_long_send(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0)  # GUIDED
            conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)

        step_until(armed, 90, "arming in GUIDED (ArduPilot's EKF needs GPS first)", every_s=2.0, action=arm)
        conn.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 10.0)
        step_until(lambda: truth().position_m[2] > 9.5, 30, "take-off to 10 m")
        heights = []
        step_until(lambda: heights.append(truth().position_m[2]) or len(heights) >= 500, 11, "10 s of hold")
        assert 9.5 < min(heights) and max(heights) < 10.5
        x, y, _ = truth().position_m
        assert math.hypot(x, y) < 1.0  # it took off straight up
        conn.mav.command_long_send(1, 1, 176, 0, 1, 9, 0, 0, 0, 0, 0)  # LAND
        step_until(lambda: not armed(), 40, "land and disarm")
        assert truth().on_ground


# --------------------------------------------------------------------------- the bus agent's bridge
def test_split_frames_mavlink1_2_signed_partial_and_junk():
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from services.uav_agent.ardupilot_bridge import frame_fields, split_frames

    m2 = mav.MAVLink(None, srcSystem=3, srcComponent=1)
    hb = m2.heartbeat_encode(2, 3, 89, 4, 4).pack(m2)
    ts = m2.timesync_encode(0, 123).pack(m2)
    signed = bytearray(ts)
    signed[2] |= 1  # the signed flag: 13 more bytes of signature after the checksum
    signed += bytes(13)
    m1 = mav.MAVLink(None, srcSystem=4, srcComponent=190)
    m1.WIRE_PROTOCOL_VERSION = "1.0"
    v1 = m1.heartbeat_encode(6, 8, 0, 0, 0).pack(m1, force_mavlink1=True)
    frames, rest, junk = split_frames(b"xx" + hb + bytes(signed) + v1 + ts[:7])
    assert frames == [hb, bytes(signed), v1] and rest == ts[:7] and junk == 2
    assert frame_fields(hb)[:3] == (3, 1, 0)
    assert frame_fields(v1)[:3] == (4, 190, 0)
    assert frame_fields(ts)[2] == mav.MAVLINK_MSG_ID_TIMESYNC
    assert split_frames(ts[:1]) == ([], ts[:1], 0)


def test_mount_pitch_and_sitl_params_from_the_scenario():
    import math

    from pymavlink.dialects.v20 import ardupilotmega as mav

    from services.uav_agent.ardupilot_bridge import mount_pitch_rad, sitl_params
    from shared.scenario import parse_scenario

    m2 = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    down = m2.command_long_encode(1, 1, mav.MAV_CMD_DO_MOUNT_CONTROL, 0, -90, 0, 0, 0, 0, 0, 2).pack(m2)
    oblique = m2.command_long_encode(1, 1, mav.MAV_CMD_DO_MOUNT_CONTROL, 0, -45, 0, 0, 0, 0, 0, 2).pack(m2)
    other = m2.command_long_encode(1, 1, mav.MAV_CMD_NAV_LAND, 0, -45, 0, 0, 0, 0, 0, 0).pack(m2)
    assert mount_pitch_rad(down) == 0.0
    assert mount_pitch_rad(oblique) == pytest.approx(math.radians(45))
    assert mount_pitch_rad(other) is None
    sc = parse_scenario({"uavs": {"count": 2, "autopilot": ["ardupilot"]}, "mission": {"kind": "search", "speed_m_s": 8},
                         "geofence": {"enabled": True, "radius_m": 900, "alt_max_m": 80}})
    p = sitl_params(sc, 1, battery=True, radio=True)
    assert (p["FENCE_ENABLE"], p["FENCE_RADIUS"], p["FENCE_ALT_MAX"], p["WPNAV_SPEED"]) == (1.0, 900.0, 80.0, 800.0)
    assert p["BATT_MONITOR"] == 29 and p["SCR_ENABLE"] == 1  # the world's battery, through the Lua script
    assert p["MAV2_POSITION"] == 0 and p["MAV3_EXT_STAT"] == 0  # SERIAL1/2: the bridge asks for its own streams
    assert p["MAV1_EXT_STAT"] > 0  # SERIAL0: SYS_STATUS and GPS_RAW_INT for MAVSDK's health
    assert "BATT_MONITOR" not in sitl_params(sc, 1, battery=False, radio=True)


def test_resent_servo_packets_are_dropped_and_an_untaken_reply_is_answered_again(tmp_path):
    """SITL sends a packet again after 1 s without a reply: copies that arrive while the backend
    holds the tick's first packet are not answered (one reply per frame). A packet repeated after
    the reply (SITL did not take it, as its parser does with the very first one) is answered."""
    from shared import messages as m
    from services.uav_agent.ardupilot import ArduPilotSitl, servo_packet

    link = ArduPilotSitl(tmp_path / "arducopter", tmp_path, instance=40 + os.getpid() % 200,
                         home=(47.0, 8.0, 488.0, 90.0), home_enu=(0.0, 0.0, 0.0), sysid=1)
    link.bind()
    stamps: list[float] = []
    held = threading.Event()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(10)
        addr = ("127.0.0.1", link.json_port)

        def stand_in():
            s.sendto(servo_packet(1200, 7, [1500] * 4), addr)
            held.wait(10)
            s.sendto(servo_packet(1200, 7, [1500] * 4), addr)  # two resends while the backend holds 7
            s.sendto(servo_packet(1200, 7, [1500] * 4), addr)
            s.sendto(servo_packet(1200, 7, [1500] * 4), addr)  # (held.wait: all in the socket before the reply)
            stamps.append(json.loads(s.recvfrom(4096)[0])["timestamp"])
            s.sendto(servo_packet(1200, 7, [1500] * 4), addr)  # the reply not taken: 7 again
            for k in range(8, 8 + 23):
                stamps.append(json.loads(s.recvfrom(4096)[0])["timestamp"])
                s.sendto(servo_packet(1200, k, [1500] * 4), addr)

        state = m.UavState.model_construct(
            uav_id=1, tick=0, sim_time_ns=0, position_m=(0.0, 0.0, 0.0), velocity_m_s=(0.0, 0.0, 0.0),
            quaternion_wxyz=(1.0, 0.0, 0.0, 0.0), angular_velocity_rad_s=(0.0, 0.0, 0.0),
            specific_force_m_s2=(0.0, 0.0, 9.81))
        th = threading.Thread(target=stand_in)
        th.start()
        try:
            assert link.begin_tick().frame_count == 7
            held.set()
            time.sleep(0.3)
            link.finish_tick(state, 0, 20_000_000)
            th.join(10)
            assert link.resends == 3
            assert len(stamps) == 24
            assert stamps == pytest.approx([j / 1200 for j in range(24)], abs=1e-9)
            # The 25th packet (k = 30) starts the next tick.
            assert link.begin_tick().frame_count == 30
        finally:
            th.join(10)
            link.close()


def _binary_or_skip() -> None:
    from services.uav_agent.ardupilot import ArduPilotError, resolve_binary

    try:
        resolve_binary(None, os.environ.get("ARDUPILOT_SITL"))
    except ArduPilotError as exc:
        pytest.skip(f"needs the ArduCopter SITL binary: {exc}")


@pytest.mark.slow
@pytest.mark.long
def test_the_mission_layer_flies_arducopter_through_the_bridge(tmp_path):
    """As on the bus (Sitl with ardupilot_bridge): the mission layer's square plan (GUIDED, arm, take off,
    an AUTO mission, land) flown by real ArduCopter over the deterministic exchange; the world's charge
    is what ArduPilot reports; a tool on the public UDP port hears ArduPilot (SERIAL0) with its streams."""
    from pymavlink import mavutil

    from services.sitl import Sitl
    from shared.scenario import parse_scenario
    from tests.helpers import free_udp_port

    _binary_or_skip()
    sc = parse_scenario({"uavs": {"count": 1, "autopilot": "ardupilot"},
                         "mission": {"kind": "square", "altitude_m": 8, "speed_m_s": 5, "square_side_m": 20,
                                     "hover_s": 1}, "wind": {"gust_std_m_s": 0.2}})
    sitl = Sitl(sc, ports={1: (free_udp_port(), free_udp_port())}, bind_host="127.0.0.1", workdir=tmp_path,
                ardupilot_instance_base=40 + os.getpid() % 200, ardupilot_bridge=True)
    seen: dict[str, object] = {}
    corners = {(20, 0): 99.0, (20, 20): 99.0, (0, 20): 99.0}
    top = 0.0
    with sitl:
        tool = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sitl.ports[1][0]}", source_system=250)
        while sitl.sim_time_ns < 200e9 and not sitl.finished():
            if sitl.tick % 50 == 0:
                tool.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            sitl.step()
            while (msg := tool.recv_msg()) is not None:
                seen[msg.get_type()] = msg
            x, y, z = sitl.physics.uav_state(1, sitl.tick, sitl.sim_time_ns).position_m
            top = max(top, z)
            for c in corners:
                corners[c] = min(corners[c], math.hypot(x - c[0], y - c[1]))
            if sitl.tick % 500 == 0 and sitl.missions[1].vehicle.battery_remaining is not None:
                truth = sitl.physics.uav_state(1, sitl.tick, sitl.sim_time_ns).battery_remaining
                assert sitl.missions[1].vehicle.battery_remaining == pytest.approx(truth, abs=0.015)
        layer, vehicle = sitl.missions[1], sitl.bridged[1]
        assert sitl.finished() and layer.phase == "done", (layer.phase, layer.error, vehicle.errors)
        final = sitl.physics.uav_state(1, sitl.tick, sitl.sim_time_ns)
    assert 7.5 < top < 9.0
    assert max(corners.values()) < 1.0, corners
    assert final.on_ground and math.hypot(*final.position_m[:2]) < 1.0
    assert final.battery_remaining < 0.98 and layer.vehicle.battery_remaining == pytest.approx(
        final.battery_remaining, abs=0.015)
    hb = seen["HEARTBEAT"]
    assert (hb.get_srcSystem(), hb.autopilot, hb.type) == (1, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                           mavutil.mavlink.MAV_TYPE_QUADROTOR)
    for t in ("SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "HOME_POSITION", "EXTENDED_SYS_STATE"):
        assert t in seen, f"{t} not streamed on the public port"
    assert vehicle.errors == {}
    assert (tmp_path / "uav1" / "scripts" / "mtst_battery.lua").is_file()


@pytest.mark.slow
@pytest.mark.long
def test_mtst_run_hover_with_uav1_on_arducopter(tmp_path, make_scenario, run_to_end, monkeypatch):
    """A mixed fleet through `mtst run`: UAV 1 on ArduCopter SITL, UAVs 2-9 builtin, fly hover.yaml's
    square and land; SITL's files are in the run folder."""
    _binary_or_skip()
    monkeypatch.setenv("ARDUPILOT_INSTANCE_BASE", str(40 + os.getpid() % 200))
    out = tmp_path / "out"
    met = run_to_end(make_scenario("hover_ap", uavs__autopilot=["ardupilot"]), out, timeout=1200)
    assert met["end_reason"] == "completed", met["_output"]
    assert set(met["exit_codes"].values()) == {0}, met["exit_codes"]
    for uid, f in met["flight"]["per_uav"].items():
        tol = 0.5 if uid == "1" else 0.1  # ArduPilot's EKF (SITL's GPS noise) against the builtin's truth
        assert f["final_phase"] == "done", (uid, f)
        assert max(f["pass_distance_m"]) < tol and f["landing_offset_m"] < tol, (uid, f)
        assert f["final_altitude_m"] < 0.3, (uid, f)
        assert f["hover_rms_m"] < (0.3 if uid == "1" else 0.05), (uid, f)
    log = (out / "ardupilot" / "uav1" / "arducopter.log").read_text()
    assert "ArduCopter" in log
    assert (out / "ardupilot" / "uav1" / "eeprom.bin").is_file()


def test_gcs_sortie_keeps_the_furthest_item_when_arducopter_resets_its_mission_on_disarm():
    """ArduCopter resets its mission when it disarms (MISSION_CURRENT back to 0): a sweep left for an
    energy-aware RTL at item 77 and landed is open from item 77, not from the start."""
    from services.gcs.search import UavMission
    from services.gcs.service import Sortie
    from services.uav_agent.mission_layer import MODE_AUTO, MODE_RTL, VehicleView

    class Link:
        uav_id = 1
        vehicle = VehicleView()

    s = Sortie(UavMission(uav_id=1, items=(), sweep_first_seq=4, sweep_last_seq=104), end_after_sweep=True,
               link_timeout_ns=10**10)
    link, v = Link(), Link.vehicle
    s._enter("transit", 0)
    v.heartbeat, v.armed, v.mode = True, True, MODE_AUTO
    for t, seq in enumerate((5, 40, 77)):
        v.mission_seq = seq
        s.advance(link, (t + 1) * 10**9)
    v.mode = MODE_RTL  # the energy-aware return
    s.advance(link, 5 * 10**9)
    v.armed, v.mission_seq = False, 0  # landed and disarmed: ArduCopter's mission reset
    s.advance(link, 6 * 10**9)
    assert s.phase == "abandoned" and s.abandoned_from_seq == 77


@pytest.mark.slow
@pytest.mark.long
def test_mavproxy_flies_the_arducopter_uav_by_hand_in_a_run_paced_at_real_time(tmp_path, make_scenario, start_run,
                                                                            monkeypatch):
    """`mtst run` paced at real time (timing.realtime_factor_max 1), UAV 1 on ArduCopter SITL: real MAVProxy
    on UAV 1's usual MAVLink port fetches ArduPilot's parameters, switches to GUIDED, arms (retrying
    until ArduPilot's EKF uses GPS), takes off to 10 m and lands, as the world's state shows."""
    import signal

    from tests.helpers import MavProxy, StateWatch, wait_for

    _binary_or_skip()
    monkeypatch.setenv("ARDUPILOT_INSTANCE_BASE", str(40 + os.getpid() % 200))
    import yaml

    sc_path = make_scenario("by_hand", uavs__count=2, uavs__autopilot=["ardupilot"], mission__kind="idle",
                            timing__duration_s=600.0, timing__realtime_factor_max=1.0)
    base = yaml.safe_load(sc_path.read_text())["uavs"]["mavlink_base_port"]
    r = start_run(sc_path, tmp_path / "out", "--agents-per-process", "1")
    watch = mp = None
    try:
        wait_for(lambda: (tmp_path / "out" / "logs" / "world.log").exists(), 60, "the world to start")
        time.sleep(1.0)
        watch = StateWatch(r.endpoint(), r.run_id, [1])
        wait_for(lambda: 1 in watch.latest, 90, "UAV 1 state on the bus")
        home = tmp_path / "mavproxy"
        home.mkdir()
        mp = MavProxy(base + 1, home)
        wait_for(lambda: mp.saw("parameters"), 120, "MAVProxy to fetch ArduPilot's parameters")
        mp.send("mode GUIDED")
        wait_for(lambda: mp.saw("GUIDED"), 30, "GUIDED in MAVProxy")
        deadline = time.monotonic() + 150
        while not mp.saw("COMPONENT_ARM_DISARM: ACCEPTED"):  # refused until the EKF uses GPS (~45 s)
            assert time.monotonic() < deadline, "\n".join(mp.collect()[-30:])
            mp.send("arm throttle")
            time.sleep(3.0)
        mp.send("takeoff 10")
        wait_for(lambda: watch.latest[1].position_m[2] > 9.5, 60, "UAV 1 at 10 m in the world state")
        mp.send("mode LAND")
        wait_for(lambda: watch.latest[1].on_ground and watch.max_z[1] > 9.5, 90, "UAV 1 to land")
        wait_for(lambda: mp.saw("DISARMED"), 30, "ArduPilot to disarm after landing")
    finally:
        if mp is not None:
            mp.close()
        if watch is not None:
            watch.close()
    r.proc.send_signal(signal.SIGINT)
    r.wait(60)
    assert r.metrics()["end_reason"] == "interrupted"

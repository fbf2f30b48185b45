"""MAVSDK (the native MAVSDK-Python binding, package ``mavsdk`` >= 4) flies a UAV as a new user would.

The vehicle is the real builtin autopilot on the in-process MuJoCo physics
(:class:`services.sitl.Sitl`), stepped in a background thread and paced at
``RTF`` simulated seconds per wall second: MAVSDK's own timeouts run on the wall clock,
and paced this way its 3 s heartbeat timeout is never near on the builtin. ArduCopter SITL on a
loaded machine can run below RTF 1/3, where MAVSDK drops and finds the system again with each
heartbeat; its calls still work (docs/ardupilot.md). Deadlines in these tests are in
simulated time. MAVSDK talks to the UAV's public UDP port exactly as to ArduCopter
(HEARTBEAT autopilot ARDUPILOTMEGA), so it takes ArduPilot's paths: flight modes by
number, MAV_CMD_NAV_TAKEOFF in GUIDED, DO_REPOSITION for goto.

ArduPilot keeps mission item 0 as home: whatever an upload puts there is overwritten and
never flown. MAVSDK's Mission plugin does not know that (it puts the plan's first item at
seq 0), so a mission plan for ArduPilot starts with a placeholder, here home itself; the
tests check that the placeholder is not flown and that every item after it is.
"""

from __future__ import annotations

import math
import os
import threading
import time

import pytest

from tests.helpers import free_udp_port

RTF = 8.0  # simulated seconds per wall second
HOME = (47.397742, 8.545594)


def _scenario(autopilot: str):
    from shared.scenario import parse_scenario

    return parse_scenario({"uavs": {"count": 1, "autopilot": autopilot}, "mission": {"kind": "idle"},
                           "wind": {"gust_std_m_s": 0.1}})


def ardupilot_binary_or_skip() -> None:
    from services.uav_agent.ardupilot import ArduPilotError, resolve_binary

    try:
        resolve_binary(None, os.environ.get("ARDUPILOT_SITL"))
    except ArduPilotError as exc:
        pytest.skip(f"needs the ArduCopter SITL binary: {exc}")


class Vehicle:
    """One UAV in a Sitl thread, on the builtin autopilot or on ArduCopter SITL; ``url`` is MAVSDK's
    connection to its public MAVLink UDP port (ArduPilot's: SITL's SERIAL0 through the bridge)."""

    def __init__(self, autopilot: str, tmp_path):
        from services.uav_agent.mission_layer import IdlePlan
        from services.sitl import Sitl

        self.kind = autopilot
        # ArduPilot as on the bus (ardupilot_bridge): SITL's SERIAL0 on the UAV's public UDP port.
        self.sitl = Sitl(_scenario(autopilot), plans={1: IdlePlan()}, ports={1: (free_udp_port(), free_udp_port())},
                         bind_host="127.0.0.1", realtime_factor=RTF, workdir=tmp_path,
                         ardupilot_instance_base=10 + os.getpid() % 200, ardupilot_bridge=True)
        self.url = f"udpout://127.0.0.1:{self.sitl.ports[1][0]}"
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._watched: list[tuple[float, float]] = []
        self.closest: list[float] = []
        self._thread = threading.Thread(target=self._loop, name="sitl", daemon=True)

    def _loop(self) -> None:
        try:
            while not self._stop.is_set():
                self.sitl.step()
                if self._watched:
                    p = self.truth_enu()
                    for k, q in enumerate(self._watched):
                        self.closest[k] = min(self.closest[k], math.hypot(p[0] - q[0], p[1] - q[1]))
        except BaseException as exc:  # reported by until(); a dead simulation must fail the test
            self._error = exc

    def watch(self, points) -> None:
        """Track the closest horizontal approach [m] to each of ``points`` (world ENU east, north) over
        every tick from now on, in ``closest`` (a poll from the test thread can miss a corner flown
        past between two polls)."""
        self.closest = [math.inf] * len(points)
        self._watched = [tuple(q) for q in points]

    def __enter__(self) -> "Vehicle":
        self.sitl.open()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(10)
        self.sitl.close()

    @property
    def sim_s(self) -> float:
        return self.sitl.sim_time_ns / 1e9

    def truth_enu(self):
        """True position, world ENU [m] (the physics' state, not the autopilot's)."""
        return self.sitl.physics.uav_state(1, self.sitl.tick, self.sitl.sim_time_ns).position_m

    def truth_velocity(self):
        """True velocity, world ENU [m/s]."""
        return self.sitl.physics.uav_state(1, self.sitl.tick, self.sitl.sim_time_ns).velocity_m_s

    def wait(self, sim_s: float) -> None:
        end = self.sim_s + sim_s
        self.until(lambda: self.sim_s >= end, sim_s + 1.0, "waiting")

    def until(self, cond, max_sim_s: float, what: str) -> None:
        end = self.sim_s + max_sim_s
        while not cond():
            if self._error is not None:
                raise AssertionError(f"the simulation stopped: {self._error!r}")
            if self.sim_s > end:
                raise AssertionError(f"{what}: not within {max_sim_s} s of simulated time")
            time.sleep(0.01)


@pytest.fixture(params=["builtin", pytest.param("ardupilot", marks=[pytest.mark.slow, pytest.mark.long])])
def vehicle(request, tmp_path):
    if request.param == "ardupilot":
        ardupilot_binary_or_skip()
    with Vehicle(request.param, tmp_path) as v:
        yield v


@pytest.fixture
def drone(vehicle):
    """A connected MAVSDK system with its plugins: (system, action, mission, telemetry)."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.mission.mission import Mission
    from mavsdk.plugins.telemetry.telemetry import Telemetry

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    assert int(sdk.add_any_connection(vehicle.url)) == 0  # SUCCESS
    system = sdk.first_autopilot(30.0)
    assert system is not None, "MAVSDK found no autopilot on the UAV's port"
    assert system.get_system_id() == 1
    try:
        yield system, Action(system), Mission(system), Telemetry(system)
    finally:
        sdk.destroy()


def _enu(lat: float, lon: float) -> tuple[float, float]:
    from shared import geometry

    e, n, _ = geometry.geodetic_to_enu(lat, lon, 0.0, HOME[0], HOME[1], 0.0)
    return e, n


def _geo(east: float, north: float) -> tuple[float, float]:
    from shared import geometry

    lat, lon, _ = geometry.enu_to_geodetic(east, north, 0.0, HOME[0], HOME[1], 0.0)
    return lat, lon


def _arm(action) -> bool:
    from mavsdk.plugins.action.action import ActionError

    try:
        action.arm()
    except ActionError:  # ArduPilot refuses until its EKF uses GPS (about 40 s after boot)
        return False
    return True


def _wait_healthy(vehicle, telemetry) -> None:
    """A global position and home (ArduPilot: its EKF has set its origin, about 20 s after boot)."""
    vehicle.until(lambda: telemetry.health().is_global_position_ok and telemetry.health().is_home_position_ok,
                  90, "health: global position and home")


def _take_off(vehicle, action, telemetry, alt_m: float) -> None:
    _wait_healthy(vehicle, telemetry)
    action.set_takeoff_altitude(alt_m)
    vehicle.until(lambda: _arm(action), 60, "arming")
    action.takeoff()
    vehicle.until(lambda: telemetry.position().relative_altitude_m > alt_m - 0.5, 30, "take-off")


def test_connect_telemetry_arm_takeoff_goto_land(vehicle, drone):
    system, action, _mission, telemetry = drone
    assert system.is_connected()
    _wait_healthy(vehicle, telemetry)
    # Telemetry is the vehicle's state: the builtin's within centimetres of the truth; ArduPilot's
    # EKF (GPS, baro and IMU noise in SITL) within a metre.
    p = telemetry.position()
    e, n = _enu(p.latitude_deg, p.longitude_deg)
    t = vehicle.truth_enu()
    tol = 0.05 if vehicle.kind == "builtin" else 1.0
    assert math.hypot(e - t[0], n - t[1]) < tol and abs(p.relative_altitude_m) < 2 * tol
    _take_off(vehicle, action, telemetry, 8.0)
    assert telemetry.armed()
    # Goto (DO_REPOSITION): 30 m north-east, at 12 m AMSL above home.
    lat, lon = _geo(20.0, 22.0)
    home_amsl = telemetry.home().absolute_altitude_m
    action.goto_location(lat, lon, home_amsl + 12.0, float("nan"))
    vehicle.until(lambda: math.dist(vehicle.truth_enu(), (20.0, 22.0, 12.0)) < 1.0, 30, "goto")
    action.land()
    vehicle.until(lambda: not telemetry.armed(), 40, "land and disarm")
    t = vehicle.truth_enu()
    assert math.hypot(t[0] - 20.0, t[1] - 22.0) < 1.0 and t[2] < 0.2
    vehicle.until(lambda: not telemetry.in_air(), 3, "MAVSDK's in_air (EXTENDED_SYS_STATE) false")


def test_mission_upload_download_progress_pause_resume_rtl(vehicle, drone):
    from mavsdk.plugins.mission.mission import MissionItem, MissionPlan

    system, action, mission, telemetry = drone
    _wait_healthy(vehicle, telemetry)
    legs = [(0.0, 30.0), (30.0, 30.0), (30.0, 0.0)]  # ENU east, north [m]
    items = [MissionItem(HOME[0], HOME[1], 0.0, 5.0, False)]  # item 0: home's place (ArduPilot)
    for e, n in legs:
        lat, lon = _geo(e, n)
        items.append(MissionItem(lat, lon, 10.0, 5.0, False, acceptance_radius_m=1.0))
    mission.upload_mission(MissionPlan(items))
    if vehicle.kind == "builtin":
        # Download: the same plan back (item 0 is home), in frames MAVSDK accepts.
        back = mission.download_mission().mission_items
        assert len(back) == 4
        for a, b in zip(back[1:], items[1:]):
            assert a.latitude_deg == pytest.approx(b.latitude_deg, abs=1e-7)
            assert a.longitude_deg == pytest.approx(b.longitude_deg, abs=1e-7)
            assert a.relative_altitude_m == pytest.approx(10.0) and a.speed_m_s == pytest.approx(5.0)
        assert back[0].latitude_deg == pytest.approx(HOME[0], abs=1e-7) and back[0].relative_altitude_m == 0.0
    else:
        # Real ArduCopter sends its home as item 0 in MAV_FRAME_GLOBAL, which MAVSDK's Mission plugin
        # refuses ("Waypoint frame 0 not supported"): on ArduPilot a download is MissionRaw's.
        from mavsdk.plugins.mission.mission import MissionError
        from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

        with pytest.raises(MissionError, match="UNSUPPORTED"):
            mission.download_mission()
        raw = MissionRaw(system).download_mission()
        assert raw[0].frame == 0 and raw[0].x == pytest.approx(HOME[0] * 1e7, abs=100)  # home, AMSL
        wps = [it for it in raw[1:] if it.command == 16]  # MAV_CMD_NAV_WAYPOINT (the speeds are DO_CHANGE_SPEEDs)
        assert len(wps) == 3, [(it.seq, it.command) for it in raw]
        for a, b in zip(wps, items[1:]):
            assert (a.x, a.y) == (round(b.latitude_deg * 1e7), round(b.longitude_deg * 1e7))
            assert a.z == pytest.approx(10.0)
        # The refused download leaves MAVSDK's Mission plugin without a plan: its progress reads
        # current -1 of total 0 from then on, while ArduPilot flies the mission. Upload it again.
        mission.upload_mission(MissionPlan(items))

    _take_off(vehicle, action, telemetry, 10.0)
    progress: list[tuple[int, int]] = []
    mission.subscribe_mission_progress(lambda p, _u: progress.append((p.current, p.total)))
    # How close a corner is flown: the builtin flies through each waypoint; ArduCopter turns for the
    # next leg once within WPNAV_RADIUS (2 m, its default; it ignores the item's acceptance radius),
    # so it rounds a corner up to 2 m inside it (1.8 and 1.4 m here, measured).
    corner_m = 1.5 if vehicle.kind == "builtin" else 2.5
    vehicle.watch(legs)
    mission.start_mission()
    # The first real waypoint (item 1 of the plan, seq 2) is flown, not skipped.
    vehicle.until(lambda: vehicle.closest[0] < corner_m and mission.mission_progress().current >= 2, 40,
                  "the first waypoint")
    # Pause on the second leg: the vehicle holds (ArduCopter's BRAKE) where it is.
    vehicle.until(lambda: math.dist(vehicle.truth_enu()[:2], legs[0]) > 8.0, 20, "on the second leg")
    mission.pause_mission()
    # Stopped (a copter braking from 5 m/s still creeps at 0.3 m/s: ArduCopter moved 0.46 m in 5 s from there).
    vehicle.until(lambda: math.hypot(*vehicle.truth_velocity()[:2]) < 0.1, 15, "stopped")
    held = vehicle.truth_enu()
    vehicle.wait(5.0)
    assert math.dist(vehicle.truth_enu(), held) < 0.5
    assert not mission.is_mission_finished()
    # Resume: on to the end; progress reaches total and the mission is finished.
    mission.start_mission()
    vehicle.until(mission.is_mission_finished, 60, "is_mission_finished")
    assert math.dist(vehicle.truth_enu()[:2], legs[-1]) < 1.5  # the last one is flown to a stop
    assert vehicle.closest[1] < corner_m, vehicle.closest
    assert mission.mission_progress().current == mission.mission_progress().total == 4
    assert progress and progress[-1] == (4, 4)
    currents = [c for c, _ in progress]
    assert currents == sorted(currents) and {1, 2, 3} <= set(currents)

    # A new mission uploaded while in AUTO starts at once (its first real item is flown).
    lat, lon = _geo(-10.0, 10.0)
    mission.upload_mission(MissionPlan([MissionItem(HOME[0], HOME[1], 0.0, 5.0, False),
                                        MissionItem(lat, lon, 12.0, 5.0, False, acceptance_radius_m=1.0)]))
    mission.start_mission()  # AUTO already: changes nothing, as on ArduPilot
    vehicle.until(mission.is_mission_finished, 60, "the second mission finished")
    assert math.dist(vehicle.truth_enu(), (-10.0, 10.0, 12.0)) < 1.5

    action.return_to_launch()
    vehicle.until(lambda: not telemetry.armed(), 120, "RTL, land and disarm")
    t = vehicle.truth_enu()
    assert math.hypot(t[0], t[1]) < 1.0 and t[2] < 0.2

"""The mission layer: QGC WPL files, and plans flown through MAVLink against the real autopilot and physics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.helpers import free_udp_port


def scenario(count: int = 1, **mission):
    from shared.scenario import parse_scenario

    mission = {"kind": "square", "altitude_m": 8.0, "square_side_m": 15.0, "speed_m_s": 4.0, "hover_s": 1.0,
               **mission}
    return parse_scenario({"uavs": {"count": count}, "mission": mission, "seed": 3})


def ports(count: int = 1) -> dict[int, tuple[int, int]]:
    return {i: (free_udp_port(), free_udp_port()) for i in range(1, count + 1)}


# ---------------------------------------------------------------------- QGC WPL 110
def mission_items() -> list:
    """A mission with items in four MAVLink frames (global, relative altitude, mission, local NED)."""
    from services.uav_agent.autopilot import MissionItem

    return [
        MissionItem(seq=0, frame=0, command=16, x=473977420, y=85455940, z=488.0),
        MissionItem(seq=1, frame=3, command=22, z=10.0),
        MissionItem(seq=2, frame=2, command=178, param1=1.0, param2=4.5, param3=-1.0),
        MissionItem(seq=3, frame=3, command=16, param1=2.0, x=473979219, y=85458589, z=10.0),
        MissionItem(seq=4, frame=1, command=16, x=12.5, y=-3.25, z=-10.0),
        MissionItem(seq=5, frame=3, command=21, autocontinue=1),
    ]


def test_qgc_wpl_round_trip_and_pymavlink_reads_it(tmp_path):
    from services.uav_agent.mission_layer import load_qgc_wpl, write_qgc_wpl
    from pymavlink import mavwp

    path = tmp_path / "m.waypoints"
    items = mission_items()
    write_qgc_wpl(path, items)
    assert path.read_text().splitlines()[0] == "QGC WPL 110"
    assert load_qgc_wpl(path) == items
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(items)
    wp = loader.wp(3)
    assert (wp.command, wp.frame, wp.param1) == (16, 3, 2.0)
    assert wp.x == pytest.approx(47.3979219, abs=1e-9) and wp.y == pytest.approx(8.5458589, abs=1e-9)
    assert loader.wp(4).x == 12.5  # local frames stay metres


def test_load_qgc_wpl_reads_what_pymavlink_writes(tmp_path):
    from services.uav_agent.mission_layer import load_qgc_wpl, write_qgc_wpl
    from pymavlink import mavwp

    src, out = tmp_path / "a.waypoints", tmp_path / "b.waypoints"
    items = mission_items()
    write_qgc_wpl(src, items)
    loader = mavwp.MAVWPLoader()
    loader.load(str(src))
    loader.save(str(out))  # MAVProxy's writer: %f, six decimals
    got = load_qgc_wpl(out)
    def key(i):
        return i.seq, i.frame, i.command, i.param2

    assert [key(g) for g in got] == [key(i) for i in items]
    assert abs(got[3].x - items[3].x) <= 10  # 1e-6 degree resolution of '%f'


@pytest.mark.parametrize("text, match", [
    ("QGC WPL 100\n", "first line"),
    ("QGC WPL 110\n0\t0\t0\t16\t0\t0\t0\t0\t47.3\t8.5\t488\n", "line 2: expected 12 values"),
    ("QGC WPL 110\n0\t0\t0\t16\t0\t0\t0\t0\tnorth\t8.5\t488\t1\n", "line 2"),
    ("QGC WPL 110\n1\t0\t0\t16\t0\t0\t0\t0\t47.3\t8.5\t488\t1\n", "out of sequence"),
])
def test_load_qgc_wpl_errors_name_the_file_and_line(tmp_path, text, match):
    from services.uav_agent.mission_layer import load_qgc_wpl

    path = tmp_path / "bad.waypoints"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as exc:
        load_qgc_wpl(path)
    assert str(path) in str(exc.value)


# ---------------------------------------------------------------------- plans in the loop
def test_square_plan_flies_the_square_and_lands():
    from services.uav_agent.mission_layer import SquarePlan
    from services.uav_agent.autopilot import Mode
    from services.sitl import Sitl, run_sitl

    sc = scenario()
    track = []

    def until(s: Sitl) -> bool:
        track.append((s.sim_time_ns, s.missions[1].phase, tuple(s.autopilots[1].sensors.position_m)))
        return s.finished() or s.missions[1].error is not None

    s = run_sitl(sc, until=until, max_sim_s=150, ports=ports(), bind_host="127.0.0.1")
    ml, ap = s.missions[1], s.autopilots[1]
    assert ml.error is None and ml.finished and ml.phase == "done"
    assert not ap.armed and ap.mode == Mode.AUTO
    phases = [p for _, p, _ in track]
    order = ["wait_vehicle", "guided", "arm", "takeoff", "climb", "hover", "upload", "auto", "mission", "done"]
    assert [p for i, p in enumerate(phases) if i == 0 or phases[i - 1] != p] == order
    # The uploaded mission: home, speed, the four corners relative to the take-off point, land.
    lat, lon, alt = ap.home_geodetic
    expected = SquarePlan(8.0, 15.0, 4.0, 1.0).mission_items(  # from HOME_POSITION, as the plan saw it
        (round(lat * 1e7) / 1e7, round(lon * 1e7) / 1e7, round(alt * 1000) / 1000))
    assert [(i.seq, i.command, i.frame, i.x, i.y, i.param1, i.param2) for i in ap.mission] == \
        [(i.seq, i.command, i.frame, i.x, i.y, i.param1, i.param2) for i in expected]
    assert [i.z for i in ap.mission] == pytest.approx([i.z for i in expected], abs=1e-3)  # float32 on the wire
    assert [i.command for i in expected] == [16, 178, 16, 16, 16, 16, 21]
    h = ap.home_enu
    positions = [p for _, ph, p in track if ph == "mission"]
    for east, north in ((15, 0), (15, 15), (0, 15), (0, 0)):
        corner = (h[0] + east, h[1] + north, h[2] + 8.0)
        assert min(math.dist(p, corner) for p in positions) < 1.0, (east, north)
    assert max(p[2] for p in positions) < h[2] + 8.0 + 1.0
    assert math.dist(ap.sensors.position_m[:2], h[:2]) < 1.0 and ap.sensors.on_ground
    # Hover at altitude before the mission lasted hover_s.
    hover = [t for t, ph, _ in track if ph == "hover"]
    assert (hover[-1] - hover[0]) / 1e9 == pytest.approx(1.0, abs=0.15)


def test_square_plan_retries_arming_after_a_prearm_refusal():
    from services.sitl import Sitl

    s = Sitl(scenario(), ports=ports(), bind_host="127.0.0.1")
    ap = s.autopilots[1]
    ap.params["BATT_LOW"] = 101.0  # every arming check fails: "PreArm: Battery below 101%"
    with s:
        ml = s.missions[1]
        assert s.run(lambda s: ml.phase == "arm", max_sim_s=10)
        s.run(max_sim_s=5)
        assert ml.phase == "arm" and not ap.armed and ml.error is None
        assert s.endpoints[1].received["COMMAND_LONG"] >= 4  # retried (DO_SET_MODE once, arm again and again)
        ap.params["BATT_LOW"] = 20.0
        assert s.run(lambda s: ml.phase == "climb", max_sim_s=5)
        assert ap.armed


def test_the_exchange_is_deterministic():
    """Two runs of the same scenario give bit-identical trajectories and phase timelines."""
    from services.sitl import Sitl, run_sitl

    def run():
        rows = []

        def until(s: Sitl) -> bool:
            for uid in s.ids:
                rows.append((s.sim_time_ns, uid, s.missions[uid].phase, np.asarray(s.autopilots[uid].sensors.position_m).tobytes()))
            return s.sim_time_ns >= 25_000_000_000

        run_sitl(scenario(count=2), until=until, ports=ports(2), bind_host="127.0.0.1")
        return rows

    a, b = run(), run()
    assert a == b
    assert {r[2] for r in a} >= {"climb", "hover", "upload", "mission"}


def test_idle_plan_only_does_the_exchange():
    from services.uav_agent.mission_layer import IdlePlan
    from services.sitl import run_sitl

    s = run_sitl(scenario(kind="idle"), until=lambda s: s.sim_time_ns >= 3_000_000_000, ports=ports(),
                 bind_host="127.0.0.1")
    ml, ep = s.missions[1], s.endpoints[1]
    assert isinstance(ml.plan, IdlePlan) and ml.phase == "idle" and not ml.finished and ml.error is None
    assert ep.received == {} and ep.errors == {}
    assert ml.vehicle.heartbeat and ml.vehicle.home is not None and ml.vehicle.mode == 0


def test_vehicle_view_comes_from_mavlink():
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from services.uav_agent.autopilot import Mode
    from services.sitl import Sitl
    from shared import geometry

    s = Sitl(scenario(kind="idle"), ports=ports(), bind_host="127.0.0.1")
    with s:
        s.run(max_sim_s=2.5)
        v = s.missions[1].vehicle
        assert v.heartbeat and v.mode == 0 and not v.armed
        lat, lon, _ = geometry.enu_to_geodetic(*s.autopilots[1].sensors.position_m, 47.397742, 8.545594, 488.0)
        assert v.lat_deg == pytest.approx(lat, abs=1e-7) and v.lon_deg == pytest.approx(lon, abs=1e-7)
        assert v.rel_alt_m == pytest.approx(0.0, abs=0.01)
        assert v.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        # A mode change shows in the view only once a heartbeat carries it.
        s.autopilots[1].set_mode(Mode.GUIDED)
        s.run(max_sim_s=0.1)
        assert v.mode == 0
        s.run(max_sim_s=1.0)
        assert v.mode == Mode.GUIDED


def test_mission_layer_step_without_an_autopilot_times_out():
    from services.uav_agent.mission_layer import IdlePlan, MissionLayer, MissionLayerError

    port = free_udp_port()
    with MissionLayer(1, port, IdlePlan(), timeout_s=0.2) as ml:
        with pytest.raises(MissionLayerError, match=f"127.0.0.1:{port}"):
            ml.step(0)


def test_tracking_plan_obeys_the_cooperative_layer():
    """A tracked UAV's mission layer (TrackingPlan) against the real autopilot: with the cooperative
    command 'search' it ignores its tracker's 'track' setpoints (another UAV holds the target) and
    keeps searching in AUTO; a 'guided' velocity command (a hand-along helper's) is flown in GUIDED
    at that velocity, not faster."""
    from services.uav_agent.autopilot import Mode
    from services.sitl import Sitl
    from shared.scenario import parse_scenario

    from services.uav_agent.coop import Command
    from services.uav_agent.mission_layer import TrackingPlan
    from shared.messages import TrackerReport

    sc = parse_scenario({"uavs": {"count": 1}, "seed": 3, "tracking": {"enabled": True},
                         "mission": {"kind": "square", "altitude_m": 8.0, "square_side_m": 60.0, "speed_m_s": 4.0,
                                     "hover_s": 1.0}})
    s = Sitl(sc, ports=ports(), bind_host="127.0.0.1")
    with s:
        ml, ap = s.missions[1], s.autopilots[1]
        plan = ml.plan
        assert isinstance(plan, TrackingPlan)
        assert s.run(lambda s: ml.phase == "mission", max_sim_s=60)

        def report(s):
            p = ap.sensors.position_m
            ml.tracker = TrackerReport(
                uav_id=1, tick=s.tick, sim_time_ns=s.sim_time_ns, status="tracking", guidance="track",
                target_position_m=(p[0] + 8, p[1], 0.0), target_velocity_m_s=(0.0, 0.0, 0.0),
                setpoint_position_m=(p[0] + 3, p[1], 8.0))
            ml.coop = Command("search")
            return False

        s.run(report, max_sim_s=3.0)
        assert plan.mode == "inner" and ap.mode == Mode.AUTO and plan.engagements == 0
        speeds = []

        def helper(s):
            p = ap.sensors.position_m
            ml.tracker = None
            ml.coop = Command("guided", (float(p[0]), float(p[1]), 8.0), 0.0, 0.0, velocity_m_s=(3.0, 0.0, 0.0))
            if plan.mode == "track":
                speeds.append(math.hypot(*ap.sensors.velocity_m_s[:2]))
            return False

        s.run(helper, max_sim_s=10.0)
        assert plan.engagements == 1 and ap.mode == Mode.GUIDED
        steady = speeds[len(speeds) // 2:]
        assert len(steady) > 100 and max(steady) < 3.4 and min(steady) > 2.6, (min(steady), max(steady))


def test_tracking_plan_relaunched_after_its_sortie_returns_home_instead_of_flying_it_again():
    """A UAV on the ground after its mission is launched for a cooperative task ('guided', a recovery
    UAV's): it arms, takes off and flies the task in GUIDED. When the task ends it goes home and lands
    (RTL), and never re-enters AUTO, which would fly the finished mission again from its first item;
    on the ground it can be launched again."""
    from services.uav_agent.mission_layer import IdlePlan, SquarePlan
    from services.uav_agent.autopilot import Mode
    from services.sitl import Sitl
    from shared.scenario import parse_scenario

    from services.uav_agent.coop import Command
    from services.uav_agent.mission_layer import TrackingPlan

    # As in a search run: the GCS flies the vehicle, the mission layer's own plan only watches.
    sc = parse_scenario({"uavs": {"count": 1}, "seed": 3, "tracking": {"enabled": True}, "mission": {"kind": "idle"}})
    s = Sitl(sc, ports=ports(), bind_host="127.0.0.1")
    with s:
        ml, ap = s.missions[1], s.autopilots[1]
        plan = ml.plan
        assert isinstance(plan, TrackingPlan) and isinstance(plan.inner, IdlePlan)
        s.run(max_sim_s=2.0)
        # Its sweep (flown, over): still the autopilot's mission, which AUTO would start again.
        assert ap.set_mission(SquarePlan(8.0, 15.0, 4.0, 1.0).mission_items(ap.home_geodetic))[0] == 0
        h = ap.home_enu
        goal = (h[0] + 20.0, h[1] + 10.0, 8.0)
        modes = []

        def task(s):
            ml.coop = Command("guided", goal, 0.0, 0.0)
            modes.append(ap.mode)
            return plan.mode == "track" and ap.mode == Mode.GUIDED and math.dist(ap.sensors.position_m, goal) < 1.0

        assert s.run(task, max_sim_s=60), ap.sensors.position_m
        assert plan.mode == "track" and plan.engagements == 1 and ap.armed and ap.mode == Mode.GUIDED

        def ended(s, until):
            ml.coop = None
            modes.append(ap.mode)
            return until()

        assert s.run(lambda s: ended(s, lambda: ap.mode == Mode.RTL), max_sim_s=10), (plan.mode, ap.mode)
        assert plan.mode == "return"
        # The task again on the way home: back to GUIDED and flown (not taken for a failsafe's RTL).
        assert s.run(task, max_sim_s=60), (plan.mode, ap.mode, ap.sensors.position_m)
        assert plan.mode == "track" and ap.mode == Mode.GUIDED and plan.engagements == 2
        assert s.run(lambda s: ended(s, lambda: plan.mode == "inner"), max_sim_s=90), \
            (plan.mode, ap.mode, ap.sensors.position_m)
        assert Mode.AUTO not in modes[1:] and Mode.RTL in modes, sorted(set(modes))
        assert [m for _, m in plan.events][-7:] == ["resume", "return", "reengage", "track", "resume", "return",
                                                    "inner"], plan.events
        assert not ap.armed and math.dist(ap.sensors.position_m[:2], h[:2]) < 1.5

        # Landed again: the next task launches it again.
        def again(s):
            ml.coop = Command("guided", goal, 0.0, 0.0)
            return ap.armed and plan.mode == "track"

        assert s.run(again, max_sim_s=30) and plan.engagements == 3


def test_tracking_plan_after_its_handover_watches_the_next_sortie():
    """In a search run (the GCS flies the sorties) a UAV that handed its track over goes home and
    lands ('rtl'). Landed, its plan is not over: on its next sortie (the GCS's AUTO mission after a
    battery swap) the energy-aware return watches again and sends it home before BATT_LOW. (In the
    whole paper run the finder flew the rest of its sweep unwatched into BATT_LOW's RTL and the
    CRITICAL LAND, far from home.)"""
    from services.uav_agent.mission_layer import SquarePlan
    from services.uav_agent.autopilot import Mode
    from services.sitl import Sitl
    from shared.scenario import parse_scenario

    from services.uav_agent.coop import Command
    from services.uav_agent.mission_layer import EnergyReturnPlan, TrackingPlan

    sc = parse_scenario({"uavs": {"count": 1, "battery_initial": [0.45]}, "seed": 3, "tracking": {"enabled": True},
                         "mission": {"kind": "search", "altitude_m": 8.0, "speed_m_s": 4.0},
                         "search": {"return_reserve": 0.40}})
    s = Sitl(sc, ports=ports(), bind_host="127.0.0.1")
    with s:
        ml, ap = s.missions[1], s.autopilots[1]
        plan = ml.plan
        assert isinstance(plan, TrackingPlan) and plan.sorties and isinstance(plan.inner, EnergyReturnPlan)
        s.run(max_sim_s=2.0)  # (the position estimate takes a second)
        assert ap.set_mode(Mode.GUIDED)[0] == 0 and ap.arm()[0] == 0 and ap.takeoff(8.0)[0] == 0
        assert s.run(lambda s: ap.sensors.position_m[2] > 7.0, max_sim_s=30)

        def handed_over(s):  # the cooperative layer's command while it flies home; none once landed
            ml.coop = Command("rtl") if ap.armed else None
            return plan.mode == "inner" and not ap.armed

        assert s.run(handed_over, max_sim_s=60), (plan.mode, ap.mode)
        assert not plan.finished and [m for _, m in plan.events] == ["home", "inner"], plan.events
        # The next sortie, the GCS's: take off and fly a long mission in AUTO.
        h = ap.home_geodetic
        assert ap.set_mission(SquarePlan(8.0, 200.0, 4.0, 1.0).mission_items(h))[0] == 0
        assert ap.set_mode(Mode.GUIDED)[0] == 0 and ap.arm()[0] == 0 and ap.takeoff(8.0)[0] == 0
        assert s.run(lambda s: ap.sensors.position_m[2] > 7.0, max_sim_s=30)
        assert ap.set_mode(Mode.AUTO)[0] == 0
        assert s.run(lambda s: ap.mode == Mode.RTL, max_sim_s=240), (plan.phase, ap.mode, ap.battery_remaining)
        (ret,) = plan.inner.returns
        assert plan.phase == "energy_return" and 0.40 < ret[1] < 0.45, ret

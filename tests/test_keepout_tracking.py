"""Tracking guidance round keep-outs (issue 28): :func:`shared.nofly.track_setpoint` holds a
tracking setpoint at the clearance when the target walks into a keep-out and routes the vehicle
round one when the target is on its far side; the real Autopilot over MAVLink flies those
setpoints round its exclusion fence (where the straight target is refused), and the agent's
tracking plan gets the scenario's keep-outs."""

from __future__ import annotations

import math

import pytest
from shapely.geometry import LineString, Point, box

from tests.helpers import write_scenario
from tests.test_fence import Gcs, fly_to_altitude, load_fence, sitl, upload_fence  # noqa: F401 (sitl: fixture)

CLEARANCE = 6.0  # the tracking clearance: 1.2 x the 5 m FENCE_MARGIN


def _fly(nf, start, goal, speed=6.0, dt=0.1, steps=600):
    """A point vehicle that flies each setpoint as the autopilot's position-and-velocity target
    does for one step: at the feed-forward velocity when routed, else straight towards the
    position at up to ``speed``. Returns the path and the kinds of setpoint it was given."""
    from shared.nofly import track_setpoint

    here, path, kinds = tuple(start), [tuple(start)], set()
    for _ in range(steps):
        pos, vel, how = track_setpoint(nf, here, (*goal, 10.0), (0.0, 1.4, 0.0), speed)
        kinds.add(how)
        if how == "routed":
            step = (vel[0] * dt, vel[1] * dt)
        else:
            dx, dy = pos[0] - here[0], pos[1] - here[1]
            d = math.hypot(dx, dy)
            k = min(1.0, speed * dt / d) if d > 1e-9 else 0.0
            step = (dx * k, dy * k)
        here = (here[0] + step[0], here[1] + step[1])
        path.append(here)
    return path, kinds


@pytest.mark.parametrize("zones", [
    [box(20, -30, 30, 30)],  # a wall between the vehicle and the target
    [box(20, -30, 30, 10), box(20, 15, 30, 40)],  # two buildings with a 5 m gap (too narrow to pass)
    [box(15, -20, 35, 20), box(40, 5, 50, 30)],  # one behind the other
])
def test_a_target_behind_a_keep_out_is_reached_round_it(zones):
    from shared.nofly import NoFly

    nf = NoFly(zones, [], CLEARANCE)
    start, goal = (0.0, 0.0), (60.0, 0.0)
    path, kinds = _fly(nf, start, goal)
    assert "routed" in kinds
    assert math.dist(path[-1], goal) < 1.0, path[-1]
    line = LineString(path)
    assert nf.length_inside(path) == 0.0
    assert min(z.distance(line) for z in zones) > 0.9 * CLEARANCE


def test_a_target_inside_a_keep_out_is_waited_for_at_the_clearance():
    from shared.nofly import NoFly, track_setpoint

    zone = box(20, -10, 40, 10)
    nf = NoFly([zone], [], CLEARANCE)
    pos, vel, how = track_setpoint(nf, (0.0, 0.0), (23.0, 2.0, 10.0), (1.4, 0.0, 0.2), 6.0)
    assert how == "held"
    assert zone.distance(Point(pos[:2])) == pytest.approx(CLEARANCE, abs=0.05)
    assert pos[2] == 10.0 and vel == (0.0, 0.0, 0.2)  # the height and climb pass, the walk into it does not
    path, kinds = _fly(nf, (0.0, 0.0), (30.0, 2.0))  # deeper in: nearest clear point round a corner
    assert kinds == {"routed", "held"}
    assert zone.distance(Point(path[-1])) == pytest.approx(CLEARANCE, abs=0.05)
    # A clear target in plain view is passed unchanged; so is everything without zones.
    assert track_setpoint(nf, (0.0, 0.0), (5.0, 3.0, 10.0), (1.0, 0.0, 0.0), 6.0) == (
        (5.0, 3.0, 10.0), (1.0, 0.0, 0.0), "direct")
    assert track_setpoint(NoFly(), (0.0, 0.0), (30.0, 0.0, 9.0), None, 6.0) == ((30.0, 0.0, 9.0), None, "direct")


def test_the_autopilot_flies_routed_tracking_setpoints_round_its_fence(sitl, tmp_path):  # noqa: F811
    """A target parked behind an exclusion fence: the straight position-and-velocity target is
    refused and the vehicle stays; the routed setpoints (from the vehicle's own position, every
    0.1 s) are all accepted and bring it to the target round the fence, outside FENCE_MARGIN."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from shared.nofly import NoFly, track_setpoint

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    ep = sitl.endpoints[1]
    fly_to_altitude(gcs, 8.0)
    h = ap.home_enu
    zone = box(h[0] + 10.0, h[1] - 15.0, h[0] + 20.0, h[1] + 15.0)
    assert upload_fence(gcs, load_fence(tmp_path, ap.home_geodetic, zones=(zone.bounds,))) == 0
    margin = ap.params["FENCE_MARGIN"]
    goal = (h[0] + 35.0, h[1], h[2] + 8.0)
    mask = 0b110111000000  # position and velocity, as the tracking plan sends them

    def send(pos, vel):
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask,
                                                   pos[1] - h[1], pos[0] - h[0], -(pos[2] - h[2]),
                                                   vel[1], vel[0], -vel[2], 0, 0, 0, 0, 0)

    send(goal, (0.0, 0.0, 0.0))
    gcs.run(2.0)
    assert ep.rejected.get("target_refused") == 1  # straight across the fence: refused
    assert math.dist(ap.sensors.position_m[:2], h[:2]) < 1.0
    nf = NoFly([zone], [], 1.2 * margin)
    closest, kinds = math.inf, set()
    for _ in range(300):  # 30 s
        here = ap.sensors.position_m
        pos, vel, how = track_setpoint(nf, (here[0], here[1]), goal, (0.0, 0.0, 0.0), 6.0)
        kinds.add(how)
        send(pos, vel)
        gcs.run(0.1)
        closest = min(closest, zone.distance(Point(ap.sensors.position_m[:2])))
    assert ep.rejected.get("target_refused") == 1  # nothing more refused
    assert kinds == {"routed", "direct"}
    assert math.dist(ap.sensors.position_m[:2], goal[:2]) < 1.5
    assert not ap.fence_breached() and ap.mode == 4
    assert closest > margin, closest


def test_the_tracking_plan_gets_the_keep_outs_with_the_tracking_clearance(tmp_path):
    from services.uav_agent.agent import mission_plan
    from services.uav_agent.mission_layer import TrackingPlan
    from shared.scenario import load_scenario

    path = write_scenario(tmp_path, "ca_keepout", "coop_assist", search__keep_out_m=[[[45, 25], [55, 25], [55, 35], [45, 35]]])
    sc = load_scenario(path)
    plan = mission_plan(sc, 1)
    assert isinstance(plan, TrackingPlan)
    assert plan.nofly is not None and plan.nofly.clearance_m == pytest.approx(1.2 * sc.search.keep_out_clearance_m)
    assert plan.speed_m_s == sc.mission.speed_m_s
    bare = mission_plan(load_scenario(write_scenario(tmp_path, "ca", "coop_assist")), 1)
    assert isinstance(bare, TrackingPlan) and bare.nofly is None  # no keep-outs: setpoints pass unchanged


def test_the_tracking_plan_flies_its_tracker_round_a_keep_out():
    """The agent's tracking plan against the real autopilot, fenced as the GCS fences a search
    (the keep-out as an exclusion polygon, FENCE_MARGIN 5 m): the tracker's setpoint lies behind
    the keep-out (the straight target is refused). The plan takes the vehicle round it, outside
    the margin, to the setpoint."""
    from services.gcs.search import fence_items
    from services.uav_agent.autopilot import Mode
    from services.uav_agent.mission_layer import TrackingPlan
    from services.sitl import Sitl
    from shared.messages import TrackerReport
    from shared.scenario import parse_scenario
    from tests.test_mission_layer import ports

    wall = [[10.0, -15.0], [20.0, -15.0], [20.0, 15.0], [10.0, 15.0]]
    sc = parse_scenario({"uavs": {"count": 1}, "seed": 3, "tracking": {"enabled": True},
                         "mission": {"kind": "search", "altitude_m": 8.0, "speed_m_s": 6.0},
                         "search": {"region_m": [[-40, -40], [80, -40], [80, 40], [-40, 40]], "keep_out_m": [wall]}})
    s = Sitl(sc, ports=ports(), bind_host="127.0.0.1")
    with s:
        ml, ap, ep = s.missions[1], s.autopilots[1], s.endpoints[1]
        plan = ml.plan
        assert isinstance(plan, TrackingPlan) and plan.nofly is not None
        assert ap.set_fence(list(fence_items(sc)))[0] == 0
        margin = ap.params["FENCE_MARGIN"]
        assert margin == 5.0
        gcs = Gcs(s)
        fly_to_altitude(gcs, 8.0)
        zone = box(10.0, -15.0, 20.0, 15.0)
        h = ap.home_enu
        assert zone.distance(Point(h[:2])) > 5.0
        goal = (35.0, h[1], 8.0)
        closest = [math.inf]

        def track(s):
            ml.tracker = TrackerReport(
                uav_id=1, tick=s.tick, sim_time_ns=s.sim_time_ns, status="tracking", guidance="track",
                target_position_m=(goal[0] + 5.0, goal[1], 0.0), target_velocity_m_s=(0.0, 0.0, 0.0),
                setpoint_position_m=goal, setpoint_velocity_m_s=(0.0, 0.0, 0.0), setpoint_yaw_rad=0.0)
            p = ap.sensors.position_m
            closest[0] = min(closest[0], zone.distance(Point(p[:2])))
            return plan.mode == "track" and math.dist(p[:2], goal[:2]) < 1.0

        assert s.run(track, max_sim_s=60), (plan.mode, ap.mode, ap.sensors.position_m, plan.steered)
        assert ap.mode == Mode.GUIDED and not ap.fence_breached()
        assert plan.steered["routed"] > 0 and not ep.rejected.get("target_refused"), (plan.steered, ep.rejected)
        assert closest[0] > margin, closest

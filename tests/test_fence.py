"""Polygon fences in the autopilot over MAVLink (issue 28): uploaded with MAV_MISSION_TYPE_FENCE as
MAVProxy's ``fence load`` does, downloaded back, enforced (targets and missions inside an exclusion
zone refused, FENCE_ACTION on a breach) and flown round (OA_TYPE 2). The real Autopilot on the
in-process MuJoCo physics (:class:`services.sitl.Sitl`), pymavlink and a real MAVProxy
on 127.0.0.1."""

from __future__ import annotations

import math

import pytest
from shapely.geometry import LineString, Point, box

from tests.helpers import MavProxy, free_udp_port
from tests.test_mavlink_endpoint import Gcs, fly_to_altitude, scenario

ZONE = (20.0, -10.0, 40.0, 10.0)  # exclusion zone east of home, world ENU [m] (x0, y0, x1, y1)


def fence_wpl(home_geodetic, zones=(ZONE,), circle=None) -> str:
    """A QGC WPL 110 fence file as MAVProxy's 'fence save' writes it: one exclusion polygon per zone
    (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, param1 = vertex count), an exclusion circle."""
    from shared import geometry

    lat0, lon0, alt0 = home_geodetic
    lines = ["QGC WPL 110"]

    def item(cmd, p1, x, y):
        lat, lon, _ = geometry.enu_to_geodetic(x, y, 0.0, lat0, lon0, alt0)
        lines.append("\t".join(map(str, [len(lines) - 1, 0, 0, cmd, p1, 0, 0, 0, f"{lat:.8f}", f"{lon:.8f}", 0, 1])))

    for x0, y0, x1, y1 in zones:
        for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
            item(5002, 4, x, y)
    if circle is not None:
        item(5004, circle[2], circle[0], circle[1])
    return "\n".join(lines) + "\n"


@pytest.fixture
def sitl():
    from services.uav_agent.mission_layer import IdlePlan
    from services.sitl import Sitl

    s = Sitl(scenario(), plans={1: IdlePlan()}, ports={1: (free_udp_port(), free_udp_port())}, bind_host="127.0.0.1")
    with s:
        yield s


def upload_fence(gcs: Gcs, items) -> int:
    """MISSION_COUNT(type FENCE), one MISSION_ITEM_INT per request; returns the ACK type."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs.mav.mission_count_send(1, 1, len(items), mav.MAV_MISSION_TYPE_FENCE)
    while True:
        m = gcs.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"))
        if m.get_type() == "MISSION_ACK":
            assert m.mission_type == mav.MAV_MISSION_TYPE_FENCE
            return m.type
        assert m.mission_type == mav.MAV_MISSION_TYPE_FENCE
        w = items[m.seq]
        gcs.mav.mission_item_int_send(1, 1, m.seq, w.frame, w.command, 0, 1, w.param1, 0, 0, 0,
                                      int(round(w.x * 1e7)), int(round(w.y * 1e7)), 0, mav.MAV_MISSION_TYPE_FENCE)


def load_fence(tmp_path, home_geodetic, **kw):
    from pymavlink import mavutil, mavwp

    p = tmp_path / "fence.waypoints"
    p.write_text(fence_wpl(home_geodetic, **kw))
    mavutil.mavlink20()
    loader = mavwp.MissionItemProtocol_Fence(target_system=1, target_component=1)
    loader.load(str(p))
    return [loader.item(i) for i in range(loader.count())]


def test_fence_upload_download_and_guided_targets_inside_are_refused_and_routes_go_round(sitl, tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    ep = sitl.endpoints[1]
    gcs.run(0.5)
    items = load_fence(tmp_path, ap.home_geodetic if ap.home_enu is not None else (47.397742, 8.545594, 488.0),
                       circle=(30.0, 40.0, 6.0))
    assert len(items) == 5
    assert upload_fence(gcs, items) == mav.MAV_MISSION_ACCEPTED
    assert [it.command for it in ap.fence_items] == [5002] * 4 + [5004]
    # Download: MISSION_REQUEST_LIST(type FENCE) gives the same items back.
    gcs.mav.mission_request_list_send(1, 1, mav.MAV_MISSION_TYPE_FENCE)
    assert gcs.wait_type("MISSION_COUNT").count == 5
    back = []
    for seq in range(5):
        gcs.mav.mission_request_int_send(1, 1, seq, mav.MAV_MISSION_TYPE_FENCE)
        back.append(gcs.wait_type("MISSION_ITEM_INT", seq=seq))
    assert [(b.command, b.x, b.y, b.param1) for b in back] == [
        (i.command, int(round(i.x * 1e7)), int(round(i.y * 1e7)), i.param1) for i in items]
    fly_to_altitude(gcs, 10.0)
    h = ap.home_enu
    # A position target inside the exclusion zone is refused: the vehicle stays put.
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, h[1], h[0] + 30.0,
                                               -10.0, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.run(2.0)
    assert ep.rejected.get("target_refused") == 1
    assert math.dist(ap.sensors.position_m[:2], h[:2]) < 1.0
    # So is a mission with a waypoint inside it.
    from services.uav_agent.autopilot import MissionItem

    inside = MissionItem(seq=1, frame=3, command=16, x=int(round(items[0].x * 1e7 + 20)),
                         y=int(round((items[0].y + items[1].y) / 2 * 1e7)), z=10.0)
    res = ap.set_mission([MissionItem(seq=0, frame=0, command=16), inside])
    assert res[0] != 0 and "inside a fence exclusion zone" in res[1]
    # A target beyond the zone is flown round it (OA_TYPE 2), OA_MARGIN_MAX away.
    ap.params["OA_TYPE"] = 2.0
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, h[1], h[0] + 60.0,
                                               -10.0, 0, 0, 0, 0, 0, 0, 0, 0)
    track = []

    def there():
        track.append(tuple(ap.sensors.position_m[:2]))
        return math.dist(ap.sensors.position_m[:2], (h[0] + 60.0, h[1])) < 1.0

    gcs.until(there, 60)
    zone = box(h[0] + ZONE[0], h[1] + ZONE[1], h[0] + ZONE[2], h[1] + ZONE[3])
    flown = LineString(track)
    assert flown.intersection(zone).length == 0.0
    print(f"routed GUIDED flight: {flown.length:.1f} m, closest {flown.distance(zone):.2f} m to the zone")
    assert flown.distance(zone) > 2.0
    # The way home (RTL) goes round it too, and lands at home.
    track.clear()
    assert gcs.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == 0

    def home():
        track.append(tuple(ap.sensors.position_m[:2]))
        return not ap.armed

    gcs.until(home, 120)
    assert LineString(track).intersection(zone).length == 0.0
    assert math.dist(ap.sensors.position_m[:2], h[:2]) < 1.0
    # Clearing the fence (MISSION_CLEAR_ALL, type FENCE) empties it.
    gcs.mav.mission_clear_all_send(1, 1, mav.MAV_MISSION_TYPE_FENCE)
    assert gcs.wait_type("MISSION_ACK").type == mav.MAV_MISSION_ACCEPTED and ap.fence_items == []


@pytest.mark.parametrize("action, mode", [(1, 6), (2, 9), (4, 17)], ids=["RTL", "LAND", "BRAKE"])
def test_a_breach_takes_fence_action(sitl, tmp_path, action, mode):
    """A fence that appears around the flying vehicle is breached: FENCE_ACTION 1 RTL, 2 LAND, 4 BRAKE."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    fly_to_altitude(gcs, 8.0)
    ap.params["FENCE_ACTION"] = float(action)
    h = ap.home_enu
    items = load_fence(tmp_path, ap.home_geodetic, zones=((h[0] - 10.0, h[1] - 10.0, h[0] + 10.0, h[1] + 10.0),))
    assert upload_fence(gcs, items) == mav.MAV_MISSION_ACCEPTED
    gcs.log.clear()
    gcs.until(lambda: ap.mode == mode, 2)
    texts = [m.text for m in gcs.run(0.2) + gcs.log if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("Fence Breach: polygon") for t in texts), texts


def test_velocity_targets_stop_at_the_fence_margin(sitl, tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    fly_to_altitude(gcs, 8.0)
    h = ap.home_enu
    zone = (h[0] + 12.0, h[1] - 20.0, h[0] + 30.0, h[1] + 20.0)
    assert upload_fence(gcs, load_fence(tmp_path, ap.home_geodetic, zones=(zone,))) == mav.MAV_MISSION_ACCEPTED
    for _ in range(8):  # 3 m/s east for 8 s (re-sent within the 3 s velocity timeout)
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0,
                                                   0.0, 3.0, 0, 0, 0, 0, 0, 0)
        gcs.run(1.0)
    assert ap.mode == 4 and not ap.fence_breached()
    margin = ap.params["FENCE_MARGIN"]  # the agent sets it to search.keep_out_clearance_m (5 m by default)
    assert margin == 5.0
    assert 12.0 - margin - 1.5 < ap.sensors.position_m[0] - h[0] < 12.0 - margin + 1.0  # stopped FENCE_MARGIN short


def test_bad_fences_are_refused_naming_the_cause(sitl):
    from services.uav_agent.autopilot import MissionItem

    ap = sitl.autopilots[1]
    lat, lon = 473977420, 85455940
    two = [MissionItem(seq=i, frame=0, command=5002, param1=3, x=lat + i * 100, y=lon) for i in range(2)]
    assert ap.set_fence(two) == (4, "Fence: polygon at item 0 needs 3 vertices of the same kind")
    bow = [MissionItem(seq=i, frame=0, command=5001, param1=4, x=lat + dx, y=lon + dy)
           for i, (dx, dy) in enumerate([(0, 0), (300, 300), (300, 0), (0, 300)])]
    assert ap.set_fence(bow) == (4, "Fence: polygon at item 0 is not a simple polygon")
    r = ap.set_fence([MissionItem(seq=0, frame=0, command=5004, param1=0.0, x=lat, y=lon)])
    assert r == (4, "Fence: circle at item 0 needs a radius above 0 (param1)")
    assert ap.set_fence([MissionItem(seq=0, frame=0, command=16, x=lat, y=lon)])[1].startswith("Fence: item 0")
    assert ap.fence_items == []


def test_real_mavproxy_fence_load_round_trips_and_stops_a_guided_target_inside(tmp_path):
    """Real MAVProxy against the SITL paced at real time: fence load (QGC WPL 110 exclusion polygon),
    fence list, GUIDED, arm, takeoff, then 'guided' to a point inside the zone: refused, it stays."""
    from services.uav_agent.autopilot import Mode
    from services.uav_agent.mission_layer import IdlePlan
    from services.sitl import Sitl

    pub = free_udp_port()
    s = Sitl(scenario(), plans={1: IdlePlan()}, ports={1: (pub, free_udp_port())}, realtime_factor=1.0,
             bind_host="127.0.0.1")
    ap = s.autopilots[1]
    home = (s.sc.home.lat_deg, s.sc.home.lon_deg, s.sc.home.alt_m)
    path = tmp_path / "fence.txt"
    path.write_text(fence_wpl(home))
    from shared import geometry

    lat_in, lon_in, _ = geometry.enu_to_geodetic(30.0, 0.0, 0.0, *home)
    mp = MavProxy(pub, tmp_path)
    steps = [
        (lambda: mp.saw("Received ") and mp.saw("parameters"), f"fence load {path}"),
        (lambda: len(ap.fence_items) == 4, "fence list"),
        (lambda: mp.saw("Requesting 4 fence"), "mode GUIDED"),
        (lambda: ap.mode == Mode.GUIDED, "arm throttle"),
        (lambda: ap.armed, "takeoff 10"),
        (lambda: ap.sensors.position_m[2] - ap.home_enu[2] > 9.5, f"guided {lat_in:.7f} {lon_in:.7f} 10"),
    ]
    done = []

    def until(sitl: Sitl) -> bool:
        mp.collect()
        if steps and steps[0][0]():
            cmd = steps.pop(0)[1]
            done.append((round(sitl.sim_time_ns / 1e9, 2), cmd))
            mp.send(cmd)
        return not steps and mp.saw("Guided target outside the fence")

    try:
        with s:
            ok = s.run(until, max_sim_s=60)
            s.run(max_sim_s=3)
            moved = math.dist(ap.sensors.position_m[:2], ap.home_enu[:2])
    finally:
        mp.close()
    out = "\n".join(mp.collect())
    assert ok, f"steps done: {done}\nMAVProxy said:\n{out}"
    assert [it.command for it in ap.fence_items] == [5002] * 4 and all(it.param1 == 4 for it in ap.fence_items)
    exp = [(round(float(a.split("\t")[8]) * 1e7), round(float(a.split("\t")[9]) * 1e7))
           for a in fence_wpl(home).splitlines()[1:]]
    got = [(it.x, it.y) for it in ap.fence_items]
    assert all(abs(a - c) <= 1 and abs(b - d) <= 1 for (a, b), (c, d) in zip(got, exp))  # to 1e-7 degree
    assert len(got) == len(exp)
    assert moved < 1.0
    assert not Point(ap.sensors.position_m[:2]).within(box(*ZONE))


def test_a_position_and_velocity_target_across_a_fence_is_refused(sitl, tmp_path):
    """Tracking guidance sends position-and-velocity targets, flown straight: one whose way crosses an
    exclusion zone (a target that walked through a keep-out) is refused; one on the near side is flown."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    fly_to_altitude(gcs, 8.0)
    h = ap.home_enu
    assert upload_fence(gcs, load_fence(tmp_path, ap.home_geodetic,
                                        zones=((h[0] + 10.0, h[1] - 20.0, h[0] + 20.0, h[1] + 20.0),))) == 0
    ep = sitl.endpoints[1]
    mask = 0b110111000000  # position and velocity
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, h[1], h[0] + 30.0, -8.0,
                                               0, 1.0, 0, 0, 0, 0, 0, 0)
    gcs.run(0.5)
    assert ep.rejected.get("target_refused") == 1
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, h[1], h[0] + 3.0, -8.0,
                                               0, 0.5, 0, 0, 0, 0, 0, 0)
    gcs.run(0.5)
    assert ep.rejected.get("target_refused") == 1 and ap.mode == 4


def test_a_position_and_velocity_target_within_the_margin_is_refused(sitl, tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mav

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    fly_to_altitude(gcs, 8.0)
    h = ap.home_enu
    ap.params["FENCE_MARGIN"] = 5.0
    assert upload_fence(gcs, load_fence(tmp_path, ap.home_geodetic,
                                        zones=((h[0] + 10.0, h[1] - 20.0, h[0] + 20.0, h[1] + 20.0),))) == 0
    mask = 0b110111000000  # position and velocity
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, h[1], h[0] + 7.0, -8.0,
                                               0, 0.5, 0, 0, 0, 0, 0, 0)  # 3 m from the zone
    gcs.run(0.5)
    assert sitl.endpoints[1].rejected.get("target_refused") == 1


def test_a_target_walking_into_a_keep_out_is_followed_only_to_the_margin(sitl, tmp_path):
    """Tracking guidance as it flies a walking target: position-and-velocity targets that creep
    towards a keep-out at 1.4 m/s, re-sent every tick, also from inside the margin. The vehicle
    stops FENCE_MARGIN out and never goes nearer."""
    from pymavlink.dialects.v20 import ardupilotmega as mav
    from shapely.geometry import Point

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    fly_to_altitude(gcs, 8.0)
    h = ap.home_enu
    zone = (h[0] + 10.0, h[1] - 20.0, h[0] + 20.0, h[1] + 20.0)
    assert upload_fence(gcs, load_fence(tmp_path, ap.home_geodetic, zones=(zone,))) == 0
    margin = ap.params["FENCE_MARGIN"]
    x = h[0]
    closest = math.inf
    for _ in range(600):  # 12 s: the target walks from x = 0 to 16.8 m, into the zone
        x += 1.4 * 0.02
        gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111000000, h[1], x, -8.0,
                                                   0, 1.4, 0, 0, 0, 0, 0, 0)
        gcs.run(0.02)
        closest = min(closest, box(*zone).distance(Point(ap.sensors.position_m[:2])))
    assert not ap.fence_breached() and ap.mode == 4
    assert margin - 1.0 < closest <= margin, closest


def test_a_fence_far_away_changes_no_velocity_flight(sitl, tmp_path):
    """GUIDED velocity targets faster than the vehicle flies, then a stop: with an exclusion zone
    200 m away the flight is the same as without one (the target point keeps its 2 m leash on
    the vehicle; it once ran 190 m ahead whenever a polygon fence was loaded, and the vehicle flew
    on 88 m further after the stop)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from services.uav_agent.mission_layer import IdlePlan
    from services.sitl import Sitl

    def fly(s, fence: bool) -> tuple[float, float]:
        gcs = Gcs(s)
        ap = s.autopilots[1]
        fly_to_altitude(gcs, 8.0)
        h = ap.home_enu
        if fence:
            zone = (h[0] - 200.0, h[1] + 100.0, h[0] - 180.0, h[1] + 120.0)
            assert upload_fence(gcs, load_fence(tmp_path, ap.home_geodetic, zones=(zone,))) == 0
        for vx in [30.0] * 20 + [0.0] * 25:  # 30 m/s east for 20 s, then 0 (re-sent every second)
            gcs.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0,
                                                       0.0, vx, 0, 0, 0, 0, 0, 0)
            gcs.run(1.0)
        assert ap.mode == 4 and not ap.fence_breached()
        return ap.sensors.position_m[0] - h[0], ap.sensors.position_m[1] - h[1]

    fenced = fly(sitl, True)
    bare = Sitl(scenario(), plans={1: IdlePlan()}, ports={1: (free_udp_port(), free_udp_port())}, bind_host="127.0.0.1")
    with bare:
        free = fly(bare, False)
    assert fenced[0] > 100.0
    assert math.dist(fenced, free) < 1.0, (fenced, free)


def test_an_auto_leg_across_a_fence_is_flown_round_it(sitl, tmp_path):
    """A mission leg straight across an exclusion zone (as the transit of a re-planned remainder
    mission, from home to the first waypoint not flown, can be) is flown round it with OA_TYPE 2,
    OA_MARGIN_MAX away, and the mission goes on to its next item."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from services.uav_agent.autopilot import MissionItem
    from shared import geometry

    gcs = Gcs(sitl)
    ap = sitl.autopilots[1]
    fly_to_altitude(gcs, 10.0)
    h = ap.home_enu
    assert upload_fence(gcs, load_fence(tmp_path, ap.home_geodetic)) == mav.MAV_MISSION_ACCEPTED
    ap.params["OA_TYPE"] = 2.0
    margin = ap.params["OA_MARGIN_MAX"]

    def wp(seq, x, y):
        lat, lon, _ = geometry.enu_to_geodetic(x, y, 0.0, *ap.home_geodetic)
        return MissionItem(seq=seq, frame=3, command=16, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=10.0)

    assert ap.set_mission([MissionItem(seq=0, frame=0, command=16), wp(1, 60.0, 0.0), wp(2, 60.0, 20.0)])[0] == 0
    assert gcs.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3).result == 0
    track = []

    def there():
        track.append(tuple(ap.sensors.position_m[:2]))
        return math.dist(ap.sensors.position_m[:2], (h[0] + 60.0, h[1] + 20.0)) < 1.0

    gcs.until(there, 90)
    zone = box(h[0] + ZONE[0], h[1] + ZONE[1], h[0] + ZONE[2], h[1] + ZONE[3])
    flown = LineString(track)
    assert ap.mode == 3 and not ap.fence_breached()
    assert flown.intersection(zone).length == 0.0
    assert flown.distance(zone) > margin - 1.0, flown.distance(zone)
    assert flown.length < 1.3 * (math.hypot(60.0, 0.0) + 20.0)  # round the zone, not far out

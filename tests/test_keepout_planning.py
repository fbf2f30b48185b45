"""Keep-outs are no-fly zones for the planner (issue 28): on concave regions (U, L, E shapes) with
holes near borders and between sub-areas, the planned paths (transit from home included) never
enter a keep-out, keep their clearance, stay inside the region with ``stay_inside``, and still see
>= 99.5 % of the allowed area (the region less its keep-outs)."""

from __future__ import annotations

import itertools

import pytest
from shapely.geometry import LineString, Polygon, box

from shared.camera import Camera

CAM = Camera()
ALT, SPEED = 10.0, 8.0
CLEARANCE = 5.0

U = [(0, 0), (300, 0), (300, 240), (200, 240), (200, 80), (100, 80), (100, 240), (0, 240)]
L = [(0, 0), (300, 0), (300, 120), (120, 120), (120, 300), (0, 300)]
E = [(0, 0), (200, 0), (200, 60), (70, 60), (70, 100), (200, 100), (200, 160), (70, 160), (70, 200),
     (200, 200), (200, 260), (0, 260)]
SHAPES = {
    # the U: a 40 x 40 m hole in one arm
    "U_hole_in_arm": (U, [box(20, 150, 60, 190)], 5),
    # L: a hole 8 m from the outer border, and one in the corner between the arms
    "L_holes_near_border": (L, [box(8, 200, 48, 250), box(80, 40, 140, 90)], 4),
    # E: holes in the spine, across where sub-areas meet, and in an arm
    "E_holes_between_subareas": (E, [box(20, 110, 55, 150), box(25, 20, 60, 45), box(120, 212, 150, 245)], 5),
    # a square with a hole that touches nothing and one 10 m from two borders
    "square_two_holes": ([(0, 0), (240, 0), (240, 200), (0, 200)], [box(90, 70, 150, 130), box(10, 10, 40, 50)], 3),
}


def _plan(shape: str, stay_inside: bool):
    from services.gcs.decomposition import plan_mission
    from services.gcs.planning import CoveragePlanner
    from services.gcs.search import REGION_CLEARANCE_M
    from shared.nofly import NoFly

    outer, holes, n = SHAPES[shape]
    region = Polygon(outer, holes=[h.exterior.coords for h in holes])
    nofly = NoFly(holes, [Polygon(outer)] if stay_inside else [], CLEARANCE, REGION_CLEARANCE_M)
    # UAVs start inside the region's first corner (stay_inside needs that) or below it
    starts = [(4.0 + 5 * i, 4.0 if stay_inside else -10.0) for i in range(n)]
    tasks = plan_mission(region, starts, CAM, ALT, SPEED, CoveragePlanner(nofly=nofly))
    paths = [nofly.route(starts[t.uav_index], t.plan.waypoints[0]) + list(t.plan.waypoints[1:]) for t in tasks]
    return region, holes, nofly, tasks, paths


@pytest.mark.parametrize("stay_inside", [False, True], ids=["free", "stay_inside"])
@pytest.mark.parametrize("shape", list(SHAPES))
def test_plan_enters_no_keep_out_and_covers_the_allowed_area(shape, stay_inside):
    from services.world.coverage import evaluate_coverage, sample_path

    region, holes, nofly, tasks, paths = _plan(shape, stay_inside)
    for t, path in zip(tasks, paths):
        line = LineString(path)
        for h in holes:
            assert line.intersection(h).length == 0.0, f"UAV {t.uav_index + 1} enters a keep-out"
            # the clearance holds (a route's vertices sit at it; segments are checked at 90 %)
            assert line.distance(h) >= 0.9 * CLEARANCE - 1e-6, f"UAV {t.uav_index + 1}: {line.distance(h):.2f} m"
        if stay_inside:
            assert nofly.length_outside(path) == pytest.approx(0.0, abs=1e-6), f"UAV {t.uav_index + 1} leaves"
        assert t.plan.length_m >= t.plan.path_length_m - 1e-6 or "detour_m" in t.plan.extras
    samples = list(itertools.chain.from_iterable(sample_path(t.plan.waypoints, ALT, SPEED, CAM.fps) for t in tasks))
    cov = evaluate_coverage(region, samples, CAM, 0.5).total
    print(f"{shape} stay_inside={stay_inside}: coverage of the allowed area {cov:.5f}, "
          f"detour {sum(t.plan.extras.get('detour_m', 0.0) for t in tasks):.0f} m")
    assert cov >= 0.995


def test_unconstrained_plan_crosses_the_hole_the_constrained_one_does_not():
    """The reference the detour is measured against: without no-fly zones the issue's U plan flies
    through the hole; with them it does not, at a cost of some extra length."""
    from services.gcs.decomposition import plan_mission
    from services.gcs.planning import CoveragePlanner

    region, holes, nofly, tasks, paths = _plan("U_hole_in_arm", False)
    starts = [(4.0 + 5 * i, -10.0) for i in range(5)]
    free = plan_mission(region, starts, CAM, ALT, SPEED, CoveragePlanner())
    assert sum(LineString(t.plan.waypoints).intersection(holes[0]).length for t in free) > 10.0
    assert sum(nofly.length_inside(p) for p in paths) == 0.0
    extra = sum(t.plan.length_m for t in tasks) - sum(t.plan.length_m for t in free)
    assert 0.0 < extra < 0.1 * sum(t.plan.length_m for t in free)


def test_gap_crossings_and_turns_never_reach_into_a_keep_out_in_the_notch():
    """A keep-out filling a U's notch (outside the area being swept): the unconstrained lanes cross
    the notch and its keep-out; the constrained ones go round it and keep the lane count."""
    from services.gcs.planning import CoveragePlanner
    from shared.nofly import NoFly

    area = Polygon(U)
    hole = box(110, 90, 190, 235)
    p0 = CoveragePlanner(sweep_angle_rad=0.0).plan(area, (0.0, -10.0), CAM, ALT, SPEED)
    assert LineString(p0.waypoints).intersection(hole).length > 100.0
    p = CoveragePlanner(sweep_angle_rad=0.0, nofly=NoFly([hole], [], CLEARANCE)).plan(
        area, (0.0, -10.0), CAM, ALT, SPEED)
    assert LineString(p.waypoints).distance(hole) >= 0.9 * CLEARANCE - 1e-6
    assert p.lanes == p0.lanes and p.extras["detour_m"] > 0.0


def test_routes_go_round_keep_outs_and_fail_clearly_when_there_is_no_way():
    from shared.nofly import NoFly, NoFlyError

    nf = NoFly([box(40, 40, 80, 80)], [], 5.0)
    r = nf.route((0.0, 60.0), (120.0, 60.0))
    assert nf.length_inside(r) == 0.0 and LineString(r).distance(box(40, 40, 80, 80)) >= 4.5 - 1e-9
    assert len(r) == 4 and LineString(r).length == pytest.approx(2 * (35 ** 2 + 25 ** 2) ** 0.5 + 50, abs=1e-6)
    assert nf.route((0.0, 0.0), (120.0, 0.0)) == [(0.0, 0.0), (120.0, 0.0)]  # clear: straight
    # a wall across the whole inclusion zone: no way through, and the error says so
    walled = NoFly([box(50, -1, 60, 101)], [box(0, 0, 100, 100)], 5.0, 2.0)
    with pytest.raises(NoFlyError, match="no route"):
        walled.route((10.0, 50.0), (90.0, 50.0))
    with pytest.raises(NoFlyError, match="cover the whole inclusion zone"):
        NoFly([box(-1, -1, 101, 101)], [box(0, 0, 100, 100)], 5.0)


@pytest.mark.parametrize("search, match", [
    ({"keep_out_m": [[[0, 0], [120, 0], [120, 80], [0, 80]]]}, "not inside search.region_m|covers the whole"),
    ({"keep_out_m": [[[10, 10], [50, 50], [50, 10], [10, 50]]]}, r"keep_out_m\[0\] is not a simple polygon"),
    ({"keep_out_m": [[[-5, -15], [20, -15], [20, 5], [-5, 5]]], "region_m": [[-10, -20], [120, -20], [120, 80],
                                                                               [-10, 80]]},
     "UAV 1 starts at .* inside search.keep_out_m"),
    ({"stay_inside": True}, "search.stay_inside: UAV 1 starts at .* outside search.region_m"),
])
def test_bad_keep_outs_are_refused_naming_the_cause(search, match):
    from shared.scenario import ScenarioError, parse_scenario

    base = {"uavs": {"count": 2, "layout": {"kind": "line", "spacing_m": 6.0, "origin_m": [0.0, -10.0]}},
            "mission": {"kind": "search", "altitude_m": 10, "speed_m_s": 8},
            "search": {"region_m": [[0, 0], [120, 0], [120, 80], [0, 80]], **search}}
    with pytest.raises((ScenarioError, ValueError), match=match):
        parse_scenario(base)


def test_cooperation_flights_go_round_keep_outs():
    """The cooperative layer's approach (assist, handover, recovery: velocity towards a point) heads
    for the corners of the route round a keep-out instead of straight through it."""
    import math

    from services.uav_agent.coop import Cooperation, CoopConfig
    from shared.nofly import NoFly

    hole = box(40, -20, 60, 20)
    coop = Cooperation(1, CoopConfig(), (0.0, 0.0, 0.0), nofly=NoFly([hole], [], CLEARANCE))
    pos = [0.0, 0.0, 10.0]
    track = [tuple(pos[:2])]
    for _ in range(4000):  # 0.02 s steps, flown exactly as commanded
        v = coop._fly_to((100.0, 0.0, 10.0), tuple(pos), 0.0).velocity_m_s
        pos[0] += v[0] * 0.02
        pos[1] += v[1] * 0.02
        track.append(tuple(pos[:2]))
    assert math.dist(pos[:2], (100.0, 0.0)) < 0.5
    assert LineString(track).distance(hole) >= 0.9 * CLEARANCE - 1e-6
    # without the keep-outs it flies straight through
    v = Cooperation(1, CoopConfig(), (0.0, 0.0, 0.0))._fly_to((100.0, 0.0, 10.0), (0.0, 0.0, 10.0), 0.0).velocity_m_s
    assert v[1] == 0.0 and v[0] > 0.0


def test_energy_aware_return_counts_the_way_round_keep_outs():
    """The energy home is that of the route RTL flies round a keep-out, not the straight line."""
    from services.uav_agent.mission_layer import EnergyReturnPlan, IdlePlan, VehicleView
    from shared import geometry
    from shared.nofly import NoFly

    origin = (47.397742, 8.545594, 488.0)
    wall = box(40, -60, 60, 60)  # between the UAV and its home
    v = VehicleView()
    v.home = origin
    v.lat_deg, v.lon_deg, _ = geometry.enu_to_geodetic(100.0, 0.0, 0.0, *origin)
    v.alt_amsl_m, v.rel_alt_m, v.battery_power_w = origin[2] + 10.0, 10.0, 200.0
    straight = EnergyReturnPlan(IdlePlan(), 0.25, 36.6, 8.0).energy_home_j(v)
    nf = NoFly([wall], [], CLEARANCE)
    routed = EnergyReturnPlan(IdlePlan(), 0.25, 36.6, 8.0, nofly=nf, origin=origin).energy_home_j(v)
    assert straight[0] == pytest.approx(100.0, abs=0.05)
    assert routed[0] == pytest.approx(nf.route_length((100.0, 0.0), (0.0, 0.0)), abs=0.1) and routed[0] > 150.0
    assert routed[1] > straight[1]


def test_paper_planner_goes_round_keep_outs_too():
    """The paper's lawnmower (its bounding-box pattern) is routed round the holes as well."""
    from services.gcs.planning import PaperPlanner
    from shared.nofly import NoFly

    hole = box(20, 150, 60, 190)
    area = Polygon(U, holes=[hole.exterior.coords])
    free = PaperPlanner().plan(area, (0.0, -10.0), CAM, ALT, SPEED)
    assert LineString(free.waypoints).intersection(hole).length > 0.0
    p = PaperPlanner(nofly=NoFly([hole], [], CLEARANCE)).plan(area, (0.0, -10.0), CAM, ALT, SPEED)
    assert LineString(p.waypoints).distance(hole) >= 0.9 * CLEARANCE - 1e-6
    assert p.extras["detour_m"] == pytest.approx(p.path_length_m - free.path_length_m, abs=1e-6)


def test_route_corners_are_costed_as_the_autopilot_flies_them():
    from services.gcs.planning import corner_time_s

    path = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (20.0, 10.0)]
    # a right angle at a new corner: slowed to 0 and back at 2.5 m/s^2 from 8 m/s = 64 / 20 s
    assert corner_time_s(path, {(10.0, 0.0)}, 8.0, 2.5) == pytest.approx(3.2)
    assert corner_time_s(path, set(), 8.0, 2.5) == 0.0  # old corners are in the pattern's own estimate
    straight = [(0.0, 0.0), (5.0, 0.0), (10.0, 0.0)]
    assert corner_time_s(straight, {(5.0, 0.0)}, 8.0, 2.5) == 0.0

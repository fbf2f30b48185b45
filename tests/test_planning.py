import math
import time

import numpy as np
import pytest
from shapely.geometry import Polygon, box
from shapely.ops import unary_union

from shared.camera import Camera, CameraGeometryError, footprint_extent

CAM = Camera()
SUB = box(0, 0, 1000 / 3, 1000 / 3)
L_SHAPE = Polygon([(0, 0), (300, 0), (300, 120), (120, 120), (120, 300), (0, 300)])


def _coverage(area, plan, alt=10.0, speed=8.0):
    from services.world.coverage import evaluate_coverage, sample_path

    return evaluate_coverage(area, sample_path(plan.waypoints, alt, speed, CAM.fps), CAM, 0.5).total


def test_paper_equations_reproduce_reference():
    from services.gcs.planning import PaperPlanner

    p = PaperPlanner().plan(SUB, (0.0, 0.0), CAM, 10.0, 8.0)
    assert p.lanes == 11
    assert p.length_m == pytest.approx(4008.95, abs=0.1)
    assert p.time_s == pytest.approx(501.12, abs=0.05)
    assert p.extras["SL"] == pytest.approx(286.611, abs=1e-3)


def test_paper_pattern_coverage_about_reference():
    from services.gcs.planning import PaperPlanner

    p = PaperPlanner().plan(SUB, (0.0, 0.0), CAM, 10.0, 8.0)
    cov = _coverage(SUB, p)
    print(f"paper pattern coverage at 10 m: {cov:.4f}")
    assert cov == pytest.approx(0.988, abs=0.005)


@pytest.mark.parametrize("area, minimum", [(SUB, 0.995), (L_SHAPE, 0.99)])
def test_coverage_planner_covers(area, minimum):
    from services.gcs.planning import CoveragePlanner

    p = CoveragePlanner().plan(area, (0.0, 0.0), CAM, 10.0, 8.0)
    cov = _coverage(area, p)
    print(f"coverage planner: {cov:.5f}, {p.lanes} lanes, L={p.length_m:.0f} m, T={p.time_s:.0f} s")
    assert cov >= minimum
    assert p.max_outside_m <= 30.0
    assert p.time_s > p.length_m / 8.0  # turns slowed by the lateral acceleration bound


def test_coverage_planner_square_figures():
    from services.gcs.planning import CoveragePlanner

    p = CoveragePlanner().plan(SUB, None, CAM, 10.0, 8.0)
    assert p.lanes == 12 and p.spacing_m == pytest.approx(27.471, abs=1e-3)
    assert p.length_m == pytest.approx(4194.3, abs=1.0)  # reference "better_8pct_overlap"
    fast = CoveragePlanner(lateral_accel_m_s2=100.0).plan(SUB, None, CAM, 10.0, 8.0)
    assert fast.time_s < p.time_s


def test_sweep_along_long_side():
    from services.gcs.planning import CoveragePlanner

    rect = box(0, 0, 100, 600)
    p = CoveragePlanner().plan(rect, None, CAM, 10.0, 8.0)
    assert p.lanes == 4
    assert abs(math.sin(p.sweep_angle_rad)) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("region, n", [
    (box(0, 0, 1000, 1000), 9),
    (Polygon([(0, 0), (1000, 0), (1000, 400), (400, 400), (400, 1000), (0, 1000)]), 7),
    (box(0, 0, 1000, 1000), 8),
    (Polygon([(0, 0), (800, 0), (800, 800), (0, 800)], [[(300, 300), (500, 300), (500, 500), (300, 500)]]), 5),
])
def test_decomposition_balanced(region, n):
    from services.gcs.decomposition import decompose

    subs = decompose(region, n, CAM, 10.0)
    assert len(subs) == n
    areas = [s.area for s in subs]
    mean = sum(areas) / n
    assert all(abs(a - mean) <= 0.10 * mean for a in areas)
    assert all(s.geom_type == "Polygon" and s.is_valid for s in subs)
    assert sum(areas) == pytest.approx(region.area, rel=1e-6)


def test_paper_scenario_nine_grid_and_timing():
    from services.gcs.decomposition import plan_mission

    region = box(0, 0, 1000, 1000)
    starts = [(i * 5.0, -20.0) for i in range(9)]
    t0 = time.perf_counter()
    tasks = plan_mission(region, starts, CAM, 10.0, 8.0)
    dt = time.perf_counter() - t0
    print(f"planning 9 sub-areas of the 1000x1000 m scenario: {dt:.3f} s")
    assert {tuple(round(v) for v in t.subarea.bounds) for t in tasks} == {
        (round(i * 1000 / 3), round(j * 1000 / 3), round((i + 1) * 1000 / 3), round((j + 1) * 1000 / 3))
        for i in range(3) for j in range(3)}
    assert sorted({round(t.plan.time_s) for t in tasks}) == [round(tasks[0].plan.time_s)]


def test_assignment_minimises_transit():
    from services.gcs.decomposition import assign

    subs = [box(0, 0, 10, 10), box(100, 0, 110, 10)]
    assert assign([(120.0, 5.0), (-5.0, 5.0)], subs) == [1, 0]


def test_bad_inputs():
    from services.gcs.decomposition import decompose
    from services.gcs.planning import CoveragePlanner, PlanningError

    bowtie = Polygon([(0, 0), (10, 10), (10, 0), (0, 10)])
    with pytest.raises(PlanningError, match="self-intersecting"):
        decompose(bowtie, 2)
    with pytest.raises(PlanningError, match="self-intersecting"):
        CoveragePlanner().plan(bowtie, None, CAM, 10.0, 8.0)
    with pytest.raises(PlanningError, match="smaller than one camera footprint"):
        decompose(box(0, 0, 10, 10), 1, CAM, 10.0)
    with pytest.raises(PlanningError, match="holds only"):
        decompose(box(0, 0, 100, 100), 20, CAM, 10.0)
    with pytest.raises(PlanningError, match="1..200"):
        decompose(box(0, 0, 1000, 1000), 201)
    with pytest.raises(PlanningError, match="altitude_m"):
        CoveragePlanner().plan(SUB, None, CAM, 0.0, 8.0)
    with pytest.raises(PlanningError, match="overlap"):
        CoveragePlanner(overlap=1.5)


U_SHAPE = Polygon([(0, 0), (600, 0), (600, 600), (420, 600), (420, 200), (180, 200), (180, 600), (0, 600)])


def test_concave_region_seven_uavs_balanced_connected_and_covered():
    from services.gcs.decomposition import plan_mission
    from services.world.coverage import evaluate_coverage, sample_path

    starts = [(8.0 * (i % 3), 8.0 * (i // 3)) for i in range(7)]
    tasks = plan_mission(U_SHAPE, starts, CAM, 10.0, 8.0)
    subs = [t.subarea for t in tasks]
    assert len(subs) == 7 and len({id(s) for s in subs}) == 7
    assert all(s.geom_type == "Polygon" and s.is_valid for s in subs)  # one piece each: connected
    areas = [s.area for s in subs]
    mean = U_SHAPE.area / 7
    assert all(abs(a - mean) <= 0.10 * mean for a in areas)
    assert sum(areas) == pytest.approx(U_SHAPE.area, rel=1e-6)
    assert unary_union(subs).symmetric_difference(U_SHAPE).area <= 1e-6 * U_SHAPE.area  # a tiling
    samples = [s for t in tasks for s in sample_path(t.plan.waypoints, 10.0, 8.0, CAM.fps)]
    res = evaluate_coverage(U_SHAPE, samples, CAM, 0.5, subs)
    print(f"U-shape, 7 UAVs: coverage {res.total:.5f}, worst sub-area {min(res.per_subarea):.5f}")
    assert res.total >= 0.99


@pytest.mark.parametrize("region, n", [(U_SHAPE, 7), (L_SHAPE, 3),
                                       (Polygon([(0, 0), (700, 300), (500, 800), (-100, 600), (100, 300)]), 6)])
def test_closed_form_cuts_match_bisection_reference(region, n):
    from services.gcs.decomposition import decompose

    fast = decompose(region, n, CAM, 10.0)
    ref = decompose(region, n, CAM, 10.0, cut_method="bisect")
    for p in fast:
        assert min(p.symmetric_difference(q).area for q in ref) <= 1e-6 * region.area


def test_cut_frames_area_and_perimeter_match_shapely():
    from services.gcs.decomposition import _CutFrames, _edges, _strip_parts

    poly = Polygon([(0, 0), (800, 0), (800, 800), (0, 800)], [[(300, 300), (500, 300), (500, 500), (300, 500)]])
    angles = [0.0, 0.3, 1.2, math.pi / 2]
    frames = _CutFrames(_edges(poly), angles, (400.0, 400.0))
    cuts = frames.solve([0.25 * poly.area, 0.6 * poly.area])
    perims = frames.perimeters(cuts)
    for a, cut, per in zip(angles, cuts, perims):
        parts = _strip_parts(poly, a, (400.0, 400.0), cut, frames.pad)
        assert [p.area / poly.area for p in parts] == pytest.approx([0.25, 0.35, 0.40], abs=1e-9)
        assert [p.length for p in parts] == pytest.approx(list(per), rel=1e-9)


@pytest.mark.parametrize("n", [1, 2, 5, 8, 23])
def test_assignment_is_exact(n):
    from scipy.optimize import linear_sum_assignment
    from services.gcs.decomposition import _lsap

    rng = np.random.default_rng(n)
    cost = rng.uniform(0, 100, (n, n))
    cost[:, : n // 2] = np.round(cost[:, : n // 2])  # some ties
    got = _lsap(cost)
    assert sorted(got) == list(range(n))
    rows, cols = linear_sum_assignment(cost)
    assert cost[np.arange(n), got].sum() == pytest.approx(cost[rows, cols].sum(), abs=1e-9)


def test_bad_mission_inputs_fail_before_planning():
    from services.gcs.decomposition import decompose, plan_mission
    from services.gcs.planning import PlanningError

    starts = [(0.0, 0.0), (8.0, 0.0)]
    bowtie = Polygon([(0, 0), (10, 10), (10, 0), (0, 10)])
    with pytest.raises(PlanningError, match="self-intersecting"):
        plan_mission(bowtie, starts, CAM, 10.0, 8.0)
    with pytest.raises(PlanningError, match="smaller than one camera footprint"):
        plan_mission(box(0, 0, 10, 10), starts[:1], CAM, 10.0, 8.0)
    with pytest.raises(PlanningError, match="use at most 13"):
        plan_mission(box(0, 0, 100, 100), [(float(i), 0.0) for i in range(14)], CAM, 10.0, 8.0)
    with pytest.raises(PlanningError, match="cut_method"):
        decompose(SUB, 2, cut_method="exact")


@pytest.mark.parametrize("planner", ["coverage", "paper"])
def test_impossible_tilt_raises_camera_geometry_error(planner):
    from services.gcs.decomposition import plan_mission
    from services.gcs.planning import CoveragePlanner, PaperPlanner

    planner = {"coverage": CoveragePlanner, "paper": PaperPlanner}[planner]()
    tilt = math.radians(45)  # VFOV/2 ~ 49.4 deg: the far edge is beyond the horizon
    with pytest.raises(CameraGeometryError, match="gimbal_pitch_from_nadir_rad"):
        footprint_extent(CAM, 10.0, tilt)
    with pytest.raises(CameraGeometryError, match="gimbal_pitch_from_nadir_rad"):
        planner.plan(SUB, None, CAM, 10.0, 8.0, tilt)
    with pytest.raises(CameraGeometryError, match="gimbal_pitch_from_nadir_rad"):
        plan_mission(box(0, 0, 1000, 1000), [(0.0, 0.0)] * 2, CAM, 10.0, 8.0, planner, tilt)

"""The measured POD curve: the step function, its reach, the POD map over flown passes, lanes spaced
by it, and the scenario's checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from shared.pod import PodCurve
from shared.scenario import Scenario, load_scenario
from services.gcs.search import plan_search
from services.world.coverage import CoverageGrid
from services.world.search_eval import SearchEvaluation, pass_segments, pod_curve, search_geometry

CURVE = PodCurve((2.0, 4.0, 6.0), (1.0, 0.9, 0.5))


def test_the_curve_is_a_step_function_of_the_absolute_offset():
    got = CURVE.at([0.0, 1.9, -2.0, 2.01, 3.9, -5.0, 6.0, 6.01, 100.0, float("nan")])
    assert got.tolist() == [1.0, 1.0, 1.0, 0.9, 0.9, 0.5, 0.5, 0.0, 0.0, 0.0]
    assert CURVE.max_offset_m == 6.0
    assert CURVE.reach_m(0.95) == 2.0 and CURVE.reach_m(0.9) == 4.0 and CURVE.reach_m(0.1) == 6.0
    assert PodCurve((2.0,), (0.3,)).reach_m(0.95) == 0.0


@pytest.mark.parametrize("edges,pod,cause", [
    ((2.0, 1.0), (1.0, 1.0), "strictly increasing"),
    ((0.0, 1.0), (1.0, 1.0), "positive"),
    ((1.0, 2.0), (1.0, 1.2), r"\[0, 1\]"),
    ((1.0, 2.0), (1.0,), "as many"),
])
def test_a_bad_curve_is_refused_naming_the_cause(edges, pod, cause):
    with pytest.raises(ValueError, match=cause):
        PodCurve(edges, pod)


def test_distance_to_segments_matches_shapely():
    grid = CoverageGrid(Polygon([(0, 0), (40, 0), (40, 30), (0, 30)]), 0.5)
    a = np.array([[5.0, 5.0], [30.0, 5.0]])
    b = np.array([[30.0, 5.0], [30.0, 25.0]])
    d = grid.distance_to_segments(a, b, 6.0)
    gx, gy = np.meshgrid(grid.xc, grid.yc)
    ref = shapely.distance(shapely.LineString([(5, 5), (30, 5), (30, 25)]), shapely.points(gx, gy))
    near = ref <= 6.0 - 1e-6
    assert np.allclose(d[near], ref[near], atol=1e-4)
    assert np.all(np.isinf(d[ref > 6.0 + 1e-6]))


def _straight_run(sc: Scenario, y_m: float, seconds: float = 20.0, pitch: float | None = None):
    """One UAV flying east along y = y_m at the search altitude and speed, the rest parked far off."""
    plan = plan_search(sc)
    n = len(plan.tasks)
    t = np.arange(0, int(seconds / 0.02)) * 20_000_000
    pos = np.zeros((len(t), n, 3))
    pos[:, :, 0] = -500.0
    pos[:, 0, 0] = np.arange(len(t)) * 0.02 * sc.mission.speed_m_s
    pos[:, 0, 1] = y_m
    pos[:, 0, 2] = sc.mission.altitude_m
    gimbal = np.full((len(t), n), plan.gimbal_pitch_rad if pitch is None else pitch)
    return plan, t, pos, gimbal


def test_the_pod_map_follows_the_curve_across_a_flown_pass():
    sc = load_scenario("scenarios/search_small.yaml")
    plan, t, pos, gimbal = _straight_run(sc, 20.0)
    ev = SearchEvaluation(plan, 0.5, pod_curve=CURVE)
    ok = search_geometry(t, pos, gimbal, plan)
    assert ok[:, 0].all() and not ok[:, 1:].any()  # the parked UAVs are on the ground
    a, b = pass_segments(t, pos[:, 0, :2], ok[:, 0], (0, len(t) - 1))
    assert 1 <= len(a) <= 3  # a straight pass simplifies to a segment or so
    pod = ev.pod_map(t, pos, gimbal)
    g = ev.grid
    col = int(np.searchsorted(g.xc, 60.0))  # halfway along the pass
    for y, want in ((20.25, 1.0), (21.75, 1.0), (22.25, 0.9), (16.25, 0.9), (15.75, 0.5), (25.75, 0.5), (26.25, 0.0)):
        row = int(np.argmin(np.abs(g.yc - y)))
        assert pod[row, col] == pytest.approx(want), (y, pod[row, col])


def test_a_pass_off_the_search_geometry_counts_for_nothing():
    sc = load_scenario("scenarios/search_small.yaml")
    plan, t, pos, gimbal = _straight_run(sc, 20.0, pitch=0.0 if sc.camera.gimbal_pitch_deg > 5 else 1.0)
    ev = SearchEvaluation(plan, 0.5, pod_curve=CURVE)
    assert ev.pod_map(t, pos, gimbal).max() == 0.0
    plan, t, pos, gimbal = _straight_run(sc, 20.0)
    pos[:, 0, 2] += 5.0  # above the search altitude
    assert ev.pod_map(t, pos, gimbal).max() == 0.0


def test_two_uavs_are_independent_looks():
    sc = load_scenario("scenarios/search_small.yaml")
    plan, t, pos, gimbal = _straight_run(sc, 20.0)
    pos[:, 1] = pos[:, 0]
    pos[:, 1, 1] = 27.5  # a second pass 7.5 m away: 3.75 m from either at y = 23.75
    gimbal[:, 1] = gimbal[:, 0]
    pod = SearchEvaluation(plan, 0.5, pod_curve=CURVE).pod_map(t, pos, gimbal)
    g = SearchEvaluation(plan, 0.5).grid
    row, col = int(np.argmin(np.abs(g.yc - 23.75))), int(np.searchsorted(g.xc, 60.0))
    assert pod[row, col] == pytest.approx(1 - 0.1 * 0.1, abs=1e-6)


def test_lanes_spaced_by_the_pod_curve(tmp_path):
    base = load_scenario("scenarios/search_small.yaml")
    curve = [[2.0, 1.0], [4.0, 0.97], [6.0, 0.6]]
    d = base.model_dump()
    sc = Scenario.model_validate(dict(d, search=dict(d["search"], pod_curve=curve, lane_pod=0.95)))
    plan = plan_search(sc)
    spacing = [t.plan.spacing_m for t in plan.tasks if t.plan.lanes > 1]
    assert spacing and all(s <= 2 * 4.0 + 1e-9 for s in spacing), spacing
    assert max(spacing) > 2 * 4.0 * 0.8, spacing  # not much closer than it needs
    assert pod_curve(sc).reach_m(0.95) == 4.0


def test_the_scenario_names_a_bad_pod_setting():
    base = load_scenario("scenarios/search_small.yaml").model_dump()
    bad = dict(base, search=dict(base["search"], pod_curve=[[4.0, 1.0], [2.0, 1.0]]))
    with pytest.raises(ValueError, match="search.pod_curve"):
        Scenario.model_validate(bad)
    bad = dict(base, search=dict(base["search"], lane_pod=0.95))
    with pytest.raises(ValueError, match="search.lane_pod needs search.pod_curve"):
        Scenario.model_validate(bad)
    bad = dict(base, search=dict(base["search"], pod_curve=[[4.0, 0.5]], lane_pod=0.95))
    with pytest.raises(ValueError, match="first bin is already below"):
        Scenario.model_validate(bad)
    assert math.isfinite(PodCurve.from_pairs([[4.0, 0.5]]).max_offset_m)

"""The many-frames coverage path against the per-frame definition it replaces.

``tests/data/search_small_trajectory.npz`` is the world's record of a ``scenarios/search_small.yaml``
run (seed 3: two UAVs take off, sweep 120 x 80 m and stop, 46 s; float32). Both paths read the
same arrays, so they must mark the same cells: a cell can only differ where its centre lies on an
edge to within rounding (the two compute the crossing in a different order, ~1e-13 m), which these
trajectories never hit. The tolerance allows a few such cells, no more.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon, box

from shared.camera import Camera, CameraGeometryError, footprint_corners, footprint_corners_many

DATA = Path(__file__).with_name("data") / "search_small_trajectory.npz"
ROUNDING_CELLS = 3  # cells allowed to differ in a whole evaluation (centres on an edge to ~1e-13 m)


@pytest.fixture(scope="module")
def recorded():
    d = np.load(DATA)
    return (d["t_ns"].astype(np.int64), d["uav_pos"].astype(float), d["uav_quat"].astype(float),
            d["gimbal_pitch"].astype(float))


@pytest.fixture(scope="module")
def plan():
    from services.gcs.search import plan_search
    from shared.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "search_small.yaml")
    p = plan_search(sc)
    # A region larger than the flown one, with a keep-out, so that coverage ends inside it: the
    # boundary of what was seen is where a raster rule shows.
    region = Polygon(box(-40, -30, 170, 110).exterior.coords, holes=[[(40, 20), (65, 20), (65, 35), (40, 35)]])
    return sc, dataclasses.replace(p, region=region)


def _evaluations(sc, plan, t, pos, quat, gimbal):
    from services.world.search_eval import SearchEvaluation, detectable_footprint

    det = detectable_footprint(sc, plan.camera)  # one trace cache for both
    fast = SearchEvaluation(plan, 0.5, det)
    fast.run(t, pos, quat, gimbal)
    ref = SearchEvaluation(plan, 0.5, det)
    ref.run_reference(t, pos, quat, gimbal)
    return fast, ref


def _assert_same(fast, ref, t, pos):
    for a, b in ((fast.grid, ref.grid), (fast.detect_grid, ref.detect_grid)):
        diff = int((a.covered != b.covered).sum())
        assert diff <= ROUNDING_CELLS, (diff, int(b.covered.sum()))
        ra, rb = a.result(), b.result()
        assert ra.total == pytest.approx(rb.total, abs=ROUNDING_CELLS / rb.inside.sum())
        assert ra.per_subarea == pytest.approx(rb.per_subarea, abs=1e-4)
        assert (ra.samples, ra.rejected_samples) == (rb.samples, rb.rejected_samples)
    mf, mr = fast.metrics(t, pos), ref.metrics(t, pos)
    assert mf.keys() == mr.keys()
    assert mf["camera_frames"] == mr["camera_frames"] == pytest.approx(2 * 30 * t[-1] / 1e9, abs=3)


def test_fast_path_marks_the_cells_of_the_per_frame_definition(recorded, plan):
    sc, p = plan
    t, pos, quat, gimbal = recorded
    fast, ref = _evaluations(sc, p, t, pos, quat, gimbal)
    _assert_same(fast, ref, t, pos)
    res = fast.grid.result()
    assert 0.2 < res.total < 0.6  # partly seen: the comparison covers boundaries, not a full map
    assert 0.3 * res.total < fast.detect_grid.result().total < res.total


def test_fast_path_with_an_oblique_gimbal_that_moves(recorded, plan):
    """The same trajectory with the gimbal swinging between nadir and 40 degrees: trapezoid
    footprints, many detectable-footprint traces (one per 2 degrees), rings and bands."""
    sc, p = plan
    t, pos, quat, _ = recorded
    sl = slice(700, 1900)  # 24 s at the mission altitude (the traces are per altitude and pitch)
    t, pos, quat = t[sl] - t[sl][0], pos[sl], quat[sl]
    k = np.arange(len(t))[:, None] + np.array([0, 400])[None, :]
    gimbal = np.radians(20.0 + 20.0 * np.sin(k / 150.0))
    fast, ref = _evaluations(sc, p, t, pos, quat, gimbal)
    _assert_same(fast, ref, t, pos)


def test_fed_as_the_run_goes_equals_all_at_once(recorded, plan):
    from services.world.search_eval import SearchEvaluation, detectable_footprint

    sc, p = plan
    t, pos, quat, gimbal = recorded
    det = detectable_footprint(sc, p.camera)
    whole = SearchEvaluation(p, 0.5, det, snapshot_every_s=7.0)
    whole.run(t, pos, quat, gimbal)
    inc = SearchEvaluation(p, 0.5, det, snapshot_every_s=7.0)
    start = 0
    for end in (2, 3, 40, 41, 500, 777, 1500, 2000):  # windows of every size, one to hundreds of ticks
        start += inc.advance(t[start:end], pos[start:end], quat[start:end], gimbal[start:end])
    inc.advance(t[start:], pos[start:], quat[start:], gimbal[start:], final=True)
    assert np.array_equal(inc.grid.covered, whole.grid.covered)
    assert np.array_equal(inc.detect_grid.covered, whole.detect_grid.covered)
    assert inc.metrics(t, pos) == whole.metrics(t, pos)
    assert [s[0] for s in inc.snapshots] == [s[0] for s in whole.snapshots]
    assert len(whole.snapshots) == int(t[-1] / 7e9) + 1
    assert all(np.array_equal(a[1], b[1]) for a, b in zip(inc.snapshots, whole.snapshots))
    with pytest.raises(RuntimeError):
        inc.advance(t[-2:], pos[-2:], quat[-2:], gimbal[-2:])


def test_corners_of_many_poses_match_one_at_a_time():
    cam = Camera()
    rng = np.random.default_rng(4)
    n = 400
    pos = np.column_stack([rng.uniform(-50, 50, n), rng.uniform(-50, 50, n), rng.uniform(-2, 30, n)])
    yaw, pitch = rng.uniform(-4, 4, n), rng.uniform(-0.8, 0.9, n)
    corners, ok = footprint_corners_many(pos, yaw, pitch, cam)
    assert 0 < ok.sum() < n
    for i in range(n):
        try:
            c = footprint_corners(pos[i], yaw[i], pitch[i], cam)
        except CameraGeometryError:
            assert not ok[i] and np.isnan(corners[i]).all()
        else:
            assert ok[i]
            np.testing.assert_allclose(corners[i], c, rtol=1e-12, atol=1e-9)


def test_region_edges_with_holes_and_far_reaching_footprints():
    """Each detectable-footprint trace (outer boundaries and holes) rasterised alone, and camera
    frames whose footprints reach kilometres past the grid (the clipped path), cell for cell."""
    from services.world.coverage import CoverageGrid, DetectableFootprint

    cam = Camera()
    d = DetectableFootprint(cam, 30.0)
    region = box(-120, -120, 120, 120)
    for alt in (3.0, 10.0, 25.0):
        for pitch_deg in (0.0, 14.0, 30.0, 44.0):
            e, _ = d.local(alt, math.radians(pitch_deg))
            if not len(e):
                continue
            e = e + np.array([0.0123, -0.0457])  # off the cell centres
            a, b = CoverageGrid(region, 0.5), CoverageGrid(region, 0.5)
            a.add_edges(e)
            b.add_region_edges(e[:, 0], e[:, 1])
            assert np.array_equal(a.covered, b.covered), (alt, pitch_deg)
            assert a.covered.any()
    rng = np.random.default_rng(5)
    n = 40
    pos = np.column_stack([rng.uniform(-300, 300, n), rng.uniform(-300, 300, n), rng.uniform(5, 40, n)])
    yaw = rng.uniform(-4, 4, n)
    pitch = rng.uniform(0.6, 0.705, n)  # the far edge tens of metres to kilometres ahead (0.708: none)
    far = 0
    for i in range(n):  # one frame per grid: each one's edges are compared
        a, b = CoverageGrid(region, 0.5), CoverageGrid(region, 0.5)
        a.add_sample(pos[i], yaw[i], pitch[i], cam)
        b.add_frames(pos[i:i + 1], yaw[i:i + 1], pitch[i:i + 1], cam)
        assert int((a.covered != b.covered).sum()) <= ROUNDING_CELLS, i
        far += bool(np.abs(footprint_corners(pos[i], yaw[i], pitch[i], cam)).max() > 120 + 256)
    assert far >= 5  # past the window margin: the clipped path

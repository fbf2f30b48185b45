import pytest
from shapely.geometry import Polygon, box

from shared.camera import Camera, footprint_corners


def test_single_footprint_rasterises_to_its_area():
    from services.world.coverage import CoverageGrid

    cam = Camera()
    region = box(-50, -50, 50, 50)
    grid = CoverageGrid(region, 0.5)
    grid.add_polygon(footprint_corners((0, 0, 10), 0.3, 0.0, cam))
    res = grid.result()
    assert res.total * region.area == pytest.approx(31.148 * 23.361, rel=0.02)


def test_per_subarea_and_rejected_samples():
    from services.world.coverage import evaluate_coverage, sample_path

    cam = Camera()
    region = box(0, 0, 100, 40)
    subs = [box(0, 0, 50, 40), box(50, 0, 100, 40)]
    samples = list(sample_path([(15, 20), (35, 20)], 10.0, 8.0, 30.0))
    samples.append(((0, 0, 0.0), 0.0, 0.0))  # on the ground: rejected, counted
    res = evaluate_coverage(region, samples, cam, 0.5, subs)
    # footprint 23.4 m along x, 31.1 m across: x 3.3..46.7, y 4.4..35.6
    assert res.per_subarea[0] == pytest.approx(43.36 * 31.15 / 2000, abs=0.01)
    assert res.per_subarea[1] == 0.0
    assert res.rejected_samples == 1
    assert res.covered.shape == res.inside.shape == (80, 200)


def test_cell_size_bound():
    from services.world.coverage import CoverageGrid

    with pytest.raises(ValueError, match="cell_m"):
        CoverageGrid(box(0, 0, 1, 1), 1.0)


def test_detectable_footprint_is_a_ring_at_nadir_and_follows_the_pose():
    """Straight below, a standing figure is seen from above (a few pixels across): the part of the
    footprint where its box reaches 30 px is a ring, inside the footprint, moved with the UAV."""
    import math

    from shapely.geometry import box

    from shared.camera import Camera, cylinder_boxes_px, footprint_corners
    from services.world.coverage import CoverageGrid, DetectableFootprint

    cam = Camera()
    d = DetectableFootprint(cam, 30.0)
    _, area = d.local(10.0, 0.0)
    foot = Polygon(footprint_corners((0.0, 0.0, 10.0), 0.0, 0.0, cam)).area
    assert 0.3 * foot < area < 0.8 * foot, (area, foot)

    def cells(pos, yaw, pitch=0.0):
        g = CoverageGrid(box(-80, -80, 80, 80), 0.5)
        g.add_edges(d.edges_world(pos, yaw, pitch))
        return g

    g = cells((10.0, 20.0, 10.0), 0.0)
    assert abs(g.covered.sum() * 0.25 - area) < 0.05 * area

    def seen(g, x, y):
        return bool(g.covered[int((y - g.y0) / g.cell_m), int((x - g.x0) / g.cell_m)])

    assert not seen(g, 10.0, 20.0)  # straight below: not detectable
    assert seen(g, 16.0, 20.0)  # 6 m ahead: in the ring
    box_ahead = cylinder_boxes_px([(6.0, 0.0)], 1.75, 0.5, (0.0, 0.0, 10.0), 0.0, 0.0, cam)[0]
    assert max(box_ahead[2], box_ahead[3]) >= 30.0
    assert not seen(g, 40.0, 20.0)  # outside the footprint
    g90 = cells((10.0, 20.0, 10.0), math.pi / 2)  # turned left: "ahead" is now north
    assert seen(g90, 10.0, 26.0) and not seen(g90, 10.0, 20.0)
    # Beyond max_reach_m no box reaches 30 px, whatever the view (a steep gimbal sees far away).
    reach = d.max_reach_m()
    for pitch_deg in (0.0, 30.0, 55.0, 70.0):
        for ahead in (0.7 * reach, reach, reach + 5.0):
            for side in (0.0, 0.3 * reach):
                b = cylinder_boxes_px([(ahead, side)], 1.75, 0.5, (0.0, 0.0, 10.0), 0.0,
                                      math.radians(pitch_deg), cam)[0]
                in_image = b[0] >= 0 and b[1] >= 0 and b[0] + b[2] <= 640 and b[1] + b[3] <= 480
                assert not (in_image and max(b[2], b[3]) >= 30.0), (pitch_deg, ahead, side, b)
    # A smaller minimum size widens it; one no target reaches leaves nothing.
    assert DetectableFootprint(cam, 20.0).local(10.0, 0.0)[1] > area
    assert DetectableFootprint(cam, 500.0).local(10.0, 0.0)[1] == 0.0
    g0 = CoverageGrid(box(-80, -80, 80, 80), 0.5)
    g0.add_edges(DetectableFootprint(cam, 500.0).edges_world((0.0, 0.0, 10.0), 0.0, 0.0))
    assert not g0.covered.any()

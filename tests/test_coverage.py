import pytest
from shapely.geometry import box

from shared.camera import Camera, footprint_corners
from services.world.coverage import CoverageGrid, evaluate_coverage, sample_path


def test_single_footprint_rasterises_to_its_area():
    cam = Camera()
    region = box(-50, -50, 50, 50)
    grid = CoverageGrid(region, 0.5)
    grid.add_polygon(footprint_corners((0, 0, 10), 0.3, 0.0, cam))
    res = grid.result()
    assert res.total * region.area == pytest.approx(31.148 * 23.361, rel=0.02)


def test_per_subarea_and_rejected_samples():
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
    with pytest.raises(ValueError, match="cell_m"):
        CoverageGrid(box(0, 0, 1, 1), 1.0)

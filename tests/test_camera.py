import math

import pytest

from shared.camera import Camera, CameraGeometryError, ground_footprint, paper_aov, paper_gdx_gdy


def test_nadir_footprint_matches_reference():
    cam = Camera()
    fp = ground_footprint((5.0, -3.0, 10.0), 0.0, 0.0, cam)
    minx, miny, maxx, maxy = fp.bounds
    # yaw 0 looks East: image width (HFOV) across = along y
    assert maxy - miny == pytest.approx(31.148154493, abs=1e-6)
    assert maxx - minx == pytest.approx(23.361115870, abs=1e-6)
    assert fp.centroid.x == pytest.approx(5.0) and fp.centroid.y == pytest.approx(-3.0)
    assert fp.area == pytest.approx(31.148154493 * 23.361115870, rel=1e-9)


def test_tilted_footprint_is_larger_trapezoid():
    cam = Camera()
    flat = ground_footprint((0, 0, 10), math.pi / 2, 0.0, cam)
    tilt = ground_footprint((0, 0, 10), math.pi / 2, math.radians(20), cam)
    xs = [c for c in tilt.exterior.coords[:-1]]
    near_w = xs[1][0] - xs[0][0]
    far_w = xs[2][0] - xs[3][0]
    assert far_w > near_w * 1.2 and tilt.area > flat.area
    assert tilt.is_valid and len(xs) == 4


def test_impossible_tilt_names_parameters():
    cam = Camera()  # VFOV ~98.9 deg -> limit ~40.6 deg
    with pytest.raises(CameraGeometryError, match="gimbal_pitch_from_nadir_rad"):
        ground_footprint((0, 0, 10), 0.0, math.radians(45), cam)
    with pytest.raises(CameraGeometryError, match="position_enu z"):
        ground_footprint((0, 0, -1.0), 0.0, 0.0, cam)


def test_camera_from_sensor_and_paper_formulas():
    cam = Camera.from_sensor(6.264, 4.698, 2.53)
    assert math.degrees(cam.hfov_rad) == pytest.approx(102.1, abs=0.2)
    gdx, gdy = paper_gdx_gdy(10.0, 0.0, Camera().hfov_rad, Camera().vfov_rad)
    assert (gdx, gdy) == pytest.approx((31.148154493, 23.361115870))
    # the paper's literal numbers: 640x480 "mm" at f = 91.28 mm and 30 deg gimbal -> negative
    x, y = paper_aov(640, 480, 91.28)
    assert math.degrees(x) == pytest.approx(148.158, abs=0.01)
    assert paper_gdx_gdy(10.0, math.radians(30), x, y)[0] < 0
    with pytest.raises(ValueError, match="hfov_rad"):
        Camera(hfov_rad=4.0)


def test_image_geometry_matches_the_footprint():
    """Image corners project onto the footprint corners (rear-left = bottom-left ...) and back."""
    import numpy as np

    from shared.camera import footprint_corners, pixel_to_ground, project

    cam = Camera()
    corners_px = [[0, 480], [640, 480], [640, 0], [0, 0]]
    for yaw, pitch in [(0.3, 0.0), (1.2, 0.4), (-2.0, 0.7)]:
        pos = (10.0, 20.0, 12.0)
        c = footprint_corners(pos, yaw, pitch, cam)
        uv, depth = project(np.column_stack([c, np.zeros(4)]), pos, yaw, pitch, cam)
        assert np.allclose(uv, corners_px, atol=1e-6) and (depth > 0).all()
        assert np.allclose(pixel_to_ground(corners_px, pos, yaw, pitch, cam)[:, :2], c)
        centre = pixel_to_ground([[320, 240]], pos, yaw, pitch, cam)[0]
        assert np.isclose(np.hypot(centre[0] - pos[0], centre[1] - pos[1]), 12.0 * math.tan(pitch))
    # A pixel above the horizon has no ground point.
    assert np.isnan(pixel_to_ground([[320, 0]], (0, 0, 10), 0.0, 1.3, cam)).all()

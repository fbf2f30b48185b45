"""Onboard camera rendering (services.tracker.render), the render scene and the target motion models.

Rendering runs headless (MUJOCO_GL=egl, set before mujoco is imported). The
projection checks compare what MuJoCo draws (segmentation masks) with
shared.camera.project: box edges within 1 px (the masks are whole pixels),
silhouette centroids within 0.5 px.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
from typing import TYPE_CHECKING  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from shared.camera import project  # noqa: E402
from tests.helpers import quat_yaw, truth  # noqa: E402

if TYPE_CHECKING:  # annotations only; imported where used, not at collection
    from services.tracker.render import SceneRenderer
    from services.world.physics import Physics

W, H = 640, 480

SCENE = {
    "uavs": {"count": 2},
    "targets": [
        {"motion": "still", "start_m": [0.0, 0.0]},
        {"motion": "still", "kind": "vehicle", "start_m": [40.0, 40.0]},
    ],
    "scene": {
        "trees": [{"position_m": [-30.0, 0.0], "height_m": 8.0, "crown_radius_m": 2.5}],
        "buildings": [{"position_m": [30.0, -30.0], "size_m": [8.0, 6.0, 5.0], "yaw_rad": 0.4}],
        "ground_marks": 50,
    },
}


@pytest.fixture(scope="module")
def rend():
    from shared.scenario import parse_scenario
    from services.tracker.render import SceneRenderer

    r = SceneRenderer(parse_scenario(SCENE, "test"))
    yield r
    r.close()


def pose(r: SceneRenderer, cam1, yaw1=0.0, pitch1=0.0, cam2=(50.0, 50.0, 30.0), targets=()):
    r.set_state([cam1, cam2], [quat_yaw(yaw1), quat_yaw(0.0)], [pitch1, 0.0], targets)


def mask_box(mask: np.ndarray) -> tuple[float, float, float, float]:
    ys, xs = np.nonzero(mask)
    assert len(xs), "nothing of the object is drawn"
    return float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)


def corners(box):
    x, y, w, h = box
    return np.array([x, y, x + w, y + h])


# ----------------------------------------------------------------------------- images
def test_nadir_target_box_at_centre_and_drawn(rend):
    pose(rend, (0.0, 0.0, 10.0), targets=[truth()])
    img = rend.render(1)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    box = rend.gt_box(1, 1)
    assert box is not None
    x, y, w, h = box
    assert abs(x + w / 2 - W / 2) < 5 and abs(y + h / 2 - H / 2) < 5
    assert 4 < min(w, h) and 10 < max(w, h) < 40  # 0.6 x 0.25 m shoulders, 8 m below f = 205 px
    pose(rend, (0.0, 0.0, 10.0), targets=[truth(pos=(500.0, 500.0, 0.0))])
    empty = rend.render(1)
    assert empty[..., 1].std() > 4.0  # textured ground, not a flat colour
    ix = slice(int(x), int(math.ceil(x + w)))
    iy = slice(int(y), int(math.ceil(y + h)))
    inside = np.abs(img[iy, ix].astype(int) - empty[iy, ix]).sum(axis=2)
    assert (inside > 60).mean() > 0.3  # the figure covers much of its box
    outside = np.abs(img.astype(int) - empty).sum(axis=2)
    outside[iy, ix] = 0
    assert outside.max() == 0  # and nothing else changed
    # The shirt (red by default) shows: BGR, so red is the last channel.
    px = img[iy, ix].reshape(-1, 3).astype(int)
    assert ((px[:, 2] > 120) & (px[:, 2] > px[:, 1] + 50)).sum() >= 10


@pytest.mark.parametrize("cam,yaw,pitch", [
    ((0.0, 0.0, 10.0), 0.0, 0.0),
    ((3.0, -2.0, 10.0), 0.7, 0.0),
    ((5.0, 4.0, 15.0), -2.0, 0.4),
    ((-6.0, 1.0, 8.0), -0.2, 0.6),
    ((0.0, -9.0, 10.0), math.pi / 2, 0.8),
])
def test_target_projection_agrees_with_image(rend, cam, yaw, pitch):
    pose(rend, cam, yaw, pitch, targets=[truth(heading=0.3, speed=1.0, phase=0.2)])
    seg = rend.segmentation(1)
    drawn = np.array(mask_box(rend.target_mask(1, 1, seg)))
    assert np.abs(drawn - corners(rend.gt_box(1, 1))).max() < 1.0
    head = rend.model.geom("target1_head").id
    ys, xs = np.nonzero(seg == head)
    uv, depth = project(rend.data.geom_xpos[head], *rend.camera_pose(1), rend.camera)
    assert depth[0] > 0
    assert abs(xs.mean() + 0.5 - uv[0, 0]) < 0.5 and abs(ys.mean() + 0.5 - uv[0, 1]) < 0.5


def test_building_corners_project_where_drawn(rend):
    """A box's silhouette box is exactly the box of its projected corners."""
    pose(rend, (20.0, -20.0, 25.0), yaw1=-0.8, pitch1=0.3)
    gids = [rend.model.geom(name).id for name in ("building1", "building1_roof")]
    seg = rend.segmentation(1)
    drawn = np.array(mask_box(np.isin(seg, gids)))
    unit = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    world = np.vstack([
        rend.data.geom_xpos[g] + (unit * rend.model.geom_size[g]) @ rend.data.geom_xmat[g].reshape(3, 3).T
        for g in gids])
    assert abs(world[:, 2].min()) < 1e-9  # it stands on the ground
    uv, depth = project(world, *rend.camera_pose(1), rend.camera)
    assert (depth > 0).all()
    expect = np.array([*uv.min(axis=0), *uv.max(axis=0)])
    assert np.abs(drawn - expect).max() < 1.0


def test_sensor_camera_with_unequal_focal_lengths():
    from shared.scenario import parse_scenario
    from services.tracker.render import SceneRenderer

    sc = parse_scenario({**SCENE, "camera": {"sensor_width_mm": 6.17, "sensor_height_mm": 4.55,
                                             "focal_length_mm": 3.0}})
    with SceneRenderer(sc) as r:
        assert r.camera.vfov_rad != pytest.approx(r.camera.hfov_rad * 0.75, rel=1e-3)
        pose(r, (4.0, 3.0, 12.0), math.atan2(-3.0, -4.0), 0.3, targets=[truth(heading=1.0, speed=1.4, phase=0.6)])
        drawn = np.array(mask_box(r.target_mask(1, 1)))
        assert np.abs(drawn - corners(r.gt_box(1, 1))).max() < 1.0


def test_yaw_turns_the_image(rend):
    """Target 5 m east of a nadir camera: looking east it is above the centre (image up = look
    direction), looking north it is right of the centre (image right = east)."""
    tgt = [truth(pos=(5.0, 0.0, 0.0))]
    pose(rend, (0.0, 0.0, 10.0), yaw1=0.0, targets=tgt)
    x, y, w, h = rend.gt_box(1, 1)
    assert abs(x + w / 2 - W / 2) < 10 and y + h / 2 < H / 2 - 60
    ys, xs = np.nonzero(rend.target_mask(1, 1))
    assert ys.mean() < H / 2 - 60
    pose(rend, (0.0, 0.0, 10.0), yaw1=math.pi / 2, targets=tgt)
    x, y, w, h = rend.gt_box(1, 1)
    assert x + w / 2 > W / 2 + 60 and abs(y + h / 2 - H / 2) < 10
    ys, xs = np.nonzero(rend.target_mask(1, 1))
    assert xs.mean() > W / 2 + 60
    pose(rend, (0.0, 0.0, 10.0), yaw1=math.pi, targets=tgt)  # looking west: behind, below the centre
    assert rend.gt_box(1, 1)[1] > H / 2 + 60


def test_out_of_view_target_has_no_box(rend):
    pose(rend, (0.0, 0.0, 10.0), targets=[truth(pos=(200.0, 0.0, 0.0))])
    assert rend.gt_box(1, 1) is None
    assert rend.visible_fraction(1, 1) is None
    pose(rend, (0.0, 0.0, 10.0), pitch1=0.6, yaw1=math.pi, targets=[truth(pos=(30.0, 0.0, 0.0))])
    assert rend.gt_box(1, 1) is None  # behind the camera


def test_gait_phase_moves_the_limbs(rend):
    side = dict(cam1=(-6.0, 0.0, 2.0), yaw1=0.0, pitch1=math.radians(78))
    imgs, boxes = [], []
    for phase in (0.0, 0.25, 0.5):
        pose(rend, **side, targets=[truth(heading=math.pi / 2, speed=1.4, phase=phase)])
        imgs.append(rend.render(1))
        boxes.append(rend.gt_box(1, 1))
    assert np.abs(imgs[0].astype(int) - imgs[1]).sum(axis=2).astype(bool).sum() > 50
    assert boxes[1][3] < boxes[0][3] - 0.5 or boxes[1][2] > boxes[0][2] + 0.5  # legs apart: wider, lower
    # Standing still, the pose does not depend on the phase.
    pose(rend, **side, targets=[truth(heading=math.pi / 2, speed=0.0, phase=0.0)])
    a = rend.render(1)
    pose(rend, **side, targets=[truth(heading=math.pi / 2, speed=0.0, phase=0.3)])
    assert np.array_equal(a, rend.render(1))


def test_gait_pose_keeps_a_foot_on_the_ground():
    from shared.scene import gait_pose

    q0, sink0 = gait_pose(0.0, 0.0)
    assert all(v == 0.0 for v in q0.values()) and sink0 == 0.0
    for phase in np.linspace(0, 1, 9):
        q, sink = gait_pose(float(phase), 1.4)
        assert 0.0 <= sink < 0.1
        assert q["hip_l"] == pytest.approx(-q["hip_r"])
        assert q["shoulder_l"] == pytest.approx(-q["hip_l"] * 0.35 / 0.45)


def test_occlusion_and_own_vehicle(rend):
    # Under the tree's crown, seen from above: hidden; in the open: fully seen.
    pose(rend, (-30.0, 0.0, 20.0), targets=[truth(pos=(-30.0, 0.5, 0.0))])
    assert rend.gt_box(1, 1) is not None
    assert rend.visible_fraction(1, 1) < 0.05
    pose(rend, (0.0, 0.0, 10.0), targets=[truth()])
    assert rend.visible_fraction(1, 1) == pytest.approx(1.0)
    # UAV 1's camera never sees UAV 1; it sees UAV 2 flying 3 m below it.
    pose(rend, (0.0, 0.0, 10.0), cam2=(0.5, 0.5, 7.0), targets=[truth()])
    names = {rend.model.geom(int(g)).name for g in np.unique(rend.segmentation(1)) if g >= 0}
    assert not any(n.startswith("uav1_") for n in names)
    assert "uav2_hull" in names


def test_vehicle_target(rend):
    pose(rend, (40.0, 40.0, 15.0), targets=[truth(target_id=2, pos=(40.0, 40.0, 0.0), heading=0.0)])
    x, y, w, h = rend.gt_box(1, 2)
    drawn = np.array(mask_box(rend.target_mask(1, 2)))
    assert np.abs(drawn - corners((x, y, w, h))).max() < 1.0
    assert 2.0 < h / w < 2.8  # 4.5 x 1.8 m from above, its length (east) along the image's up


def test_bad_arguments_and_close():
    from shared.scenario import parse_scenario
    from services.tracker.render import SceneRenderer

    sc = parse_scenario({"uavs": {"count": 1}, "targets": [{"motion": "still"}]})
    r = SceneRenderer(sc, width=320, height=240)
    assert r.render(1).shape == (240, 320, 3)
    with pytest.raises(ValueError, match="uav_pos"):
        r.set_state(np.zeros((2, 3)), [[1, 0, 0, 0]], [0.0])
    with pytest.raises(ValueError, match="uav_quat"):
        r.set_state([[0, 0, 10]], [[0, 0, 0, 0]], [0.0])
    with pytest.raises(ValueError, match="target_id=3"):
        r.set_state([[0, 0, 10]], [[1, 0, 0, 0]], [0.0], [truth(target_id=3)])
    with pytest.raises(ValueError, match="uav_id=2"):
        r.render(2)
    r.close()
    r.close()
    with pytest.raises(RuntimeError, match="closed"):
        r.render(1)
    with pytest.raises(ValueError, match="width"):
        SceneRenderer(sc, width=4)


# ----------------------------------------------------------------------------- scene and model
def test_scene_is_seeded_and_keeps_clear():
    from shared.scenario import parse_scenario
    from shared.scene import ground_texture, scene_objects

    data = {**SCENE, "seed": 4, "scene": {"random_trees": 30, "random_buildings": 4, "clear_radius_m": 8.0,
                                          "area_m": [[-60, -60], [60, 60]]}}
    sc = parse_scenario(data)
    trees, buildings = scene_objects(sc)
    assert len(trees) == 30 and len(buildings) == 4
    assert scene_objects(parse_scenario(data)) == (trees, buildings)
    assert scene_objects(parse_scenario({**data, "seed": 5}))[0] != trees
    keep = [np.array(p) for p in sc.start_positions()] + [np.array(t.start_m) for t in sc.targets]
    for t in trees:
        assert min(np.linalg.norm(np.array(t.position_m) - k) for k in keep) >= 8.0
    assert np.array_equal(ground_texture(sc), ground_texture(parse_scenario(data)))
    with pytest.raises(ValueError, match="scene.random_buildings"):
        scene_objects(parse_scenario({"scene": {"random_buildings": 200, "area_m": [[0, 0], [20, 20]]}}))


def test_world_model_is_unchanged_by_the_scene():
    """The physics model has no scenery or joints for targets: mocap bodies only."""
    from shared.scenario import parse_scenario
    from shared.scene import build_mjcf

    import mujoco

    sc = parse_scenario({**SCENE, "scene": {"random_trees": 20}})
    m = mujoco.MjModel.from_xml_string(build_mjcf(sc))
    assert m.nmocap == 2 and m.njnt == sc.uavs.count
    plain = mujoco.MjModel.from_xml_string(build_mjcf(parse_scenario({**SCENE, "scene": {}})))
    assert m.ngeom == plain.ngeom


def test_same_scenario_same_image():
    from shared.scenario import parse_scenario
    from services.tracker.render import SceneRenderer

    sc = parse_scenario(SCENE)
    imgs = []
    for _ in range(2):
        with SceneRenderer(sc) as r:
            pose(r, (2.0, 1.0, 12.0), 0.4, 0.2, targets=[truth(speed=1.4, phase=0.3)])
            imgs.append(r.render(1))
    assert np.array_equal(*imgs)


# ----------------------------------------------------------------------------- scenario fields
@pytest.mark.parametrize("target,needle", [
    ({"motion": "stop_and_go", "walk_s": [-1.0, 3.0]}, "walk_s: min -1.0"),
    ({"motion": "stop_and_go", "stand_s": [-2.0, 3.0]}, "stand_s: min -2.0"),
    ({"motion": "stop_and_go", "stand_s": [5.0, 3.0]}, "stand_s: max 3.0 is below min 5.0"),
    ({"speed_range_m_s": [2.0, 1.0]}, "speed_range_m_s: max 1.0"),
    ({"motion": "waypoints"}, "waypoints_m"),
    ({"area_m": [[10, 0], [0, 10]]}, "area_m"),
    ({"kind": "bicycle"}, "targets.0.kind"),
    ({"shirt_rgb": [1.5, 0, 0]}, "targets.0.shirt_rgb"),
    ({"stride_m": 0.0}, "targets.0.stride_m"),
    ({"heading_noise": 1.0}, "targets.0.heading_noise: unknown key"),
])
def test_target_fields_validate(target, needle):
    from shared.scenario import ScenarioError, parse_scenario

    with pytest.raises(ScenarioError, match="targets.0") as exc:
        parse_scenario({"targets": [target]})
    assert needle in str(exc.value)


@pytest.mark.parametrize("scene,needle", [
    ({"trees": [{"position_m": [0, 0], "height_m": 3.0, "crown_radius_m": 2.0}]}, "scene.trees.0"),
    ({"buildings": [{"position_m": [0, 0], "size_m": [4, -1, 3]}]}, "size_m"),
    ({"random_trees": -1}, "scene.random_trees"),
    ({"tree_height_m": [10, 5]}, "tree_height_m: max 5.0"),
    ({"ground": "sand"}, "scene.ground"),
    ({"area_m": [[0, 0], [0, 10]]}, "area_m"),
])
def test_scene_fields_validate(scene, needle):
    from shared.scenario import ScenarioError, parse_scenario

    with pytest.raises(ScenarioError, match="scene") as exc:
        parse_scenario({"scene": scene})
    assert needle in str(exc.value)


def test_defaults_are_backward_compatible():
    from shared.messages import TargetTruth
    from shared.scenario import parse_scenario

    sc = parse_scenario({"targets": [{"motion": "random_waypoints", "start_m": [1, 2]}]})
    t = sc.targets[0]
    assert t.kind.value == "pedestrian" and t.speed_range_m_s is None and t.waypoints_m == ()
    assert sc.scene.trees == () and sc.scene.random_trees == 0
    assert TargetTruth(target_id=1, tick=0, sim_time_ns=0, position_m=(0, 0, 0), velocity_m_s=(0, 0, 0),
                       heading_rad=0.0).gait_phase == 0.0


# ----------------------------------------------------------------------------- motion models
def run_targets(targets, ticks, seed=0) -> tuple[Physics, np.ndarray, np.ndarray]:
    from shared.scenario import parse_scenario
    from services.world.physics import Physics

    sc = parse_scenario({"seed": seed, "uavs": {"count": 1}, "targets": targets,
                         "wind": {"gust_std_m_s": 0.0}})
    ph = Physics(sc)
    pos, vel = [], []
    for _ in range(ticks):
        ph._update_targets(ph.period_s)  # targets only: the UAV physics plays no part
        pos.append(ph.target_pos.copy())
        vel.append(ph.target_vel.copy())
    return ph, np.array(pos), np.array(vel)


def test_waypoint_walk_visits_in_order_and_stops():
    wps = [[10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]
    ph, pos, vel = run_targets([{"motion": "waypoints", "start_m": [0, 0], "waypoints_m": wps, "loop": False,
                                 "speed_m_s": 2.0}], 1500)
    p = pos[:, 0, :2]
    hit = [int(np.argmin(np.linalg.norm(p - w, axis=1))) for w in wps]
    assert hit == sorted(hit)
    assert np.allclose(p[-1], wps[-1]) and np.allclose(vel[-1], 0.0)
    speed = np.linalg.norm(vel[:, 0], axis=1)
    assert speed.max() == pytest.approx(2.0)
    walked = ph.target_walked_m[0]
    assert 28.5 < walked <= 30.0  # corners cut within 0.5 m of each waypoint
    truth_msg = ph.target_truth(0, 0, 0)
    assert truth_msg.gait_phase == pytest.approx(walked / 1.4 % 1.0)


def test_start_s_holds_the_target_then_it_moves():
    # 20 ms ticks: it stands for the first 50 (1 s), then walks east at 5 m/s.
    _, pos, vel = run_targets([{"motion": "waypoints", "start_m": [0, 0], "waypoints_m": [[100.0, 0.0]],
                                "speed_m_s": 5.0, "loop": False, "start_s": 1.0}], 100)
    p = pos[:, 0, :2]
    assert np.allclose(p[:50], 0.0) and np.allclose(vel[:50], 0.0)
    assert p[-1, 0] == pytest.approx(5.0 * 50 * 0.02, abs=0.11) and vel[-1, 0, 0] == pytest.approx(5.0)


def test_random_turns_stay_in_area_and_turn():
    area = [[-10.0, -10.0], [10.0, 10.0]]
    _, pos, vel = run_targets([{"motion": "random_turns", "start_m": [0, 0], "area_m": area, "speed_m_s": 3.0,
                                "heading_noise_rad_per_sqrt_s": 1.0}], 3000)
    p = pos[:, 0]
    assert (p[:, :2] >= -10.1).all() and (p[:, :2] <= 10.1).all()
    assert np.linalg.norm(vel[:, 0], axis=1) == pytest.approx(3.0)
    heading = np.unwrap(np.arctan2(vel[:, 0, 1], vel[:, 0, 0]))
    assert np.ptp(heading) > 2.0


def test_stop_and_go_durations_and_speed_range():
    _, pos, vel = run_targets([{"motion": "stop_and_go", "start_m": [0, 0], "walk_s": [2.0, 4.0],
                                "stand_s": [1.0, 3.0], "speed_range_m_s": [0.5, 1.0]}], 5000)
    speed = np.linalg.norm(vel[:, 0], axis=1)
    moving = speed > 1e-6
    assert speed[moving].min() >= 0.5 - 1e-9 and speed.max() <= 1.0 + 1e-9
    edges = np.flatnonzero(np.diff(moving.astype(int)))
    runs = np.diff(edges) * 0.02  # durations of the inner walk / stand phases [s]
    starts_moving = moving[edges[:-1] + 1]
    walks, stands = runs[starts_moving], runs[~starts_moving]
    assert len(walks) >= 5 and len(stands) >= 5
    assert walks.min() >= 2.0 - 0.03 and walks.max() <= 4.0 + 0.03
    assert stands.min() >= 1.0 - 0.03 and stands.max() <= 3.0 + 0.03
    assert np.unique(np.round(speed[moving], 6)).size > 1  # speeds drawn per walk


def test_motion_is_seeded_and_targets_independent():
    turns = {"motion": "random_turns", "start_m": [0, 0]}
    _, a, _ = run_targets([turns], 300, seed=1)
    _, b, _ = run_targets([turns], 300, seed=1)
    _, c, _ = run_targets([turns], 300, seed=2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    _, d, _ = run_targets([turns, {"motion": "stop_and_go"}], 300, seed=1)
    assert np.array_equal(a[:, 0], d[:, 0])  # adding a target leaves the first one's path alone

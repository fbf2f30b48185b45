"""The shipped target cascades (services/tracker/data/) on fresh renders.

The frames come from a scene the cascades were not trained on (scenario seed 7;
training scenes are seeds 1000-1019 and 3000-3019, the held-out set 2000-2009):
the default pedestrian at 10 m under a nadir camera and under the oblique
tracking gimbal, and target-free views of trees and buildings. The detector is
the tracker's pair (tracking.cascade below 15 degrees of gimbal pitch,
tracking.cascade_oblique from there on) with tracking.min_neighbors 2. A frame
counts as detected when one detection overlaps the true box at IoU >= 0.3
(services.tracker.metrics.match_detections). Rendering runs headless
(MUJOCO_GL=egl, set before mujoco is imported).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tests.helpers import quat_yaw, truth  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "services/tracker/data"
XML = DATA / "target_cascade.xml"
XML_OBLIQUE = DATA / "target_cascade_oblique.xml"
PARK = (500.0, 500.0)

SCENE = {
    "seed": 7,
    "uavs": {"count": 1, "layout": {"origin_m": [-300.0, -300.0]}},
    "targets": [{"motion": "still", "start_m": list(PARK)}],
    "scene": {
        "trees": [{"position_m": [6.0, 5.0], "height_m": 9.0, "crown_radius_m": 2.5},
                  {"position_m": [-7.0, -4.0], "height_m": 7.0, "crown_radius_m": 2.0},
                  {"position_m": [30.0, 8.0], "height_m": 11.0, "crown_radius_m": 3.0},
                  {"position_m": [14.0, -9.0], "height_m": 8.0, "crown_radius_m": 2.2}],
        "buildings": [{"position_m": [-14.0, 8.0], "size_m": [8.0, 6.0, 5.0], "yaw_rad": 0.4},
                      {"position_m": [22.0, -20.0], "size_m": [10.0, 7.0, 7.0], "yaw_rad": -0.2}],
        "random_trees": 12, "random_buildings": 2, "area_m": [[-60.0, -60.0], [60.0, 60.0]],
        "clear_radius_m": 0.0, "ground_marks": 400,
    },
}

# (UAV x, y, z [m], yaw [rad], gimbal pitch [deg], target x, y [m], target heading [rad], gait phase)
NADIR = [
    ((0.0, 0.0, 10.0), 0.0, 0.0, (1.0, 0.5), 0.3, 0.1),
    ((0.0, 0.0, 10.0), 0.7, 0.0, (-2.5, 1.5), 2.0, 0.4),
    ((2.0, -3.0, 10.0), -1.2, 0.0, (4.0, -1.0), -0.8, 0.7),
    ((2.0, -3.0, 10.0), 2.5, 0.0, (0.5, -5.5), 1.2, 0.25),
]


def _ahead(uav, yaw, fwd, right):
    """Ground point ``fwd`` m ahead of the UAV along ``yaw`` and ``right`` m to its right."""
    return (uav[0] + fwd * math.cos(yaw) + right * math.sin(yaw), uav[1] + fwd * math.sin(yaw) - right * math.cos(yaw))


# The tracking view: gimbal 25-50 deg, the target 4-9 m ahead (the standoff geometry).
_OBL = [((0.0, 0.0, 10.0), -1.57, 35.0, 6.0, 0.5, 2.8, 0.15), ((0.0, -4.0, 10.0), 1.57, 45.0, 7.5, -0.5, -1.0, 0.6),
        ((-5.0, -5.0, 10.0), 0.8, 30.0, 5.0, 0.3, 0.5, 0.35), ((-20.0, 15.0, 10.0), -2.0, 45.0, 8.0, 0.4, 1.6, 0.8),
        ((-12.0, 3.0, 10.0), -0.4, 28.0, 4.5, -0.8, 0.9, 0.05), ((8.0, -8.0, 10.0), 2.2, 40.0, 6.5, 1.0, -2.5, 0.5),
        ((0.0, 12.0, 10.0), -1.9, 33.0, 5.5, 0.0, 0.2, 0.9), ((-3.0, -14.0, 10.0), 1.1, 38.0, 7.0, -1.2, 2.2, 0.7)]
OBLIQUE = [(pos, yaw, pitch, _ahead(pos, yaw, fwd, right), heading, phase)
           for pos, yaw, pitch, fwd, right, heading, phase in _OBL]
WITH_TARGET = NADIR + OBLIQUE
TARGET_FREE = [
    ((0.0, 0.0, 10.0), 0.0, 0.0), ((5.0, 0.0, 10.0), 1.0, 0.0), ((-8.0, 4.0, 10.0), -2.0, 0.0),
    ((12.0, -5.0, 10.0), 0.5, 0.0), ((0.0, 0.0, 10.0), 0.3, 40.0), ((-2.0, 10.0, 10.0), -1.5, 45.0),
    ((10.0, 0.0, 10.0), 2.9, 30.0), ((0.0, -10.0, 10.0), 1.2, 55.0),
]


@pytest.fixture(scope="module")
def rendered():
    """(detector, [(image, ctx, true box or None)] for every frame above, visible fraction of the
    target in each OBLIQUE frame)."""
    from shared.scenario import parse_scenario
    from services.tracker.detector import CascadeDetector, FrameContext, ViewSwitchingDetector
    from services.tracker.render import SceneRenderer

    det = ViewSwitchingDetector(CascadeDetector(XML, min_neighbors=2), CascadeDetector(XML_OBLIQUE, min_neighbors=2),
                                math.radians(15.0))
    sc = parse_scenario(SCENE, "cascade test")
    frames, vis = [], []
    with SceneRenderer(sc) as r:
        for k, (pos, yaw, pitch, txy, heading, phase) in enumerate(WITH_TARGET):
            r.set_state([pos], [quat_yaw(yaw)], [math.radians(pitch)],
                        [truth(pos=(txy[0], txy[1], 0.0), heading=heading, speed=1.3, phase=phase)])
            frames.append((r.render(1).copy(), FrameContext(0, pos, yaw, math.radians(pitch), r.camera),
                           r.gt_box(1, 1)))
            if k >= len(NADIR):
                vis.append(r.visible_fraction(1, 1) or 0.0)
        for pos, yaw, pitch in TARGET_FREE:
            r.set_state([pos], [quat_yaw(yaw)], [math.radians(pitch)], [truth(pos=(PARK[0], PARK[1], 0.0))])
            frames.append((r.render(1).copy(), FrameContext(0, pos, yaw, math.radians(pitch), r.camera), None))
    return det, frames, vis


def test_shipped_cascades_load():
    from services.tracker.detector import CascadeDetector, FrameContext

    det = CascadeDetector(XML)
    assert det.window_size_px == (16, 16)
    ctx = FrameContext(0, (0.0, 0.0, 10.0), 0.0, 0.0)
    lo, hi = det.size_bounds(ctx)
    assert lo[0] >= 16 and hi[0] <= 160  # the known altitude bounds the scan
    assert CascadeDetector(XML_OBLIQUE).window_size_px == (12, 24)  # upright figures of the tracking view


def _hits(det, frames, poses, window: bool):
    from services.tracker.detector import SearchWindow
    from services.tracker.metrics import match_detections

    hits = []
    for (img, ctx, gt), _pose in zip(frames, poses):
        win = None
        if window:  # the tracker's search window around a prediction 1 m off the truth
            win = SearchWindow.around(gt, ctx, margin_px=20.0)
        hits.append(match_detections([d.box_px for d in det.detect(img, ctx, win)], gt)[0])
    return hits


def test_oblique_cascade_finds_the_target_in_the_tracking_view(rendered):
    det, frames, rendered_visible = rendered
    obl = frames[len(NADIR):len(WITH_TARGET)]
    assert all(gt is not None for _, _, gt in obl)  # every target is inside its image
    assert all(v >= 0.9 for v in rendered_visible), rendered_visible  # the poses leave it unoccluded
    full = _hits(det, obl, OBLIQUE, window=False)
    tracked = _hits(det, obl, OBLIQUE, window=True)
    # Held-out figures for this cascade (evaluate.py, track10, 150 frames): recall 0.72 in the search
    # window. Eight frames here: a regression guard at half of them (the tracker needs a fraction of
    # its 30 frames/s, tests/test_tracking_run.py checks the tracking that results).
    assert sum(tracked) >= 4, f"found in {sum(tracked)} of {len(tracked)} tracking-window frames: {tracked}"
    assert sum(full) >= 3, f"found in {sum(full)} of {len(full)} whole frames: {full}"


def test_cascades_few_false_positives_without_target(rendered):
    det, frames, rendered_visible = rendered
    free = frames[len(WITH_TARGET):]
    fps = [len(det.detect(img, ctx)) for img, ctx, gt in free]
    assert len(fps) == len(TARGET_FREE)
    assert sum(fps) / len(fps) <= 0.5, f"false positives per target-free frame: {fps}"


def test_nadir_cascade_false_positives_stay_rare(rendered):
    # The nadir cascade finds few targets yet (docs/detection.md) but must not flood the tracker.
    from services.tracker.metrics import match_detections

    det, frames, rendered_visible = rendered
    nadir = frames[:len(NADIR)] + [f for f, p in zip(frames[len(WITH_TARGET):], TARGET_FREE) if p[2] == 0.0]
    fps = [match_detections([d.box_px for d in det.detect(img, ctx)], gt)[1] for img, ctx, gt in nadir]
    assert sum(fps) <= len(nadir), fps


def _feet_range_m(d, ctx):
    from shared.camera import pixel_to_ground

    x, y, w, h = d.box_px
    g = pixel_to_ground(np.array([(x + w / 2.0, y + h)]), ctx.position_enu, ctx.yaw_rad, ctx.gimbal_pitch_rad,
                        ctx.camera, 0.0)[0]
    return float(np.hypot(g[0] - ctx.position_enu[0], g[1] - ctx.position_enu[1]))


def test_whole_frame_scan_keeps_only_detections_within_the_search_range(rendered):
    # tracking.search_range_m: the oblique targets stand 4.5-8 m ahead. Within 12 m they are found
    # as before; a 3 m range drops them, and nothing a scan keeps stands beyond its range.
    from services.tracker.detector import CascadeDetector
    from services.tracker.metrics import match_detections

    _, frames, _ = rendered
    obl = frames[len(NADIR):len(WITH_TARGET)]
    near = CascadeDetector(XML_OBLIQUE, min_neighbors=2, search_range_m=12.0)
    short = CascadeDetector(XML_OBLIQUE, min_neighbors=2, search_range_m=3.0)
    found = [match_detections([d.box_px for d in near.detect(img, ctx)], gt)[0] for img, ctx, gt in obl]
    assert sum(found) >= 3, found
    assert not any(match_detections([d.box_px for d in short.detect(img, ctx)], gt)[0] for img, ctx, gt in obl)
    for det, limit in ((near, 12.0), (short, 3.0)):
        for img, ctx, _ in frames[len(NADIR):]:
            assert all(_feet_range_m(d, ctx) <= limit + 1e-6 for d in det.detect(img, ctx)), limit


def _feet_ahead_m(d, ctx):
    from shared.camera import pixel_to_ground

    x, y, w, h = d.box_px
    g = pixel_to_ground(np.array([(x + w / 2.0, y + h)]), ctx.position_enu, ctx.yaw_rad, ctx.gimbal_pitch_rad,
                        ctx.camera, 0.0)[0]
    return float((g[0] - ctx.position_enu[0]) * math.cos(ctx.yaw_rad)
                 + (g[1] - ctx.position_enu[1]) * math.sin(ctx.yaw_rad))


def test_a_band_scan_looks_at_fewer_rows_and_keeps_only_the_band(rendered):
    # tracking.search_ahead_min_m: the oblique targets stand 4.5-8 m ahead. A band from 3 m ahead
    # out to 12 m scans fewer rows than the 12 m range alone and finds the same targets; a band
    # from 8.5 m finds none of them; nothing a band keeps stands outside it.
    from services.tracker.detector import CascadeDetector
    from services.tracker.metrics import match_detections

    _, frames, _ = rendered
    obl = frames[len(NADIR):len(WITH_TARGET)]
    rng = CascadeDetector(XML_OBLIQUE, min_neighbors=2, search_range_m=12.0)
    band = CascadeDetector(XML_OBLIQUE, min_neighbors=2, search_range_m=12.0, search_ahead_min_m=3.0)
    far = CascadeDetector(XML_OBLIQUE, min_neighbors=2, search_range_m=12.0, search_ahead_min_m=8.5)
    for _, ctx, _ in obl:
        (_, _, _, h), _ = rng.scan_region(ctx)
        (_, b0, _, bh), _ = band.scan_region(ctx)
        nearest = band.extent.box_px(_ahead(ctx.position_enu, ctx.yaw_rad, 3.0, 0.0), ctx)
        farthest = band.extent.box_px(_ahead(ctx.position_enu, ctx.yaw_rad, 12.0, 0.0), ctx)
        assert b0 <= farthest[1] and nearest[1] + nearest[3] <= b0 + bh <= 480, (b0, bh, nearest, farthest)
        assert bh < 0.8 * h, (ctx.gimbal_pitch_rad, h, bh)
    hit = lambda det: [match_detections([d.box_px for d in det.detect(img, ctx)], gt)[0]  # noqa: E731
                       for img, ctx, gt in obl]
    found, in_band = hit(rng), hit(band)
    assert sum(found) >= 3 and sum(in_band) >= sum(found) - 1, (found, in_band)
    assert not any(hit(far)), hit(far)
    for det, near in ((band, 3.0), (far, 8.5)):
        for img, ctx, _ in frames[len(NADIR):]:
            for d in det.detect(img, ctx):
                assert _feet_ahead_m(d, ctx) >= near - 1e-6 and _feet_range_m(d, ctx) <= 12.0 + 1e-6, near


def test_a_band_needs_a_range_beyond_it():
    from services.tracker.detector import CascadeDetector

    with pytest.raises(ValueError, match="search_ahead_min_m needs search_range_m"):
        CascadeDetector(XML_OBLIQUE, search_ahead_min_m=3.0)
    with pytest.raises(ValueError, match=r"search_ahead_min_m=12.0 must be in \[0, search_range_m=12.0\)"):
        CascadeDetector(XML_OBLIQUE, search_range_m=12.0, search_ahead_min_m=12.0)


def test_search_min_neighbors_applies_to_whole_frame_scans_only(rendered):
    # tracking.search_min_neighbors: a whole-frame scan keeps weaker groups (more true and more
    # false detections, for a verifier to sort out); a scan of a track's search window keeps
    # tracking.min_neighbors.
    from services.tracker.detector import CascadeDetector, SearchWindow

    _, frames, _ = rendered
    strict = CascadeDetector(XML_OBLIQUE, min_neighbors=3, search_range_m=12.0)
    loose = CascadeDetector(XML_OBLIQUE, min_neighbors=3, search_range_m=12.0, search_min_neighbors=0)
    n_strict = n_loose = 0
    for img, ctx, gt in frames[len(NADIR):]:
        a, b = strict.detect(img, ctx), loose.detect(img, ctx)
        n_strict, n_loose = n_strict + len(a), n_loose + len(b)
        assert min((d.score for d in a), default=4) >= 4  # OpenCV keeps groups of more than minNeighbors
        if gt is not None:
            win = SearchWindow.around(gt, ctx, margin_px=20.0)
            assert strict.detect(img, ctx, win) == loose.detect(img, ctx, win)
    assert n_loose > n_strict, (n_loose, n_strict)
    with pytest.raises(ValueError, match="search_min_neighbors=-1 must be a non-negative integer"):
        CascadeDetector(XML_OBLIQUE, search_min_neighbors=-1)


def test_search_scale_factor_applies_to_whole_frame_scans_only(rendered):
    # tracking.search_scale_factor: a whole-frame scan steps the window scale more finely (more
    # windows tried, more raw windows kept); a scan of a track's search window keeps scale_factor.
    from services.tracker.detector import CascadeDetector, SearchWindow

    _, frames, _ = rendered
    coarse = CascadeDetector(XML_OBLIQUE, min_neighbors=0, search_range_m=12.0)
    fine = CascadeDetector(XML_OBLIQUE, min_neighbors=0, search_range_m=12.0, search_scale_factor=1.05)
    n_coarse = n_fine = windows = 0
    for img, ctx, gt in frames[len(NADIR):]:
        n_coarse, n_fine = n_coarse + len(coarse.detect(img, ctx)), n_fine + len(fine.detect(img, ctx))
        if gt is not None:
            win = SearchWindow.around(gt, ctx, margin_px=20.0)
            assert fine.detect(img, ctx, win) == coarse.detect(img, ctx, win)
            windows += 1
    assert windows and n_fine > n_coarse > 0, (windows, n_fine, n_coarse)
    with pytest.raises(ValueError, match="search_scale_factor=1.0 must be > 1 or None"):
        CascadeDetector(XML_OBLIQUE, search_scale_factor=1.0)


def test_truncated_cascade_keeps_its_first_stages(rendered, tmp_path):
    # services/tracker/training/truncate_cascade.py: the first N stages of a cascade, readable by
    # OpenCV; fewer stages keep more windows (each stage only rejects).
    from services.tracker.detector import CascadeDetector

    from services.tracker.training.truncate_cascade import main, truncate

    text = XML_OBLIQUE.read_text()
    assert main([str(XML_OBLIQUE), "10", str(tmp_path / "ten.xml")]) == 0
    assert "<stageNum>10</stageNum>" in (tmp_path / "ten.xml").read_text()
    assert truncate(text, 15) == text  # all its stages: unchanged
    ten = CascadeDetector(tmp_path / "ten.xml", min_neighbors=0, search_range_m=12.0)
    full = CascadeDetector(XML_OBLIQUE, min_neighbors=0, search_range_m=12.0)  # 0: every raw window
    _, frames, _ = rendered
    n_ten = n_full = 0
    for img, ctx, _ in frames[len(NADIR):]:
        n_ten, n_full = n_ten + len(ten.detect(img, ctx)), n_full + len(full.detect(img, ctx))
    assert n_ten > n_full > 0, (n_ten, n_full)
    with pytest.raises(ValueError, match=r"n=16 must be in 1..15"):
        truncate(text, 16)
    with pytest.raises(ValueError, match="no <stageNum>"):
        truncate("<opencv_storage/>", 3)
    assert main([str(tmp_path / "missing.xml"), "3", str(tmp_path / "x.xml")]) == 2


def test_search_stages_cut_whole_frame_scans_only(rendered, tmp_path):
    # tracking.search_stages: a whole-frame scan uses the cascade's first N stages (the same
    # detections as the file truncate_cascade.py writes); a track's search window, all of them.
    from services.tracker.detector import CascadeDetector, SearchWindow

    from services.tracker.training.truncate_cascade import main

    assert main([str(XML_OBLIQUE), "10", str(tmp_path / "ten.xml")]) == 0
    _, frames, _ = rendered
    full = CascadeDetector(XML_OBLIQUE, min_neighbors=1, search_range_m=12.0)
    cut = CascadeDetector(XML_OBLIQUE, min_neighbors=1, search_range_m=12.0, search_stages=10)
    ten = CascadeDetector(tmp_path / "ten.xml", min_neighbors=1, search_range_m=12.0)
    n_full = n_cut = windows = 0
    for img, ctx, gt in frames[len(NADIR):]:
        a, b = full.detect(img, ctx), cut.detect(img, ctx)
        assert b == ten.detect(img, ctx)
        n_full, n_cut = n_full + len(a), n_cut + len(b)
        if gt is not None:
            win = SearchWindow.around(gt, ctx, margin_px=20.0)
            assert cut.detect(img, ctx, win) == full.detect(img, ctx, win)
            windows += 1
    assert windows and n_cut > n_full, (windows, n_cut, n_full)
    assert CascadeDetector(XML_OBLIQUE, search_stages=15).detect(*frames[len(NADIR)][:2]) == \
        CascadeDetector(XML_OBLIQUE).detect(*frames[len(NADIR)][:2])
    with pytest.raises(ValueError, match=r"search_stages=16 for .*n=16 must be in 1..15"):
        CascadeDetector(XML_OBLIQUE, search_stages=16)
    with pytest.raises(ValueError, match=r"search_stages=2.5 must be a positive integer"):
        CascadeDetector(XML_OBLIQUE, search_stages=2.5)

"""The shipped learned detector (services/tracker/data/learned_detector.onnx) on fresh renders.

The frames come from render_dataset.py's held-out families (patchwork ground,
yard clutter) with a scene seed and a pose stream no training, validation or
held-out split uses (the splits' scene seeds are S * 100000 + k for --seed S
< 100; here 7_654_321). A target is found when a detection overlaps its true
box at IoU >= 0.3 (services.tracker.metrics); ignore boxes (occluded or cut by
the image edge) are not scored. Rendering runs headless (MUJOCO_GL=egl).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

TEST_SEED = 7_654_321
N_FRAMES = 24


@pytest.fixture(scope="module")
def frames():
    from services.tracker.training.render_dataset import Family, FamilyScene, render_frame

    rng = np.random.default_rng([TEST_SEED, 1])
    s = FamilyScene(Family("patchwork", "yard", TEST_SEED))
    try:
        return [render_frame(s, rng, with_targets=k % 6 != 5) for k in range(N_FRAMES)]
    finally:
        s.close()


def _found(det, frames, cls: int, min_h: float):
    from services.tracker.metrics import iou

    hits = n = false = 0
    for fr in frames:
        boxes = [d.box_px for d in det.detect(fr.image)]
        objs = [o for o in fr.objects if o["class"] == cls]
        for o in objs:
            if not o["ignore"] and o["box"][3] >= min_h:
                n += 1
                hits += any(iou(b, tuple(o["box"])) >= 0.3 for b in boxes)
        false += sum(1 for b in boxes if not any(iou(b, tuple(o["box"])) >= 0.3 for o in objs))
    return hits, n, false


def test_shipped_model_finds_the_walker_on_unseen_frames(frames):
    """Recall of the pedestrians at least 16 px tall with the second stage at 0.9 (held-out figures
    at it: recall 0.81, 0.23 false detections per frame; services/tracker/data/README.md), with no
    camera pose; the first stage alone at its proposal threshold finds more; at the shipped
    threshold (chosen for 0.01 false detections per frame) few false detections."""
    from shared.camera import Camera
    from services.tracker.detector import TargetExtent
    from services.tracker.learned import LearnedDetector

    cam = Camera(hfov_rad=frames[0].pose["hfov_rad"])
    walker = TargetExtent(1.75, 0.5)
    shipped = LearnedDetector(cam, walker)
    assert shipped.second_stage is not None and shipped.threshold > 0.9  # the JSON's pair and threshold
    hits, n, _ = _found(LearnedDetector(cam, walker, 0.9), frames, 0, 16.0)
    assert n >= 10, f"only {n} scorable pedestrians in {len(frames)} frames"
    assert hits / n >= 0.5, f"found {hits} of {n} pedestrians >= 16 px"
    first, _, _ = _found(LearnedDetector(cam, walker, shipped.proposal_threshold, second_stage=None), frames, 0, 16.0)
    assert first >= hits
    _, _, false = _found(shipped, frames, 0, 16.0)
    assert false <= 2, f"{false} false detections in {len(frames)} frames at the shipped threshold"


def test_same_boxes_twice_and_raw_detections(frames):
    from services.tracker.learned import LearnedDetector, patch_side

    a, b = LearnedDetector(threshold=0.2), LearnedDetector(threshold=0.2)
    alone = LearnedDetector(threshold=a.proposal_threshold, second_stage=None, max_detections=16)
    for fr in frames[:6]:
        first = a.scan(fr.image)
        assert first.kept == b.detect(fr.image) == a.detect(fr.image)
        # raw: the first stage's proposals, before the second stage looks again
        assert first.raw == alone.detect(fr.image)
        # each kept one is a raw one looked at again (its box refined within the patch it was seen in)
        assert len(first.kept) <= len(first.raw)
        assert all(any(abs(k.center_px[0] - r.center_px[0]) <= patch_side(r.box_px)
                       and abs(k.center_px[1] - r.center_px[1]) <= patch_side(r.box_px) for r in first.raw)
                   for k in first.kept)
        assert all(0.0 < d.score <= 1.0 for d in first.raw + first.kept)


def test_box_refinement_inverts_its_target():
    """The second stage's box deltas for a proposal and a true box refine the proposal into that box."""
    from services.tracker.learned import box_deltas, refine

    for prop, true in (((100.0, 50.0, 12.0, 30.0), (97.0, 44.0, 10.0, 36.0)),
                       ((10.0, 20.0, 40.0, 25.0), (22.0, 12.0, 14.0, 38.0))):
        assert np.allclose(refine(prop, box_deltas(prop, true)), true, atol=1e-9)
    assert refine((3.0, 4.0, 10.0, 20.0), (0.0, 0.0, 0.0, 0.0)) == (3.0, 4.0, 10.0, 20.0)  # zeros: as proposed


def test_window_scan_keeps_what_the_window_allows(frames):
    """With a search window: only the window's part of the image is scanned, and a target inside it
    is still found; detections outside it are raw, not kept."""
    from services.tracker.detector import FrameContext, SearchWindow
    from services.tracker.learned import LearnedDetector
    from services.tracker.metrics import iou

    det = LearnedDetector(threshold=0.3)
    tried = 0
    for fr in frames:
        for o in fr.objects:
            if o["class"] != 0 or o["ignore"] or o["box"][3] < 16:
                continue
            ctx = FrameContext(0, tuple(fr.pose["position_enu"]), fr.pose["yaw_rad"], fr.pose["gimbal_pitch_rad"])
            win = SearchWindow.around(tuple(o["box"]), ctx, margin_px=10.0)
            whole = det.detect(fr.image)
            if not any(iou(d.box_px, tuple(o["box"])) >= 0.3 for d in whole):
                continue
            s = det.scan(fr.image, ctx, win)
            assert any(iou(d.box_px, tuple(o["box"])) >= 0.3 for d in s.kept)
            x, y, w, h = win.roi_px
            assert all(x <= d.center_px[0] < x + w and y <= d.center_px[1] < y + h for d in s.kept)
            tried += 1
    assert tried >= 3


def test_constructor_checks_and_needs_no_scenario(tmp_path):
    from shared.camera import Camera
    from services.tracker.detector import TargetExtent
    from services.tracker.learned import LearnedDetector, model_meta

    det = LearnedDetector(Camera(hfov_rad=2.0, width_px=640, height_px=480), TargetExtent(1.6, 0.5), 0.4,
                          kind="vehicle")
    assert det.threshold == 0.4 and det.kind == "vehicle"
    # the JSON names a second stage per class (the car's refines its boxes), each with its threshold
    ped, car = LearnedDetector(), LearnedDetector(kind="vehicle")
    assert ped.second_stage.name == "learned_second.onnx" and car.second_stage.name == "learned_second_vehicle.onnx"
    assert car.threshold == model_meta(car.model_path)["thresholds"]["vehicle"]
    assert det.detect(np.zeros((480, 640, 3), np.uint8)) == []
    with pytest.raises(ValueError, match="640x480"):
        det.detect(np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(ValueError, match="kind"):
        LearnedDetector(kind="bicycle")
    with pytest.raises(ValueError, match="threshold"):
        LearnedDetector(threshold=1.5)
    with pytest.raises(FileNotFoundError):
        LearnedDetector(model_path=tmp_path / "none.onnx")
    with pytest.raises(FileNotFoundError, match="second_stage"):
        LearnedDetector(second_stage=tmp_path / "none.onnx")
    with pytest.raises(ValueError, match="proposal_threshold"):
        LearnedDetector(proposal_threshold=0.0)
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="OpenCV"):
        LearnedDetector(model_path=bad)


def test_scenario_selects_the_detector():
    """tracking.detector: learned builds the learned detector for the first target's kind; cascade
    (the paper's baseline) still builds the cascade pipeline."""
    from shared.scenario import ScenarioError, load_scenario, parse_scenario
    from services.tracker.detector import ViewSwitchingDetector
    from services.tracker.learned import LearnedDetector
    from services.tracker.service import make_detector

    sc = load_scenario("scenarios/paper.yaml")
    cascade = make_detector(sc.model_copy(update={"tracking": sc.tracking.model_copy(update={"detector": "cascade"})}))
    assert isinstance(cascade, ViewSwitchingDetector)
    assert cascade.detect(np.zeros((480, 640, 3), np.uint8), _ctx()) == []
    learned = make_detector(sc.model_copy(update={"tracking": sc.tracking.model_copy(update={"detector": "learned"})}))
    assert isinstance(learned, LearnedDetector) and learned.kind == "pedestrian"
    car = make_detector(parse_scenario({"tracking": {"enabled": True, "detector": "learned", "learned_threshold": 0.3},
                                        "targets": [{"kind": "vehicle"}]}, "t"))
    assert car.kind == "vehicle" and car.threshold == 0.3 and car.extent.width_m == 4.5
    with pytest.raises(ScenarioError):
        parse_scenario({"tracking": {"detector": "yolo"}}, "t")
    with pytest.raises(FileNotFoundError, match="learned_model"):
        make_detector(parse_scenario({"tracking": {"enabled": True, "detector": "learned",
                                                   "learned_model": "no/such.onnx"}}, "t"))


def _ctx():
    from services.tracker.detector import FrameContext

    return FrameContext(0, (0.0, 0.0, 10.0), 0.0, 0.5)


def test_splits_keep_the_heldout_families_out():
    """Training and validation scenes never use a held-out ground or clutter family; every held-out
    scene uses at least one; the scene seeds of the splits do not meet; textures follow the seed."""
    from services.tracker.training.render_dataset import (HELDOUT_CLUTTER, HELDOUT_GROUND, _families,
                                                          ground_texture)

    train = _families("train", 1, 200) + _families("val", 50, 20)
    held = _families("heldout", 90, 30)
    assert not any(f.heldout for f in train)
    assert all(f.heldout for f in held)
    assert {f.ground for f in held} >= set(HELDOUT_GROUND) and {f.clutter for f in held} >= set(HELDOUT_CLUTTER)
    assert not {f.seed for f in train} & {f.seed for f in held} and TEST_SEED not in {f.seed for f in train + held}
    a, ta = ground_texture("gravel", np.random.default_rng(3), 64)
    b, tb = ground_texture("gravel", np.random.default_rng(3), 64)
    assert a.shape == (64, 64, 3) and a.dtype == np.uint8 and np.array_equal(a, b) and ta == tb

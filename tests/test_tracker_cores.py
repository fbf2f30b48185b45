"""Pure cores of the tracker: detector plumbing, ground-plane Kalman tracking, metrics, guidance."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING

import numpy as np
import pytest

from shared.camera import Camera, project

if TYPE_CHECKING:  # annotations only; imported where used, not at collection
    from services.tracker.detector import Detection, FrameContext

FPS = 30
DT_NS = 1_000_000_000 // FPS
CAM = Camera()
MOTION_MODELS = ("cv", "ca")  # services.tracker.estimator.MotionModel's values


def nadir() -> FrameContext:
    """A frame of the nadir camera at 10 m over the origin, at t = 0."""
    from services.tracker.detector import FrameContext

    return FrameContext(0, (0.0, 0.0, 10.0), 0.0, 0.0, CAM)


def face_xml() -> str:
    """OpenCV's frontal face cascade: a real cascade to drive the detector with drawn faces."""
    import cv2

    return cv2.data.haarcascades + "haarcascade_frontalface_default.xml"
PERSON_OFFSETS = np.array([(a, b, z) for a in (-0.15, 0.15) for b in (-0.225, 0.225)
                           for z in np.linspace(0.0, 1.75, 8)])  # depth, width, height [m]


def person_box(ground_xy, ctx: FrameContext, heading_rad: float = 0.3) -> tuple[float, float, float, float]:
    """Box of a person (0.45 x 0.3 x 1.75 m prism, a model independent of TargetExtent)."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    a, b, z = PERSON_OFFSETS.T
    pts = np.column_stack([ground_xy[0] + a * c - b * s, ground_xy[1] + a * s + b * c, z])
    uv, depth = project(pts, ctx.position_enu, ctx.yaw_rad, ctx.gimbal_pitch_rad, ctx.camera)
    assert (depth > 0).all()
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])


def ctx_at(k: int, base: FrameContext | None = None) -> FrameContext:
    from services.tracker.detector import FrameContext

    base = nadir() if base is None else base
    return FrameContext(k * DT_NS, base.position_enu, base.yaw_rad, base.gimbal_pitch_rad, base.camera)


def noisy_det(p, ctx, rng, std_px=3.0) -> Detection:
    from services.tracker.detector import Detection

    x, y, w, h = person_box(p, ctx)
    return Detection((x + rng.normal(0, std_px), y + rng.normal(0, std_px), w, h))


def assert_followed(statuses, min_updated=0.97, max_coast_frames=3):
    """Confirmed throughout on one track; a 0.99 gate rejects ~1 % of true measurements."""
    from services.tracker.estimator import TrackStatus

    assert all(s in (TrackStatus.TRACKING, TrackStatus.COASTING) for s in statuses)
    assert sum(s is TrackStatus.TRACKING for s in statuses) >= min_updated * len(statuses)
    run = longest = 0
    for s in statuses:
        run = run + 1 if s is TrackStatus.COASTING else 0
        longest = max(longest, run)
    assert longest <= max_coast_frames


def straight(k: int, start=(2.0, -10.0), vel=(0.0, 1.4)) -> np.ndarray:
    return np.asarray(start) + np.asarray(vel) * k / FPS


# ----------------------------------------------------------------------------- projection rule
@pytest.mark.parametrize("pitch_deg", [0.0, 30.0])
@pytest.mark.parametrize("ground_xy", [(0.0, 0.0), (4.0, 3.0), (-6.0, 5.0), (8.0, -9.0), (12.0, 2.0)])
def test_box_maps_back_to_ground_point(pitch_deg, ground_xy):
    from services.tracker.detector import FrameContext
    from services.tracker.estimator import ground_from_box

    ctx = FrameContext(0, (0.0, 0.0, 10.0), 0.0, math.radians(pitch_deg), CAM)
    box = person_box(ground_xy, ctx)
    g, jac = ground_from_box(box, ctx)
    assert np.hypot(*(g - ground_xy)) < 0.3
    assert abs(np.linalg.det(jac)) > 0


def test_measurement_covariance_grows_with_range():
    from services.tracker.detector import Detection
    from services.tracker.estimator import EstimatorConfig, measurement_from_detection

    cfg = EstimatorConfig()
    near = measurement_from_detection(Detection(person_box((0.0, 0.0), nadir())), nadir(), cfg)
    far = measurement_from_detection(Detection(person_box((10.0, 10.0), nadir())), nadir(), cfg)
    assert np.trace(far.cov_m2) > np.trace(near.cov_m2) > 0


# ----------------------------------------------------------------------------- Kalman tracking
def test_every_motion_model_is_tested():
    from services.tracker.estimator import MotionModel

    assert {m.value for m in MotionModel} == set(MOTION_MODELS)


@pytest.mark.parametrize("model", MOTION_MODELS)
def test_kf_converges_on_straight_walk(model):
    from services.tracker.estimator import EstimatorConfig, MotionModel, TargetTracker

    model = MotionModel(model)
    rng = np.random.default_rng(1)
    tr = TargetTracker(EstimatorConfig(motion_model=model))
    err, statuses, vel = [], [], []
    for k in range(15 * FPS):
        ctx, p = ctx_at(k), straight(k)
        out = tr.step(ctx, [noisy_det(p, ctx, rng)])
        if k >= 2 * FPS:
            assert out.track_id == 1
            statuses.append(out.status)
            err.append(np.hypot(*(np.array(out.position_enu[:2]) - p)))
            vel.append(out.velocity_enu[:2])
    assert_followed(statuses)
    assert math.sqrt(np.mean(np.square(err))) < 0.5
    assert np.hypot(*(np.mean(vel[-2 * FPS:], axis=0) - (0.0, 1.4))) < 0.3
    assert out.estimated_box_px is not None and out.predicted_box_px is not None
    assert out.measured_box_px is not None


def test_gap_of_3s_is_bridged_and_reacquired_in_gate():
    from services.tracker.estimator import measurement_from_detection, TargetTracker, TrackStatus

    rng = np.random.default_rng(2)
    tr = TargetTracker()
    gap = range(5 * FPS, 8 * FPS)
    m_hits = tr.config.confirm_hits
    statuses = []
    for k in range(12 * FPS):
        ctx, p = ctx_at(k), straight(k)
        if k == gap.stop:  # first frame after the gap: the measurement must be inside the gate
            m = measurement_from_detection(noisy_det(p, ctx, rng), ctx, tr.config)
            track = tr.confirmed_track
            track.predict_to(ctx.sim_time_ns, tr.config)
            assert track.mahalanobis2(m) <= tr.config.gate_d2
            out = tr.step_measurements(ctx.sim_time_ns, [m], ctx)
        else:
            out = tr.step(ctx, [] if k in gap else [noisy_det(p, ctx, rng)])
        if k in gap:
            assert out.status is TrackStatus.COASTING and out.measured_box_px is None
            assert out.predicted_box_px is not None
        elif k >= FPS:
            assert out.track_id == 1, k
            if k >= gap.stop + m_hits:
                statuses.append(out.status)
        # After a 3 s coast one detection is not enough: re-acquired on M hits, same track.
        if gap.stop <= k < gap.stop + m_hits - 1:
            assert out.status is TrackStatus.COASTING, k
        if k == gap.stop + m_hits - 1:
            assert out.status is TrackStatus.TRACKING and out.measured_box_px is not None
    assert_followed(statuses)
    assert np.hypot(*(np.array(out.position_enu[:2]) - p)) < 0.5


@pytest.mark.parametrize("coast_s", [5.0, 6.0, 8.0])
def test_a_track_coasts_for_its_whole_coast_time_not_less(coast_s):
    """for_coasting (what the tracker service builds from tracking.lost_after_s): the target
    vanishes after 4 s of tracking; the track coasts until max_coast_s, not until the covariance
    its coast grows reaches the default position-std cap (8 m: about 5.7 s of a walker's coast)."""
    from services.tracker.estimator import EstimatorConfig, TargetTracker, TrackStatus, for_coasting

    rng = np.random.default_rng(3)
    tr = TargetTracker(for_coasting(EstimatorConfig(), coast_s))
    last = 4 * FPS
    for k in range(last):
        ctx = ctx_at(k)
        out = tr.step(ctx, [noisy_det(straight(k), ctx, rng)])
    assert out.status is TrackStatus.TRACKING
    for k in range(last, last + 12 * FPS):
        out = tr.step(ctx_at(k), [])
        if out.status is TrackStatus.LOST:
            break
    assert out.status is TrackStatus.LOST
    assert (k - last + 1) / FPS == pytest.approx(coast_s, abs=2.0 / FPS)
    # The default cap alone would have ended the 6 and 8 s coasts early.
    if coast_s > 5.0:
        tr = TargetTracker(EstimatorConfig(max_coast_s=coast_s))
        for k in range(last):
            ctx = ctx_at(k)
            tr.step(ctx, [noisy_det(straight(k), ctx, rng)])
        for k in range(last, last + 12 * FPS):
            if tr.step(ctx_at(k), []).status is TrackStatus.LOST:
                break
        assert (k - last + 1) / FPS < coast_s - 0.2


def test_clutter_in_the_gate_of_a_coasting_track_neither_moves_it_nor_keeps_it():
    """The target vanishes; a static false detection 2 m off its prediction fires once a second.
    The wide gate of the coasting track holds it, but single hits do not update the track, so the
    estimate stays on the prediction and the track is deleted after max_coast_s."""
    from services.tracker.detector import Detection
    from services.tracker.estimator import Measurement, TargetTracker, TrackStatus

    rng = np.random.default_rng(12)
    tr = TargetTracker()
    last = 4 * FPS
    for k in range(last):
        ctx = ctx_at(k)
        out = tr.step(ctx, [noisy_det(straight(k), ctx, rng)])
    assert out.status is TrackStatus.TRACKING
    clutter = straight(last + 2 * FPS) + (0.0, 2.0)
    statuses = []
    for k in range(last, last + 10 * FPS):
        ctx = ctx_at(k)
        fire = k >= last + 2 * FPS and (k - last) % FPS == 0
        pred = tr.predicted_target(ctx.sim_time_ns)
        out = tr.step(ctx, [Detection(person_box(clutter, ctx))] if fire else [])
        statuses.append(out.status)
        if out.confirmed and fire:
            m = Measurement(clutter, 0.01 * np.eye(2))
            assert tr.confirmed_track.mahalanobis2(m) <= tr.config.gate_d2  # the gate would take it
            assert np.hypot(*(np.array(out.position_enu[:2]) - pred[0])) < 1e-6, k  # but it does not
        if out.status is TrackStatus.LOST:
            break
    assert TrackStatus.TRACKING not in statuses
    assert out.status is TrackStatus.LOST
    assert (k - last + 1) / FPS == pytest.approx(tr.config.max_coast_s, abs=2.0 / FPS)


def test_outlier_is_gated_out():
    from services.tracker.detector import Detection
    from services.tracker.estimator import TargetTracker, TrackStatus

    rng = np.random.default_rng(3)
    tr = TargetTracker()
    for k in range(3 * FPS):
        ctx = ctx_at(k)
        out = tr.step(ctx, [noisy_det(straight(k), ctx, rng)])
    before = np.array(out.position_enu[:2])
    k = 3 * FPS
    ctx = ctx_at(k)
    out = tr.step(ctx, [Detection(person_box(straight(k) + (3.0, 2.0), ctx))])
    assert out.status is TrackStatus.COASTING and out.track_id == 1
    assert np.hypot(*(np.array(out.position_enu[:2]) - straight(k))) < 0.3
    assert np.hypot(*(np.array(out.position_enu[:2]) - before)) < 0.2
    assert out.n_candidates == 1  # the outlier is only a candidate


def test_90_degree_turn_is_followed():
    from services.tracker.estimator import TargetTracker

    rng = np.random.default_rng(4)
    tr = TargetTracker()
    corner = np.array([-6.0, -6.0]) + (1.4 * 6.0, 0.0)

    def walk(k):  # east for 6 s, then north (instant corner)
        t = k / FPS
        return np.array([-6.0, -6.0]) + (1.4 * t, 0.0) if t <= 6.0 else corner + (0.0, 1.4 * (t - 6.0))

    statuses, vel = [], []
    for k in range(12 * FPS):
        ctx, p = ctx_at(k), walk(k)
        out = tr.step(ctx, [noisy_det(p, ctx, rng)])
        if k >= FPS:
            assert out.track_id == 1, k
            statuses.append(out.status)
        if k >= 10 * FPS:
            vel.append(out.velocity_enu[:2])
    assert_followed(statuses)
    assert np.hypot(*(np.array(out.position_enu[:2]) - p)) < 0.5
    assert np.hypot(*(np.mean(vel, axis=0) - (0.0, 1.4))) < 0.3


def _false_detection(ctx, rng) -> Detection:
    from services.tracker.detector import Detection

    g = rng.uniform((-10.0, -14.0), (10.0, 14.0))
    return Detection(person_box(g, ctx))


def test_sporadic_false_detections_never_confirm():
    from services.tracker.estimator import TargetTracker, TrackStatus

    rng = np.random.default_rng(5)
    tr = TargetTracker()
    for k in range(3000):
        ctx = ctx_at(k)
        out = tr.step(ctx, [_false_detection(ctx, rng)] if rng.random() < 0.1 else [])
        assert out.status in (TrackStatus.NONE, TrackStatus.CANDIDATE), k


def test_a_blob_of_clutter_shorter_than_the_minimum_age_never_confirms():
    """Clutter that fires in every frame for 0.4 s (more than M of N) and then stops is not
    confirmed when its candidate comes of age (0.5 s) on a miss; the same for 0.6 s is."""
    from services.tracker.detector import Detection
    from services.tracker.estimator import TargetTracker

    for seconds, confirmed in ((0.4, False), (0.6, True)):
        tr = TargetTracker()
        blob = np.array([3.0, -2.0])
        seen = []
        for k in range(2 * FPS):
            ctx = ctx_at(k)
            out = tr.step(ctx, [Detection(person_box(blob, ctx))] if k < seconds * FPS else [])
            seen.append(out.confirmed)
        assert any(seen) is confirmed, seconds


def test_false_detections_do_not_steal_the_track():
    from services.tracker.estimator import TargetTracker

    rng = np.random.default_rng(6)
    tr = TargetTracker()
    for k in range(20 * FPS):
        ctx = ctx_at(k)
        p = np.array([4.0 * math.cos(k / FPS / 4.0), 4.0 * math.sin(k / FPS / 4.0)])  # 1 m/s circle
        dets = [noisy_det(p, ctx, rng)] if rng.random() < 0.8 else []
        if rng.random() < 0.1:
            dets.append(_false_detection(ctx, rng))
        out = tr.step(ctx, dets)
        if k >= FPS:
            assert out.confirmed and out.track_id == 1, k
            assert np.hypot(*(np.array(out.position_enu[:2]) - p)) < 0.6, k


def test_confirmed_track_is_deleted_after_miss_time():
    from services.tracker.estimator import EstimatorConfig, TargetTracker, TrackStatus

    rng = np.random.default_rng(7)
    cfg = EstimatorConfig(max_coast_s=2.0, max_position_std_m=100.0)
    tr = TargetTracker(cfg)
    for k in range(2 * FPS):
        out = tr.step(ctx_at(k), [noisy_det(straight(k), ctx_at(k), rng)])
    last = out.last_update_ns
    statuses = [(k, tr.step(ctx_at(k), []).status) for k in range(2 * FPS, 5 * FPS)]
    lost = [k for k, s in statuses if s is TrackStatus.LOST]
    assert len(lost) == 1 and (lost[0] * DT_NS - last) / 1e9 == pytest.approx(2.0, abs=1.5 / FPS)
    assert statuses[-1][1] is TrackStatus.NONE and tr.confirmed_track is None


def test_time_must_not_go_back_and_config_errors_name_parameter():
    from services.tracker.estimator import EstimatorConfig, TargetTracker

    tr = TargetTracker()
    tr.step(ctx_at(10), [])
    with pytest.raises(ValueError, match="sim_time_ns"):
        tr.step(ctx_at(9), [])
    with pytest.raises(ValueError, match="confirm_hits"):
        EstimatorConfig(confirm_hits=11, confirm_window=10)
    with pytest.raises(ValueError, match="accel_std_mps2"):
        EstimatorConfig(accel_std_mps2=0.0)
    assert EstimatorConfig().gate_d2 == pytest.approx(9.2103, abs=1e-3)


def test_step_measurements_without_camera():
    from services.tracker.estimator import Measurement, TargetTracker, TrackStatus

    tr = TargetTracker()
    for k in range(20):  # confirmation needs confirm_hits and a track age of confirm_min_age_s
        out = tr.step_measurements(k * DT_NS, [Measurement(np.array([1.0, 2.0]), 0.01 * np.eye(2))])
    assert out.status is TrackStatus.TRACKING and out.estimated_box_px is None
    assert out.position_enu[:2] == pytest.approx((1.0, 2.0), abs=1e-3)


# ----------------------------------------------------------------------------- detector
def _draw_face(img, cx, cy, s):
    import cv2

    cv2.ellipse(img, (cx, cy), (int(0.42 * s), int(0.55 * s)), 0, 0, 360, 200, -1)
    for dx in (-0.2, 0.2):
        cv2.ellipse(img, (int(cx + dx * s), int(cy - 0.12 * s)), (int(0.1 * s), int(0.05 * s)), 0, 0, 360, 40, -1)
        cv2.line(img, (int(cx + dx * s - 0.12 * s), int(cy - 0.22 * s)),
                 (int(cx + dx * s + 0.12 * s), int(cy - 0.22 * s)), 60, max(1, int(0.03 * s)))
    cv2.ellipse(img, (cx, int(cy + 0.05 * s)), (int(0.05 * s), int(0.12 * s)), 0, 0, 360, 150, -1)
    cv2.ellipse(img, (cx, int(cy + 0.28 * s)), (int(0.16 * s), int(0.05 * s)), 0, 0, 360, 60, -1)


def test_cascade_size_bounds_follow_altitude_and_contain_the_target():
    import cv2
    from services.tracker.detector import CascadeDetector, FrameContext

    det = CascadeDetector(cv2.data.haarcascades + "haarcascade_fullbody.xml")
    w0, h0 = det.window_size_px
    prev = None
    for alt in (8.0, 10.0, 20.0):
        ctx = FrameContext(0, (0.0, 0.0, alt), 0.0, math.radians(20.0), CAM)
        (wmin, hmin), (wmax, hmax) = det.size_bounds(ctx)
        assert wmin >= w0 and hmin >= h0 and wmax >= wmin
        assert wmax / hmax == pytest.approx(w0 / h0, rel=0.05)  # window aspect
        boxes = det.expected_boxes_px(ctx)
        assert (boxes[:, 2] <= wmax).all() and (boxes[:, 3] <= hmax).all()  # the largest fits
        if prev is not None:
            assert wmax < prev
        prev = wmax


def test_cascade_detects_within_size_bounds_only():
    import cv2
    from services.tracker.detector import CascadeDetector, FrameContext

    g = np.full((480, 640), 120, np.uint8)
    _draw_face(g, 160, 240, 40)   # ~53 px box
    _draw_face(g, 440, 240, 120)  # ~149 px box
    g = cv2.GaussianBlur(g, (3, 3), 0)
    raw, _ = cv2.CascadeClassifier(face_xml()).detectMultiScale2(g, 1.1, 3)
    assert len(raw) == 2
    det = CascadeDetector(face_xml(), 1.1, 3, equalize=False)
    img = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
    found = det.detect(img, nadir())  # at 10 m the largest expected target box is ~115 px
    assert len(found) == 1 and found[0].box_px[0] < 320 and found[0].score > 0
    assert det.detect(g, nadir()) == found  # grey input too
    assert det.detect(img, FrameContext(0, (0.0, 0.0, 40.0), 0.0, 0.0, CAM)) == []
    assert isinstance(CascadeDetector(face_xml()).detect(img, nadir()), list)  # equalised path


def test_cascade_load_errors_name_the_path(tmp_path):
    from services.tracker.detector import CascadeDetector

    with pytest.raises(FileNotFoundError, match="xml_path"):
        CascadeDetector(tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<opencv_storage></opencv_storage>")
    with pytest.raises(ValueError, match="xml_path"):
        CascadeDetector(bad)
    with pytest.raises(ValueError, match="scale_factor"):
        CascadeDetector(face_xml(), scale_factor=1.0)


# ----------------------------------------------------------------------------- metrics
def test_identical_boxes_give_perfect_scores():
    from services.tracker.metrics import precision_success

    boxes = [(100.0 + i, 50.0, 40.0, 40.0) for i in range(20)]
    r = precision_success(boxes, boxes)
    assert r["precision_at_20px"] == 1.0 and r["success_auc"] == pytest.approx(1.0)
    assert r["precision_curve"][0] == 1.0 and r["success_curve"][-1] == 0.0  # IoU 1 is not > 1


def test_shifted_boxes_give_known_precision_and_success():
    from services.tracker.metrics import center_error_px, iou, precision_curve, precision_success, success_curve

    ref = [(100.0, 100.0, 40.0, 40.0)] * 10
    cand = [(110.0, 100.0, 40.0, 40.0)] * 5 + [(130.0, 100.0, 40.0, 40.0)] * 5  # 10 px and 30 px
    r = precision_success(cand, ref)
    assert r["precision_at_20px"] == pytest.approx(0.5)
    assert precision_curve(cand, ref, [9.9, 10.0, 30.0]).tolist() == [0.0, 0.5, 1.0]
    iou10, iou30 = 30 * 40 / (3200 - 30 * 40), 10 * 40 / (3200 - 10 * 40)
    assert iou(cand[0], ref[0]) == pytest.approx(iou10)
    assert r["success_auc"] == pytest.approx((iou10 + iou30) / 2)
    assert success_curve(cand, ref, [0.1, 0.2, 0.7]).tolist() == [1.0, 0.5, 0.0]
    assert center_error_px(cand[5], ref[5]) == pytest.approx(30.0)


def test_missing_candidates_fail_and_missing_references_are_skipped():
    from services.tracker.metrics import precision_success

    ref = [(0.0, 0.0, 10.0, 10.0), None, (0.0, 0.0, 10.0, 10.0), (0.0, 0.0, 10.0, 10.0)]
    cand = [(0.0, 0.0, 10.0, 10.0), (500.0, 0.0, 10.0, 10.0), None, (0.0, 0.0, 10.0, 10.0)]
    r = precision_success(cand, ref)
    assert r["n_frames"] == 3 and r["precision_at_20px"] == pytest.approx(2 / 3)
    assert r["success_auc"] == pytest.approx(2 / 3)


def test_evaluate_tracking_run_summary(tmp_path):
    from services.tracker.metrics import evaluate_tracking, FrameRecord, write_plots

    gt = (100.0, 100.0, 20.0, 40.0)
    frames = []
    for k in range(10):
        seen = k >= 2
        frames.append(FrameRecord(
            sim_time_ns=k * 100_000_000,
            gt_box_px=gt if k != 9 else None,
            detections_px=((gt,) if seen and k != 5 else ()) + (((300.0, 300.0, 20.0, 40.0),) if k == 3 else ()),
            measured_box_px=gt if seen and k != 5 else None,
            estimated_box_px=(102.0, 100.0, 20.0, 40.0) if k >= 4 else None,
            predicted_box_px=(104.0, 100.0, 20.0, 40.0) if k >= 4 else None,
            confirmed=k >= 4,
            true_position_enu=(float(k), 0.0, 0.0),
            estimated_position_enu=(float(k) + 0.3, 0.4, 0.0) if k >= 4 else None))
    r = evaluate_tracking(frames, out_dir=tmp_path)
    json.dumps(r)
    assert r["time_to_first_detection_s"] == pytest.approx(0.2)
    assert r["time_to_first_confirmation_s"] == pytest.approx(0.4)
    assert r["detector_recall"] == pytest.approx(6 / 9)  # frames 2-8 minus 5, over 9 GT frames
    assert r["false_positives_per_frame"] == pytest.approx(2 / 10)  # frame 3 clutter + frame 9 (no GT)
    assert r["continuity"] == pytest.approx(5 / 8)  # frames 2..9: confirmed with GT in 4..8
    assert r["world_rmse_m"] == pytest.approx(0.5)
    assert r["curves"]["estimated_vs_gt"]["precision_at_20px"] == pytest.approx(5 / 9)
    assert r["curves"]["estimated_vs_measured"]["n_frames"] == 7
    assert (tmp_path / "precision.png").stat().st_size > 0 and (tmp_path / "success.png").stat().st_size > 0
    p, s = write_plots(r, tmp_path / "again")
    assert p.name == "precision.png" and s.name == "success.png"


# ----------------------------------------------------------------------------- guidance
def _centre_error_px(sp, target_xy, aim_h=0.875) -> float:
    uv, depth = project([(target_xy[0], target_xy[1], aim_h)], sp.position_enu, sp.yaw_rad,
                        sp.gimbal_pitch_rad, CAM)
    assert depth[0] > 0
    return float(np.hypot(uv[0, 0] - CAM.width_px / 2, uv[0, 1] - CAM.height_px / 2))


def test_guidance_centres_the_target_behind_it():
    from services.tracker.guidance import (aim_angles, GuidanceConfig, GuidanceMode, TargetEstimate,
                                           TrackingGuidance, UavState)

    cfg = GuidanceConfig(standoff_m=5.0, altitude_m=10.0)
    g = TrackingGuidance(cfg)
    vel = np.array([1.0, 1.0])  # 1.41 m/s towards north-east
    behind = -vel / np.linalg.norm(vel) * 5.0
    yaw0, pitch0, _ = aim_angles((behind[0], behind[1], 10.0), (0.0, 0.0), cfg.aim_height_m)
    uav = UavState((behind[0], behind[1], 10.0), (vel[0], vel[1], 0.0), yaw0, pitch0)
    for k in range(10 * FPS):
        p = vel * k / FPS
        sp = g.step(k * DT_NS, uav, TargetEstimate(tuple(p), tuple(vel), k * DT_NS))
        assert sp.mode is GuidanceMode.TRACKING
        assert _centre_error_px(sp, p) < 2.0, k
    assert np.hypot(*(np.array(sp.position_enu[:2]) - (p + behind))) < 0.05
    assert sp.velocity_enu[:2] == pytest.approx(tuple(vel), abs=1e-3)
    assert sp.gimbal_pitch_rad == pytest.approx(math.atan2(5.0, 10.0 - 0.875), abs=1e-3)


def test_guidance_converges_from_search_state():
    from services.tracker.guidance import TargetEstimate, TrackingGuidance, UavState

    g = TrackingGuidance()
    uav = UavState((10.0, -8.0, 12.0), (6.0, 0.0, 0.0), 0.0, 0.0)  # flying a search lane
    for k in range(40 * FPS):
        p = np.array([0.0, 1.2 * k / FPS])
        sp = g.step(k * DT_NS, uav, TargetEstimate(tuple(p), (0.0, 1.2), k * DT_NS))
    assert _centre_error_px(sp, p) < 5.0
    assert np.hypot(*(np.array(sp.position_enu[:2]) - (p + (0.0, -5.0)))) < 0.2
    assert sp.position_enu[2] == pytest.approx(10.0, abs=0.05)


def test_guidance_setpoints_are_continuous():
    from services.tracker.guidance import GuidanceConfig, TargetEstimate, TrackingGuidance, UavState

    cfg = GuidanceConfig()
    g = TrackingGuidance(cfg)
    uav = UavState((3.0, -4.0, 10.0), (5.0, 0.0, 0.0), 1.0, 0.0)
    dt = 1.0 / FPS
    prev = None
    p = np.array([0.0, 0.0])
    for k in range(30 * FPS):
        t = k / FPS
        v = np.array([1.4, 0.0]) if t < 10 else (np.array([0.0, 1.4]) if t < 20 else np.zeros(2))  # turn, stop
        p = p + v * dt
        sp = g.step(k * DT_NS, uav, TargetEstimate(tuple(p), tuple(v), k * DT_NS))
        if prev is None:  # the first setpoint is the UAV's own state: no jump from search
            assert sp.position_enu == pytest.approx(uav.position_enu)
            assert sp.yaw_rad == pytest.approx(uav.yaw_rad)
        else:
            dpos = np.linalg.norm(np.subtract(sp.position_enu, prev.position_enu))
            dvel = np.linalg.norm(np.subtract(sp.velocity_enu, prev.velocity_enu))
            dyaw = abs((sp.yaw_rad - prev.yaw_rad + math.pi) % (2 * math.pi) - math.pi)
            assert dpos <= cfg.max_speed_mps * dt + 1e-9
            assert dvel <= cfg.max_accel_mps2 * dt + 1e-9
            assert dyaw <= cfg.max_yaw_rate_rad_s * dt + 1e-9
            assert abs(sp.gimbal_pitch_rad - prev.gimbal_pitch_rad) <= cfg.max_gimbal_rate_rad_s * dt + 1e-9
        prev = sp
    assert _centre_error_px(sp, p) < 5.0  # stopped target still centred
    assert np.hypot(*(np.array(sp.position_enu[:2]) - p)) == pytest.approx(cfg.standoff_m, abs=0.1)


def test_guidance_lost_after_p_seconds():
    from services.tracker.guidance import GuidanceConfig, GuidanceMode, TargetEstimate, TrackingGuidance, UavState

    cfg = GuidanceConfig(lost_after_s=3.0)
    g = TrackingGuidance(cfg)
    uav = UavState((0.0, -5.0, 10.0), (0.0, 1.0, 0.0), math.pi / 2, 0.5)
    last = 2 * FPS * DT_NS
    modes = []
    for k in range(8 * FPS):
        t_ns = k * DT_NS
        est = TargetEstimate((0.0, min(t_ns, last) / 1e9), (0.0, 1.0), min(t_ns, last))
        modes.append((t_ns, g.step(t_ns, uav, est).mode))
    first_lost = next(t for t, m in modes if m is GuidanceMode.LOST)
    assert (first_lost - last) / 1e9 == pytest.approx(3.0, abs=1.5 / FPS)
    assert all(m is GuidanceMode.LOST for t, m in modes if t >= first_lost)
    assert g.step(8 * FPS * DT_NS, uav, None).mode is GuidanceMode.LOST
    # re-detection: tracking restarts from the UAV's state
    sp = g.step(9 * FPS * DT_NS, uav, TargetEstimate((1.0, 1.0), (0.0, 0.0), 9 * FPS * DT_NS))
    assert sp.mode is GuidanceMode.TRACKING and sp.position_enu == pytest.approx(uav.position_enu)


def test_the_scenario_target_size_reaches_detector_tracker_and_detectable_model():
    """One target size (shared.scenario.Target.extent_m) for every camera model: a taller figure
    gives taller expected boxes in the detector, the tracker's projections and the detectable footprint."""
    from services.tracker.detector import FrameContext

    from services.tracker.service import OnboardTracker, make_detector
    from services.world.search_eval import detectable_footprint
    from shared.camera import Camera as Cam
    from shared.scenario import parse_scenario

    def built(height):
        sc = parse_scenario({"name": "x", "uavs": {"count": 1}, "mission": {"kind": "search"},
                             "search": {"region_m": [[0, 0], [50, 0], [50, 50], [0, 50]]},
                             "tracking": {"enabled": True},
                             "targets": [{"motion": "still", "height_m": height}]})
        det = make_detector(sc)
        ob = OnboardTracker(sc, 1, det)
        return det, ob, detectable_footprint(sc, Cam())

    ctx = FrameContext(0, (0.0, 0.0, 10.0), 0.0, math.radians(30.0), CAM)
    (d1, t1, f1), (d2, t2, f2) = built(1.6), built(2.0)
    assert t1.tracker.extent.height_m == 1.6 and t2.tracker.extent.height_m == 2.0
    assert f1.height_m == 1.6 and f2.height_m == 2.0
    for d, t in ((d1, t1), (d2, t2)):
        oblique = d.oblique if hasattr(d, "oblique") else d
        assert oblique.extent == t.tracker.extent
    b1, b2 = t1.tracker.extent.box_px((6.0, 0.0), ctx), t2.tracker.extent.box_px((6.0, 0.0), ctx)
    assert b2[3] > b1[3] * 1.15
    vehicle = parse_scenario({"name": "v", "uavs": {"count": 1},
                              "targets": [{"motion": "still", "kind": "vehicle"}]}).targets[0]
    assert vehicle.extent_m == (1.5, 4.5)


def test_the_paper_run_s_false_track_check_is_per_track(tmp_path):
    # tests/helpers.py::false_tracks (the paper run's check): a track of the target that coasts off it for a moment
    # is not a false track; one confirmed on something else is, and so is one that drifts onto it.
    from services.tracker.metrics import FrameRecord

    from services.tracker.metrics import write_frames_csv
    from tests.helpers import false_tracks

    def rec(t, tid, est, true=(0.0, 0.0)):
        return FrameRecord(sim_time_ns=int(t * 1e9), confirmed=tid is not None, track_id=tid, status="tracking",
                           true_position_enu=true, estimated_position_enu=est)

    coasting = [rec(0.2 * i, 1, (0.5 + (6.0 if 10 <= i < 13 else 0.0), 0.0)) for i in range(30)]
    write_frames_csv(coasting, tmp_path / "camera_frames_uav1.csv")
    parked = [rec(0.2 * i, 4, (16.0, 16.0), true=(325.0, 360.0)) for i in range(10)]
    write_frames_csv([rec(0.0, None, None)] + parked, tmp_path / "camera_frames_uav2.csv")
    drift = [rec(0.2 * i, 2, (1.0 + (0.0 if i < 3 else 9.0), 0.0)) for i in range(12)]
    write_frames_csv(coasting[:5] + drift, tmp_path / "camera_frames_uav3.csv")
    got = false_tracks(tmp_path, [1, 2, 3])
    assert set(got) == {(2, "4"), (3, "2")}, got
    assert got[(2, "4")][3] == round(float(np.hypot(309.0, 344.0)), 1)
    assert got[(3, "2")][3] == 1.0 and got[(3, "2")][4] == 10.0

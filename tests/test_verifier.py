"""The detection verifier (services/tracker/verifier.py) and its shipped model, on fresh renders.

The rendered frames come from the paper scenario's own scene (scenarios/paper.yaml: its grass
texture, seed 7; the shipped model was trained on scenes of seeds 11000-11023), at its search pose
(10 m, gimbal 30 deg, lane headings): the default pedestrian 5-11 m ahead, and target-free views
anywhere in the search region. The detector is the tracker's oblique cascade with the scenario's
12 m search range and min_neighbors 1 (groups of two windows too, which the tracker's 2 drops: the
near misses the verifier was trained on; more false detections for the checks to count). Rendering runs headless
(MUJOCO_GL=egl, set before mujoco is imported).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tests.helpers import truth  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "services/tracker/data/target_verifier.npz"
XML_OBLIQUE = ROOT / "services/tracker/data/target_cascade_oblique.xml"
PAPER = ROOT / "scenarios/paper.yaml"
N_TARGET, N_FREE = 30, 40


def test_patch_resamples_the_widened_box_and_repeats_the_edge():
    from services.tracker.verifier import PATCH, features, patch

    img = np.zeros((480, 640, 3), np.uint8)
    img[100:124, 200:212] = (0, 0, 255)  # a red 12 x 24 box
    p = patch(img, (200.0, 100.0, 12.0, 24.0))
    assert p.shape == (PATCH[1], PATCH[0], 3)
    # widened 1.5 times: the box fills the middle two thirds of the patch, black around it
    assert (p[16, 8] == (0, 0, 255)).all() and (p[1, 1] == 0).all() and (p[30, 14] == 0).all()
    edge = patch(img, (-6.0, 100.0, 12.0, 24.0))  # half outside the image: the edge column repeats
    assert edge.shape == p.shape and (edge[16, 0] == 0).all()
    with pytest.raises(ValueError, match="positive"):
        patch(img, (10.0, 10.0, 0.0, 24.0))
    assert features(p).shape == (948,)


def test_shipped_verifier_loads_and_bad_model_files_are_named(tmp_path):
    from services.tracker.verifier import PATCH, BoxVerifier

    v = BoxVerifier(MODEL)
    assert v.weights.shape == (948,) and 0.0 < v.threshold < 1.0
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        BoxVerifier(tmp_path / "nope.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        BoxVerifier(junk)
    short = tmp_path / "short.npz"
    np.savez(short, mean=np.zeros(3), scale=np.ones(3), weights=np.zeros(3), bias=0.0, threshold=0.5,
             patch=np.array(PATCH), context=1.5)
    with pytest.raises(ValueError, match="3 weights"):
        BoxVerifier(short)
    lacking = tmp_path / "lacking.npz"
    np.savez(lacking, mean=np.zeros(3))
    with pytest.raises(ValueError, match="lacks"):
        BoxVerifier(lacking)
    # The fleet stage (module notes): every array or none, shapes that fit, a threshold in (0, 1).
    assert v.fleet is not None and 0.0 < v.fleet["threshold"] < 1.0
    with np.load(MODEL) as z:
        full = {k: z[k] for k in z.files}
    for name, change, msg in (("partial", {"fleet_threshold": None}, "fleet stage lacks"),
                              ("badbasis", {"fleet_basis": full["fleet_basis"][:-1]}, "do not fit 948 features"),
                              ("badthr", {"fleet_threshold": np.float64(1.5)}, "fleet_threshold=1.5")):
        d = {k: a for k, a in {**full, **change}.items() if a is not None}
        np.savez(tmp_path / f"{name}.npz", **d)
        with pytest.raises(ValueError, match=msg):
            BoxVerifier(tmp_path / f"{name}.npz")
    plain = {k: a for k, a in full.items() if not k.startswith("fleet_")}
    np.savez(tmp_path / "plain.npz", **plain)  # a model without the stage still loads, and scores alike
    f = np.random.default_rng(1).normal(size=(50, 948)) * v.scale + v.mean
    one = BoxVerifier(tmp_path / "plain.npz")
    assert one.fleet is None and np.allclose(one.feature_probabilities(f), v.target_probabilities(f))
    assert not v.feature_probabilities(f)[v.fleet_probabilities(f) < v.fleet["threshold"]].any()


def test_scenario_verifier_wraps_the_oblique_detector():
    from shared.scenario import ScenarioError, parse_scenario
    from services.tracker.detector import CascadeDetector, ViewSwitchingDetector
    from services.tracker.service import make_detector
    from services.tracker.verifier import BoxVerifier, VerifiedDetector

    base = {"tracking": {"enabled": True, "detector": "cascade", "cascade": None}, "targets": [{"motion": "still"}]}
    plain = make_detector(parse_scenario(base, "t"))  # cascade null: no nadir detection, the oblique unverified
    assert isinstance(plain, ViewSwitchingDetector) and plain.nadir is None
    assert isinstance(plain.oblique, CascadeDetector)
    sc = parse_scenario({**base, "tracking": {**base["tracking"], "verifier": str(MODEL)}}, "t")
    det = make_detector(sc)
    assert isinstance(det.oblique, VerifiedDetector) and isinstance(det.oblique.base, CascadeDetector)
    assert det.oblique.base.min_neighbors == det.oblique.base.search_min_neighbors == 2
    assert det.oblique.verifier.threshold == BoxVerifier(MODEL).threshold  # the model's own
    lower = make_detector(parse_scenario({**base, "tracking": {**base["tracking"], "verifier": str(MODEL),
                                                               "verifier_threshold": 0.5}}, "t"))
    assert lower.oblique.verifier.threshold == 0.5
    with pytest.raises(ScenarioError, match="verifier_threshold needs tracking.verifier"):
        parse_scenario({**base, "tracking": {**base["tracking"], "verifier_threshold": 0.5}}, "t")
    with pytest.raises(ScenarioError, match="verifier_threshold"):
        parse_scenario({**base, "tracking": {**base["tracking"], "verifier": str(MODEL), "verifier_threshold": 1.0}},
                       "t")
    loose = make_detector(parse_scenario({**base, "tracking": {**base["tracking"], "verifier": str(MODEL),
                                                               "search_min_neighbors": 1}}, "t"))
    assert (loose.oblique.base.min_neighbors, loose.oblique.base.search_min_neighbors) == (2, 1)
    assert loose.oblique.base.search_scale_factor == loose.oblique.base.scale_factor == 1.1
    fine = make_detector(parse_scenario({**base, "tracking": {**base["tracking"], "search_scale_factor": 1.05}}, "t"))
    assert (fine.oblique.scale_factor, fine.oblique.search_scale_factor) == (1.1, 1.05)
    with pytest.raises(ScenarioError, match="search_scale_factor"):
        parse_scenario({**base, "tracking": {**base["tracking"], "search_scale_factor": 1.0}}, "t")
    cut = make_detector(parse_scenario({"tracking": {"enabled": True, "detector": "cascade", "verifier": str(MODEL), "search_stages": 12},
                                        "targets": [{"motion": "still"}]}, "t"))
    assert cut.oblique.base._search_clf is not cut.oblique.base._clf  # the verified one's scans are cut
    assert cut.nadir._search_clf is cut.nadir._clf  # the unverified nadir cascade keeps all its stages
    with pytest.raises(ValueError, match=r"tracking.search_stages=16 for tracking.cascade_oblique"):
        make_detector(parse_scenario({**base, "tracking": {**base["tracking"], "search_stages": 16}}, "t"))
    single = make_detector(parse_scenario({"tracking": {"enabled": True, "detector": "cascade", "cascade_oblique": None,
                                                        "verifier": "services/tracker/data/target_verifier.npz"},
                                           "targets": [{"motion": "still"}]}, "t"))
    assert isinstance(single, VerifiedDetector)  # one cascade for every view: it is the one verified
    both = make_detector(parse_scenario({"tracking": {"enabled": True, "detector": "cascade", "verifier": str(MODEL)},
                                         "targets": [{"motion": "still"}]}, "t"))
    assert isinstance(both, ViewSwitchingDetector) and isinstance(both.oblique, VerifiedDetector)
    assert isinstance(both.nadir, CascadeDetector)
    bad = parse_scenario({**base, "tracking": {**base["tracking"], "verifier": "no/such/model.npz"}}, "t")
    with pytest.raises(FileNotFoundError, match="tracking.verifier"):
        make_detector(bad)


def _poses(rng, region, n, with_target):
    out = []
    while len(out) < n:
        xy = rng.uniform(region[0] + 20.0, region[1] - 20.0)
        yaw = float(rng.integers(4)) * math.pi / 2 + float(rng.normal(0.0, 0.05))
        tgt = None
        if with_target:
            fwd, side = rng.uniform(5.0, 11.0), rng.uniform(-2.0, 2.0)
            tgt = (xy[0] + fwd * math.cos(yaw) - side * math.sin(yaw), xy[1] + fwd * math.sin(yaw) + side * math.cos(yaw),
                   float(rng.uniform(-math.pi, math.pi)), float(rng.random()))
        out.append(((float(xy[0]), float(xy[1]), 10.0), yaw, tgt))
    return out


@pytest.fixture(scope="module")
def paper_frames():
    """[(image, ctx, true box or None)]: N_TARGET frames with the target, then N_FREE without."""
    from shared.scenario import load_scenario
    from services.tracker.detector import CascadeDetector, FrameContext
    from services.tracker.render import SceneRenderer
    from services.tracker.service import target_extent

    sc = load_scenario(PAPER)
    region = np.array(sc.search.region_m, float)
    rng = np.random.default_rng(2026)
    poses = _poses(rng, (region.min(axis=0), region.max(axis=0)), N_TARGET, True)
    poses += _poses(rng, (region.min(axis=0), region.max(axis=0)), N_FREE, False)
    pitch = math.radians(sc.camera.gimbal_pitch_deg)
    frames = []
    with SceneRenderer(sc) as r:
        n = r.n_uavs
        for pos, yaw, tgt in poses:
            uav = [[5000.0 + 10.0 * i, -5000.0, 10.0] for i in range(n)]
            uav[0] = list(pos)
            quat = [[1.0, 0.0, 0.0, 0.0]] * n
            quat[0] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
            tt = (truth(pos=(tgt[0], tgt[1], 0.0), heading=tgt[2], speed=1.4, phase=tgt[3]) if tgt
                  else truth(pos=(-5000.0, -5000.0, 0.0)))
            r.set_state(uav, quat, [pitch] * n, [tt])
            frames.append((r.render(1).copy(), FrameContext(0, pos, yaw, pitch, r.camera),
                           r.gt_box(1, 1) if tgt else None))
    cascade = CascadeDetector(XML_OBLIQUE, min_neighbors=1, search_range_m=12.0, extent=target_extent(sc))
    return cascade, frames


def test_verifier_keeps_the_target_and_drops_ground_texture_in_the_paper_scene(paper_frames):
    from services.tracker.metrics import match_detections
    from services.tracker.verifier import BoxVerifier, VerifiedDetector

    cascade, frames = paper_frames
    verified = VerifiedDetector(cascade, BoxVerifier(MODEL))
    with_t, free = frames[:N_TARGET], frames[N_TARGET:]
    assert all(gt is not None for _, _, gt in with_t)
    found = {}
    fps = {}
    for name, det in (("cascade", cascade), ("verified", verified)):
        hits = [match_detections([d.box_px for d in det.detect(img, ctx)], gt) for img, ctx, gt in with_t]
        found[name] = sum(1 for h in hits if h[0])
        fps[name] = sum(len(det.detect(img, ctx)) for img, ctx, _ in free) + sum(h[1] for h in hits)
    # Measured (train_verifier.py, 800 frames of this scene, min_neighbors 1): the cascade finds the
    # target in 0.84 of such frames and fires 0.38 times per target-free frame; with the verifier
    # 0.835 and 0 (it rejected all 327 false detections, the highest at p 0.0035 for a 0.97 threshold).
    assert found["cascade"] >= N_TARGET // 2, found
    assert found["verified"] >= 0.8 * found["cascade"], found
    assert fps["cascade"] >= 5, fps  # the grass does fool the cascade here: the check below means something
    assert fps["verified"] <= 0.3 * fps["cascade"], fps


def test_the_fleet_stage_keeps_the_walker(paper_frames):
    # The fleet stage's threshold is high (0.98): the walker's boxes must still pass it.
    from services.tracker.metrics import iou
    from services.tracker.verifier import BoxVerifier, features, patch

    cascade, frames = paper_frames
    v = BoxVerifier(MODEL)
    boxes = [(img, d.box_px) for img, ctx, gt in frames[:N_TARGET] for d in cascade.detect(img, ctx)
             if iou(d.box_px, gt) >= 0.3]
    assert len(boxes) >= N_TARGET // 2
    q = v.fleet_probabilities(np.stack([features(patch(img, b)) for img, b in boxes]))
    assert (q >= v.fleet["threshold"]).mean() >= 0.9, np.sort(q)[:5]


def test_verified_detector_passes_window_detections_and_needs_colour(paper_frames):
    from services.tracker.detector import SearchWindow
    from services.tracker.verifier import BoxVerifier, VerifiedDetector

    cascade, frames = paper_frames
    verified = VerifiedDetector(cascade, BoxVerifier(MODEL))
    img, ctx, gt = frames[0]
    win = SearchWindow.around(gt, ctx, margin_px=20.0)
    assert verified.detect(img, ctx, win) == cascade.detect(img, ctx, win)  # a track's window: the gate vets
    with pytest.raises(ValueError, match="colour"):
        verified.detect(img[:, :, 0].copy(), ctx)


def test_training_rates_split_recall_by_true_box_height():
    # train_verifier.rates: frame recall overall and per height bin of the true box (the 12 x 24
    # window cannot match a much smaller target); target-free frames count only as false positives.
    from services.tracker.training.train_verifier import rates

    d = {"with_target": np.array([True, True, True, False]), "box_h": np.array([18.0, 33.0, 27.0, np.nan]),
         "frame": np.array([0, 1, 1, 2, 3]), "y": np.array([1, 1, 0, 1, 0]), "n": np.array([5, 5, 5, 1, 5])}
    r = rates(d, None, 0.5, mn=2)  # frame 2's hit has n 1 <= mn: not kept
    assert r["recall"] == round(2 / 3, 4) and r["fp_per_frame"] == 0.5
    assert r["recall_by_box_height_px"]["0-20"] == [1, 1.0]
    assert r["recall_by_box_height_px"]["25-30"] == [1, 0.0]
    assert r["recall_by_box_height_px"][">=30"] == [1, 1.0]
    assert r["recall_by_box_height_px"]["40-inf"] == [0, None]
    verified = rates(d, np.array([0.9, 0.1, 0.9, 0.9, 0.1]), 0.5, mn=2)
    assert verified["recall"] == round(1 / 3, 4) and verified["fp_per_frame"] == 0.25


def test_a_lower_threshold_keeps_more_true_and_more_false_detections():
    # train_verifier.threshold_sweep (--thresholds): the rates at other thresholds than the model's.
    from services.tracker.training.train_verifier import rates, threshold_sweep

    rng = np.random.default_rng(4)
    n_frames, n_det = 60, 400
    d = {"with_target": rng.random(n_frames) < 0.5, "box_h": rng.uniform(15, 45, n_frames),
         "frame": rng.integers(0, n_frames, n_det), "y": rng.integers(0, 2, n_det), "n": rng.integers(1, 6, n_det)}
    d["y"][~d["with_target"][d["frame"]]] = 0  # no true detection in a target-free frame
    p = np.where(d["y"] == 1, rng.uniform(0.3, 1.0, n_det), rng.uniform(0.0, 0.7, n_det))
    sweep = threshold_sweep(d, p, [0.9, 0.5, 0.1, 0.5])
    assert list(sweep) == ["0.9", "0.5", "0.1"]
    assert sweep["0.5"]["verified"] == rates(d, p, 0.5)
    rec = [sweep[t]["verified"]["recall"] for t in sweep]
    fp = [sweep[t]["verified"]["fp_per_frame"] for t in sweep]
    assert rec == sorted(rec) and fp == sorted(fp) and fp[0] < fp[-1] and rec[0] < rec[-1]
    for t in sweep:  # min_neighbors 1 keeps at least what the tracker's 2 keeps
        assert sweep[t]["verified_min_neighbors_1"]["recall"] >= sweep[t]["verified"]["recall"]


def test_training_reports_of_other_evaluations_do_not_overwrite_each_other():
    from services.tracker.training.train_verifier import report_name

    names = {report_name("_obl12_sf1.05", 800, None), report_name("_obl12_sf1.05", 4000, None),
             report_name("_obl12_sf1.05", 800, Path("services/tracker/data/target_verifier.npz")),
             report_name("_obl12_sf1.05", 800, Path("build/verifier/v12.npz")),
             report_name("_obl12_sf1.05_min30px", 800, None)}
    assert len(names) == 5
    assert report_name("", 800, None) == "report.json"  # the training run's name is unchanged
    assert report_name("_obl12", 4000, Path("v12.npz")) == "report_obl12_paper4000_eval-v12.json"


N_FLEET = 40


@pytest.fixture(scope="module")
def fleet_views():
    """The paper scenario's detector with whole-frame scans at 12 stages and window scales 1.05 apart
    (the scan that found the fleet's parked UAVs in the whole paper run of 2026-12-22), and per view
    of train_verifier.fleet_poses (the fleet on its home grid from a climbing UAV, neighbours in the
    air; seed 2027, not a training seed): (image, ctx, airframe flag per detection of the cascade alone,
    the cascade's detections, the verified ones)."""
    from shared.scenario import load_scenario, parse_scenario
    from services.tracker.detector import FrameContext, ViewSwitchingDetector
    from services.tracker.render import SceneRenderer
    from services.tracker.service import make_detector
    from services.tracker.verifier import VerifiedDetector

    from services.tracker.training.train_verifier import airframe_flags, fleet_poses, pose_fleet

    raw = load_scenario(PAPER).model_dump(mode="json")
    raw["tracking"].update(detector="cascade", search_stages=12, search_scale_factor=1.05)
    sc = parse_scenario(raw, "paper-12-stages")
    det = make_detector(sc)
    det = det.oblique if isinstance(det, ViewSwitchingDetector) else det  # every view here is oblique (>= 20 deg)
    assert isinstance(det, VerifiedDetector)
    out = []
    with SceneRenderer(sc) as r:
        for pos, yaws, pitch in fleet_poses(sc, N_FLEET, np.random.default_rng([2027, 0xF1EE])):
            pose_fleet(r, pos, yaws, pitch)
            img = r.render(1).copy()
            ctx = FrameContext(0, tuple(float(v) for v in pos[0]), float(yaws[0]), pitch, r.camera)
            raw_dets = det.base.detect(img, ctx)
            out.append((airframe_flags(r, raw_dets), raw_dets, det.detect(img, ctx)))
    return out


def test_the_verifier_rejects_the_fleet_s_own_airframes(fleet_views):
    # The whole paper run of 2026-12-22 confirmed false tracks on parked UAVs seen by UAVs climbing
    # out of the home grid: the verifier then had never seen a quadrotor. The shipped one is trained
    # with views of the fleet among its negatives (train_verifier.py --fleet-frames).
    on_airframe = [d for flags, dets, _ in fleet_views for d, f in zip(dets, flags) if f]
    frames_with = sum(1 for flags, _, _ in fleet_views if any(flags))
    kept = [v for flags, dets, verified in fleet_views for v in verified
            if any(f and v.box_px == d.box_px for d, f in zip(dets, flags))]
    n_cascade = sum(len(dets) for _, dets, _ in fleet_views)
    n_verified = sum(len(v) for _, _, v in fleet_views)
    assert len(on_airframe) >= 5 and frames_with >= 3, (len(on_airframe), frames_with)  # the views mean something
    assert not kept, [v.box_px for v in kept]
    assert n_cascade >= 20 and n_verified <= 0.05 * n_cascade, (n_cascade, n_verified)

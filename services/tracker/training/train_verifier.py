"""Train and evaluate the detection verifier (:mod:`services.tracker.verifier`) on the project's renders.

Samples: the oblique cascade (``services/tracker/data/target_cascade_oblique.xml``,
as :func:`services.tracker.service.make_detector` builds it, ``search_range_m``
``--range`` m) runs with ``min_neighbors`` 1 on views of the training
distribution of that cascade (:mod:`make_dataset`'s ``oblique`` family: UAV at
8-15 m, gimbal 20-60 deg, any heading, random scenes: grass texture, ground
marks, trees, buildings, pedestrians of random size and clothing):

* frames with a target 3-12 m ahead: its detections overlapping the true box
  at IoU >= 0.3 are positives; those not touching it are negatives (in between:
  left out);
* as many target-free frames: every detection is a negative;
* ``--fleet-frames`` views of the scenario's scene with the fleet's own UAVs in them
  (:func:`fleet_poses`: parked on the home grid seen from a UAV climbing out of it,
  neighbours in the air): every detection is a negative. The verifier rejects what it
  was shown: the sets above render the other UAVs far away, and a verifier trained on them
  alone kept detections on parked UAVs (a whole paper run confirmed false tracks on them:
  docs/detection.md). Views of seed ``--seed`` are trained on (all negatives, so none is
  held back for the threshold), as many of ``--heldout-seed`` are evaluated (``fleet`` in the
  report: false positives per frame, and ``airframe_detections``, those on another UAV).

Each sample keeps the cascade's merged-window count ``n``. OpenCV keeps a group
of windows only when it has more than ``min_neighbors``: mined with 1, the
samples have ``n >= 2``; the tracker (``tracking.min_neighbors`` 2) keeps
``n >= 3``, so the reported rates count those. Training uses all (the groups of
two are near misses, as hard as negatives come). A logistic regression (L2, ``--c``; scipy L-BFGS, deterministic) is
fitted on the standardised features of the training scenes; the threshold is
the highest that keeps ``--recall`` of the validation scenes' positives
(a fifth of the scenes, not trained on). ``--cascade`` takes another oblique
cascade's detections (e.g. the shipped one's first stages,
``truncate_cascade.py``).

Evaluation, on scenes of ``--heldout-seed`` (other textures, objects, colours,
poses) and on the paper scenario's own scene (``--scenario``, default
``scenarios/paper.yaml``: its grass, at its search pose: mission altitude,
the scenario's gimbal pitch, axis-aligned headings as on the coverage lanes,
anywhere in the search region; its target, walking 3-12 m ahead, in half the
frames): recall of the frames with the target (a detection at IoU >= 0.3) and
false positives per frame, cascade alone and with the verifier, and the
recall per height of the true box (``recall_by_box_height_px``: the 12 x 24
window cannot match a target much under 24 px tall); and the verifier's cost
per detection. ``--scale-factor`` is the scans' ``detectMultiScale``
scaleFactor (``tracking.search_scale_factor``); ``--heldout-min-box-px`` draws
the held-out target poses again until the target is that tall (a held-out set
at the sizes the cascade is made for).

Usage::

    python services/tracker/training/train_verifier.py --out build/verifier \
        [--scenes 30 --frames 60 --seed 11 --heldout-seed 12] [--dest services/tracker/data/target_verifier.npz]
    python services/tracker/training/train_verifier.py --out build/verifier \
        --model services/tracker/data/target_verifier.npz     # evaluate the shipped one only

Rates are reported for the tracker's default ``tracking.min_neighbors`` 2 and for 1.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

from shared.messages import TargetTruth  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402
from services.tracker.detector import CascadeDetector, FrameContext  # noqa: E402
from services.tracker.metrics import iou  # noqa: E402
from services.tracker.render import SceneRenderer  # noqa: E402
from services.tracker.service import ROOT as _REPO, target_extent  # noqa: E402
from services.tracker.verifier import CONTEXT, PATCH, BoxVerifier, features, patch, quadratic_terms  # noqa: E402
from services.tracker.training.make_dataset import (  # noqa: E402
    Pose, SceneSampler, _scene_seeds, box_inside, sample_pose, sample_view, scene_scenario)

CASCADE = _REPO / "services/tracker/data/target_cascade_oblique.xml"
SCENARIO_FRAMES = 800  # default --scenario-frames
FLEET_FRAMES = 800  # default --fleet-frames
FLEET_PCA = 24  # default --fleet-pca
FLEET_THRESHOLD = 0.98  # default --fleet-threshold (module notes of services.tracker.verifier)
ALTITUDE, PITCH_DEG, TARGET_RANGE = (8.0, 15.0), (20.0, 60.0), (3.0, 12.0)
POS_IOU, NEG_IOU = 0.3, 0.05
RUNTIME_MIN_NEIGHBORS = 2  # tracking.min_neighbors default
SCALE_FACTOR = 1.1  # CascadeDetector's default scale_factor: the tracker's scans without tracking.search_scale_factor


def _detect(det: CascadeDetector, img: np.ndarray, xyz, yaw: float, pitch: float, cam) -> list:
    ctx = FrameContext(sim_time_ns=0, position_enu=xyz, yaw_rad=yaw, gimbal_pitch_rad=pitch, camera=cam)
    return det.detect(img, ctx)


def _label(dets, box) -> list[int]:
    """1 positive, 0 negative, -1 ambiguous, per detection, against the true box (None: no target)."""
    if box is None:
        return [0] * len(dets)
    out = []
    for d in dets:
        o = iou(d.box_px, box)
        out.append(1 if o >= POS_IOU else (0 if o < NEG_IOU else -1))
    return out


def _accumulator(scene: bool = False) -> dict[str, list]:
    keys = ("X", "y", "n", "frame", "with_target", "box_h") + (("scene",) if scene else ())
    return {k: [] for k in keys}


def _harvest(acc: dict, img: np.ndarray, dets, box, frame: int, scene: int | None = None) -> None:
    """Record frame ``frame`` (with a target when ``box`` is its true box) and its labelled detections."""
    acc["with_target"].append(box is not None)
    acc["box_h"].append(float(box[3]) if box is not None else float("nan"))
    for d, lab in zip(dets, _label(dets, box)):
        if lab < 0:  # ambiguous: partly on the target
            continue
        acc["X"].append(features(patch(img, d.box_px)))
        acc["y"].append(lab)
        acc["n"].append(int(d.score))
        acc["frame"].append(frame)
        if scene is not None:
            acc["scene"].append(scene)


def _arrays(acc: dict) -> dict:
    out = {"X": np.stack(acc["X"]) if acc["X"] else np.empty((0, 948), np.float32)}
    out.update({k: np.array(v, int) for k, v in acc.items() if k not in ("X", "with_target", "box_h")})
    out["with_target"] = np.array(acc["with_target"], bool)
    out["box_h"] = np.array(acc["box_h"], float)
    return out


def collect(seed: int, n_scenes: int, frames: int, range_m: float, log=print, cascade: Path = CASCADE,
            scale_factor: float = SCALE_FACTOR, min_box_px: float = 0.0) -> dict:
    """Samples from ``n_scenes`` random scenes: ``frames`` target frames and as many target-free ones
    per scene (target poses drawn again until the true box is at least ``min_box_px`` tall). Returns
    arrays X (features), y (label), n (merged windows), scene (index), frame (global index),
    with_target and box_h (the true box's height [px], NaN without a target) per frame."""
    rng = np.random.default_rng([seed, 0x7E5F])
    acc = _accumulator(scene=True)
    t0 = time.time()
    for k, sseed in enumerate(_scene_seeds(seed, n_scenes)):
        s = SceneSampler(scene_scenario(sseed, rng))
        det = CascadeDetector(cascade, scale_factor, min_neighbors=1, search_range_m=range_m)
        try:
            for f in range(2 * frames):
                if f % 2 == 0:
                    while True:
                        p = sample_pose(s, rng, altitude=ALTITUDE, pitch_deg=PITCH_DEG, target_range=TARGET_RANGE)
                        s.set_pose(p)
                        box = s.r.gt_box(1, p.truth.target_id)
                        if (box is not None and box[3] >= min_box_px and box_inside(box, s.r.width, s.r.height)
                                and s.visible(p, p.truth) >= 0.9):
                            break
                else:
                    p = Pose(*sample_view(s, rng, ALTITUDE, PITCH_DEG))
                    s.set_pose(p)
                    box = None
                img = s.r.render(1)
                dets = _detect(det, img, p.uav_xyz, p.yaw, p.pitch, s.r.camera)
                _harvest(acc, img, dets, box, len(acc["with_target"]), scene=k)
        finally:
            s.close()
        log(f"[verifier] scene {k + 1}/{n_scenes} (seed {sseed}): {len(acc['with_target'])} frames, "
            f"{sum(acc['y'])} pos, {len(acc['y']) - sum(acc['y'])} neg, {time.time() - t0:.0f} s")
    return _arrays(acc)


def fit(X: np.ndarray, y: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(mean, scale, weights, bias) of an L2 logistic regression on standardised X; positives and
    negatives weigh equally in total."""
    mean = X.mean(axis=0).astype(np.float64)
    scale = X.std(axis=0).astype(np.float64)
    scale[scale < 1e-6] = 1.0
    Z = (X - mean) / scale
    w_pos, w_neg = 0.5 / max(1, (y == 1).sum()), 0.5 / max(1, (y == 0).sum())
    sw = np.where(y == 1, w_pos, w_neg)
    t = y.astype(np.float64)
    lam = 1.0 / (c * len(y))

    def loss(theta):
        w, b = theta[:-1], theta[-1]
        z = Z @ w + b
        lp = np.logaddexp(0.0, -z)  # -log sigmoid(z)
        ln = np.logaddexp(0.0, z)   # -log(1 - sigmoid(z))
        val = float((sw * (t * lp + (1 - t) * ln)).sum() + 0.5 * lam * (w @ w))
        p = 1.0 / (1.0 + np.exp(-z))
        g = sw * (p - t)
        return val, np.concatenate([Z.T @ g + lam * w, [g.sum()]])

    res = minimize(loss, np.zeros(Z.shape[1] + 1), jac=True, method="L-BFGS-B", options={"maxiter": 2000})
    return mean, scale, res.x[:-1], float(res.x[-1])


def fit_fleet(X_pos: np.ndarray, X_fleet: np.ndarray, k: int, c: float, threshold: float) -> dict:
    """The fleet stage (:mod:`services.tracker.verifier`): a logistic regression of the target's
    samples ``X_pos`` against the fleet views' ``X_fleet`` on the features and the pairwise products
    of their first ``k`` principal components (SVD of every third standardised sample)."""
    Xf = np.concatenate([X_pos, X_fleet]).astype(np.float64)
    yf = np.concatenate([np.ones(len(X_pos), int), np.zeros(len(X_fleet), int)])
    mean = Xf.mean(axis=0)
    scale = Xf.std(axis=0) + 1e-6
    _, _, vt = np.linalg.svd(((Xf - mean) / scale)[::3], full_matrices=False)
    basis = vt[:k].T
    ex_mean, ex_scale, w, b = fit(quadratic_terms(Xf, mean, scale, basis), yf, c)
    return {"fleet_mean": mean, "fleet_scale": scale, "fleet_basis": basis, "fleet_ex_mean": ex_mean,
            "fleet_ex_scale": ex_scale, "fleet_weights": w, "fleet_bias": np.float64(b),
            "fleet_threshold": np.float64(threshold)}


def save_model(dest: Path, model, stage: dict | None, threshold: float, trained: dict) -> None:
    """Write a verifier model file (:class:`services.tracker.verifier.BoxVerifier` reads it)."""
    mean, scale, w, b = model
    dest.parent.mkdir(parents=True, exist_ok=True)
    extra = {} if stage is None else {k: (v if k in ("fleet_bias", "fleet_threshold") else np.asarray(v, np.float32))
                                      for k, v in stage.items()}
    np.savez(dest, mean=mean.astype(np.float32), scale=scale.astype(np.float32), weights=w.astype(np.float32),
             bias=np.float64(b), threshold=np.float64(threshold), patch=np.array(PATCH), context=np.float64(CONTEXT),
             trained=np.array(json.dumps(trained)), **extra)


def rates(d: dict, prob: np.ndarray | None, threshold: float, mn: int = RUNTIME_MIN_NEIGHBORS) -> dict:
    """Frame recall (the target found by a kept positive) and false positives per frame, counting the
    detections the tracker's cascade keeps (n > mn), kept by the verifier when ``prob`` is given."""
    kept = d["n"] > mn
    if prob is not None:
        kept &= prob >= threshold
    wt = d["with_target"]
    found = np.zeros(len(wt), bool)
    found[d["frame"][kept & (d["y"] == 1)]] = True
    fp = int((kept & (d["y"] == 0)).sum())
    nf = len(wt)
    out = {"frames": nf, "target_frames": int(wt.sum()), "recall": round(float(found[wt].mean()), 4) if wt.any() else None,
           "fp_per_frame": round(fp / nf, 4), "fp_per_target_free_frame":
           round(int((kept & (d["y"] == 0) & ~wt[d["frame"]]).sum()) / max(1, int((~wt).sum())), 4)}
    if "box_h" in d:
        out["recall_by_box_height_px"] = recall_by_height(found, wt, d["box_h"])
    return out


def threshold_sweep(d: dict, prob: np.ndarray, thresholds) -> dict:
    """What the verifier keeps at other thresholds than its own (recall against false positives), with
    the tracker's min_neighbors and with 1: {"t": {"verified": rates, "verified_min_neighbors_1": rates}}."""
    return {f"{t:g}": {"verified": rates(d, prob, t), "verified_min_neighbors_1": rates(d, prob, t, 1)}
            for t in sorted(set(thresholds), reverse=True)}


HEIGHT_BINS_PX = (0.0, 20.0, 25.0, 30.0, 40.0, math.inf)


def recall_by_height(found: np.ndarray, with_target: np.ndarray, box_h: np.ndarray) -> dict:
    """Frame recall per bin of the true box's height [px] ("lo-hi": [target frames, recall]), and
    over all frames with the box at least 30 px tall (">=30")."""
    out = {}
    h = np.where(with_target, box_h, np.nan)
    bins = [(f"{lo:g}-{hi:g}", (h >= lo) & (h < hi)) for lo, hi in zip(HEIGHT_BINS_PX, HEIGHT_BINS_PX[1:])]
    for name, sel in bins + [(">=30", h >= 30.0)]:
        out[name] = [int(sel.sum()), round(float(found[sel].mean()), 4) if sel.any() else None]
    return out


def _yaw_quat(yaw: float) -> list[float]:
    """world_from_body (w, x, y, z) of a level UAV heading ``yaw`` [rad]."""
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _away() -> TargetTruth:
    """Target 1 standing far outside every view (a target-free frame)."""
    return TargetTruth(target_id=1, tick=0, sim_time_ns=0, position_m=(-5000.0, -5000.0, 0.0),
                       velocity_m_s=(0.0, 0.0, 0.0), heading_rad=0.0)


def collect_scenario(path: Path, n_frames: int, seed: int, range_m: float, log=print,
                     cascade: Path = CASCADE, scale_factor: float = SCALE_FACTOR) -> dict:
    """Samples from the scenario's own scene at its search pose (module notes)."""
    sc = load_scenario(path)
    rng = np.random.default_rng([seed, 0x5CE7])
    r = SceneRenderer(sc)
    det = CascadeDetector(cascade, scale_factor, min_neighbors=1, search_range_m=range_m, extent=target_extent(sc))
    region = np.array(sc.search.region_m, float)
    lo, hi = region.min(axis=0), region.max(axis=0)
    alt, pitch = sc.mission.altitude_m, math.radians(sc.camera.gimbal_pitch_deg)
    nu = r.n_uavs
    far = [[5000.0 + 10 * i, -5000.0, 10.0] for i in range(nu)]
    acc = _accumulator()
    t0 = time.time()
    try:
        for f in range(n_frames):
            xy = rng.uniform(lo, hi)
            yaw = float(rng.integers(4)) * math.pi / 2 + float(rng.normal(0.0, 0.05))
            xyz = (float(xy[0]), float(xy[1]), float(alt))
            pos = [list(p) for p in far]
            pos[0] = list(xyz)
            quat = [[1.0, 0.0, 0.0, 0.0]] * nu
            quat[0] = _yaw_quat(yaw)
            box = None
            tt = None
            if f % 2 == 0:
                d_ahead, side = rng.uniform(*TARGET_RANGE), rng.uniform(-2.0, 2.0)
                gx = xyz[0] + d_ahead * math.cos(yaw) - side * math.sin(yaw)
                gy = xyz[1] + d_ahead * math.sin(yaw) + side * math.cos(yaw)
                h = float(rng.uniform(-math.pi, math.pi))
                tt = TargetTruth(target_id=1, tick=0, sim_time_ns=0, position_m=(gx, gy, 0.0),
                                 velocity_m_s=(1.4 * math.cos(h), 1.4 * math.sin(h), 0.0), heading_rad=h,
                                 gait_phase=float(rng.random()))
            else:
                tt = _away()
            r.set_state(pos, quat, [pitch] * nu, [tt])
            if f % 2 == 0:
                box = r.gt_box(1, 1)
                if box is None or not box_inside(box, r.width, r.height):
                    continue
            img = r.render(1)
            dets = _detect(det, img, xyz, yaw, pitch, r.camera)
            _harvest(acc, img, dets, box, len(acc["with_target"]))
    finally:
        r.close()
    log(f"[verifier] {sc.name}: {len(acc['with_target'])} frames, {sum(acc['y'])} pos, "
        f"{len(acc['y']) - sum(acc['y'])} neg, {time.time() - t0:.0f} s")
    return _arrays(acc)


FLEET_SPACING_M = (4.0, 12.0)  # home-grid spacings of the fleet views (paper.yaml: 8 m)
PARKED_Z_M = 0.12  # body origin of a UAV standing on the ground (SceneRenderer's start pose)
AIRFRAME_SHARE = 0.05  # a fleet view's detection is on an airframe when this share of its box shows one


def _box_share(mask: np.ndarray, box) -> float:
    """Share of the pixels of ``box`` (x, y, w, h) [px] where ``mask`` is set."""
    x, y, w, h = (int(round(v)) for v in box)
    sub = mask[max(0, y):max(0, y + h), max(0, x):max(0, x + w)]
    return float(sub.mean()) if sub.size else 0.0


def fleet_poses(sc, n_frames: int, rng: np.random.Generator):
    """``n_frames`` views of scenario ``sc``'s scene with the fleet's own airframes in them, as
    (UAV positions (n, 3) [m, world ENU], yaws (n,) [rad], gimbal pitch [rad]); the viewer is UAV 1.
    Even frames: it climbs out of the home grid (its pad +-0.5 m, 1 m to 3 m over the mission
    altitude, looking within 60 deg of a neighbour on the grid), the others stand on their pads of a
    square grid (random spacing ``FLEET_SPACING_M``, the grid anywhere in the search region), each
    airborne over its pad with probability 0.2 (taking off or landing); odd frames: the viewer at its
    search pose anywhere in the region (mission altitude -2 to +5 m) with 1-3 neighbours 2-15 m ahead
    at 0.12 m (landed) to 5 m over the mission altitude, the rest far away. Any heading of the others;
    the gimbal at the scenario's pitch in half the frames, 20-60 deg in the rest."""
    nu = sc.uavs.count
    if nu < 2:
        raise ValueError(f"scenario {sc.name!r}: uavs.count={nu}: fleet views need at least 2 UAVs")
    region = np.array(sc.search.region_m, float)
    lo, hi = region.min(axis=0), region.max(axis=0)
    alt = sc.mission.altitude_m
    cols = max(1, math.ceil(math.sqrt(nu)))
    for f in range(n_frames):
        pos = np.array([[5000.0 + 10 * i, -5000.0, 10.0] for i in range(nu)])
        yaws = rng.uniform(-math.pi, math.pi, nu)
        pitch = math.radians(sc.camera.gimbal_pitch_deg if rng.random() < 0.5 else rng.uniform(*PITCH_DEG))
        if f % 2 == 0:
            spacing = rng.uniform(*FLEET_SPACING_M)
            origin = rng.uniform(lo, np.maximum(lo, hi - spacing * cols))
            slots = rng.permutation(nu)
            for i, k in enumerate(slots):
                pos[i] = (origin[0] + (k % cols) * spacing, origin[1] + (k // cols) * spacing, PARKED_Z_M)
                if i > 0 and rng.random() < 0.2:
                    pos[i, 2] = rng.uniform(0.5, alt + 3.0)
            pos[0, :2] += rng.uniform(-0.5, 0.5, 2)
            pos[0, 2] = rng.uniform(1.0, alt + 3.0)
            near = [i for i in range(1, nu) if np.hypot(*(pos[i, :2] - pos[0, :2])) < 1.6 * spacing]
            other = pos[near[int(rng.integers(len(near)))] if near else 1 + int(rng.integers(nu - 1))]
            yaws[0] = math.atan2(other[1] - pos[0, 1], other[0] - pos[0, 0]) + rng.uniform(-1.05, 1.05)
        else:
            pos[0] = (*rng.uniform(lo, hi), rng.uniform(alt - 2.0, alt + 5.0))
            for i in range(1, 1 + int(rng.integers(1, 4))):
                d, side = rng.uniform(2.0, 15.0), rng.uniform(-0.6, 0.6)
                ang = yaws[0] + side
                z = PARKED_Z_M if rng.random() < 0.2 else rng.uniform(0.5, alt + 5.0)
                pos[i] = (pos[0, 0] + d * math.cos(ang), pos[0, 1] + d * math.sin(ang), z)
        yield pos, yaws, pitch


def pose_fleet(r: SceneRenderer, pos: np.ndarray, yaws: np.ndarray, pitch: float) -> None:
    """Pose a :func:`fleet_poses` view in ``r`` (the target, if any, far away)."""
    r.set_state(pos, [_yaw_quat(float(y)) for y in yaws], [pitch] * r.n_uavs, [_away()] if r.n_targets else [])


def airframe_flags(r: SceneRenderer, dets) -> list[bool]:
    """Per detection of UAV 1's current view: at least ``AIRFRAME_SHARE`` of its box shows another UAV
    (one segmentation pass)."""
    if not dets:
        return []
    mask = r.airframe_mask(1)
    return [_box_share(mask, d.box_px) >= AIRFRAME_SHARE for d in dets]


def collect_fleet(path: Path, n_frames: int, seed: int, range_m: float, log=print,
                  cascade: Path = CASCADE, scale_factor: float = SCALE_FACTOR) -> dict:
    """Samples of :func:`fleet_poses` views of the scenario's scene (target-free: every detection is
    a negative), with ``airframe`` per sample (1: on another UAV, :func:`airframe_flags`)."""
    sc = load_scenario(path)
    rng = np.random.default_rng([seed, 0xF1EE])
    poses = fleet_poses(sc, n_frames, rng)
    r = SceneRenderer(sc)
    det = CascadeDetector(cascade, scale_factor, min_neighbors=1, search_range_m=range_m, extent=target_extent(sc))
    acc = _accumulator()
    acc["airframe"] = []
    t0 = time.time()
    try:
        for pos, yaws, pitch in poses:
            pose_fleet(r, pos, yaws, pitch)
            img = r.render(1)
            dets = _detect(det, img, tuple(float(v) for v in pos[0]), float(yaws[0]), pitch, r.camera)
            _harvest(acc, img, dets, None, len(acc["with_target"]))
            acc["airframe"] += [int(v) for v in airframe_flags(r, dets)]
    finally:
        r.close()
    log(f"[verifier] {sc.name} fleet views: {len(acc['with_target'])} frames, {len(acc['y'])} neg "
        f"({sum(acc['airframe'])} on airframes), {time.time() - t0:.0f} s")
    return _arrays(acc)


def _cached(path: Path, make) -> dict:
    if path.is_file():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    d = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **d)
    return d


def report_name(tag: str, scenario_frames: int, model: Path | None) -> str:
    """The report's file name: one per sample sets (``tag``: cascade, scale factor, held-out floor),
    paper-scene view count and evaluated model, so that one evaluation does not overwrite another's."""
    frames = "" if scenario_frames == SCENARIO_FRAMES else f"_paper{scenario_frames}"
    evaluated = "" if model is None else f"_eval-{model.stem}"
    return f"report{tag}{frames}{evaluated}.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="sample caches and report (kept: delete to re-render)")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--heldout-seed", type=int, default=12)
    ap.add_argument("--scenes", type=int, default=30)
    ap.add_argument("--heldout-scenes", type=int, default=10)
    ap.add_argument("--frames", type=int, default=60, help="target frames per scene (as many target-free)")
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios/paper.yaml")
    ap.add_argument("--scenario-frames", type=int, default=SCENARIO_FRAMES)
    ap.add_argument("--fleet-frames", type=int, default=FLEET_FRAMES,
                    help="views of the scenario's scene with the fleet's own UAVs in them (collect_fleet), for "
                    "training (--seed) and as many held out (--heldout-seed); 0: none")
    ap.add_argument("--fleet-pca", type=int, default=FLEET_PCA,
                    help="principal components whose pairwise products the fleet stage also weighs; 0: no stage")
    ap.add_argument("--fleet-threshold", type=float, default=FLEET_THRESHOLD,
                    help="the fleet stage's probability a box needs (fleet_threshold)")
    ap.add_argument("--range", type=float, default=12.0, help="search_range_m of the detector [m]")
    ap.add_argument("--c", type=float, default=1.0, help="inverse L2 strength")
    ap.add_argument("--recall", type=float, default=0.98, help="validation positives kept by the threshold")
    ap.add_argument("--dest", type=Path, default=None, help="write the model there")
    ap.add_argument("--model", type=Path, default=None,
                    help="evaluate this trained verifier (.npz) instead of training one (no training renders)")
    ap.add_argument("--cascade", type=Path, default=CASCADE,
                    help="the oblique cascade whose detections are the samples (default: the shipped one)")
    ap.add_argument("--scale-factor", type=float, default=SCALE_FACTOR,
                    help="detectMultiScale scaleFactor of the cascade's scans (tracking.search_scale_factor)")
    ap.add_argument("--heldout-min-box-px", type=float, default=0.0,
                    help="held-out target poses are drawn again until the true box is this tall [px]")
    ap.add_argument("--thresholds", type=lambda v: [float(x) for x in v.split(",")], default=[],
                    metavar="T1,T2,...", help="also report the verified rates at these thresholds (at_threshold)")
    ap.add_argument("--only", choices=("train", "heldout", "scenario", "fleet"), default=None,
                    help="only render that sample set (to run them in parallel), then stop")
    a = ap.parse_args(argv)
    if a.seed == a.heldout_seed:
        ap.error("--seed and --heldout-seed must differ")
    tag = "" if a.cascade.resolve() == CASCADE.resolve() else f"_{a.cascade.stem}"  # caches per cascade
    if a.scale_factor != SCALE_FACTOR:
        tag += f"_sf{a.scale_factor:g}"
    ho_tag = tag + (f"_min{a.heldout_min_box_px:g}px" if a.heldout_min_box_px > 0 else "")
    tr_path = a.out / f"train_s{a.seed}_{a.scenes}x{a.frames}{tag}.npz"
    ho_path = a.out / f"heldout_s{a.heldout_seed}_{a.heldout_scenes}x{a.frames // 2}{ho_tag}.npz"
    scn_path = a.out / f"scenario_{a.scenario.stem}_{a.scenario_frames}{tag}.npz"
    fleet_path = {s: a.out / f"fleet_{a.scenario.stem}_s{s}_{a.fleet_frames}{tag}.npz" for s in (a.seed, a.heldout_seed)}
    kw = dict(cascade=a.cascade, scale_factor=a.scale_factor)

    def fleet(seed: int) -> dict | None:
        if a.fleet_frames <= 0:
            return None
        return _cached(fleet_path[seed], lambda: collect_fleet(a.scenario, a.fleet_frames, seed, a.range, **kw))
    ho_kw = dict(kw, min_box_px=a.heldout_min_box_px)
    if a.only == "train":
        _cached(tr_path, lambda: collect(a.seed, a.scenes, a.frames, a.range, **kw))
        return 0
    if a.only == "heldout":
        _cached(ho_path, lambda: collect(a.heldout_seed, a.heldout_scenes, a.frames // 2, a.range, **ho_kw))
        return 0
    if a.only == "scenario":
        _cached(scn_path, lambda: collect_scenario(a.scenario, a.scenario_frames, a.heldout_seed, a.range,
                                                   **kw))
        return 0
    if a.only == "fleet":
        fleet(a.seed), fleet(a.heldout_seed)
        return 0
    if a.model is not None and a.dest is not None:
        ap.error("--model evaluates a trained verifier; --dest writes a newly trained one")
    if a.model is None:
        tr = _cached(tr_path, lambda: collect(a.seed, a.scenes, a.frames, a.range, **kw))
        fleet_tr = fleet(a.seed)
    ho = _cached(ho_path, lambda: collect(a.heldout_seed, a.heldout_scenes, a.frames // 2, a.range, **ho_kw))
    scn = _cached(scn_path, lambda: collect_scenario(a.scenario, a.scenario_frames, a.heldout_seed, a.range,
                                                     **kw))
    fleet_ho = fleet(a.heldout_seed)
    if a.model is not None:
        v = BoxVerifier(a.model)
        threshold = v.threshold
        with np.load(a.model) as z:
            report = {"model": str(a.model), "trained": json.loads(str(z["trained"])), "threshold": threshold}
    else:
        n_val = max(1, a.scenes // 5)
        val = tr["scene"] >= a.scenes - n_val
        X, y = tr["X"][~val], tr["y"][~val]
        t0 = time.time()
        model = fit(X, y, a.c)
        stage = None
        if fleet_tr is not None and len(fleet_tr["X"]) and a.fleet_pca > 0:
            stage = fit_fleet(X[y == 1], fleet_tr["X"], a.fleet_pca, a.c, a.fleet_threshold)
        fit_s = time.time() - t0
        trained = {"seed": a.seed, "scenes": a.scenes, "frames": a.frames, "c": a.c, "recall": a.recall,
                   "range_m": a.range, "cascade": a.cascade.name, "scale_factor": a.scale_factor,
                   "fleet_frames": a.fleet_frames if stage is not None else 0, "fleet_pca": a.fleet_pca,
                   "fleet_threshold": a.fleet_threshold,
                   "scenario": a.scenario.name}
        dest = a.dest if a.dest is not None else a.out / "trained_verifier.npz"
        save_model(dest, model, stage, 0.5, trained)
        v = BoxVerifier(dest)  # loads back: every probability below is the shipped code's
        pv = v.target_probabilities(tr["X"][val])  # the first model's threshold, as without a fleet stage
        pos_v = np.sort(pv[tr["y"][val] == 1])
        threshold = float(pos_v[int(math.floor((1.0 - a.recall) * len(pos_v)))]) if len(pos_v) else 0.5
        save_model(dest, model, stage, threshold, trained)
        v = BoxVerifier(dest)
        fleet_thr = v.fleet["threshold"] if v.fleet is not None else 0.0
        fleet_kept = v.fleet_probabilities(tr["X"][val][tr["y"][val] == 1]) >= fleet_thr
        report = {"validation_positives_kept_by_fleet_stage": round(float(fleet_kept.mean()), 4) if len(fleet_kept) else None,
                  "train": {"samples": len(y), "positives": int((y == 1).sum()),
                            "scenes": a.scenes - n_val, "fit_s": round(fit_s, 1),
                            "fleet_negatives": 0 if stage is None else len(fleet_tr["y"])},
                  "threshold": threshold, "validation_positive_recall": a.recall}
    sets = [("heldout", ho), ("scenario", scn)] + ([("fleet", fleet_ho)] if fleet_ho is not None else [])
    for name, d in sets:
        p = v.feature_probabilities(d["X"]) if len(d["X"]) else np.empty(0)
        rt = d["n"] > RUNTIME_MIN_NEIGHBORS
        neg, pos = p[(d["y"] == 0) & rt], p[(d["y"] == 1) & rt]
        report[name] = {"cascade": rates(d, None, threshold), "verified": rates(d, p, threshold),
                        # what a tracker with tracking.min_neighbors 1 would keep (the mined samples hold it)
                        "cascade_min_neighbors_1": rates(d, None, threshold, 1),
                        "verified_min_neighbors_1": rates(d, p, threshold, 1),
                        "negatives": len(neg), "negatives_rejected": round(float((neg < threshold).mean()), 4)
                        if len(neg) else None, "negative_p_max": round(float(neg.max()), 4) if len(neg) else None,
                        "positives": len(pos), "positives_kept": round(float((pos >= threshold).mean()), 4)
                        if len(pos) else None}
        if "airframe" in d:  # fleet views: the detections on the fleet's own airframes
            af = d["airframe"].astype(bool)
            report[name]["airframe_detections"] = {
                "cascade": int((af & rt).sum()), "verified": int((af & rt & (p >= threshold)).sum()),
                "cascade_min_neighbors_1": int(af.sum()), "verified_min_neighbors_1": int((af & (p >= threshold)).sum()),
                "p_max": round(float(p[af].max()), 4) if af.any() else None}
        if a.thresholds:
            report[name]["at_threshold"] = threshold_sweep(d, p, a.thresholds)
    if a.model is None:
        img = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
        boxes = [(300.0, 200.0, 12.0, 24.0)] * 200
        t0 = time.perf_counter()
        v.probabilities(img, boxes)
        report["verifier_ms_per_detection"] = round((time.perf_counter() - t0) * 1e3 / len(boxes), 3)
        report["dest"] = str(v.path)
    report["cascade"] = str(a.cascade)
    report["scale_factor"] = a.scale_factor
    report["heldout_min_box_px"] = a.heldout_min_box_px
    path = a.out / report_name(ho_tag, a.scenario_frames, a.model)
    path.write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(report, indent=1))
    print(f"report: {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Render a seeded dataset for the target cascade (positives, backgrounds, held-out frames).

Every image comes from :class:`services.tracker.render.SceneRenderer` with the
simulation's own render settings (``SceneRenderer(sc)``: the scenario camera,
640 x 480, 2.0 rad HFOV, ``fast`` rendering), in scenes drawn from the seed:
grass texture and ground marks, random trees (6-14 m) and buildings, and
pedestrian targets of random height and clothing colours (several per scene,
one shown at a time; the others are parked far away).

Poses: UAV altitude 8-15 m, gimbal pitch 0 (a third of the poses: the search's
nadir camera) or uniform 0-50 deg, any heading; the target stands on the ground
under a random image point (anywhere in the image, up to 25 m away), with a
random heading, gait phase and walking speed (a quarter stand still). A pose is
kept only when the target's box lies inside the image and at least 90 % of its
silhouette is seen (occlusion by trees and buildings). The camera is never put
inside a crown or a building.

``--split train`` writes (under ``--out``):

* ``pos/*.png`` + ``info.dat``: one crop per target pose, in the
  ``opencv_createsamples -info`` format (``file 1 0 0 w h``: the whole crop).
  The crop is square, centred on the true box (:meth:`SceneRenderer.gt_box`)
  with side ``CROP_SCALE * sqrt(w * h)`` (plus a small random jitter in
  position and size), cut from the grey, histogram-equalised full frame, i.e.
  what :class:`services.tracker.detector.CascadeDetector` scans. The square
  window's box then overlaps the true box at IoU >= 0.3 up to a box aspect of
  about 4:1 (the elongated figures near the edge of a nadir image).
* ``bg/*.png`` + ``bg.txt``: grey, equalised full frames of the same scenes and
  poses with every target moved away, for ``opencv_traincascade -bg``: tree
  trunks, crowns, building walls and roofs, ground marks are the negatives.
* ``meta.json``: counts, seed, parameters.

``--split heldout`` writes ``frames/*.png`` (BGR, as the simulation delivers
them) and ``heldout.json`` (one record per frame: subset, UAV pose, target
ground offset, true box or null) for :mod:`evaluate`. Subsets: ``mixed`` (the
training distribution), ``nadir10`` (10 m, nadir, target uniform over the
image: the detection footprint), ``track10`` (10 m, gimbal 25-60 deg, target
4-9 m ahead: the tracking view); each also has target-free frames.

Training and held-out sets must use different seeds: scene seeds, poses,
colours all derive from ``--seed``.

Usage::

    python services/tracker/training/make_dataset.py --split train --seed 1 --out build/cascade/train
    python services/tracker/training/make_dataset.py --split heldout --seed 2 --out build/cascade/heldout
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from shared.camera import pixel_to_ground  # noqa: E402
from shared.messages import TargetTruth  # noqa: E402
from shared.scenario import Scenario, parse_scenario  # noqa: E402
from services.tracker.render import SceneRenderer  # noqa: E402
from shared.scene import scene_objects  # noqa: E402

CROP_SCALE = 1.15  # crop side / sqrt(box w * h)
CROP_JITTER = 0.15  # window centre: uniform +- this fraction of the side (a scan step or so)
CROP_JITTER_SIZE = 0.12  # window side: uniform * (1 +- this) (a scale step or so)
CROPS_PER_TARGET = 3  # jittered windows per rendered target (each also mirrored)
BG_SCALES = (1.0, 0.5, 1.0 / 3.0)  # each background frame is also stored at these scales
CONTEXT_SCALE = 1.6  # the stored crop: this times the side, clipped to the image
MIN_CROP_PX = 14  # smaller targets are left out of the positives (the window is 16 px)
MAX_ASPECT = 4.0  # boxes more elongated than this are left out (no square window matches them)
MIN_VISIBLE = 0.9  # share of the silhouette that must be seen (occlusion)
MAX_RANGE_M = 25.0  # farthest horizontal distance of a target from the UAV
TARGETS_PER_SCENE = 4
PARK_M = 5000.0  # where the targets not shown stand (far outside every view)
SCENE_AREA_M = 60.0  # scenery in [-A, A]^2; the UAV flies in the middle (+-UAV_AREA_M)
UAV_AREA_M = 35.0

# Clothing colours (linear RGB 0..1): common garments. Colours whose grey level matches the grass
# (olive, green, mid brown: grey ~0.33-0.38 like the grass's ~0.34) are left out: the detector sees
# grey images, where such a figure is only a head (the scenario default is a red shirt, navy trousers).
SHIRTS = ((0.85, 0.2, 0.2), (0.15, 0.25, 0.7), (0.9, 0.9, 0.88), (0.08, 0.08, 0.09), (0.5, 0.5, 0.52),
          (0.9, 0.8, 0.15), (0.95, 0.45, 0.1), (0.1, 0.12, 0.3), (0.6, 0.15, 0.45), (0.3, 0.6, 0.75),
          (0.8, 0.7, 0.55), (0.25, 0.2, 0.15))
TROUSERS = ((0.15, 0.18, 0.35), (0.08, 0.08, 0.09), (0.35, 0.35, 0.37), (0.6, 0.55, 0.42),
            (0.25, 0.3, 0.5), (0.2, 0.16, 0.1), (0.85, 0.85, 0.82))
SKINS = ((0.95, 0.82, 0.7), (0.9, 0.75, 0.6), (0.75, 0.57, 0.42), (0.55, 0.38, 0.26), (0.35, 0.24, 0.16))


def _jitter_rgb(rng: np.random.Generator, rgb) -> list[float]:
    return [float(c) for c in np.clip(np.asarray(rgb) + rng.uniform(-0.06, 0.06, 3), 0.0, 1.0)]


def scene_scenario(seed: int, rng: np.random.Generator, n_targets: int = TARGETS_PER_SCENE) -> Scenario:
    """A one-UAV scenario whose scene (texture, marks, trees, buildings, targets) is drawn from ``rng``;
    ``seed`` is the scenario seed (grass texture, ground marks, random object placement)."""
    a = SCENE_AREA_M
    targets = []
    for j in range(n_targets):
        targets.append({
            "motion": "still", "start_m": [PARK_M + 10.0 * j, PARK_M],
            "height_m": float(rng.uniform(1.6, 1.95)),
            "shirt_rgb": _jitter_rgb(rng, SHIRTS[int(rng.integers(len(SHIRTS)))]),
            "trousers_rgb": _jitter_rgb(rng, TROUSERS[int(rng.integers(len(TROUSERS)))]),
            "skin_rgb": _jitter_rgb(rng, SKINS[int(rng.integers(len(SKINS)))]),
        })
    n_trees, n_buildings = int(rng.integers(25, 80)), int(rng.integers(2, 9))
    while True:
        sc = parse_scenario({
            "name": f"cascade_{seed}", "seed": int(seed),
            "uavs": {"count": 1, "layout": {"origin_m": [PARK_M, -PARK_M]}},
            "targets": targets,
            "scene": {
                "random_trees": n_trees, "random_buildings": n_buildings,
                "area_m": [[-a, -a], [a, a]], "clear_radius_m": 0.0,
                "ground_marks": int(rng.integers(300, 900)),
                "building_side_m": [5.0, 16.0], "building_height_m": [3.0, 10.0],
            },
        }, f"cascade scene {seed}")
        try:
            scene_objects(sc)  # raises when the objects do not fit
            return sc
        except ValueError:
            n_trees, n_buildings = int(n_trees * 0.8), max(1, n_buildings - 1)


@dataclass
class Pose:
    """A UAV camera pose and the targets shown (the others stand parked far away)."""

    uav_xyz: tuple[float, float, float]
    yaw: float
    pitch: float
    truths: tuple[TargetTruth, ...] = ()

    @property
    def truth(self) -> TargetTruth | None:
        return self.truths[0] if self.truths else None


def _truth(j: int, x: float, y: float, heading: float, speed: float, phase: float) -> TargetTruth:
    return TargetTruth(target_id=j, tick=0, sim_time_ns=0, position_m=(x, y, 0.0),
                       velocity_m_s=(speed * math.cos(heading), speed * math.sin(heading), 0.0),
                       heading_rad=heading, gait_phase=phase % 1.0)


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (k,) [m] of points (k, 2) from the segment a-b."""
    ab = b - a
    t = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-9), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


class SceneSampler:
    """Renders poses of one scene: the renderer plus the obstacle geometry used to reject poses."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        self.r = SceneRenderer(sc)
        trees, buildings = scene_objects(sc)
        self.trees = np.array([(t.position_m[0], t.position_m[1], t.crown_radius_m, t.height_m) for t in trees]
                              ).reshape(-1, 4)
        self.buildings = [(np.array(b.position_m), b.yaw_rad, b.size_m) for b in buildings]

    def close(self) -> None:
        self.r.close()

    def _in_building(self, xy, margin: float, z: float = 0.0) -> bool:
        for c, yaw, (lx, ly, hz) in self.buildings:
            if z > hz + 0.2 + margin:
                continue
            d = np.asarray(xy) - c
            u = d[0] * math.cos(yaw) + d[1] * math.sin(yaw)
            v = -d[0] * math.sin(yaw) + d[1] * math.cos(yaw)
            if abs(u) <= lx / 2 + margin and abs(v) <= ly / 2 + margin:
                return True
        return False

    def camera_ok(self, xyz) -> bool:
        """The camera is outside every crown (with 0.7 m to spare) and every building."""
        x, y, z = xyz
        if len(self.trees):
            d = np.hypot(self.trees[:, 0] - x, self.trees[:, 1] - y)
            if ((d < self.trees[:, 2] + 0.7) & (z < self.trees[:, 3] + 0.7)).any():
                return False
        return not self._in_building((x, y), 0.7, z)

    def ground_ok(self, xy) -> bool:
        """A target may stand at ``xy``: clear of trunks and building footprints."""
        if len(self.trees):
            d = np.hypot(self.trees[:, 0] - xy[0], self.trees[:, 1] - xy[1])
            if (d < np.maximum(0.08, 0.07 * self.trees[:, 2]) + 0.6).any():
                return False
        return not self._in_building(xy, 0.5)

    def near_obstacle(self, cam_xyz, xy) -> bool:
        """Whether a tree or building is near the line of sight (then occlusion is measured)."""
        a, b = np.asarray(cam_xyz[:2], float), np.asarray(xy, float)
        if len(self.trees) and (_segment_distance(self.trees[:, :2], a, b) < self.trees[:, 2] + 1.0).any():
            return True
        return any(float(_segment_distance(c[None, :], a, b)[0]) < 0.5 * math.hypot(sz[0], sz[1]) + 1.0
                   for c, _, sz in self.buildings)

    def set_pose(self, p: Pose) -> None:
        q = [math.cos(p.yaw / 2), 0.0, 0.0, math.sin(p.yaw / 2)]
        parked = [_truth(j, PARK_M + 10.0 * j, PARK_M, 0.0, 0.0, 0.0) for j in range(1, self.r.n_targets + 1)]
        self.r.set_state([list(p.uav_xyz)], [q], [p.pitch], parked + list(p.truths))

    def visible(self, p: Pose, tt: TargetTruth) -> float:
        """Share of target ``tt``'s silhouette seen (1 without measuring when nothing is near the line
        of sight; the pose must be set)."""
        if not self.near_obstacle(p.uav_xyz, tt.position_m[:2]):
            return 1.0
        v = self.r.visible_fraction(1, tt.target_id)
        return 0.0 if v is None else float(v)


def box_inside(box, w: int, h: int, border: float = 1.0) -> bool:
    x, y, bw, bh = box
    return x >= border and y >= border and x + bw <= w - border and y + bh <= h - border


def crop_window(box, aspect: float) -> tuple[float, float, float, float]:
    """(centre u, centre v, width, height) [px] of the positive window around a true box, with the
    window's width/height ``aspect``: a square (aspect 1) of side ``CROP_SCALE * sqrt(w * h)``, or a
    rectangle ``CROP_SCALE`` times the box height tall (the upright figure of an oblique view)."""
    if aspect == 1.0:
        cu, cv, side = crop_square(box)
        return cu, cv, side, side
    x, y, w, h = box
    wh = CROP_SCALE * h
    return x + w / 2.0, y + h / 2.0, aspect * wh, wh


# View families: name -> (altitude range [m], gimbal pitch range [deg] or None for the mixed
# default, target distance ahead [m] or None for anywhere in the image, window aspect w/h).
VIEWS = {
    "all": ((8.0, 15.0), None, None, 1.0),
    "oblique": ((8.0, 15.0), (20.0, 60.0), (3.0, 12.0), 0.5),
}


def crop_square(box, scale: float = CROP_SCALE) -> tuple[float, float, float]:
    """(centre u, centre v, side) [px] of the positive crop around a true box."""
    x, y, w, h = box
    return x + w / 2.0, y + h / 2.0, scale * math.sqrt(w * h)


def equalized_grey(bgr: np.ndarray) -> np.ndarray:
    """What :class:`CascadeDetector` scans: grey, histogram-equalised."""
    return cv2.equalizeHist(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))


def sample_view(s: SceneSampler, rng: np.random.Generator, altitude=(8.0, 15.0), pitch_deg=None):
    """(UAV position, yaw, gimbal pitch) with the camera clear of trees and buildings.
    ``pitch_deg``: (lo, hi) uniform [deg]; None: 0 with probability 1/3, else uniform 0-50."""
    while True:
        xyz = (float(rng.uniform(-UAV_AREA_M, UAV_AREA_M)), float(rng.uniform(-UAV_AREA_M, UAV_AREA_M)),
               float(rng.uniform(*altitude)))
        if s.camera_ok(xyz):
            break
    yaw = float(rng.uniform(-math.pi, math.pi))
    if pitch_deg is None:
        pitch = 0.0 if rng.random() < 1.0 / 3.0 else math.radians(rng.uniform(0.0, 50.0))
    else:
        pitch = math.radians(rng.uniform(*pitch_deg))
    return xyz, yaw, pitch


def sample_target(s: SceneSampler, rng: np.random.Generator, view, j: int, target_range=None,
                  max_tries: int = 30) -> TargetTruth | None:
    """Target ``j`` standing under a random image point of ``view`` (or, with ``target_range`` =
    (lo, hi) [m], that far ahead along the look direction, +-2 m sideways), random heading, gait
    phase and speed (a quarter stand still). None when no clear ground point was found."""
    xyz, yaw, pitch = view
    cam = s.r.camera
    for _ in range(max_tries):
        if target_range is None:
            uv = (rng.uniform(0, cam.width_px), rng.uniform(0, cam.height_px))
            g = pixel_to_ground(np.array([uv]), xyz, yaw, pitch, cam, 0.0)[0]
            if np.isnan(g).any():
                continue
            gx, gy = float(g[0]), float(g[1])
        else:
            d, side = rng.uniform(*target_range), rng.uniform(-2.0, 2.0)
            gx = xyz[0] + d * math.cos(yaw) - side * math.sin(yaw)
            gy = xyz[1] + d * math.sin(yaw) + side * math.cos(yaw)
        if math.hypot(gx - xyz[0], gy - xyz[1]) > MAX_RANGE_M or not s.ground_ok((gx, gy)):
            continue
        walking = rng.random() < 0.75
        return _truth(j, gx, gy, float(rng.uniform(-math.pi, math.pi)),
                      float(rng.uniform(0.9, 1.7)) if walking else 0.0, float(rng.random()))
    return None


def sample_pose(s: SceneSampler, rng: np.random.Generator, *, altitude=(8.0, 15.0), pitch_deg=None,
                target_range=None) -> Pose:
    """A random view with one random target of the scene in it (see :func:`sample_target`)."""
    while True:
        view = sample_view(s, rng, altitude, pitch_deg)
        tt = sample_target(s, rng, view, int(rng.integers(1, s.r.n_targets + 1)), target_range)
        if tt is not None:
            return Pose(*view, truths=(tt,))


def render_target_pose(s: SceneSampler, p: Pose, min_visible: float = MIN_VISIBLE):
    """(BGR frame, true box, visible fraction) of ``p``'s (single) target, or None when its box is
    not wholly in the image or it is occluded."""
    s.set_pose(p)
    box = s.r.gt_box(1, p.truth.target_id)
    if box is None or not box_inside(box, s.r.width, s.r.height):
        return None
    vis = s.visible(p, p.truth)
    if vis < min_visible:
        return None
    return s.r.render(1).copy(), box, vis


def _overlap(a, b) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def _scene_seeds(seed: int, n: int) -> list[int]:
    return [int(seed) * 1000 + k for k in range(n)]


def make_train(out: Path, seed: int, n_pos: int, n_bg: int, n_scenes: int, per_frame: int = 3,
               mirror: bool = True, log=print, view_family: str = "all") -> dict:
    """Training crops and background frames (see the module notes). Each view shows up to
    ``per_frame`` targets at once (crops that would hold part of another target are dropped), and
    the same view with the targets moved away is a background frame (while backgrounds are due).
    ``mirror``: each crop is also written mirrored left-right (``n_pos`` rendered crops give
    2 ``n_pos`` positives); ``info.dat`` lists them in a seeded random order."""
    rng = np.random.default_rng([seed, 0xCA5C])
    (out / "pos").mkdir(parents=True, exist_ok=True)
    (out / "bg").mkdir(parents=True, exist_ok=True)
    info, bg, mirrored, bg_files = [], [], [], []
    stats = {"views": 0, "rejected_small": 0, "rejected_aspect": 0, "rejected_edge": 0, "rejected_overlap": 0,
             "rejected_occluded": 0}
    altitude, pitch_deg, target_range, aspect = VIEWS[view_family]
    pos_per_scene = math.ceil(n_pos / n_scenes)
    bg_per_scene = math.ceil(n_bg / n_scenes)
    t0 = time.time()
    W = H = None

    def write_bg(img: np.ndarray) -> None:
        grey = equalized_grey(img)
        stem = f"bg/{len(bg):05d}"
        for f in BG_SCALES:  # downscaled copies: the detector's large windows, as often as its small ones
            name = f"{stem}.png" if f == 1.0 else f"{stem}_{int(round(1 / f))}.png"
            im = grey if f == 1.0 else cv2.resize(grey, None, fx=f, fy=f, interpolation=cv2.INTER_LINEAR)
            cv2.imwrite(str(out / name), im, [cv2.IMWRITE_PNG_COMPRESSION, 1])
            bg_files.append(name)
        bg.append(stem)

    for k, sseed in enumerate(_scene_seeds(seed, n_scenes)):
        s = SceneSampler(scene_scenario(sseed, rng))
        W, H = s.r.width, s.r.height
        pos_goal, bg_goal = min(n_pos, (k + 1) * pos_per_scene), min(n_bg, (k + 1) * bg_per_scene)
        try:
            while len(info) < pos_goal:
                view = sample_view(s, rng, altitude, pitch_deg)
                ids = rng.permutation(s.r.n_targets)[:per_frame] + 1
                truths = [t for t in (sample_target(s, rng, view, int(j), target_range) for j in ids)
                          if t is not None]
                p = Pose(*view, truths=tuple(truths))
                s.set_pose(p)
                boxes = {t.target_id: s.r.gt_box(1, t.target_id) for t in truths}
                crops = []  # (context box in the image, [(x, y, side) windows in it])
                for t in truths:
                    box = boxes[t.target_id]
                    if box is None or not box_inside(box, W, H):
                        stats["rejected_edge"] += 1
                        continue
                    cu, cv, ww, wh = crop_window(box, aspect)
                    side = max(ww, wh)
                    if min(ww, wh) < MIN_CROP_PX * min(aspect, 1.0):
                        stats["rejected_small"] += 1
                        continue
                    if (aspect == 1.0 and max(box[2], box[3]) / max(min(box[2], box[3]), 1e-6) > MAX_ASPECT) or \
                            (aspect != 1.0 and box[2] > 1.2 * ww):
                        stats["rejected_aspect"] += 1  # no window of this shape holds the figure
                        continue
                    # Context square (clipped to the image) holding the jittered windows.
                    half = CONTEXT_SCALE * side / 2.0
                    cx0, cy0 = max(0, int(math.floor(cu - half))), max(0, int(math.floor(cv - half)))
                    cx1, cy1 = min(W, int(math.ceil(cu + half))), min(H, int(math.ceil(cv + half)))
                    wins = []
                    for _ in range(CROPS_PER_TARGET):
                        f = 1.0 + rng.uniform(-CROP_JITTER_SIZE, CROP_JITTER_SIZE)
                        nw, nh = int(round(ww * f)), int(round(wh * f))
                        x0 = int(round(cu + rng.uniform(-CROP_JITTER, CROP_JITTER) * ww - nw / 2.0))
                        y0 = int(round(cv + rng.uniform(-CROP_JITTER, CROP_JITTER) * wh - nh / 2.0))
                        if x0 >= cx0 and y0 >= cy0 and x0 + nw <= cx1 and y0 + nh <= cy1:
                            wins.append((x0 - cx0, y0 - cy0, nw, nh))
                    if not wins:
                        stats["rejected_edge"] += 1
                        continue
                    ctx = (cx0, cy0, cx1 - cx0, cy1 - cy0)
                    if any(o is not None and _overlap(ctx, o) for jj, o in boxes.items() if jj != t.target_id):
                        stats["rejected_overlap"] += 1
                        continue
                    if s.visible(p, t) < MIN_VISIBLE:
                        stats["rejected_occluded"] += 1
                        continue
                    crops.append((ctx, wins))
                if not crops:
                    continue
                stats["views"] += 1
                grey = equalized_grey(s.r.render(1))
                for (cx0, cy0, cw, ch), wins in crops[:pos_goal - len(info)]:
                    name = f"pos/{len(info):05d}.png"
                    crop = grey[cy0:cy0 + ch, cx0:cx0 + cw]
                    cv2.imwrite(str(out / name), crop)
                    info.append(f"{name} {len(wins)} " + " ".join(f"{x} {y} {w} {h}" for x, y, w, h in wins))
                    if mirror:  # the mirror image: another plausible figure (the light is nearly frontal)
                        cv2.imwrite(str(out / name.replace(".png", "m.png")), crop[:, ::-1])
                        mirrored.append(f"{name.replace('.png', 'm.png')} {len(wins)} "
                                        + " ".join(f"{cw - x - w} {y} {w} {h}" for x, y, w, h in wins))
                if len(bg) < bg_goal:  # the same view without the targets: its own distractors
                    s.set_pose(Pose(*view))
                    write_bg(s.r.render(1))
            while len(bg) < bg_goal:
                s.set_pose(Pose(*sample_view(s, rng, altitude, pitch_deg)))
                write_bg(s.r.render(1))
        finally:
            s.close()
        log(f"[make_dataset] scene {k + 1}/{n_scenes}: {len(info)} positives, {len(bg)} backgrounds, "
            f"{time.time() - t0:.0f} s", flush=True)
    n_windows = sum(int(line.split()[1]) for line in info + mirrored)
    lines = info + mirrored
    lines = [lines[i] for i in rng.permutation(len(lines))]  # createsamples keeps this order; stages read it in turn
    (out / "info.dat").write_text("\n".join(lines) + "\n")
    bg_files = [bg_files[i] for i in rng.permutation(len(bg_files))]
    (out / "bg.txt").write_text("\n".join(bg_files) + "\n")
    meta = {"split": "train", "seed": seed, "view": view_family, "window_aspect": aspect, "n_positives": n_windows, "n_rendered_positives": len(info),
            "mirrored": bool(mirror), "n_backgrounds": len(bg), "background_scales": list(BG_SCALES),
            "n_background_images": len(bg_files),
            "n_scenes": n_scenes, "targets_per_scene": TARGETS_PER_SCENE, "targets_per_view": per_frame,
            "scene_seeds": _scene_seeds(seed, n_scenes), "crop_scale": CROP_SCALE,
            "crop_jitter": CROP_JITTER, "crop_jitter_size": CROP_JITTER_SIZE,
            "windows_per_target": CROPS_PER_TARGET, "min_crop_px": MIN_CROP_PX, "max_aspect": MAX_ASPECT,
            "min_visible": MIN_VISIBLE, "altitude_m": list(altitude),
            "pitch_deg": list(pitch_deg) if pitch_deg else "0 (1/3) or U(0, 50)",
            "target_ahead_m": list(target_range) if target_range else "anywhere in the image",
            "max_range_m": MAX_RANGE_M,
            "render": "SceneRenderer(sc) defaults (fast), 640x480, grey + equalizeHist",
            "seconds": round(time.time() - t0, 1), **stats}
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


# Held-out subsets: name -> (frames with the target, target-free frames, sample_pose keywords).
HELDOUT_SUBSETS = {
    "mixed": (300, 100, {}),
    "nadir10": (500, 100, {"altitude": (10.0, 10.0), "pitch_deg": (0.0, 0.0)}),
    "track10": (150, 50, {"altitude": (10.0, 10.0), "pitch_deg": (25.0, 60.0), "target_range": (4.0, 9.0)}),
}


def make_heldout(out: Path, seed: int, n_scenes: int, scale: float = 1.0, log=print) -> dict:
    rng = np.random.default_rng([seed, 0x4E1D])
    (out / "frames").mkdir(parents=True, exist_ok=True)
    plan = []  # (subset, with_target, kwargs)
    for name, (n_t, n_e, kw) in HELDOUT_SUBSETS.items():
        plan += [(name, True, kw)] * max(1, int(round(n_t * scale)))
        plan += [(name, False, kw)] * max(1, int(round(n_e * scale)))
    order = rng.permutation(len(plan))
    per_scene = np.array_split(order, n_scenes)
    records = []
    t0 = time.time()
    for k, (sseed, idx) in enumerate(zip(_scene_seeds(seed, n_scenes), per_scene)):
        s = SceneSampler(scene_scenario(sseed, rng))
        try:
            for i in idx:
                subset, with_target, kw = plan[int(i)]
                if with_target:
                    while True:
                        p = sample_pose(s, rng, **kw)
                        got = None if p is None else render_target_pose(s, p, min_visible=0.8)
                        if got is not None:
                            break
                    img, box, vis = got
                else:
                    p = Pose(*sample_view(s, rng, kw.get("altitude", (8.0, 15.0)), kw.get("pitch_deg")))
                    s.set_pose(p)
                    img, box, vis = s.r.render(1).copy(), None, None
                fname = f"frames/{len(records):05d}.png"
                cv2.imwrite(str(out / fname), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
                rec = {"file": fname, "subset": subset, "scene_seed": sseed,
                       "uav_position_enu": list(p.uav_xyz), "yaw_rad": p.yaw, "gimbal_pitch_rad": p.pitch,
                       "gt_box_px": None if box is None else [float(c) for c in box], "visible_fraction": vis}
                if p.truth is not None:
                    dx = p.truth.position_m[0] - p.uav_xyz[0]
                    dy = p.truth.position_m[1] - p.uav_xyz[1]
                    rec["target_position_enu"] = list(p.truth.position_m)
                    rec["target_forward_m"] = dx * math.cos(p.yaw) + dy * math.sin(p.yaw)
                    rec["target_right_m"] = dx * math.sin(p.yaw) - dy * math.cos(p.yaw)
                    rec["target_height_m"] = s.sc.targets[p.truth.target_id - 1].height_m
                records.append(rec)
        finally:
            s.close()
        log(f"[make_dataset] held-out scene {k + 1}/{n_scenes}: {len(records)} frames, {time.time() - t0:.0f} s")
    meta = {"split": "heldout", "seed": seed, "n_scenes": n_scenes, "scene_seeds": _scene_seeds(seed, n_scenes),
            "camera": {"hfov_rad": 2.0, "width_px": 640, "height_px": 480},
            "subsets": {n: {"with_target": sum(1 for r in records if r["subset"] == n and r["gt_box_px"]),
                            "target_free": sum(1 for r in records if r["subset"] == n and not r["gt_box_px"])}
                        for n in HELDOUT_SUBSETS},
            "seconds": round(time.time() - t0, 1), "frames": records}
    (out / "heldout.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--split", choices=("train", "heldout"), required=True)
    ap.add_argument("--seed", type=int, required=True, help="dataset seed (use different ones for the two splits)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--positives", type=int, default=2200, help="train: rendered positive crops")
    ap.add_argument("--no-mirror", action="store_true", help="train: no mirrored copies of the crops")
    ap.add_argument("--backgrounds", type=int, default=1200, help="train: target-free frames")
    ap.add_argument("--scenes", type=int, default=None, help="scenes (default: train 20, held-out 10)")
    ap.add_argument("--per-view", type=int, default=3, help="train: targets shown per view (1..4)")
    ap.add_argument("--view", choices=sorted(VIEWS), default="all",
                    help="train: 'all' (nadir and tilted, target anywhere, square windows) or 'oblique' "
                         "(gimbal 20-60 deg, target 3-12 m ahead, upright 1:2 windows: the tracking view)")
    ap.add_argument("--heldout-scale", type=float, default=1.0, help="held-out: scale the subset sizes")
    a = ap.parse_args(argv)
    if a.split == "train":
        meta = make_train(a.out, a.seed, a.positives, a.backgrounds, a.scenes or 20, a.per_view, not a.no_mirror,
                          view_family=a.view)
    else:
        meta = make_heldout(a.out, a.seed, a.scenes or 10, a.heldout_scale)
        meta = {k: v for k, v in meta.items() if k != "frames"}
    print(json.dumps(meta, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

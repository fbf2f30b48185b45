"""Domain-randomised renders for the learned target detector: training crops, validation and held-out frames.

Every image comes from :class:`services.tracker.render.SceneRenderer` (the
simulation's own renderer and camera model, :mod:`shared.camera`), in scenes
drawn from a **scene family** and a seed:

* a *ground family* (:data:`GROUND_FAMILIES`): the texture written into the
  render model's ground (grass as the simulation draws it, dry grass, soil,
  asphalt with painted lines, gravel, sand with ripples, random two-colour
  noise; held out: ``patchwork``, a mosaic of ploughed and cropped fields),
  its tile size, and the colours of the ground marks;
* a *clutter family* (:data:`CLUTTER_FAMILIES`): what stands on the ground
  (``open``: a few trees and rocks; ``forest``: trees, bushes, rocks;
  ``village``: buildings, crates, cars; ``depot``: crates, rocks, cars, parked
  UAVs; held out: ``yard``: barrels, posts, fences, bins, hay bales, cones).

Each scene also draws the light (sun elevation 15-90 deg and azimuth, its
diffuse and ambient light, the camera headlight), shadows (on in an eighth of
the scenes: a 1024 px shadow map; the simulation renders without), the sky
(none, as the simulation renders, or a gradient of random colours), the lens
(the scenario camera's 640 x 480 with hfov 2.0 rad in most scenes, else 1.2,
1.6 or 2.2 rad), three pedestrians of random height (1.5-1.95 m) and two cars
(the scenario model's vehicle target), and two more UAVs of the fleet.

Per frame: camera altitude 5-30 m, gimbal pitch 0 (nadir) in a quarter of the
frames, else uniform 0-70 deg, any heading; one to three pedestrians (each
with new clothing and skin colours, gait phase and walking speed) and, in a
third of the frames, a car, standing under random image points no farther than
50 m; the other UAVs parked on the ground or flying in view in some frames; a
quarter of the frames show no target. Ground truth: the renderer's projection
of each target's true 3D extent (:meth:`SceneRenderer.gt_box`), with the share
of its silhouette that is seen (two segmentation passes): a target seen at
less than :data:`MIN_VISIBLE` of its silhouette, or cut by the image edge to
less than :data:`MIN_INSIDE` of its box, is an *ignore* box (neither a target
to find nor a false detection).

Splits (``--split``):

* ``train``: training families only; each frame gives two 320 x 240 crops of
  the full-resolution image (one around a target where there is one, one
  anywhere), written to ``crops.u8`` (raw BGR, N x 240 x 320 x 3) and
  ``labels.jsonl`` (one line per crop: boxes [px, crop frame], class 0
  pedestrian / 1 vehicle, ignore flag, the frame's family and pose);
* ``val``: training families, other seeds: full frames for choosing the
  detection threshold;
* ``heldout``: frames whose ground or clutter family (or both) is held out,
  seeds no other split uses: the figures of ``benchmarks/eval_detector.py``.

``val`` and ``heldout`` write ``frames/*.png`` (BGR, 640 x 480 or the lens's
size) and ``frames.json`` (per frame: families, camera pose and lens, every
target's class, true box, visible share and ignore flag).

Seeds: scene ``k`` of a split with ``--seed S`` has seed ``S * 100000 + k``;
use disjoint ``--seed`` values per split (the defaults of the commands below).

Usage (``MUJOCO_GL=egl``)::

    python services/tracker/training/render_dataset.py --split train --seed 1 --frames 3500 --out build/learned/train1
    python services/tracker/training/render_dataset.py --split val --seed 50 --frames 500 --out build/learned/val
    python services/tracker/training/render_dataset.py --split heldout --seed 90 --frames 1200 \
        --out build/learned/heldout
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[3]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from shared.camera import pixel_to_ground  # noqa: E402
from shared.messages import TargetTruth  # noqa: E402
from shared.scenario import Scenario, TargetKind, parse_scenario  # noqa: E402
from services.tracker.render import SceneRenderer  # noqa: E402
from shared.scene import (GROUND_TEXTURE, GROUP_SCENERY, _ground_texture, _periodic_noise,  # noqa: E402
                          scene_objects, target_body)

GROUND_FAMILIES = ("grass", "dry_grass", "soil", "asphalt", "gravel", "sand", "noise", "patchwork")
CLUTTER_FAMILIES = ("open", "forest", "village", "depot", "yard")
HELDOUT_GROUND = ("patchwork",)
HELDOUT_CLUTTER = ("yard",)
TRAIN_GROUND = tuple(g for g in GROUND_FAMILIES if g not in HELDOUT_GROUND)
TRAIN_CLUTTER = tuple(c for c in CLUTTER_FAMILIES if c not in HELDOUT_CLUTTER)

N_PEDESTRIANS, N_VEHICLES, N_UAVS = 3, 2, 3
CLASS_PEDESTRIAN, CLASS_VEHICLE = 0, 1
PARK_M = 5000.0  # where targets not shown stand (far outside every view)
AREA_M = 80.0  # scenery in [-A, A]^2
UAV_AREA_M = 45.0  # the camera flies in [-U, U]^2
MAX_RANGE_M = 50.0  # farthest horizontal distance of a target from the camera
ALTITUDE_M = (5.0, 30.0)
MAX_PITCH_DEG = 70.0
NADIR_SHARE = 0.25  # frames at gimbal pitch 0
EMPTY_SHARE = 0.25  # frames with no target
MIN_VISIBLE = 0.5  # below this share of its silhouette seen, a target is an ignore box
MIN_INSIDE = 0.6  # below this share of its box inside the image, likewise
CROP_W, CROP_H = 320, 240
FRAMES_PER_SCENE = 40
SHADOW_SHARE = 0.12  # scenes whose sun casts shadows (a 1024 px shadow map: several times the render time)
LENSES = ((2.0, 0.7), (1.2, 0.1), (1.6, 0.1), (2.2, 0.1))  # (hfov [rad], share of scenes)


# ----------------------------------------------------------------------------- families
@dataclass(frozen=True)
class Family:
    """One scene: ground and clutter family and the scene seed (everything else derives from it)."""

    ground: str
    clutter: str
    seed: int

    def __post_init__(self) -> None:
        if self.ground not in GROUND_FAMILIES:
            raise ValueError(f"ground={self.ground!r} must be one of {GROUND_FAMILIES}")
        if self.clutter not in CLUTTER_FAMILIES:
            raise ValueError(f"clutter={self.clutter!r} must be one of {CLUTTER_FAMILIES}")

    @property
    def heldout(self) -> bool:
        return self.ground in HELDOUT_GROUND or self.clutter in HELDOUT_CLUTTER


def _fractal(rng: np.random.Generator, n: int, periods, falloff: float = 0.35) -> np.ndarray:
    """(n, n) tileable fractal value noise in [0, 1]."""
    acc = sum(_periodic_noise(rng, n, p) * np.float32(p ** -falloff) for p in periods)
    acc -= acc.min()
    return acc / max(float(acc.max()), 1e-9)


def _mix(a, b, t: np.ndarray) -> np.ndarray:
    a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
    return a + (b - a) * t[..., None]


def _jit(rng: np.random.Generator, rgb, s: float = 0.05) -> np.ndarray:
    return np.clip(np.asarray(rgb, np.float32) + rng.uniform(-s, s, 3).astype(np.float32), 0, 1)


def _wrap_dist(a: np.ndarray, b: float, n: int) -> np.ndarray:
    d = np.abs(a - b)
    return np.minimum(d, n - d)


def ground_texture(family: str, rng: np.random.Generator, n: int = 1024) -> tuple[np.ndarray, float]:
    """((n, n, 3) uint8 RGB tileable texture, tile side [m]) of a ground family."""
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    grain = rng.standard_normal((n, n), dtype=np.float32)
    if family == "grass":
        rgb = _ground_texture(int(rng.integers(1 << 30)), n).astype(np.float32) / 255.0
        rgb = rgb * _jit(rng, (1.0, 1.0, 1.0), 0.12)
        tile = rng.uniform(10.0, 24.0)
    elif family == "dry_grass":
        tone = _fractal(rng, n, (4, 8, 16, 32, 64, 128, 256))
        tuft = np.clip((_fractal(rng, n, (64, 128, 256), 0.2) - 0.55) * 4.0, 0, 1)
        rgb = _mix(_jit(rng, (0.62, 0.55, 0.32), 0.08), _jit(rng, (0.42, 0.38, 0.2), 0.06), tone)
        rgb = rgb + (_jit(rng, (0.3, 0.3, 0.15)) - rgb) * (0.5 * tuft)[..., None]
        rgb += grain[..., None] * 0.04
        tile = rng.uniform(10.0, 24.0)
    elif family == "soil":
        tone = _fractal(rng, n, (2, 4, 8, 16, 32, 64, 128, 256, 512), 0.3)
        wet = np.clip((_fractal(rng, n, (2, 4, 8)) - 0.5) * 3.0, 0, 1)
        rgb = _mix(_jit(rng, (0.45, 0.33, 0.22), 0.08), _jit(rng, (0.3, 0.2, 0.13), 0.05), tone)
        rgb = rgb * (1.0 - 0.35 * wet)[..., None]
        rgb += grain[..., None] * 0.05
        tile = rng.uniform(6.0, 20.0)
    elif family == "asphalt":
        g = float(rng.uniform(0.18, 0.4))
        tone = _fractal(rng, n, (4, 16, 64, 256, 512), 0.2)
        rgb = np.full((n, n, 3), g, np.float32) * (0.85 + 0.3 * tone)[..., None]
        rgb += grain[..., None] * 0.06
        paint = _jit(rng, (0.92, 0.9, 0.85) if rng.random() < 0.6 else (0.9, 0.75, 0.15), 0.04)
        for _ in range(int(rng.integers(0, 4))):  # painted lines across the tile (tileable: axis-aligned)
            pos, width = float(rng.uniform(0, n)), float(rng.uniform(6, 14))
            across, along = (xx, yy) if rng.random() < 0.5 else (yy, xx)
            line = (_wrap_dist(across, pos, n) < width / 2).astype(np.float32)
            if rng.random() < 0.5:  # dashed
                line *= ((along % 256) < 160).astype(np.float32)
            rgb = rgb + (paint - rgb) * (0.85 * line)[..., None]
        tile = rng.uniform(8.0, 24.0)
    elif family == "gravel":
        base = _fractal(rng, n, (4, 8, 16), 0.3)
        stones = _fractal(rng, n, (128, 256, 512), 0.1)
        c1, c2 = _jit(rng, (0.55, 0.53, 0.5), 0.1), _jit(rng, (0.35, 0.33, 0.3), 0.08)
        rgb = _mix(c1, c2, np.clip((stones - 0.5) * 3.0 + 0.5, 0, 1)) * (0.85 + 0.3 * base)[..., None]
        rgb += grain[..., None] * 0.05
        tile = rng.uniform(6.0, 16.0)
    elif family == "sand":
        tone = _fractal(rng, n, (2, 4, 8, 16, 32, 64), 0.4)
        k = int(rng.integers(12, 40))
        warp = _fractal(rng, n, (2, 4), 0.5) * float(rng.uniform(20, 80))
        ripple = 0.5 + 0.5 * np.sin(2 * math.pi * (k * (xx if rng.random() < 0.5 else yy) / n) + warp)
        rgb = _mix(_jit(rng, (0.85, 0.76, 0.56), 0.08), _jit(rng, (0.7, 0.6, 0.42), 0.06), 0.7 * tone + 0.3 * ripple)
        rgb += grain[..., None] * 0.025
        tile = rng.uniform(8.0, 24.0)
    elif family == "noise":
        periods = sorted({int(p) for p in rng.choice([2, 4, 8, 16, 32, 64, 128, 256], size=4, replace=False)})
        t = _fractal(rng, n, periods, float(rng.uniform(0.1, 0.6)))
        if rng.random() < 0.5:
            t = np.clip((t - 0.5) * float(rng.uniform(1.5, 5.0)) + 0.5, 0, 1)
        rgb = _mix(rng.uniform(0.1, 0.8, 3), rng.uniform(0.1, 0.8, 3), t)
        rgb += grain[..., None] * float(rng.uniform(0.0, 0.06))
        tile = rng.uniform(5.0, 30.0)
    elif family == "patchwork":  # held out: fields in a tileable Voronoi mosaic
        k = int(rng.integers(3, 7))
        seeds = rng.uniform(0, n, (k, 2)).astype(np.float32)
        d = np.stack([np.hypot(_wrap_dist(xx, sx, n), _wrap_dist(yy, sy, n)) for sx, sy in seeds])
        cell = np.argmin(d, axis=0)
        dd = np.sort(d, axis=0)
        border = (dd[1] - dd[0] < 6.0).astype(np.float32)
        palette = [((0.42, 0.3, 0.2), (0.3, 0.2, 0.13)), ((0.35, 0.5, 0.2), (0.22, 0.32, 0.12)),
                   ((0.78, 0.7, 0.45), (0.6, 0.52, 0.3)), ((0.5, 0.45, 0.2), (0.33, 0.4, 0.15))]
        rgb = np.zeros((n, n, 3), np.float32)
        tone = _fractal(rng, n, (8, 32, 128), 0.3)
        for c in range(k):
            a, b = palette[int(rng.integers(len(palette)))]
            ang = float(rng.uniform(0, math.pi))
            freq = int(rng.integers(16, 64))
            # rows tile only when they run along an axis, so use axis-aligned rows per field
            rows = 0.5 + 0.5 * np.sin(2 * math.pi * freq * ((xx if ang < math.pi / 2 else yy) / n))
            col = _mix(_jit(rng, a, 0.05), _jit(rng, b, 0.05), 0.6 * rows + 0.4 * tone)
            rgb = np.where((cell == c)[..., None], col, rgb)
        rgb = rgb + (np.float32([0.25, 0.33, 0.15]) - rgb) * (0.8 * border)[..., None]
        rgb += grain[..., None] * 0.035
        tile = rng.uniform(24.0, 60.0)
    else:
        raise ValueError(f"family={family!r} must be one of {GROUND_FAMILIES}")
    gain = float(rng.uniform(0.8, 1.2))
    out = (np.clip(rgb * gain, 0, 1) * 255 + 0.5).astype(np.uint8)
    return out, float(tile)


def _mark_palette(ground: str) -> list[tuple[float, float, float]]:
    """Colours of the ground marks (flat patches) for a ground family."""
    return {
        "grass": [(0.4, 0.3, 0.2), (0.5, 0.48, 0.3), (0.18, 0.3, 0.1), (0.45, 0.45, 0.42)],
        "dry_grass": [(0.45, 0.35, 0.22), (0.3, 0.35, 0.15), (0.7, 0.62, 0.4)],
        "soil": [(0.25, 0.17, 0.1), (0.5, 0.4, 0.28), (0.3, 0.38, 0.15)],
        "asphalt": [(0.12, 0.12, 0.12), (0.4, 0.4, 0.4), (0.3, 0.28, 0.25)],
        "gravel": [(0.6, 0.58, 0.55), (0.3, 0.28, 0.26), (0.4, 0.36, 0.3)],
        "sand": [(0.75, 0.65, 0.45), (0.55, 0.48, 0.32), (0.45, 0.5, 0.3)],
        "noise": [tuple(float(c) for c in np.random.default_rng(k).uniform(0.1, 0.8, 3)) for k in range(4)],
        "patchwork": [(0.28, 0.36, 0.15), (0.45, 0.32, 0.2), (0.7, 0.62, 0.4)],
    }[ground]


# Clutter: (name, kind) -> geoms. Sizes [m], colours linear RGB.
_WOOD = ((0.55, 0.4, 0.25), (0.45, 0.32, 0.2), (0.65, 0.5, 0.3))
_CRATE = _WOOD + ((0.3, 0.35, 0.2), (0.35, 0.37, 0.4), (0.2, 0.3, 0.5), (0.6, 0.6, 0.58))
_ROCK = ((0.45, 0.44, 0.42), (0.35, 0.33, 0.3), (0.5, 0.45, 0.38), (0.6, 0.6, 0.58))
_BUSH = ((0.18, 0.33, 0.12), (0.25, 0.38, 0.15), (0.3, 0.32, 0.15))
_BARREL = ((0.15, 0.3, 0.65), (0.7, 0.15, 0.12), (0.85, 0.7, 0.1), (0.2, 0.45, 0.2), (0.45, 0.25, 0.15),
           (0.6, 0.6, 0.62))


def _g(name: str, kind: str, rgb, **attrs) -> str:
    extra = " ".join(f'{k}="{v}"' for k, v in attrs.items())
    r, g, b = (float(c) for c in rgb)
    return (f'    <geom name="{name}" type="{kind}" {extra} rgba="{r:.3f} {g:.3f} {b:.3f} 1" '
            f'group="{GROUP_SCENERY}" contype="0" conaffinity="0"/>')


def _v(*xs) -> str:
    return " ".join(f"{float(x):.4g}" for x in xs)


@dataclass
class Clutter:
    """Static clutter of a scene: MJCF geoms and their ground footprints (x, y, radius) [m]."""

    geoms: list[str] = field(default_factory=list)
    footprints: list[tuple[float, float, float]] = field(default_factory=list)

    def add(self, geom: str, x: float, y: float, r: float) -> None:
        self.geoms.append(geom)
        self.footprints.append((float(x), float(y), float(r)))


def clutter(family: str, rng: np.random.Generator, area: float = AREA_M) -> tuple[Clutter, dict]:
    """(static clutter, scene keywords: random trees / buildings) of a clutter family."""
    c = Clutter()
    k = 0

    def pick(pal):
        return _jit(rng, pal[int(rng.integers(len(pal)))], 0.06)

    def xy():
        return rng.uniform(-area, area, 2)

    def rocks(n):
        nonlocal k
        for _ in range(n):
            x, y = xy()
            a, b, h = rng.uniform(0.15, 1.1), rng.uniform(0.15, 0.9), rng.uniform(0.1, 0.6)
            k += 1
            c.add(_g(f"rock{k}", "ellipsoid", pick(_ROCK), pos=_v(x, y, 0), size=_v(a, b, h),
                     euler=_v(0, 0, rng.uniform(0, math.pi))), x, y, max(a, b))

    def bushes(n):
        nonlocal k
        for _ in range(n):
            x, y = xy()
            r, h = rng.uniform(0.3, 1.4), rng.uniform(0.3, 1.2)
            k += 1
            c.add(_g(f"bush{k}", "ellipsoid", pick(_BUSH), pos=_v(x, y, h * 0.6),
                     size=_v(r, r * rng.uniform(0.7, 1), h)), x, y, r)

    def crates(n):
        nonlocal k
        for _ in range(n):
            x, y = xy()
            s = rng.uniform(0.4, 1.3, 3)
            col, yaw = pick(_CRATE), rng.uniform(0, math.pi)
            k += 1
            c.add(_g(f"crate{k}", "box", col, pos=_v(x, y, s[2] / 2), size=_v(*(s / 2)), euler=_v(0, 0, yaw)),
                  x, y, float(np.hypot(s[0], s[1]) / 2))
            if rng.random() < 0.3:  # a second one stacked on top
                t = s * rng.uniform(0.6, 1.0, 3)
                k += 1
                c.geoms.append(_g(f"crate{k}", "box", pick(_CRATE), pos=_v(x, y, s[2] + t[2] / 2), size=_v(*(t / 2)),
                                  euler=_v(0, 0, yaw + rng.uniform(-0.3, 0.3))))

    def yard(n):  # held-out clutter: upright person-sized things and long thin ones
        nonlocal k
        for _ in range(n):
            x, y = xy()
            kind = rng.choice(["barrel", "post", "fence", "bin", "bale", "cone", "tent"],
                              p=[0.25, 0.2, 0.15, 0.12, 0.1, 0.1, 0.08])
            k += 1
            if kind == "barrel":
                r, h = rng.uniform(0.25, 0.35), rng.uniform(0.8, 1.0)
                c.add(_g(f"barrel{k}", "cylinder", pick(_BARREL), pos=_v(x, y, h / 2), size=_v(r, h / 2)), x, y, r)
            elif kind == "post":
                r, h = rng.uniform(0.04, 0.12), rng.uniform(1.2, 3.0)
                c.add(_g(f"post{k}", "cylinder", pick(_WOOD + _ROCK), pos=_v(x, y, h / 2), size=_v(r, h / 2)), x, y, r)
            elif kind == "fence":
                ln, h, yaw = rng.uniform(2, 5), rng.uniform(0.9, 1.6), rng.uniform(0, math.pi)
                c.add(_g(f"fence{k}", "box", pick(_WOOD + _ROCK), pos=_v(x, y, h / 2), size=_v(ln / 2, 0.03, h / 2),
                         euler=_v(0, 0, yaw)), x, y, ln / 2)
            elif kind == "bin":
                s = rng.uniform(0.5, 0.8)
                h = rng.uniform(0.9, 1.25)
                c.add(_g(f"bin{k}", "box", pick(_BARREL), pos=_v(x, y, h / 2), size=_v(s / 2, s / 2, h / 2),
                         euler=_v(0, 0, rng.uniform(0, math.pi))), x, y, s)
            elif kind == "bale":
                r, ln = rng.uniform(0.5, 0.8), rng.uniform(1.0, 1.5)
                c.add(_g(f"bale{k}", "cylinder", _jit(rng, (0.8, 0.7, 0.4), 0.08), pos=_v(x, y, r), size=_v(r, ln / 2),
                         euler=_v(math.pi / 2, 0, rng.uniform(0, math.pi))), x, y, ln / 2 + r)
            elif kind == "cone":
                c.add(_g(f"cone{k}", "cylinder", _jit(rng, (0.95, 0.4, 0.05), 0.05), pos=_v(x, y, 0.35),
                         size=_v(0.12, 0.35)), x, y, 0.2)
            else:
                s = rng.uniform(1.5, 3.0, 2)
                h = rng.uniform(1.1, 1.8)
                col = pick(_BARREL + _BUSH)
                c.add(_g(f"tent{k}", "box", col, pos=_v(x, y, h / 2), size=_v(s[0] / 2, s[1] / 2, h / 2),
                         euler=_v(0, 0, rng.uniform(0, math.pi))), x, y, float(np.hypot(*s) / 2))

    scene: dict = {"random_trees": 0, "random_buildings": 0}
    if family == "open":
        scene["random_trees"] = int(rng.integers(0, 12))
        rocks(int(rng.integers(5, 30)))
    elif family == "forest":
        scene["random_trees"] = int(rng.integers(40, 120))
        bushes(int(rng.integers(20, 80)))
        rocks(int(rng.integers(10, 40)))
    elif family == "village":
        scene["random_buildings"] = int(rng.integers(4, 14))
        scene["random_trees"] = int(rng.integers(5, 30))
        crates(int(rng.integers(10, 40)))
        bushes(int(rng.integers(0, 20)))
    elif family == "depot":
        scene["random_buildings"] = int(rng.integers(0, 5))
        crates(int(rng.integers(40, 120)))
        rocks(int(rng.integers(5, 20)))
    elif family == "yard":
        scene["random_buildings"] = int(rng.integers(0, 6))
        scene["random_trees"] = int(rng.integers(0, 20))
        yard(int(rng.integers(40, 120)))
        crates(int(rng.integers(0, 15)))
    else:
        raise ValueError(f"family={family!r} must be one of {CLUTTER_FAMILIES}")
    return c, scene


# ----------------------------------------------------------------------------- appearance
SHIRTS = ((0.85, 0.2, 0.2), (0.15, 0.25, 0.7), (0.9, 0.9, 0.88), (0.08, 0.08, 0.09), (0.5, 0.5, 0.52),
          (0.9, 0.8, 0.15), (0.95, 0.45, 0.1), (0.1, 0.12, 0.3), (0.6, 0.15, 0.45), (0.3, 0.6, 0.75),
          (0.8, 0.7, 0.55), (0.25, 0.2, 0.15), (0.3, 0.38, 0.2), (0.2, 0.45, 0.25), (0.45, 0.35, 0.25))
TROUSERS = ((0.15, 0.18, 0.35), (0.08, 0.08, 0.09), (0.35, 0.35, 0.37), (0.6, 0.55, 0.42),
            (0.25, 0.3, 0.5), (0.2, 0.16, 0.1), (0.85, 0.85, 0.82), (0.3, 0.33, 0.2))
SKINS = ((0.95, 0.82, 0.7), (0.9, 0.75, 0.6), (0.75, 0.57, 0.42), (0.55, 0.38, 0.26), (0.35, 0.24, 0.16))


def _garment(rng: np.random.Generator, palette) -> np.ndarray:
    """A garment colour: from the palette (jittered) mostly, any colour sometimes."""
    if rng.random() < 0.2:
        return rng.uniform(0.03, 0.95, 3).astype(np.float32)
    return _jit(rng, palette[int(rng.integers(len(palette)))], 0.07)


# ----------------------------------------------------------------------------- scenes
def family_scenario(fam: Family, rng: np.random.Generator, hfov: float) -> tuple[Scenario, Clutter]:
    """A scenario (one camera UAV and two more, three pedestrians and two cars parked far away) whose
    scene follows ``fam``; ``rng`` draws everything (the family's seed seeds it)."""
    cl, scene_kw = clutter(fam.clutter, rng)
    targets = [{"motion": "still", "start_m": [PARK_M + 10.0 * j, PARK_M], "height_m": float(rng.uniform(1.5, 1.95))}
               for j in range(N_PEDESTRIANS)]
    targets += [{"motion": "still", "kind": "vehicle", "start_m": [PARK_M + 10.0 * (N_PEDESTRIANS + j), PARK_M],
                 "vehicle_rgb": [float(c) for c in rng.uniform(0.05, 0.95, 3)]} for j in range(N_VEHICLES)]
    n_trees, n_build = scene_kw["random_trees"], scene_kw["random_buildings"]
    while True:
        sc = parse_scenario({
            "name": f"learned_{fam.ground}_{fam.clutter}_{fam.seed}", "seed": int(fam.seed % (1 << 30)),
            "uavs": {"count": N_UAVS, "layout": {"origin_m": [PARK_M, -PARK_M]}},
            "camera": {"hfov_rad": float(hfov), "width_px": 640, "height_px": 480},
            "targets": targets,
            "scene": {"random_trees": n_trees, "random_buildings": n_build,
                      "area_m": [[-AREA_M, -AREA_M], [AREA_M, AREA_M]], "clear_radius_m": 0.0,
                      "ground_marks": int(rng.integers(50, 300)),
                      "building_side_m": [5.0, 16.0], "building_height_m": [3.0, 10.0]},
        }, f"learned scene {fam}")
        try:
            scene_objects(sc)
            return sc, cl
        except ValueError:
            n_trees, n_build = int(n_trees * 0.8), max(0, n_build - 1)


class FamilyScene:
    """A rendered scene of one family: the renderer, its ground, light and clutter, and the obstacles."""

    def __init__(self, fam: Family):
        self.fam = fam
        rng = np.random.default_rng([fam.seed, 0x5CE7E])
        self.rng = rng
        hfovs, shares = zip(*LENSES)
        hfov = float(hfovs[int(rng.choice(len(hfovs), p=np.array(shares) / sum(shares)))])
        sc, cl = family_scenario(fam, rng, hfov)
        self.sc, self.clutter = sc, cl
        self.shadows = bool(rng.random() < SHADOW_SHARE)
        self.sky = bool(rng.random() < 0.5)
        sky1, sky2 = rng.uniform(0.3, 1.0, 3), rng.uniform(0.5, 1.0, 3)

        def edit(xml: str) -> str:
            if self.shadows:
                xml = re.sub(r'<quality shadowsize="0" offsamples="0"/>', '<quality shadowsize="1024" offsamples="0"/>',
                             xml)
                xml = xml.replace('castshadow="false"', 'castshadow="true"')
            xml = re.sub(r'(<texture name="sky" type="skybox" builtin="gradient") rgb1="[^"]*" rgb2="[^"]*"',
                         rf'\1 rgb1="{_v(*sky1)}" rgb2="{_v(*sky2)}"', xml)
            return xml.replace("  </worldbody>", "\n".join(cl.geoms) + "\n  </worldbody>", 1)

        self.r = SceneRenderer(sc, mjcf_edit=edit)
        m = self.r.model
        flags = self.r._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(self.shadows)
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(self.sky)
        # ground texture and tile
        tex, tile = ground_texture(fam.ground, rng, int(m.tex_width[m.texture(GROUND_TEXTURE).id]))
        tid = m.texture(GROUND_TEXTURE).id
        adr = m.tex_adr[tid]
        m.tex_data[adr:adr + tex.size] = tex.reshape(-1)
        self.r._gl.make_current()
        mujoco.mjr_uploadTexture(m, self.r._mjr, tid)
        m.mat_texrepeat[m.material("ground").id] = (1.0 / tile, 1.0 / tile)
        pal = _mark_palette(fam.ground)
        for g in range(m.ngeom):
            if m.geom(g).name.startswith("mark"):
                m.geom_rgba[g, :3] = _jit(rng, pal[int(rng.integers(len(pal)))], 0.05)
        # light: sun elevation and azimuth, diffuse and ambient; the headlight
        el, az = math.radians(rng.uniform(15.0, 90.0)), rng.uniform(-math.pi, math.pi)
        sun = m.light("sun").id
        m.light_dir[sun] = (-math.cos(el) * math.cos(az), -math.cos(el) * math.sin(az), -math.sin(el))
        warm = rng.uniform(-0.05, 0.05, 3)
        m.light_diffuse[sun] = np.clip(rng.uniform(0.35, 0.9) + warm, 0, 1)
        m.light_ambient[sun] = np.clip(rng.uniform(0.0, 0.25) + warm, 0, 1)
        m.vis.headlight.ambient[:] = rng.uniform(0.15, 0.45)
        m.vis.headlight.diffuse[:] = rng.uniform(0.05, 0.35)
        # obstacles (camera and target placement)
        trees, buildings = scene_objects(sc)
        obs = [(t.position_m[0], t.position_m[1], t.crown_radius_m, t.height_m + 0.7) for t in trees]
        obs += [(b.position_m[0], b.position_m[1], 0.5 * math.hypot(b.size_m[0], b.size_m[1]), b.size_m[2] + 0.7)
                for b in buildings]
        self.cam_obstacles = np.array(obs, float).reshape(-1, 4)
        ground = [(t.position_m[0], t.position_m[1], max(0.08, 0.07 * t.crown_radius_m)) for t in trees]
        ground += [(b.position_m[0], b.position_m[1], 0.5 * math.hypot(b.size_m[0], b.size_m[1])) for b in buildings]
        ground += cl.footprints
        self.ground_obstacles = np.array(ground, float).reshape(-1, 3)
        # target geoms by part, for per-frame colours
        self.parts: list[dict[str, np.ndarray]] = []
        for j, t in enumerate(sc.targets, start=1):
            tb = target_body(j)
            names = {g: m.geom(int(g)).name for g in self.r._tgt_geoms[j - 1]}
            by = {}
            for part, keys in (("shirt", ("torso", "upperarm")), ("trousers", ("pelvis", "thigh", "shin")),
                               ("skin", ("neck", "head", "forearm")), ("body", ("_body",))):
                ids = [g for g, nm in names.items() if any(k in nm[len(tb):] for k in keys)]
                if ids:
                    by[part] = np.array(ids, dtype=np.intp)
            self.parts.append(by)

    def close(self) -> None:
        self.r.close()

    @property
    def kinds(self) -> list[int]:
        return [CLASS_VEHICLE if t.kind == TargetKind.VEHICLE else CLASS_PEDESTRIAN for t in self.sc.targets]

    def camera_ok(self, xyz) -> bool:
        o = self.cam_obstacles
        if not len(o):
            return True
        d = np.hypot(o[:, 0] - xyz[0], o[:, 1] - xyz[1])
        return not ((d < o[:, 2] + 0.7) & (xyz[2] < o[:, 3])).any()

    def ground_ok(self, xy, radius: float, placed) -> bool:
        o = self.ground_obstacles
        if len(o) and (np.hypot(o[:, 0] - xy[0], o[:, 1] - xy[1]) < o[:, 2] + radius).any():
            return False
        return all(math.hypot(xy[0] - p[0], xy[1] - p[1]) > radius + p[2] for p in placed)

    def recolour(self, j: int) -> None:
        """New clothing and skin colours for pedestrian ``j`` (1-based); a new body colour for a car."""
        m, rng, by = self.r.model, self.rng, self.parts[j - 1]
        if "shirt" in by:
            m.geom_rgba[by["shirt"], :3] = _garment(rng, SHIRTS)
            m.geom_rgba[by["trousers"], :3] = _garment(rng, TROUSERS)
            m.geom_rgba[by["skin"], :3] = _jit(rng, SKINS[int(rng.integers(len(SKINS)))], 0.05)
        if "body" in by:
            m.geom_rgba[by["body"], :3] = rng.uniform(0.05, 0.95, 3) if rng.random() < 0.6 else \
                _jit(rng, ((0.9, 0.9, 0.9), (0.1, 0.1, 0.1), (0.5, 0.5, 0.52), (0.6, 0.1, 0.1))[int(rng.integers(4))])


def _truth(j: int, x: float, y: float, heading: float, speed: float, phase: float) -> TargetTruth:
    return TargetTruth(target_id=j, tick=0, sim_time_ns=0, position_m=(x, y, 0.0),
                       velocity_m_s=(speed * math.cos(heading), speed * math.sin(heading), 0.0),
                       heading_rad=heading, gait_phase=phase % 1.0)


def _level_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


@dataclass
class Frame:
    """One rendered view: the BGR image, camera pose, and each shown target's label."""

    image: np.ndarray
    pose: dict
    objects: list[dict]


def _segment_ids(r: SceneRenderer, option, hide) -> np.ndarray:
    """Geom id per pixel (as :meth:`SceneRenderer.segmentation`), UAV 1's camera, ``hide`` left out."""
    rgb = r._draw(1, option, hide, segment=True)[::-1]
    seg = rgb[..., 0].astype(np.int32) | rgb[..., 1].astype(np.int32) << 8 | rgb[..., 2].astype(np.int32) << 16
    scn = r._scene
    lut = np.full(scn.ngeom + 1, -1, dtype=np.int32)
    for k in range(scn.ngeom):
        g = scn.geoms[k]
        if g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM) and g.segid >= 0:
            lut[g.segid + 1] = g.objid
    return lut[np.minimum(seg, scn.ngeom)]


def _near_line(obstacles: np.ndarray, cam_xyz, target_xyz, target_r: float) -> bool:
    """Whether any obstacle (x, y, radius) [m] other than the target itself comes within 1 m of the
    ground segment from below the camera to the target."""
    if not len(obstacles):
        return False
    a, b = np.asarray(cam_xyz[:2], float), np.asarray(target_xyz[:2], float)
    ab = b - a
    t = np.clip(((obstacles[:, :2] - a) @ ab) / max(float(ab @ ab), 1e-9), 0.0, 1.0)
    d = np.linalg.norm(obstacles[:, :2] - (a + t[:, None] * ab), axis=1)
    self_ = np.linalg.norm(obstacles[:, :2] - b, axis=1) < 1e-6
    return bool(((d < obstacles[:, 2] + 1.0) & ~self_).any())


def render_frame(s: FamilyScene, rng: np.random.Generator, *, with_targets: bool | None = None) -> Frame:
    """A random view of scene ``s`` (module notes): pose, targets, other UAVs, and the labels."""
    r = s.r
    while True:
        xyz = (float(rng.uniform(-UAV_AREA_M, UAV_AREA_M)), float(rng.uniform(-UAV_AREA_M, UAV_AREA_M)),
               float(math.exp(rng.uniform(math.log(ALTITUDE_M[0]), math.log(ALTITUDE_M[1])))))
        if s.camera_ok(xyz):
            break
    yaw = float(rng.uniform(-math.pi, math.pi))
    pitch = 0.0 if rng.random() < NADIR_SHARE else math.radians(float(rng.uniform(0.0, MAX_PITCH_DEG)))
    cam = r.camera
    kinds = s.kinds
    peds = [j for j, k in enumerate(kinds, start=1) if k == CLASS_PEDESTRIAN]
    cars = [j for j, k in enumerate(kinds, start=1) if k == CLASS_VEHICLE]
    if with_targets is None:
        with_targets = rng.random() >= EMPTY_SHARE
    shown: list[int] = []
    if with_targets:
        shown = list(rng.choice(peds, size=int(rng.integers(1, len(peds) + 1)), replace=False))
        if rng.random() < 1.0 / 3.0:
            shown.append(int(rng.choice(cars)))
        if rng.random() < 0.15:  # a car alone
            shown = [int(rng.choice(cars))]
    truths, placed = [], []
    for j in shown:
        radius = 2.4 if kinds[j - 1] == CLASS_VEHICLE else 0.4
        for _ in range(40):
            if rng.random() < 0.5:
                uv = (rng.uniform(0, cam.width_px), rng.uniform(0, cam.height_px))
                g = pixel_to_ground(np.array([uv]), xyz, yaw, pitch, cam, 0.0)[0]
                if np.isnan(g).any():
                    continue
                gx, gy = float(g[0]), float(g[1])
            else:  # near: the distance uniform, the bearing inside the horizontal field of view
                d = rng.uniform(0.0, MAX_RANGE_M)
                half = cam.hfov_rad / 2
                b = yaw + rng.uniform(-half, half) if pitch > 0.3 else rng.uniform(-math.pi, math.pi)
                gx, gy = xyz[0] + d * math.cos(b), xyz[1] + d * math.sin(b)
            if math.hypot(gx - xyz[0], gy - xyz[1]) > MAX_RANGE_M or not s.ground_ok((gx, gy), radius, placed):
                continue
            walking = kinds[j - 1] == CLASS_PEDESTRIAN and rng.random() < 0.7
            speed = float(rng.uniform(0.6, 1.8)) if walking else 0.0
            truths.append(_truth(j, gx, gy, float(rng.uniform(-math.pi, math.pi)), speed, float(rng.random())))
            placed.append((gx, gy, radius))
            s.recolour(j)
            break
    shown_ids = {t.target_id for t in truths}
    parked = [_truth(j, PARK_M + 10.0 * j, PARK_M, 0.0, 0.0, 0.0) for j in range(1, r.n_targets + 1)
              if j not in shown_ids]
    # the other UAVs: parked far away, on the ground in view, or flying in view
    pos = [list(xyz)] + [[PARK_M + 30.0 * i, -PARK_M, 0.12] for i in range(1, N_UAVS)]
    quat = [_level_quat(yaw)] + [_level_quat(0.0)] * (N_UAVS - 1)
    for i in range(1, N_UAVS):
        u = rng.random()
        if u < 0.35:
            uv = (rng.uniform(0, cam.width_px), rng.uniform(0, cam.height_px))
            g = pixel_to_ground(np.array([uv]), xyz, yaw, pitch, cam, 0.0)[0]
            if not np.isnan(g).any() and math.hypot(g[0] - xyz[0], g[1] - xyz[1]) < 40.0:
                z = 0.12 if u < 0.2 else float(rng.uniform(0.5, max(0.6, xyz[2] - 2.0)))
                pos[i] = [float(g[0]), float(g[1]), z]
                quat[i] = _level_quat(float(rng.uniform(-math.pi, math.pi)))
    r.set_state(pos, quat, [pitch] + [0.0] * (N_UAVS - 1), parked + truths)
    image = r.render(1).copy()
    objects = []
    if truths:
        # what may hide a target: scenery, the other shown targets and UAVs near its line of sight
        others = [(p[0], p[1], 0.6) for p in pos[1:]] + [(p[0], p[1], p[2] + 0.3) for p in placed]
        blockers = np.vstack([s.cam_obstacles[:, :3], np.array(s.clutter.footprints, float).reshape(-1, 3),
                              np.array(others, float).reshape(-1, 3)])  # trees by their crowns
        blocked = any(_near_line(blockers, xyz, t.position_m, own_r) for t, (_, _, own_r) in zip(truths, placed))
        seen = alone = None
        if blocked:  # measured: two segmentation passes
            own = r._uav_geoms[0]
            flags = r._scene.flags
            keep = flags[mujoco.mjtRndFlag.mjRND_SHADOW], flags[mujoco.mjtRndFlag.mjRND_SKYBOX]
            flags[mujoco.mjtRndFlag.mjRND_SHADOW] = flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
            seg_all = _segment_ids(r, r._opt, own)
            seen_ids = seg_all[seg_all >= 0]
            seen = np.bincount(r.geom_target[seen_ids], minlength=r.n_targets + 1)
            alone_ids = _segment_ids(r, r._opt_target, own)
            alone_ids = alone_ids[alone_ids >= 0]
            alone = np.bincount(r.geom_target[alone_ids], minlength=r.n_targets + 1)
            flags[mujoco.mjtRndFlag.mjRND_SHADOW], flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = keep
        for t in truths:
            j = t.target_id
            box = r.gt_box(1, j)
            if box is None:
                continue
            # the unclipped box: the share of it inside the image
            from shared.camera import project  # local: only here
            uv, depth = project(r.target_points(j), *r.camera_pose(1), cam)
            uv = uv[depth > 0.1]
            full = (uv[:, 0].max() - uv[:, 0].min()) * (uv[:, 1].max() - uv[:, 1].min()) if len(uv) else 0.0
            inside = box[2] * box[3] / full if full > 0 else 0.0
            if seen is None:  # nothing near any line of sight
                vis = 1.0
            else:
                vis = float(seen[j]) / float(alone[j]) if alone[j] > 0 else 0.0
            objects.append({"class": kinds[j - 1], "box": [round(float(c), 3) for c in box],
                            "visible": round(min(vis, 1.0), 4), "inside": round(float(min(inside, 1.0)), 4),
                            "ignore": bool(vis < MIN_VISIBLE or inside < MIN_INSIDE),
                            "height_m": s.sc.targets[j - 1].height_m if kinds[j - 1] == CLASS_PEDESTRIAN else 1.5,
                            "range_m": round(math.hypot(t.position_m[0] - xyz[0], t.position_m[1] - xyz[1]), 3)})
    pose = {"position_enu": [round(c, 4) for c in xyz], "yaw_rad": round(yaw, 6), "gimbal_pitch_rad": round(pitch, 6),
            "hfov_rad": cam.hfov_rad, "width_px": cam.width_px, "height_px": cam.height_px}
    return Frame(image, pose, objects)


def _families(split: str, seed: int, n_scenes: int) -> list[Family]:
    """The scenes of a split: families drawn from ``seed``, scene seeds ``seed * 100000 + k``."""
    rng = np.random.default_rng([seed, 0xFA4])
    out = []
    for k in range(n_scenes):
        if split == "heldout":
            which = k % 3  # held-out ground, held-out clutter, both
            g = HELDOUT_GROUND[0] if which != 1 else TRAIN_GROUND[int(rng.integers(len(TRAIN_GROUND)))]
            c = HELDOUT_CLUTTER[0] if which != 0 else TRAIN_CLUTTER[int(rng.integers(len(TRAIN_CLUTTER)))]
        else:
            g = TRAIN_GROUND[int(rng.integers(len(TRAIN_GROUND)))]
            c = TRAIN_CLUTTER[int(rng.integers(len(TRAIN_CLUTTER)))]
        out.append(Family(g, c, seed * 100000 + k))
    return out


def _crop_origin(rng: np.random.Generator, W: int, H: int, box=None) -> tuple[int, int]:
    """Top-left corner of a CROP_W x CROP_H crop: anywhere, or holding ``box`` at a random place."""
    if box is None:
        return int(rng.integers(0, W - CROP_W + 1)), int(rng.integers(0, H - CROP_H + 1))
    x, y, w, h = box
    lo_x, hi_x = max(0, math.ceil(x + w - CROP_W)), min(W - CROP_W, int(x))
    lo_y, hi_y = max(0, math.ceil(y + h - CROP_H)), min(H - CROP_H, int(y))
    if lo_x > hi_x:  # wider than the crop: centre it
        lo_x = hi_x = int(min(max(x + w / 2 - CROP_W / 2, 0), W - CROP_W))
    if lo_y > hi_y:
        lo_y = hi_y = int(min(max(y + h / 2 - CROP_H / 2, 0), H - CROP_H))
    return int(rng.integers(lo_x, hi_x + 1)), int(rng.integers(lo_y, hi_y + 1))


def _crop_objects(objects, x0: int, y0: int) -> list[dict]:
    """The objects' boxes in a crop at (x0, y0); boxes cut by the crop edge to < MIN_INSIDE become ignore."""
    out = []
    for o in objects:
        x, y, w, h = o["box"]
        cx0, cy0 = max(x, x0), max(y, y0)
        cx1, cy1 = min(x + w, x0 + CROP_W), min(y + h, y0 + CROP_H)
        if cx1 <= cx0 or cy1 <= cy0:
            continue
        share = (cx1 - cx0) * (cy1 - cy0) / max(w * h, 1e-9)
        out.append({"class": o["class"], "box": [round(cx0 - x0, 3), round(cy0 - y0, 3), round(cx1 - cx0, 3),
                                                  round(cy1 - cy0, 3)],
                    "ignore": bool(o["ignore"] or share < MIN_INSIDE)})
    return out


def make_split(split: str, out: Path, seed: int, n_frames: int, frames_per_scene: int = FRAMES_PER_SCENE,
               log=print) -> dict:
    """Render ``n_frames`` views of split ``split`` into ``out`` (module notes); returns the metadata."""
    if split not in ("train", "val", "heldout"):
        raise ValueError(f"split={split!r} must be 'train', 'val' or 'heldout'")
    out.mkdir(parents=True, exist_ok=True)
    n_scenes = max(1, math.ceil(n_frames / frames_per_scene))
    fams = _families(split, seed, n_scenes)
    rng = np.random.default_rng([seed, 0xF4A3E])
    t0 = time.time()
    records, n_crops, done = [], 0, 0
    crops_f = open(out / "crops.u8", "wb") if split == "train" else None
    labels_f = open(out / "labels.jsonl", "w") if split == "train" else None
    if split != "train":
        (out / "frames").mkdir(exist_ok=True)
    try:
        for k, fam in enumerate(fams):
            s = FamilyScene(fam)
            try:
                for _ in range(min(frames_per_scene, n_frames - done)):
                    fr = render_frame(s, rng)
                    done += 1
                    meta = {"ground": fam.ground, "clutter": fam.clutter, "scene_seed": fam.seed,
                            "shadows": s.shadows, "sky": s.sky, **fr.pose}
                    if split == "train":
                        H, W = fr.image.shape[:2]
                        if (W, H) != (640, 480):  # other lenses render at the same size; keep the crop logic simple
                            raise RuntimeError(f"unexpected frame size {W}x{H}")
                        pos = [o for o in fr.objects if not o["ignore"]]
                        origins = [_crop_origin(rng, W, H, pos[int(rng.integers(len(pos)))]["box"] if pos else None),
                                   _crop_origin(rng, W, H)]
                        for x0, y0 in origins:
                            crops_f.write(np.ascontiguousarray(fr.image[y0:y0 + CROP_H, x0:x0 + CROP_W]).tobytes())
                            labels_f.write(json.dumps({"objects": _crop_objects(fr.objects, x0, y0),
                                                       "crop_xy": [x0, y0], **meta}) + "\n")
                            n_crops += 1
                    else:
                        name = f"frames/{len(records):05d}.png"
                        cv2.imwrite(str(out / name), fr.image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
                        records.append({"file": name, **meta, "objects": fr.objects})
            finally:
                s.close()
            if (k + 1) % 10 == 0 or k + 1 == len(fams):
                log(f"[render_dataset] {split} scene {k + 1}/{len(fams)}: {done} frames, {time.time() - t0:.0f} s",
                    flush=True)
    finally:
        if crops_f is not None:
            crops_f.close()
            labels_f.close()
    meta = {"split": split, "seed": seed, "frames": done, "scenes": len(fams), "frames_per_scene": frames_per_scene,
            "ground_families": sorted({f.ground for f in fams}), "clutter_families": sorted({f.clutter for f in fams}),
            "heldout_ground": list(HELDOUT_GROUND), "heldout_clutter": list(HELDOUT_CLUTTER),
            "seconds": round(time.time() - t0, 1)}
    if split == "train":
        meta.update(crops=n_crops, crop_size=[CROP_W, CROP_H])
    else:
        (out / "frames.json").write_text(json.dumps({**meta, "records": records}, indent=0) + "\n")
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--split", choices=("train", "val", "heldout"), required=True)
    ap.add_argument("--seed", type=int, required=True, help="split seed (disjoint values per split)")
    ap.add_argument("--frames", type=int, required=True, help="rendered views")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames-per-scene", type=int, default=FRAMES_PER_SCENE)
    a = ap.parse_args(argv)
    if a.split != "heldout" and a.seed >= 90:
        raise SystemExit("--seed 90 and above are the held-out split's: use a lower one for train and val")
    if a.split == "heldout" and a.seed < 90:
        raise SystemExit("--split heldout takes --seed 90 or above (seeds no training or validation split uses)")
    print(json.dumps(make_split(a.split, a.out, a.seed, a.frames, a.frames_per_scene), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Target detection in camera images: a small detector interface and a Haar/LBP cascade detector.

Boxes are ``(x, y, w, h)`` [px] in OpenCV's image frame: ``(x, y)`` the
top-left corner, x right, y down, pixel (0, 0) the top-left corner of the
image (see :mod:`shared.camera`). Frames: world ENU [m], flat ground z = 0.

:class:`FrameContext` is the camera pose of one frame (stabilised gimbal
looking along ``yaw_rad``, pitched from nadir by ``gimbal_pitch_rad``) and its
simulation time; the detector uses it to bound the object size, the estimator
to map boxes to the ground. :class:`TargetExtent` is the target's shape (an
upright cylinder standing on the ground) and projects it into the image.
"""

from __future__ import annotations

import math
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from shared.camera import Camera, cylinder_boxes_px, pixel_to_ground

Box = tuple[float, float, float, float]  # (x, y, w, h) [px], top-left corner, OpenCV image frame

STAGE_NUM = re.compile(r"<stageNum>\s*(\d+)\s*</stageNum>")


def truncate_cascade_xml(text: str, n: int) -> str:
    """The cascade XML ``text`` (as ``opencv_traincascade`` writes it) with only its first ``n`` stages
    (ValueError naming what is wrong). It trains stage by stage, so this is what a run with
    ``-numStages n`` gives: fewer stages keep more windows, targets and clutter alike."""
    m = STAGE_NUM.search(text)
    if m is None:
        raise ValueError("no <stageNum>: not a cascade written by opencv_traincascade")
    total = int(m.group(1))
    if not 1 <= n <= total:
        raise ValueError(f"n={n} must be in 1..{total} (the cascade's stages)")
    for k in range(total):
        if f"<!-- stage {k} -->" not in text:
            raise ValueError(f"stage {k} has no '<!-- stage {k} -->' marker: cannot cut the stages safely")
    if n < total:
        start = text.index(f"<!-- stage {n} -->")
        end = text.index("</stages>", start)
        text = text[:start] + text[end:]
    return text[:m.start()] + f"<stageNum>{n}</stageNum>" + text[m.end():]


@dataclass(frozen=True)
class FrameContext:
    """Camera pose of one image: ``position_enu`` [m, world ENU] of the camera, ``yaw_rad`` its
    look direction (CCW from East), ``gimbal_pitch_rad`` its tilt from nadir [rad], the image's
    ``sim_time_ns`` [ns]."""

    sim_time_ns: int
    position_enu: tuple[float, float, float]
    yaw_rad: float
    gimbal_pitch_rad: float
    camera: Camera = field(default_factory=Camera)

    def __post_init__(self) -> None:
        if not isinstance(self.sim_time_ns, (int, np.integer)) or isinstance(self.sim_time_ns, bool):
            raise TypeError(f"sim_time_ns={self.sim_time_ns!r} must be an integer count of nanoseconds")
        pos = tuple(float(c) for c in self.position_enu)
        if len(pos) != 3 or not all(math.isfinite(c) for c in pos):
            raise ValueError(f"position_enu={self.position_enu!r} must be three finite numbers [m]")
        if not pos[2] > 0.0:
            raise ValueError(f"position_enu z={pos[2]!r} m: the camera must be above the ground z=0")
        object.__setattr__(self, "position_enu", pos)
        if not math.isfinite(self.yaw_rad) or not math.isfinite(self.gimbal_pitch_rad):
            raise ValueError(f"yaw_rad={self.yaw_rad!r}, gimbal_pitch_rad={self.gimbal_pitch_rad!r} "
                             "must be finite")

    @property
    def altitude_m(self) -> float:
        """Camera height above the ground plane z = 0 [m]."""
        return self.position_enu[2]


@dataclass(frozen=True)
class TargetExtent:
    """The target as an upright cylinder on z = 0: ``height_m`` tall, ``width_m`` in diameter [m]."""

    height_m: float = 1.75
    width_m: float = 0.5

    def __post_init__(self) -> None:
        if not self.height_m > 0.0:
            raise ValueError(f"height_m={self.height_m!r} must be positive [m]")
        if not self.width_m > 0.0:
            raise ValueError(f"width_m={self.width_m!r} must be positive [m]")

    def boxes_px(self, ground_xy, ctx: FrameContext) -> np.ndarray:
        """Image boxes (k, 4) [px] of targets at ground points (k, 2); NaN rows where part of the
        target is behind (or within 5 cm of) the camera. Not clipped to the image."""
        return cylinder_boxes_px(ground_xy, self.height_m, self.width_m, ctx.position_enu, ctx.yaw_rad,
                                 ctx.gimbal_pitch_rad, ctx.camera)

    def box_px(self, ground_xy, ctx: FrameContext) -> Box | None:
        """Image box (x, y, w, h) [px] of the target standing at ``ground_xy`` [m], or None."""
        b = self.boxes_px(np.asarray(ground_xy, dtype=float)[:2], ctx)[0]
        return None if np.isnan(b).any() else (float(b[0]), float(b[1]), float(b[2]), float(b[3]))


@dataclass(frozen=True)
class Detection:
    """One detected object: ``box_px`` (x, y, w, h) [px] and a detector-specific ``score``
    (higher is more confident)."""

    box_px: Box
    score: float = 1.0

    @property
    def center_px(self) -> tuple[float, float]:
        """Box centre (u, v) [px]."""
        x, y, w, h = self.box_px
        return x + w / 2.0, y + h / 2.0


@dataclass(frozen=True)
class SearchWindow:
    """Where to look for a target already tracked: the image region ``roi_px`` (x, y, w, h) [px]
    and the expected box ``box_px`` (x, y, w, h) [px] (its size bounds the scan)."""

    roi_px: tuple[int, int, int, int]
    box_px: Box

    @staticmethod
    def around(box_px: Box, ctx: FrameContext, margin_px: float, scale: float = 2.0) -> "SearchWindow | None":
        """The window around an expected box: ``scale`` times its size plus ``margin_px`` on each
        side (the prediction's uncertainty in pixels), clipped to the image; None when that leaves
        nothing."""
        x, y, w, h = box_px
        cx, cy = x + w / 2.0, y + h / 2.0
        hw, hh = scale * w / 2.0 + margin_px, scale * h / 2.0 + margin_px
        x0, y0 = max(0, int(math.floor(cx - hw))), max(0, int(math.floor(cy - hh)))
        x1 = min(ctx.camera.width_px, int(math.ceil(cx + hw)))
        y1 = min(ctx.camera.height_px, int(math.ceil(cy + hh)))
        if x1 - x0 < 4 or y1 - y0 < 4:
            return None
        return SearchWindow((x0, y0, x1 - x0, y1 - y0), box_px)


class Detector(ABC):
    """Finds target candidates in one image."""

    @abstractmethod
    def detect(self, image_bgr: np.ndarray, ctx: FrameContext, window: SearchWindow | None = None
               ) -> list[Detection]:
        """Detections in ``image_bgr`` (H, W, 3) uint8 BGR (or (H, W) grey), taken at pose ``ctx``;
        with ``window``, only inside it and at the sizes its expected box allows."""


class CascadeDetector(Detector):
    """OpenCV cascade classifier (Viola-Jones) with object-size bounds from the camera geometry.

    Per frame, the target (:class:`TargetExtent`) is placed on the ground under a
    ``grid`` of image points and projected with the camera intrinsics from the
    pose in ``ctx`` (altitude, tilt); the cascade's scan is then limited to the
    window scales whose window could just contain one of those boxes, widened
    by ``size_margin`` = (low, high) factors. Ground points farther than
    ``max_range_m`` horizontally (near the horizon of a tilted camera) are left
    out. With ``search_range_m`` a whole-frame scan looks only at the image rows
    that can hold a target within that range and keeps only the detections
    standing within it; with ``search_ahead_min_m`` as well, only at the rows of a
    target standing at least that far ahead of the camera (along its look
    direction), and keeps only those detections: for a camera without roll a
    ground line at a fixed distance ahead is an image row, so the band of ground
    from ``search_ahead_min_m`` ahead out to ``search_range_m`` is a band of rows
    (:meth:`scan_region`). The image is converted to grey and, if ``equalize``, histogram-
    equalised. ``score`` is the number of raw windows merged into a detection
    (OpenCV's ``numDetections``). A whole-frame scan (no search window: no track yet) may use
    another ``search_min_neighbors``, a finer ``search_scale_factor`` and only the cascade's first
    ``search_stages`` stages, for more targets and more clutter, meant for a verifier to sort out;
    scans around a track keep the whole cascade, ``scale_factor`` and ``min_neighbors``.
    """

    def __init__(self, xml_path: str | Path, scale_factor: float = 1.1, min_neighbors: int = 3, *,
                 extent: TargetExtent = TargetExtent(), size_margin: tuple[float, float] = (0.6, 1.6),
                 equalize: bool = True, max_range_m: float = 60.0, grid: tuple[int, int] = (9, 7),
                 search_range_m: float | None = None, search_ahead_min_m: float | None = None,
                 search_min_neighbors: int | None = None, search_stages: int | None = None,
                 search_scale_factor: float | None = None):
        path = Path(xml_path)
        if not path.is_file():
            raise FileNotFoundError(f"xml_path={str(xml_path)!r}: cascade file does not exist")
        if not scale_factor > 1.0:
            raise ValueError(f"scale_factor={scale_factor!r} must be > 1")
        if search_scale_factor is not None and not search_scale_factor > 1.0:
            raise ValueError(f"search_scale_factor={search_scale_factor!r} must be > 1 or None")
        if int(min_neighbors) != min_neighbors or min_neighbors < 0:
            raise ValueError(f"min_neighbors={min_neighbors!r} must be a non-negative integer")
        if search_min_neighbors is not None and (int(search_min_neighbors) != search_min_neighbors
                                                 or search_min_neighbors < 0):
            raise ValueError(f"search_min_neighbors={search_min_neighbors!r} must be a non-negative integer or None")
        lo, hi = (float(s) for s in size_margin)
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"size_margin={size_margin!r} must be (low, high) with 0 < low <= 1 <= high")
        if not max_range_m > 0.0:
            raise ValueError(f"max_range_m={max_range_m!r} must be positive [m]")
        if search_range_m is not None and not search_range_m > 0.0:
            raise ValueError(f"search_range_m={search_range_m!r} must be positive [m] or None")
        if search_ahead_min_m is not None:
            if search_range_m is None:
                raise ValueError("search_ahead_min_m needs search_range_m (the far end of the scanned band)")
            if not 0.0 <= search_ahead_min_m < search_range_m:
                raise ValueError(f"search_ahead_min_m={search_ahead_min_m!r} must be in [0, search_range_m="
                                 f"{search_range_m!r}) [m]")
        if len(grid) != 2 or min(grid) < 2:
            raise ValueError(f"grid={grid!r} must be (columns, rows), each >= 2")
        try:
            self._clf = cv2.CascadeClassifier(str(path))
        except (cv2.error, SystemError) as exc:  # a malformed file raises from inside OpenCV
            raise ValueError(f"xml_path={str(xml_path)!r}: OpenCV could not parse the cascade: {exc}") from exc
        if self._clf.empty():
            raise ValueError(f"xml_path={str(xml_path)!r}: OpenCV could not load a cascade classifier from it")
        self._search_clf = self._clf
        if search_stages is not None:
            self._search_clf = self._first_stages(path, search_stages)
        w0, h0 = self._clf.getOriginalWindowSize()
        self.window_size_px: tuple[int, int] = (int(w0), int(h0))
        self.scale_factor = float(scale_factor)
        # whole-frame scans may step the window scale more finely (a target between two scales is
        # often missed; the scan costs about (ln 1.1 / ln s) times as much)
        self.search_scale_factor = self.scale_factor if search_scale_factor is None else float(search_scale_factor)
        self.min_neighbors = int(min_neighbors)
        # whole-frame scans (no search window) may keep weaker groups, e.g. behind a verifier
        self.search_min_neighbors = self.min_neighbors if search_min_neighbors is None else int(search_min_neighbors)
        self.extent = extent
        self.size_margin = (lo, hi)
        self.equalize = bool(equalize)
        self.max_range_m = float(max_range_m)
        self.search_range_m = None if search_range_m is None else float(search_range_m)
        self.search_ahead_min_m = None if search_ahead_min_m is None else float(search_ahead_min_m)
        self.grid = (int(grid[0]), int(grid[1]))

    @staticmethod
    def _first_stages(path: Path, n: int) -> cv2.CascadeClassifier:
        """The cascade in ``path`` cut to its first ``n`` stages (:func:`truncate_cascade_xml`)."""
        if int(n) != n:
            raise ValueError(f"search_stages={n!r} must be a positive integer or None")
        try:
            text = truncate_cascade_xml(path.read_text(), int(n))
        except ValueError as exc:
            raise ValueError(f"search_stages={n!r} for {str(path)!r}: {exc}") from exc
        clf = cv2.CascadeClassifier()
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        if not clf.read(fs.getFirstTopLevelNode()) or clf.empty():
            raise ValueError(f"search_stages={n!r}: OpenCV could not load the first {n} stages of {str(path)!r}")
        return clf

    def expected_boxes_px(self, ctx: FrameContext, range_m: float | None = None) -> np.ndarray:
        """Boxes (k, 4) [px] of the target on the ground under the sample grid (valid ones only),
        within ``range_m`` (default ``max_range_m``)."""
        cam = ctx.camera
        u = (np.arange(self.grid[0]) + 0.5) * cam.width_px / self.grid[0]
        v = (np.arange(self.grid[1]) + 0.5) * cam.height_px / self.grid[1]
        uv = np.array([(a, b) for b in v for a in u])
        g = pixel_to_ground(uv, ctx.position_enu, ctx.yaw_rad, ctx.gimbal_pitch_rad, cam, 0.0)
        ok = ~np.isnan(g).any(axis=1)
        rng = self.max_range_m if range_m is None else range_m
        ok &= np.hypot(g[:, 0] - ctx.position_enu[0], g[:, 1] - ctx.position_enu[1]) <= rng
        boxes = self.extent.boxes_px(g[ok, :2], ctx) if ok.any() else np.empty((0, 4))
        return boxes[~np.isnan(boxes).any(axis=1)]

    def size_bounds(self, ctx: FrameContext) -> tuple[tuple[int, int], tuple[int, int]] | None:
        """(minSize, maxSize) (w, h) [px] for ``detectMultiScale``, in the cascade window's aspect;
        None when no part of the ground is in view within ``max_range_m``."""
        boxes = self.expected_boxes_px(ctx)
        if not len(boxes):
            return None
        return self._bounds(boxes)

    def scan_region(self, ctx: FrameContext) -> tuple[tuple[int, int, int, int], tuple[tuple[int, int],
                                                                                   tuple[int, int]]] | None:
        """Where and at which sizes a whole-frame scan with ``search_range_m`` looks: the image rows
        (x, y, w, h) [px] that can hold a target standing within that range (the expected boxes under
        the sample grid, widened by one grid row each way, so nothing at the range limit is cut) and
        the window sizes for those boxes; None when no ground is in view within range."""
        if self.search_ahead_min_m is not None:
            return self._band_region(ctx)
        boxes = self.expected_boxes_px(ctx, self.search_range_m)
        if not len(boxes):
            return None
        cam = ctx.camera
        step = cam.height_px / self.grid[1]
        y0 = max(0, int(math.floor(float(boxes[:, 1].min()) - step)))
        y1 = min(cam.height_px, int(math.ceil(float((boxes[:, 1] + boxes[:, 3]).max()) + step)))
        if y1 - y0 < 4:
            return None
        return (0, y0, cam.width_px, y1 - y0), self._bounds(boxes)

    def band_boxes_px(self, ctx: FrameContext) -> np.ndarray:
        """Boxes (k, 4) [px] of the target standing on a grid of the scanned ground band: 12 distances
        ahead from ``search_ahead_min_m`` to ``search_range_m``, each at 9 lateral offsets out to the
        range circle; only boxes whose centre is in the image (valid ones only)."""
        near, far = self.search_ahead_min_m, self.search_range_m
        ahead = np.linspace(near, far, 12)
        side = np.sqrt(np.maximum(far * far - ahead * ahead, 0.0))[:, None] * np.linspace(-1.0, 1.0, 9)[None, :]
        a = np.repeat(ahead, 9)
        s = side.reshape(-1)
        c, n = math.cos(ctx.yaw_rad), math.sin(ctx.yaw_rad)
        px, py, _ = ctx.position_enu
        ground = np.column_stack([px + a * c - s * n, py + a * n + s * c])
        boxes = self.extent.boxes_px(ground, ctx)
        boxes = boxes[~np.isnan(boxes).any(axis=1)]
        cu, cv = boxes[:, 0] + boxes[:, 2] / 2.0, boxes[:, 1] + boxes[:, 3] / 2.0
        cam = ctx.camera
        return boxes[(cu >= 0) & (cu < cam.width_px) & (cv >= 0) & (cv < cam.height_px)]

    def _band_region(self, ctx: FrameContext):
        """:meth:`scan_region` with ``search_ahead_min_m``: the rows from the top of the farthest
        target's box to the bottom of the nearest one's, each widened by a third of that box's
        height (the cascade's windows around a target are up to ``size_margin`` times its size)."""
        boxes = self.band_boxes_px(ctx)
        if not len(boxes):
            return None
        cam = ctx.camera
        top, bottom = boxes[:, 1], boxes[:, 1] + boxes[:, 3]
        i, j = int(np.argmin(top)), int(np.argmax(bottom))
        y0 = max(0, int(math.floor(float(top[i]) - boxes[i, 3] / 3.0 - 2.0)))
        y1 = min(cam.height_px, int(math.ceil(float(bottom[j]) + boxes[j, 3] / 3.0 + 2.0)))
        if y1 - y0 < 4:
            return None
        return (0, y0, cam.width_px, y1 - y0), self._bounds(boxes)

    def _bounds(self, boxes: np.ndarray) -> tuple[tuple[int, int], tuple[int, int]]:
        w0, h0 = self.window_size_px
        scale = np.maximum(boxes[:, 2] / w0, boxes[:, 3] / h0)  # smallest window containing the box
        s_lo = max(float(scale.min()) * self.size_margin[0], 1.0)
        s_hi = max(float(scale.max()) * self.size_margin[1], s_lo)
        return ((int(math.floor(w0 * s_lo)), int(math.floor(h0 * s_lo))),
                (int(math.ceil(w0 * s_hi)), int(math.ceil(h0 * s_hi))))

    def _within_range(self, dets: list[Detection], ctx: FrameContext) -> list[Detection]:
        """The whole-frame detections whose feet (the box's bottom centre) stand on the ground
        within ``search_range_m`` of the camera: beyond it a cascade trained on nearer views can
        fire on ground texture (as on the paper scenario's grass: docs/detection.md); with
        ``search_ahead_min_m``, also at least that far ahead of it."""
        feet = np.array([(d.box_px[0] + d.box_px[2] / 2.0, d.box_px[1] + d.box_px[3]) for d in dets])
        g = pixel_to_ground(feet, ctx.position_enu, ctx.yaw_rad, ctx.gimbal_pitch_rad, ctx.camera, 0.0)
        dx, dy = g[:, 0] - ctx.position_enu[0], g[:, 1] - ctx.position_enu[1]
        rng = np.hypot(dx, dy)
        ok = np.isfinite(rng) & (rng <= self.search_range_m)
        if self.search_ahead_min_m is not None:
            ok &= dx * math.cos(ctx.yaw_rad) + dy * math.sin(ctx.yaw_rad) >= self.search_ahead_min_m
        return [d for d, keep in zip(dets, ok) if keep]

    def window_bounds(self, window: SearchWindow) -> tuple[tuple[int, int], tuple[int, int]]:
        """(minSize, maxSize) for a search window: the expected box's smallest containing window
        scaled by ``size_margin``."""
        w0, h0 = self.window_size_px
        s = max(window.box_px[2] / w0, window.box_px[3] / h0)
        s_lo = max(s * self.size_margin[0], 1.0)
        s_hi = max(s * self.size_margin[1], s_lo)
        return ((int(math.floor(w0 * s_lo)), int(math.floor(h0 * s_lo))),
                (int(math.ceil(w0 * s_hi)), int(math.ceil(h0 * s_hi))))

    def detect(self, image_bgr: np.ndarray, ctx: FrameContext, window: SearchWindow | None = None
               ) -> list[Detection]:
        img = np.asarray(image_bgr)
        if img.dtype != np.uint8 or img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
            raise ValueError(f"image_bgr must be (H, W[, 3|4]) uint8, got shape {img.shape} dtype {img.dtype}")
        grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3
                                                       else cv2.COLOR_BGRA2GRAY)
        if self.equalize:
            grey = cv2.equalizeHist(grey)
        ox = oy = 0
        if window is not None:
            min_size, max_size = self.window_bounds(window)
            x0, y0, ww, wh = window.roi_px
            if ww < min_size[0] or wh < min_size[1]:
                return []
            grey = grey[y0:y0 + wh, x0:x0 + ww]  # equalised over the whole frame, as in training
            ox, oy = x0, y0
        elif self.search_range_m is None:
            bounds = self.size_bounds(ctx)
            if bounds is None:
                return []
            min_size, max_size = bounds
        else:
            region = self.scan_region(ctx)
            if region is None:
                return []
            (x0, y0, ww, wh), (min_size, max_size) = region
            grey = grey[y0:y0 + wh, x0:x0 + ww]  # equalised over the whole frame, as in training
            ox, oy = x0, y0
        clf = self._clf if window is not None else self._search_clf
        rects, counts = clf.detectMultiScale2(grey, scaleFactor=self.scale_factor if window is not None
                                              else self.search_scale_factor,
                                              minNeighbors=self.min_neighbors if window is not None
                                              else self.search_min_neighbors,
                                              minSize=min_size, maxSize=max_size)
        out = [Detection((float(x + ox), float(y + oy), float(w), float(h)), float(n))
               for (x, y, w, h), n in zip(np.asarray(rects).reshape(-1, 4), np.asarray(counts).reshape(-1))]
        if window is None and out and self.search_range_m is not None:
            out = self._within_range(out, ctx)
        out.sort(key=lambda d: (-d.score, d.box_px))  # deterministic order, best first
        return out


class ViewSwitchingDetector(Detector):
    """Two detectors, one per view: ``nadir`` below ``pitch_threshold_rad`` of gimbal pitch (the
    search camera: the figure seen from above, in any image orientation), ``oblique`` from it on
    (the tracking camera: the figure upright in the image, where a tall 1:2 window fits it).
    ``nadir`` None: nothing is detected in nadir views."""

    def __init__(self, nadir: Detector | None, oblique: Detector, pitch_threshold_rad: float = math.radians(15.0)):
        if not 0.0 < pitch_threshold_rad < math.pi / 2.0:
            raise ValueError(f"pitch_threshold_rad={pitch_threshold_rad!r} must be in (0, pi/2)")
        self.nadir = nadir
        self.oblique = oblique
        self.pitch_threshold_rad = float(pitch_threshold_rad)

    def for_view(self, ctx: FrameContext) -> Detector:
        return self.oblique if ctx.gimbal_pitch_rad >= self.pitch_threshold_rad else self.nadir

    def detect(self, image_bgr: np.ndarray, ctx: FrameContext, window: SearchWindow | None = None
               ) -> list[Detection]:
        det = self.for_view(ctx)
        return [] if det is None else det.detect(image_bgr, ctx, window)

"""Raster coverage evaluator: which ground cells did the cameras see?

The region is rasterised into square cells (``cell_m`` <= 0.5 m); a cell is
covered when its centre lies inside at least one camera footprint. Footprints
are convex (rectangles or trapezoids, see :mod:`shared.camera`), so each is
rasterised with half-plane tests on the cells of its bounding box (numpy).

:class:`DetectableFootprint` is the part of a footprint where a target would be
detectable: where the image box of an upright target (:func:`shared.camera.cylinder_boxes_px`)
lies wholly inside the image and its longer side is at least ``min_px``. It is not
convex (at nadir it is a ring: straight below, a figure seen from above is a few
pixels across), so it is kept as polygon edges (outer boundaries and holes) and
rasterised with the even-odd rule.
Frames: world ENU [m].
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon

from shared.camera import Camera, CameraGeometryError, cylinder_boxes_px, footprint_corners

log = logging.getLogger(__name__)

MAX_CELL_M = 0.5


@dataclass(frozen=True)
class CoverageResult:
    """``total``: covered fraction of the region's cells [0..1]; ``per_subarea``:
    the same per sub-area, in the order given; ``covered``: boolean map (rows = y,
    columns = x, row 0 at ``origin_xy``'s y); ``inside``: cells inside the region."""

    total: float
    per_subarea: tuple[float, ...]
    covered: np.ndarray
    inside: np.ndarray
    origin_xy: tuple[float, float]
    cell_m: float
    samples: int
    rejected_samples: int


class CoverageGrid:
    """Accumulates camera footprints over a region polygon."""

    def __init__(self, region: Polygon, cell_m: float = MAX_CELL_M,
                 subareas: Sequence[Polygon] = ()) -> None:
        if not 0 < cell_m <= MAX_CELL_M:
            raise ValueError(f"cell_m={cell_m!r} must be in (0, {MAX_CELL_M}] m")
        if region.is_empty or not region.is_valid:
            raise ValueError("region must be a valid, non-empty polygon")
        self.region = region
        self.cell_m = float(cell_m)
        minx, miny, maxx, maxy = region.bounds
        self.x0, self.y0 = minx, miny
        self.nx = max(1, int(math.ceil((maxx - minx) / cell_m)))
        self.ny = max(1, int(math.ceil((maxy - miny) / cell_m)))
        self.xc = minx + (np.arange(self.nx) + 0.5) * cell_m
        self.yc = miny + (np.arange(self.ny) + 0.5) * cell_m
        gx, gy = np.meshgrid(self.xc, self.yc)
        self.inside = shapely.contains_xy(region, gx, gy)
        self.sub_masks = [shapely.contains_xy(s, gx, gy) & self.inside for s in subareas]
        self.covered = np.zeros((self.ny, self.nx), dtype=bool)
        self.samples = 0
        self.rejected = 0

    def _cell_span(self, pts: np.ndarray) -> tuple[int, int, int, int] | None:
        """(i0, i1, j0, j1): the cell columns and rows whose centres the bounding box of the points
        (k, 2) [m] can contain, clipped to the grid; None when it misses the grid."""
        cs = self.cell_m
        j0 = max(int(math.floor((pts[:, 1].min() - self.y0) / cs - 0.5)), 0)
        j1 = min(int(math.ceil((pts[:, 1].max() - self.y0) / cs - 0.5)), self.ny - 1)
        i0 = max(int(math.floor((pts[:, 0].min() - self.x0) / cs - 0.5)), 0)
        i1 = min(int(math.ceil((pts[:, 0].max() - self.x0) / cs - 0.5)), self.nx - 1)
        return None if i0 > i1 or j0 > j1 else (i0, i1, j0, j1)

    def add_polygon(self, corners: np.ndarray) -> None:
        """Mark cells whose centre is inside the convex polygon ``corners`` (k, 2), either orientation.

        Scanline form: for each cell row of the bounding box, the polygon's x-span at the row's
        centre line (from the edges that cross it), then one comparison against the cell
        columns; about 4x cheaper than one half-plane test per edge.
        """
        c = np.asarray(corners, dtype=float)
        span = self._cell_span(c)
        if span is None:
            return
        i0, i1, j0, j1 = span
        ys = self.yc[j0:j1 + 1][:, None]
        a = c
        b = np.roll(c, -1, axis=0)
        dy = b[:, 1] - a[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ys - a[:, 1]) / dy  # (rows, edges); edges along a row (dy = 0) give inf/nan
        ok = (t >= 0.0) & (t <= 1.0)
        x = a[:, 0] + t * (b[:, 0] - a[:, 0])
        lo = np.where(ok, x, np.inf).min(axis=1)
        hi = np.where(ok, x, -np.inf).max(axis=1)
        xs = self.xc[i0:i1 + 1][None, :]
        mask = (xs >= lo[:, None]) & (xs <= hi[:, None])
        self.covered[j0:j1 + 1, i0:i1 + 1] |= mask

    def add_edges(self, edges: np.ndarray) -> None:
        """Mark cells whose centre is inside the region bounded by ``edges`` (e, 2, 2) [m] (every
        boundary of a polygon with holes, or of several polygons), by the even-odd rule."""
        e = np.asarray(edges, dtype=float)
        if not len(e):
            return
        span = self._cell_span(e.reshape(-1, 2))
        if span is None:
            return
        i0, i1, j0, j1 = span
        ys = self.yc[j0:j1 + 1][:, None]
        a, b = e[:, 0], e[:, 1]
        crosses = (a[:, 1] <= ys) != (b[:, 1] <= ys)  # half-open: a vertex on the row counts once
        with np.errstate(divide="ignore", invalid="ignore"):
            x = a[:, 0] + (ys - a[:, 1]) / (b[:, 1] - a[:, 1]) * (b[:, 0] - a[:, 0])
        xs = np.sort(np.where(crosses, x, np.inf), axis=1)
        n = int(crosses.sum(axis=1).max()) // 2
        cols = self.xc[i0:i1 + 1][None, :]
        mask = np.zeros((j1 - j0 + 1, i1 - i0 + 1), dtype=bool)
        for k in range(n):
            lo, hi = xs[:, 2 * k][:, None], xs[:, 2 * k + 1][:, None]
            mask |= (cols >= lo) & (cols <= hi)
        self.covered[j0:j1 + 1, i0:i1 + 1] |= mask

    def add_sample(self, position_enu, yaw_rad: float, gimbal_pitch_from_nadir_rad: float,
                   camera: Camera) -> bool:
        """Add one camera frame; returns False (and counts it) when the camera
        cannot see the ground (e.g. UAV on the ground)."""
        self.samples += 1
        try:
            corners = footprint_corners(position_enu, yaw_rad, gimbal_pitch_from_nadir_rad, camera)
        except CameraGeometryError as exc:
            if self.rejected == 0:
                log.warning("coverage sample without footprint (logged once): %s", exc)
            self.rejected += 1
            return False
        self.add_polygon(corners)
        return True

    def add_samples(self, samples: Iterable[tuple[Sequence[float], float, float]], camera: Camera) -> None:
        for pos, yaw, pitch in samples:
            self.add_sample(pos, yaw, pitch, camera)

    def result(self) -> CoverageResult:
        n_in = int(self.inside.sum())
        cov = self.covered & self.inside
        total = float(cov.sum()) / n_in if n_in else 0.0
        per = tuple(float((self.covered & m).sum()) / max(1, int(m.sum())) for m in self.sub_masks)
        return CoverageResult(total=total, per_subarea=per, covered=cov, inside=self.inside.copy(),
                              origin_xy=(self.x0, self.y0), cell_m=self.cell_m,
                              samples=self.samples, rejected_samples=self.rejected)


def evaluate_coverage(region: Polygon, samples: Iterable[tuple[Sequence[float], float, float]],
                      camera: Camera, cell_m: float = MAX_CELL_M,
                      subareas: Sequence[Polygon] = ()) -> CoverageResult:
    """Covered fraction of ``region`` (total and per sub-area) seen by the camera
    frames ``samples`` = (position_enu [m], yaw_rad, gimbal_pitch_from_nadir_rad)."""
    grid = CoverageGrid(region, cell_m, subareas)
    grid.add_samples(samples, camera)
    return grid.result()


def sample_path(waypoints_xy: Sequence[tuple[float, float]], altitude_m: float, speed_m_s: float,
                fps: float, gimbal_pitch_from_nadir_rad: float = 0.0):
    """Camera frames along a waypoint polyline flown at constant speed: one
    sample every speed/fps metres, yaw along the current segment. Yields
    ((x, y, z), yaw_rad, pitch)."""
    pts = np.asarray(waypoints_xy, dtype=float)
    step = speed_m_s / fps
    carry = 0.0
    for a, b in zip(pts[:-1], pts[1:]):
        d = b - a
        seg = float(np.hypot(*d))
        if seg < 1e-12:
            continue
        yaw = math.atan2(d[1], d[0])
        s = carry
        while s < seg:
            p = a + d * (s / seg)
            yield (float(p[0]), float(p[1]), altitude_m), yaw, gimbal_pitch_from_nadir_rad
            s += step
        carry = s - seg
    if len(pts) >= 2:
        d = pts[-1] - pts[-2]
        yield (float(pts[-1, 0]), float(pts[-1, 1]), altitude_m), math.atan2(d[1], d[0]), gimbal_pitch_from_nadir_rad


class DetectableFootprint:
    """Where, around a camera, a target standing on the ground would be detectable.

    A ground point counts when the image box of an upright cylinder ``height_m`` tall and
    ``width_m`` across standing there lies wholly inside the image and its longer side is at
    least ``min_px`` [px] (a cascade's smallest reliable size: ``search.detect_min_px``, 30 by
    default; docs/detection.md). The region is computed on a ``step_m`` grid in the camera's
    heading frame (x forward, y left; origin under the camera) once per altitude (rounded to
    ``ALT_STEP_M``) and gimbal pitch (rounded to ``PITCH_STEP_DEG``: the tracking guidance moves
    the gimbal continuously), traced into polygon edges with OpenCV, then moved to each frame's
    pose.
    """

    ALT_STEP_M = 1.0
    PITCH_STEP_DEG = 2.0
    MIN_ALT_M = 1.0

    def __init__(self, camera: Camera, min_px: float, height_m: float = 1.75, width_m: float = 0.5,
                 step_m: float = 0.5) -> None:
        if not min_px > 0:
            raise ValueError(f"min_px={min_px!r} must be positive [px]")
        self.camera, self.min_px = camera, float(min_px)
        self.height_m, self.width_m, self.step_m = float(height_m), float(width_m), float(step_m)
        self._cache: dict[tuple[int, int], tuple[np.ndarray, float]] = {}

    def local(self, altitude_m: float, pitch_rad: float) -> tuple[np.ndarray, float]:
        """(edges (e, 2, 2) [m] in the heading frame, area [m^2]) at this altitude and pitch."""
        key = (int(round(altitude_m / self.ALT_STEP_M)), int(round(math.degrees(pitch_rad) / self.PITCH_STEP_DEG)))
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = self._trace(key[0] * self.ALT_STEP_M, math.radians(key[1] * self.PITCH_STEP_DEG))
        return hit

    def _trace(self, alt: float, pitch: float) -> tuple[np.ndarray, float]:
        import cv2

        if alt < self.MIN_ALT_M:
            return np.zeros((0, 2, 2)), 0.0
        try:
            corners = footprint_corners((0.0, 0.0, alt), 0.0, pitch, self.camera)
        except CameraGeometryError:
            return np.zeros((0, 2, 2)), 0.0
        s = self.step_m
        reach = self.max_reach_m()
        lo = np.maximum(corners.min(axis=0) - 2 * s, -reach)
        hi = np.minimum(corners.max(axis=0) + 2 * s, reach)
        if np.any(hi <= lo):
            return np.zeros((0, 2, 2)), 0.0
        xs = np.arange(lo[0], hi[0] + s, s)
        ys = np.arange(lo[1], hi[1] + s, s)
        gx, gy = np.meshgrid(xs, ys)
        g = np.column_stack([gx.ravel(), gy.ravel()])
        # Only ground points inside the footprint, and within reach, can have a box wholly in the
        # image and large enough.
        inside = shapely.contains_xy(Polygon(corners), g[:, 0], g[:, 1]) & (np.hypot(g[:, 0], g[:, 1]) <= reach)
        b = cylinder_boxes_px(g[inside], self.height_m, self.width_m, (0.0, 0.0, alt), 0.0, pitch, self.camera)
        w, h = self.camera.width_px, self.camera.height_px
        ok = np.zeros(len(g), dtype=bool)
        with np.errstate(invalid="ignore"):
            ok[inside] = ((b[:, 0] >= 0) & (b[:, 1] >= 0) & (b[:, 0] + b[:, 2] <= w) & (b[:, 1] + b[:, 3] <= h)
                          & (np.maximum(b[:, 2], b[:, 3]) >= self.min_px))
        mask = ok.reshape(gx.shape)
        area = float(mask.sum()) * s * s
        if not mask.any():
            return np.zeros((0, 2, 2)), 0.0
        # Trace the boundaries (outer and holes) of the cell mask upsampled 2x: the contour
        # of the upsampled mask runs along the original cells' outer edges.
        m2 = np.kron(mask.astype(np.uint8), np.ones((2, 2), np.uint8))
        m2 = np.pad(m2, 1)
        contours, _ = cv2.findContours(m2, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        edges = []
        for c in contours:
            c = cv2.approxPolyDP(c, 1.0, True)[:, 0, :].astype(float)  # within half a cell
            if len(c) < 3:
                continue
            # upsampled pixel (u, v) -> metres: original cell (u - 1) / 2, centred, corner at -s/2
            pts = np.column_stack([xs[0] + ((c[:, 0] - 1) / 2.0) * s, ys[0] + ((c[:, 1] - 1) / 2.0) * s])
            pts -= s / 4.0
            edges.append(np.stack([pts, np.roll(pts, -1, axis=0)], axis=1))
        return (np.concatenate(edges) if edges else np.zeros((0, 2, 2))), area

    def max_reach_m(self) -> float:
        """Horizontal distance [m] beyond which no target's box can reach ``min_px``.

        For u = f x / z the gradient of a pixel coordinate has norm f sqrt(1 + (x/z)^2) / z, and
        |x/z| <= tan(hfov/2) for a point in the image: a target of extent D (the cylinder's
        diagonal) at depth >= z spans at most f D / (z cos(hfov/2)) pixels (likewise vertically).
        So its depth is at most z_max = max(fx / cos(hfov/2), fy / cos(vfov/2)) D / min_px, its
        distance at most z_max / cos(half the diagonal field of view), and its ground point one
        D further."""
        cam = self.camera
        th, tv = math.tan(cam.hfov_rad / 2.0), math.tan(cam.vfov_rad / 2.0)
        fx, fy = cam.width_px / 2.0 / th, cam.height_px / 2.0 / tv
        d = math.hypot(self.height_m, self.width_m)
        z_max = max(fx * math.sqrt(1.0 + th * th), fy * math.sqrt(1.0 + tv * tv)) * d / self.min_px
        return z_max * math.sqrt(1.0 + th * th + tv * tv) + d

    def edges_world(self, position_enu, yaw_rad: float, pitch_rad: float) -> np.ndarray:
        """The detectable region's edges (e, 2, 2) [m, world ENU] for one camera pose."""
        e, _ = self.local(float(position_enu[2]), pitch_rad)
        if not len(e):
            return e
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        rot = np.array([[c, s], [-s, c]])  # row vectors: p @ rot = R(yaw) p
        return e @ rot + np.asarray(position_enu[:2], dtype=float)

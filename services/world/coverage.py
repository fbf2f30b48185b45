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

Two ways to rasterise, one cell rule: :meth:`CoverageGrid.add_polygon`,
:meth:`CoverageGrid.add_edges` and :meth:`CoverageGrid.add_sample` take one frame at a time
(the reference); :meth:`CoverageGrid.add_frames` and :meth:`CoverageGrid.add_region_edges` take
thousands of frames in one call (numpy over every edge's crossings with the cell rows, a winding
number per cell summed over frames: a cell is covered where the sum is positive). The two agree
cell for cell except where a cell centre lies on an edge to within rounding (a few 1e-12 m).
Frames: world ENU [m].
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon

from shared.camera import (Camera, CameraGeometryError, cylinder_boxes_px, footprint_corners,
                           footprint_corners_many)

log = logging.getLogger("mtst.world.coverage")

MAX_CELL_M = 0.5


# Edges reaching farther than this outside the grid [cells] take the clipped path,
# _crossing_counts_clipped (a nearly horizontal camera's footprint reaches kilometres).
_WINDOW_MARGIN_CELLS = 512


def _stepping_order(n: np.ndarray) -> np.ndarray:
    """Indices that sort ``n`` (row counts, >= 1) longest first; a radix sort when they fit 16 bits."""
    top = int(n.max())
    if top < 32768:
        return np.argsort((top - n).astype(np.int16), kind="stable")
    return np.argsort(-n, kind="stable")


def _crossing_counts(x: np.ndarray, step: np.ndarray, n: np.ndarray, size: int) -> np.ndarray:
    """Count, into ``size`` bins, ceil(x[e] + k step[e]) for every edge e and k < n[e].

    The caller folds each crossing's window cell into x: x[e] is edge e's crossing column at its
    first row plus that row's and its sign's offset in the flat window, step[e] its slope plus the
    window width, so ceil gives the flat index directly. The edges are stepped one row at a time,
    longest first: step k works on the edges longer than k, a prefix, so it is two numpy calls on a
    contiguous slice whatever the number of edges."""
    order = _stepping_order(n)
    n = n[order]
    x = x[order]
    s = step[order]
    longer = np.searchsorted(-n, -np.arange(1, int(n[0]) + 1), side="right")  # edges with n > k
    out = np.empty(int(n.sum()))
    pos = 0
    for m in longer.tolist():
        np.ceil(x[:m], out=out[pos:pos + m])
        x[:m] += s[:m]
        pos += m
    return np.bincount(out.astype(np.int64), minlength=size)


def _crossing_counts_clipped(u: np.ndarray, slope: np.ndarray, n: np.ndarray, off: np.ndarray, wc: int,
                             c_lo: int, c_hi: int, size: int) -> np.ndarray:
    """:func:`_crossing_counts` for edges reaching far outside the window: each crossing's column
    ceil(u[e] + k slope[e]) is clipped to [c_lo, c_hi] before its row's offset is added."""
    order = _stepping_order(n)
    n = n[order]
    x = u[order]
    s = slope[order]
    base = off[order]
    longer = np.searchsorted(-n, -np.arange(1, int(n[0]) + 1), side="right")
    out = np.empty(int(n.sum()))
    col = np.empty(len(n))
    pos = 0
    for m in longer.tolist():
        cv = col[:m]
        np.ceil(x[:m], out=cv)
        np.maximum(cv, c_lo, out=cv)
        np.minimum(cv, c_hi, out=cv)
        np.add(cv, base[:m], out=out[pos:pos + m])
        x[:m] += s[:m]
        base[:m] += wc
        pos += m
    return np.bincount(out.astype(np.int64), minlength=size)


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
        self.sub_masks = [self._mask(s) & self.inside for s in subareas]
        self.covered = np.zeros((self.ny, self.nx), dtype=bool)
        self.samples = 0
        self.rejected = 0

    def _mask(self, poly: Polygon) -> np.ndarray:
        """Cells whose centre ``poly`` contains (tested within its bounding box only)."""
        out = np.zeros((self.ny, self.nx), dtype=bool)
        span = self._cell_span(np.asarray(poly.bounds, dtype=float).reshape(2, 2))
        if span is not None:
            i0, i1, j0, j1 = span
            gx, gy = np.meshgrid(self.xc[i0:i1 + 1], self.yc[j0:j1 + 1])
            out[j0:j1 + 1, i0:i1 + 1] = shapely.contains_xy(poly, gx, gy)
        return out

    def empty_like(self) -> "CoverageGrid":
        """A grid over the same region and sub-areas (sharing their cell masks), nothing covered."""
        other = copy.copy(self)
        other.covered = np.zeros_like(self.covered)
        other.samples = other.rejected = 0
        return other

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

    # ----- many frames per call -----
    def add_frames(self, position_enu, yaw_rad, gimbal_pitch_from_nadir_rad, camera: Camera) -> np.ndarray:
        """:meth:`add_sample` for n frames at once: ``position_enu`` (n, 3) [m], ``yaw_rad`` and
        ``gimbal_pitch_from_nadir_rad`` (n,) [rad]. Returns ok (n,) bool, False for the frames
        that cannot see the ground (counted in ``rejected``, as add_sample does)."""
        corners, ok = footprint_corners_many(position_enu, yaw_rad, gimbal_pitch_from_nadir_rad, camera)
        self.samples += len(ok)
        bad = int((~ok).sum())
        if bad:
            if self.rejected == 0:
                i = int(np.flatnonzero(~ok)[0])
                p = np.asarray(position_enu, dtype=float).reshape(-1, 3)[i]
                log.warning("coverage sample without footprint (logged once): camera at z=%.3f m, "
                            "gimbal pitch %.3f rad: no corner-ray ground hit", p[2],
                            float(np.asarray(gimbal_pitch_from_nadir_rad).reshape(-1)[i]))
            self.rejected += bad
        c = corners[ok]
        if len(c):
            # Footprints are counter-clockwise (shared.camera); orient any that are not, so that
            # each one's interior lies to the left of its edges.
            x, y = c[:, :, 0], c[:, :, 1]
            area2 = (x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1)
            c[area2 < 0] = c[area2 < 0, ::-1]
            inv = 1.0 / self.cell_m
            u = (c[:, :, 0] - self.x0) * inv - 0.5
            v = (c[:, :, 1] - self.y0) * inv - 0.5
            self.add_cell_edges(u.ravel(), v.ravel(), np.roll(u, -1, axis=1).ravel(), np.roll(v, -1, axis=1).ravel())
        return ok

    def add_region_edges(self, a: np.ndarray, b: np.ndarray) -> None:
        """Mark the cells whose centre is inside any of the regions bounded by the directed edges
        ``a[i] -> b[i]`` ((m, 2) each [m]). Each region lies to the left of its edges (outer
        boundaries counter-clockwise, holes clockwise: winding number 1 inside, 0 outside); the
        edges of any number of regions (frames) may come in one call, overlapping or not.

        The cell rule is that of :meth:`add_polygon` and :meth:`add_edges`: a cell row counts an
        edge when ``min(ya, yb) <= y < max(ya, yb)`` at the row's centre line, a cell is inside
        when its centre lies between crossings, edges included. Per edge and row crossed, the
        cell where the edge's winding contribution starts (+1 for an edge going down, -1 going
        up) is counted into a window array spanning the edges' bounding box; the running sum
        along each row is the number of regions holding the cell's centre.
        """
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        if not len(a):
            return
        inv = 1.0 / self.cell_m
        self.add_cell_edges((a[:, 0] - self.x0) * inv - 0.5, (a[:, 1] - self.y0) * inv - 0.5,
                            (b[:, 0] - self.x0) * inv - 0.5, (b[:, 1] - self.y0) * inv - 0.5)

    def add_cell_edges(self, ua: np.ndarray, va: np.ndarray, ub: np.ndarray, vb: np.ndarray) -> None:
        """:meth:`add_region_edges` with the edges in cell units: (u, v) = ((x - x0) / cell_m - 0.5,
        (y - y0) / cell_m - 0.5), so that cell (row j, column i) has its centre at (i, j)."""
        r0 = np.ceil(np.minimum(va, vb))
        r1 = np.ceil(np.maximum(va, vb))
        np.clip(r0, 0, self.ny, out=r0)
        np.clip(r1, 0, self.ny, out=r1)
        keep = np.flatnonzero(r1 > r0)  # the edges that cross a row centre line inside the grid
        if not len(keep):
            return
        ua, va, ub, vb, r0, r1 = ua[keep], va[keep], ub[keep], vb[keep], r0[keep], r1[keep]
        slope = (ub - ua) / (vb - va)  # columns per row; vb != va where a row is crossed
        u = ua + (r0 - va) * slope  # the crossing at row r0
        row0, row1 = int(r0.min()), int(r1.max())
        lo = min(float(ua.min()), float(ub.min()))
        hi = max(float(ua.max()), float(ub.max()))
        clipped = lo < -_WINDOW_MARGIN_CELLS or hi > self.nx + _WINDOW_MARGIN_CELLS
        if clipped:  # far outside the grid: columns clipped to the grid one crossing at a time
            c_lo = int(np.clip(math.floor(lo) - 2, 0, self.nx))
            c_hi = int(np.clip(math.ceil(hi) + 2, 0, self.nx))
        else:  # the window spans the edges (2 columns of margin for rounding): nothing to clip
            c_lo, c_hi = int(math.floor(lo)) - 2, int(math.ceil(hi)) + 2
        wc = c_hi - c_lo + 1
        size = (row1 - row0) * wc
        n = (r1 - r0).astype(np.int64)
        # An edge going down enters the region to its left (+1 from its crossing rightwards), one
        # going up leaves it (-1): counted in the window's second half.
        off = (r0 - row0) * wc - c_lo + np.where(vb < va, 0, size)
        if clipped:
            counts = _crossing_counts_clipped(u, slope, n, off, wc, c_lo, c_hi, 2 * size)
        else:
            counts = _crossing_counts(u + off, slope + wc, n, 2 * size)
        delta = counts[:size] - counts[size:]
        inside = np.cumsum(delta.reshape(row1 - row0, wc), axis=1) > 0
        g0, g1 = max(c_lo, 0), min(c_hi, self.nx - 1)  # grid columns in the window
        if g1 >= g0:
            self.covered[row0:row1, g0:g1 + 1] |= inside[:, g0 - c_lo:g1 - c_lo + 1]

    def distance_to_segments(self, a: np.ndarray, b: np.ndarray, max_m: float) -> np.ndarray:
        """Horizontal distance [m] from every cell centre to the nearest of the segments a[k]-b[k]
        ((k, 2) each, world ENU [m]), float32 (ny, nx); ``inf`` where none is within ``max_m``.
        Each segment touches only the cells of its bounding box grown by ``max_m``."""
        out = np.full((self.ny, self.nx), np.inf, dtype=np.float32)
        a, b = np.asarray(a, dtype=float).reshape(-1, 2), np.asarray(b, dtype=float).reshape(-1, 2)
        for pa, pb in zip(a, b):
            span = self._cell_span(np.array([np.minimum(pa, pb) - max_m, np.maximum(pa, pb) + max_m]))
            if span is None:
                continue
            i0, i1, j0, j1 = span
            dx, dy = pb - pa
            L2 = dx * dx + dy * dy
            px = (self.xc[i0:i1 + 1] - pa[0])[None, :]
            py = (self.yc[j0:j1 + 1] - pa[1])[:, None]
            s = np.clip((px * dx + py * dy) / L2, 0.0, 1.0) if L2 > 0 else np.zeros((len(py), px.shape[1]))
            d = np.hypot(px - s * dx, py - s * dy).astype(np.float32)
            d[d > max_m] = np.inf
            win = out[j0:j1 + 1, i0:i1 + 1]
            np.minimum(win, d, out=win)
        return out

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
        self._contour_lengths: dict[tuple[int, int], tuple[int, ...]] = {}
        self._vertex_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}

    def local(self, altitude_m: float, pitch_rad: float) -> tuple[np.ndarray, float]:
        """(edges (e, 2, 2) [m] in the heading frame, area [m^2]) at this altitude and pitch."""
        key = (int(round(altitude_m / self.ALT_STEP_M)), int(round(math.degrees(pitch_rad) / self.PITCH_STEP_DEG)))
        hit = self._cache.get(key)
        if hit is None:
            edges, area, lengths = self._trace(key[0] * self.ALT_STEP_M, math.radians(key[1] * self.PITCH_STEP_DEG))
            hit = self._cache[key] = (edges, area)
            self._contour_lengths[key] = lengths
        return hit

    def _trace(self, alt: float, pitch: float) -> tuple[np.ndarray, float, tuple[int, ...]]:
        """(edges, area, the number of edges of each contour, in the order of ``edges``)."""
        import cv2

        if alt < self.MIN_ALT_M:
            return np.zeros((0, 2, 2)), 0.0, ()
        try:
            corners = footprint_corners((0.0, 0.0, alt), 0.0, pitch, self.camera)
        except CameraGeometryError:
            return np.zeros((0, 2, 2)), 0.0, ()
        s = self.step_m
        reach = self.max_reach_m()
        lo = np.maximum(corners.min(axis=0) - 2 * s, -reach)
        hi = np.minimum(corners.max(axis=0) + 2 * s, reach)
        if np.any(hi <= lo):
            return np.zeros((0, 2, 2)), 0.0, ()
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
            return np.zeros((0, 2, 2)), 0.0, ()
        # Trace the boundaries (outer and holes) of the cell mask upsampled 2x: the contour
        # of the upsampled mask runs along the original cells' outer edges.
        m2 = np.kron(mask.astype(np.uint8), np.ones((2, 2), np.uint8))
        m2 = np.pad(m2, 1)
        contours, hierarchy = cv2.findContours(m2, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        edges = []
        for c, h in zip(contours, hierarchy[0] if hierarchy is not None else ()):
            c = cv2.approxPolyDP(c, 1.0, True)[:, 0, :].astype(float)  # within half a cell
            if len(c) < 3:
                continue
            # upsampled pixel (u, v) -> metres: original cell (u - 1) / 2, centred, corner at -s/2
            pts = np.column_stack([xs[0] + ((c[:, 0] - 1) / 2.0) * s, ys[0] + ((c[:, 1] - 1) / 2.0) * s])
            pts -= s / 4.0
            # Outer boundaries counter-clockwise, holes (a parent in the two-level hierarchy)
            # clockwise: the winding number is 1 inside, as CoverageGrid.add_region_edges needs.
            area2 = float((pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]).sum())
            if (area2 < 0) == (h[3] < 0):
                pts = pts[::-1]
            edges.append(np.stack([pts, np.roll(pts, -1, axis=0)], axis=1))
        return (np.concatenate(edges) if edges else np.zeros((0, 2, 2))), area, tuple(len(e) for e in edges)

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

    def add_frames_to(self, grid: CoverageGrid, position_enu, yaw_rad, pitch_rad) -> None:
        """Mark in ``grid`` the detectable regions of n camera poses (``position_enu`` (n, 3) [m],
        ``yaw_rad`` and ``pitch_rad`` (n,) [rad]): what ``grid.add_edges(self.edges_world(...))``
        does frame by frame, in one :meth:`CoverageGrid.add_cell_edges` call per altitude and pitch
        step present."""
        p = np.asarray(position_enu, dtype=float).reshape(-1, 3)
        yaw = np.asarray(yaw_rad, dtype=float).reshape(-1)
        pitch = np.asarray(pitch_rad, dtype=float).reshape(-1)
        if not len(p):
            return
        ka = np.round(p[:, 2] / self.ALT_STEP_M).astype(np.int64)
        kp = np.round(np.degrees(pitch) / self.PITCH_STEP_DEG).astype(np.int64)
        uniq, inv = np.unique(np.stack([ka, kp], axis=1), axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        scale = 1.0 / grid.cell_m
        for g, (a, q) in enumerate(uniq.tolist()):
            verts = self._vertices(a, q)
            if verts is None:
                continue
            lx, ly, nxt = verts
            idx = np.flatnonzero(inv == g) if len(uniq) > 1 else slice(None)
            c = np.cos(yaw[idx])[:, None] * scale
            s = np.sin(yaw[idx])[:, None] * scale
            pu = ((p[idx, 0] - grid.x0) * scale - 0.5)[:, None]
            pv = ((p[idx, 1] - grid.y0) * scale - 0.5)[:, None]
            u = lx * c - ly * s + pu  # (frames, vertices), cell units
            v = lx * s + ly * c + pv
            grid.add_cell_edges(u.ravel(), v.ravel(), u[:, nxt].ravel(), v[:, nxt].ravel())

    def _vertices(self, alt_key: int, pitch_key: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The local edges of a key as vertices (x, y) [m] and, per edge, the index of its end vertex."""
        key = (alt_key, pitch_key)
        hit = self._vertex_cache.get(key, False)
        if hit is False:
            e, _ = self.local(alt_key * self.ALT_STEP_M, math.radians(pitch_key * self.PITCH_STEP_DEG))
            if not len(e):
                hit = None
            else:
                # Edges run contour by contour, each edge's end the next one's start, the last
                # edge of a contour back to its first.
                lengths = np.asarray(self._contour_lengths[key])
                last = np.cumsum(lengths) - 1
                nxt = np.arange(1, len(e) + 1)
                nxt[last] = last - lengths + 1
                hit = (e[:, 0, 0].copy(), e[:, 0, 1].copy(), nxt)
            self._vertex_cache[key] = hit
        return hit

    def edges_world(self, position_enu, yaw_rad: float, pitch_rad: float) -> np.ndarray:
        """The detectable region's edges (e, 2, 2) [m, world ENU] for one camera pose."""
        e, _ = self.local(float(position_enu[2]), pitch_rad)
        if not len(e):
            return e
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        rot = np.array([[c, s], [-s, c]])  # row vectors: p @ rot = R(yaw) p
        return e @ rot + np.asarray(position_enu[:2], dtype=float)

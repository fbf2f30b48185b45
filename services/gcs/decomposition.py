"""Split a region into n balanced sub-areas and assign them to UAVs (pure core).

Decomposition is recursive strip splitting: a polygon meant for n UAVs is cut
into k = 3 (when n is odd and a multiple of 3) or 2 parts by parallel straight
cuts placed so that each part gets area in proportion to the UAVs it will hold
(n//2 and n - n//2 for k = 2). The cut direction is chosen among several
angles, keeping only cuts that leave each part connected and preferring
compact parts. Holes in the region are keep-out zones: they are excluded from
the areas being balanced. Area is the balance criterion: for lawnmower
coverage, flight time is nearly proportional to it.

Cut offsets and part perimeters are computed in closed form from the
polygon's edges for all candidate angles at once (:class:`_CutFrames`: the
area left of a line u = c is piecewise quadratic in c, with breaks at the
vertices); shapely clips only the angles that would improve on the best so far,
to check that the parts are connected. ``cut_method="bisect"`` keeps the
earlier shapely bisection of every cut at every angle, as a reference.

Assignment matches sub-areas to UAV start positions minimising the total
transit distance (start -> nearest point of the sub-area), solved exactly by a
shortest-augmenting-path linear assignment (:func:`_lsap`, numpy only).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import Polygon, box
from shapely.geometry.polygon import orient

from shared.camera import Camera, footprint_extent
from services.gcs.planning import CoveragePlanner, Plan, Planner, PlanningError, validate_area

log = logging.getLogger("mtst.gcs.decomposition")

MAX_UAVS = 200  # as uavs.count allows (100 sub-areas plan in about 0.2 s, 200 in 0.5 s)
CUT_METHODS = ("analytic", "bisect")
_BISECT_TOL_M = 1e-9  # reference bisection: stop when the bracket is this narrow [m]
_ANGLES = tuple(math.radians(a) for a in range(0, 180, 15))


def _compactness(p: Polygon) -> float:
    """Perimeter / (4 sqrt(area)): 1 for a square, larger for thin or ragged shapes."""
    return p.length / (4.0 * math.sqrt(p.area)) if p.area > 0 else math.inf


def _edges(poly: Polygon) -> np.ndarray:
    """(E, 4) ring edges (x0, y0, x1, y1) [m], exterior counter-clockwise and holes clockwise."""
    p = orient(poly, 1.0)
    segs = []
    for ring in (p.exterior, *p.interiors):
        c = np.asarray(ring.coords, dtype=float)
        segs.append(np.hstack([c[:-1], c[1:]]))
    return np.vstack(segs)


class _CutFrames:
    """A polygon's edges in the cut frames of several angles (u along the
    angle, v across; about ``origin_xy``), with closed-form cut geometry for
    all angles at once: area left of u = c, cross-section lengths and the
    perimeters of the strip parts, from the edges without clipping.

    By Green's theorem area = -sum over edges of the integral of v du (exterior
    counter-clockwise, holes clockwise); a cut line u = c has du = 0 and adds
    nothing, so clipping each edge's u range to u < c gives the clipped area
    exactly. It is piecewise quadratic in c with breaks at the vertices.
    Arrays are (angle, edge) or (angle, cut); lengths [m], areas [m^2].
    """

    def __init__(self, edges: np.ndarray, angles: Sequence[float], origin_xy: tuple[float, float]) -> None:
        ang = np.asarray(angles, dtype=float)[:, None]
        ca, sa = np.cos(ang), np.sin(ang)
        x0, y0 = edges[:, 0] - origin_xy[0], edges[:, 1] - origin_xy[1]
        x1, y1 = edges[:, 2] - origin_xy[0], edges[:, 3] - origin_xy[1]
        u0, v0 = ca * x0 + sa * y0, -sa * x0 + ca * y0   # world -> cut frame (rotation by -angle)
        u1, v1 = ca * x1 + sa * y1, -sa * x1 + ca * y1
        du = u1 - u0
        sloped = np.abs(du) > 1e-12
        self.lo, self.hi = np.minimum(u0, u1), np.maximum(u0, u1)
        self.v_lo = np.where(du > 0, v0, v1)
        self.slope = np.where(sloped, (v1 - v0) / np.where(sloped, du, 1.0), 0.0)
        self.sign = np.where(sloped, np.sign(du), 0.0)
        self.stretch = np.where(sloped, np.hypot(1.0, self.slope), 0.0)  # edge length per unit u
        self.vert_len = np.where(sloped, 0.0, np.abs(v1 - v0))
        self.u0 = u0
        self.breaks = np.sort(u0, axis=1)                  # every vertex starts one edge
        self.pad = 1.0 + float(np.abs(u0).max() + np.abs(v0).max())

    def area_left(self, c: np.ndarray) -> np.ndarray:
        """(A, M) areas [m^2] of the parts u < c for c (A, M) [m]."""
        lo = self.lo[:, None, :]
        w = np.clip(c[:, :, None], lo, self.hi[:, None, :]) - lo
        return -(self.sign[:, None, :] * w * (self.v_lo[:, None, :] + 0.5 * self.slope[:, None, :] * w)).sum(-1)

    def section(self, c: np.ndarray, right: bool) -> np.ndarray:
        """(A, K) cross-section lengths [m] at u = c (A, K), as the limit from
        the right (u -> c+) or the left (u -> c-)."""
        cc, lo, hi = c[:, :, None], self.lo[:, None, :], self.hi[:, None, :]
        on = ((lo <= cc) & (cc < hi)) if right else ((lo < cc) & (cc <= hi))
        val = self.sign[:, None, :] * (self.v_lo[:, None, :] + self.slope[:, None, :] * (cc - lo))
        return -np.where(on, val, 0.0).sum(-1)

    def solve(self, targets: Sequence[float]) -> np.ndarray:
        """(A, T) smallest u [m] with area_left(u) = target, for targets (T,) [m^2]."""
        xs = self.breaks
        a_bp = self.area_left(xs)
        t = np.asarray(targets, dtype=float)[None, :]
        k = np.clip((a_bp[:, :, None] < t[:, None, :]).sum(axis=1), 1, xs.shape[1] - 1)
        a, b = np.take_along_axis(xs, k - 1, 1), np.take_along_axis(xs, k, 1)
        a0, a1 = np.take_along_axis(a_bp, k - 1, 1), np.take_along_axis(a_bp, k, 1)
        am = self.area_left(0.5 * (a + b))
        # exact quadratic on [a, b] in s = (u - a) / (b - a): a0 + c1 s + c2 s^2
        c2 = 2.0 * (a0 + a1) - 4.0 * am
        c1 = (a1 - a0) - c2
        d = t - a0
        den = c1 + np.sqrt(np.maximum(c1 * c1 + 4.0 * c2 * d, 0.0))
        s = np.where(den > 0, 2.0 * d / np.where(den > 0, den, 1.0), 0.0)
        return a + np.clip(s, 0.0, 1.0) * (b - a)

    def perimeters(self, cuts: np.ndarray) -> np.ndarray:
        """(A, K+1) perimeters [m] of the parts between cuts (A, K) (sorted along
        u): boundary strictly inside each strip plus its cut cross-sections."""
        inf = np.full((cuts.shape[0], 1), math.inf)
        ub = np.hstack([-inf, cuts, inf])
        c_lo, c_hi = ub[:, :-1, None], ub[:, 1:, None]
        clipped = np.clip(self.hi[:, None, :], c_lo, c_hi) - np.clip(self.lo[:, None, :], c_lo, c_hi)
        u0 = self.u0[:, None, :]
        inner = (u0 > c_lo) & (u0 < c_hi)
        out = (clipped * self.stretch[:, None, :]).sum(-1) + np.where(inner, self.vert_len[:, None, :], 0.0).sum(-1)
        out[:, 1:] += self.section(cuts, right=True)
        out[:, :-1] += self.section(cuts, right=False)
        return out


def _bisect_positions(rot: Polygon, targets: Sequence[float]) -> list[float]:
    """Reference: u positions by bisection on shapely clipped areas (tolerance ``_BISECT_TOL_M``)."""
    minx, miny, maxx, maxy = rot.bounds
    pad = 1.0 + (maxx - minx + maxy - miny)
    out = []
    lo0 = minx
    for t in targets:
        lo, hi = lo0, maxx
        for _ in range(200):  # float spacing may exceed the tolerance far from the origin
            if hi - lo <= _BISECT_TOL_M:
                break
            mid = 0.5 * (lo + hi)
            if rot.intersection(box(minx - pad, miny - pad, mid, maxy + pad)).area < t:
                lo = mid
            else:
                hi = mid
        lo0 = 0.5 * (lo + hi)
        out.append(lo0)
    return out


def _strip_parts(poly: Polygon, angle: float, origin_xy: tuple[float, float], cuts: Sequence[float],
                 pad: float) -> list[Polygon] | None:
    """``poly`` cut at u = cuts (cut frame of ``angle`` about ``origin_xy``) into
    strips, in order along u. None when a part is not one polygon."""
    ca, sa = math.cos(angle), math.sin(angle)
    ub = np.array([-pad, *cuts, pad], dtype=float)
    uu = np.column_stack([ub[:-1], ub[1:], ub[1:], ub[:-1]])
    vv = np.broadcast_to(np.array([-pad, -pad, pad, pad]), uu.shape)
    ox, oy = origin_xy
    strips = shapely.polygons(np.stack([ox + ca * uu - sa * vv, oy + sa * uu + ca * vv], axis=-1))
    total = poly.area
    out = []
    for p in shapely.intersection(poly, strips):
        if not isinstance(p, Polygon):
            polys = [g for g in getattr(p, "geoms", []) if isinstance(g, Polygon) and g.area > 1e-6 * total]
            if len(polys) != 1:
                return None
            p = polys[0]
        if p.is_empty or p.area <= 0:
            return None
        out.append(p)
    return out


def _best_cut_analytic(poly: Polygon, angles: Sequence[float],
                       fractions: Sequence[float]) -> list[Polygon] | None:
    """Parts of the most compact connected cut over ``angles``. Cut offsets and
    compactness come in closed form for every angle; shapely clips only the
    angles that would improve on the best so far (to check connectivity)."""
    minx, miny, maxx, maxy = poly.bounds
    origin = (0.5 * (minx + maxx), 0.5 * (miny + maxy))
    total = poly.area
    areas = np.asarray(fractions, dtype=float) * total
    frames = _CutFrames(_edges(poly), angles, origin)
    cuts = frames.solve(np.cumsum(areas[:-1]))
    scores = (frames.perimeters(cuts) / (4.0 * np.sqrt(areas))).max(axis=1)
    best: tuple[float, list[Polygon]] | None = None
    for a, cut, score in zip(angles, cuts, scores):
        if best is not None and not score < best[0] - 1e-3:
            continue
        parts = _strip_parts(poly, a, origin, cut, frames.pad)
        if parts is not None:
            best = (float(score), parts)
    return None if best is None else best[1]


def _best_cut_bisect(poly: Polygon, angles: Sequence[float],
                     fractions: Sequence[float]) -> list[Polygon] | None:
    """Reference for :func:`_best_cut_analytic`: bisection and shapely clipping
    for every angle (the earlier implementation; slow)."""
    minx, miny, maxx, maxy = poly.bounds
    origin = (0.5 * (minx + maxx), 0.5 * (miny + maxy))
    pad = 1.0 + (maxx - minx + maxy - miny)
    targets = list(np.cumsum(fractions[:-1]) * poly.area)
    best: tuple[float, list[Polygon]] | None = None
    for a in angles:
        rot = affinity.rotate(poly, -a, origin=origin, use_radians=True)
        cuts = [c - origin[0] for c in _bisect_positions(rot, targets)]  # rot's x -> u about origin
        parts = _strip_parts(poly, a, origin, cuts, pad)
        if parts is None:
            continue
        score = max(_compactness(p) for p in parts)
        if best is None or score < best[0] - 1e-3:
            best = (score, parts)
    return None if best is None else best[1]


def _split(poly: Polygon, n: int, cut_method: str = "analytic") -> list[Polygon]:
    if n == 1:
        return [poly]
    if n % 2 == 1 and n % 3 == 0:
        counts = [n // 3] * 3
    else:
        counts = [n // 2, n - n // 2]
    fractions = [c / n for c in counts]
    rect = poly.minimum_rotated_rectangle
    rc = np.asarray(rect.exterior.coords)
    e0, e1 = rc[1] - rc[0], rc[2] - rc[1]
    l0, l1 = float(np.hypot(*e0)), float(np.hypot(*e1))
    if abs(l0 - l1) <= 1e-9 * max(l0, l1):  # square: the side nearer the x axis, whatever the vertex order
        long_edge = min((e0, e1), key=lambda e: abs(math.remainder(math.atan2(e[1], e[0]), math.pi)))
    else:
        long_edge = e0 if l0 > l1 else e1
    long_axis = math.atan2(long_edge[1], long_edge[0]) % math.pi
    angles: list[float] = []
    for a in [long_axis, (long_axis + math.pi / 2) % math.pi, *_ANGLES]:
        if all(abs(math.remainder(a - b, math.pi)) > 1e-9 for b in angles):
            angles.append(a)  # a duplicate direction gives the same parts and score
    best_cut = _best_cut_analytic if cut_method == "analytic" else _best_cut_bisect
    parts = best_cut(poly, angles, fractions)
    if parts is None:
        raise PlanningError(f"cannot cut the region into {len(counts)} connected parts")
    out: list[Polygon] = []
    for p, c in zip(parts, counts):
        out += _split(p, c, cut_method)
    return out


def decompose(region: Polygon, n: int, camera: Camera | None = None, altitude_m: float | None = None,
              gimbal_pitch_from_nadir_rad: float = 0.0, cut_method: str = "analytic") -> list[Polygon]:
    """Split ``region`` (holes = keep-out zones) into ``n`` connected sub-areas of
    equal area. With ``camera`` and ``altitude_m`` given, refuses a region smaller
    than one footprint and more UAVs than footprints that fit. ``cut_method``:
    "analytic" (exact, default) or "bisect" (the earlier shapely bisection,
    kept as a reference and benchmark baseline)."""
    validate_area(region)
    if not isinstance(n, int) or not 1 <= n <= MAX_UAVS:
        raise PlanningError(f"number of sub-areas n={n!r} must be an integer in 1..{MAX_UAVS}")
    if cut_method not in CUT_METHODS:
        raise PlanningError(f"cut_method={cut_method!r} must be one of {CUT_METHODS}")
    if camera is not None and altitude_m is not None:
        ext = footprint_extent(camera, altitude_m, gimbal_pitch_from_nadir_rad)
        fp = ext.swath_m * (ext.far_m - ext.near_m)
        if region.area < fp:
            raise PlanningError(
                f"region area {region.area:.1f} m^2 is smaller than one camera footprint "
                f"({fp:.1f} m^2 at altitude_m={altitude_m})")
        usable = int(region.area // fp)
        if n > usable:
            raise PlanningError(
                f"{n} UAVs requested but the region ({region.area:.0f} m^2) holds only {usable} "
                f"camera footprints of {fp:.1f} m^2 at altitude_m={altitude_m}: use at most {usable}")
    return [p.buffer(0) if not p.is_valid else p for p in _split(region, n, cut_method)]


def transit_cost(starts_xy: Sequence[tuple[float, float]], subareas: Sequence[Polygon]) -> np.ndarray:
    """(n_uav, n_area) distance [m] from each start to the nearest point of each sub-area."""
    pts = shapely.points(np.asarray(starts_xy, dtype=float).reshape(-1, 2))
    areas = np.array(list(subareas), dtype=object)
    return np.asarray(shapely.distance(pts[:, None], areas[None, :]), dtype=float)


def assign(starts_xy: Sequence[tuple[float, float]], subareas: Sequence[Polygon]) -> list[int]:
    """Sub-area index for each UAV (one each), minimising the summed transit distance."""
    if len(starts_xy) != len(subareas):
        raise PlanningError(f"{len(starts_xy)} start positions for {len(subareas)} sub-areas")
    return _lsap(transit_cost(starts_xy, subareas))


def _lsap(cost: np.ndarray) -> list[int]:
    """Exact square linear assignment: column for each row minimising the summed
    cost. Shortest augmenting paths with dual potentials (Jonker-Volgenant, in
    the form of Crouse 2016, the algorithm behind scipy's
    ``linear_sum_assignment``); O(n^3), a few ms for n = 50."""
    c = np.asarray(cost, dtype=float)
    n = c.shape[0]
    if c.shape != (n, n) or not np.isfinite(c).all():
        raise PlanningError(f"assignment cost must be a finite square matrix, got shape {c.shape}")
    u, v = np.zeros(n), np.zeros(n)
    col4row = np.full(n, -1)
    row4col = np.full(n, -1)
    for cur in range(n):
        shortest = np.full(n, math.inf)
        path = np.full(n, -1)
        free_col = np.ones(n, dtype=bool)   # columns not yet on the tree
        rows_seen = [cur]
        cols_seen = []
        i, min_val, sink = cur, 0.0, -1
        while sink < 0:
            r = min_val + c[i] - u[i] - v
            better = free_col & (r < shortest)
            shortest[better] = r[better]
            path[better] = i
            cand = np.where(free_col, shortest, math.inf)
            lowest = cand.min()
            ties = np.flatnonzero(cand == lowest)
            unassigned = ties[row4col[ties] < 0]   # prefer ending the path now
            j = int(unassigned[0] if len(unassigned) else ties[0])
            min_val = float(lowest)
            free_col[j] = False
            cols_seen.append(j)
            if row4col[j] < 0:
                sink = j
            else:
                i = int(row4col[j])
                rows_seen.append(i)
        u[cur] += min_val
        for i in rows_seen[1:]:
            u[i] += min_val - shortest[col4row[i]]
        for j in cols_seen:
            v[j] -= min_val - shortest[j]
        j = sink
        while True:
            i = int(path[j])
            row4col[j] = i
            col4row[i], j = j, int(col4row[i])
            if i == cur:
                break
    return [int(j) for j in col4row]


@dataclass(frozen=True)
class UavTask:
    uav_index: int
    subarea: Polygon
    plan: Plan


def plan_mission(region: Polygon, starts_xy: Sequence[tuple[float, float]], camera: Camera,
                 altitude_m: float, speed_m_s: float, planner: Planner | None = None,
                 gimbal_pitch_from_nadir_rad: float = 0.0, cut_method: str = "analytic") -> list[UavTask]:
    """Decompose ``region`` into one sub-area per start position (world ENU x/y
    [m]), assign them and plan each UAV's coverage path (ordered by UAV index).
    ``cut_method``: see :func:`decompose`."""
    planner = planner or CoveragePlanner()
    subs = decompose(region, len(starts_xy), camera, altitude_m, gimbal_pitch_from_nadir_rad, cut_method)
    idx = assign(starts_xy, subs)
    tasks = []
    for i, (s, j) in enumerate(zip(starts_xy, idx)):
        p = planner.plan(subs[j], s, camera, altitude_m, speed_m_s, gimbal_pitch_from_nadir_rad)
        tasks.append(UavTask(uav_index=i, subarea=subs[j], plan=p))
    log.info("planned %d sub-areas: makespan %.1f s", len(tasks), max(t.plan.time_s for t in tasks))
    return tasks

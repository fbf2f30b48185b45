"""Split a region into n balanced sub-areas and assign them to UAVs (pure core).

Decomposition is recursive strip splitting: a polygon meant for n UAVs is cut
into k = 3 (when n is odd and a multiple of 3) or 2 parts by parallel straight
cuts whose offsets are found by bisection so that each part gets area in
proportion to the UAVs it will hold (n//2 and n - n//2 for k = 2). The cut
direction is chosen among several angles, keeping only cuts that leave each
part connected and preferring compact parts. Holes in the region are keep-out
zones: they are excluded from the areas being balanced. Area is the balance
criterion: for lawnmower coverage, flight time is nearly proportional to it.

Assignment matches sub-areas to UAV start positions minimising the total
transit distance (start -> nearest point of the sub-area), with scipy's
``linear_sum_assignment`` when scipy is importable and an exact/2-opt fallback
otherwise.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from shapely import affinity
from shapely.geometry import Point, Polygon, box

from shared.camera import Camera, footprint_extent
from services.gcs.planning import CoveragePlanner, Plan, Planner, PlanningError, validate_area

log = logging.getLogger(__name__)

MAX_UAVS = 50
_BISECT_ITERS = 40
_ANGLES = tuple(math.radians(a) for a in range(0, 180, 15))


def _compactness(p: Polygon) -> float:
    """Perimeter / (4 sqrt(area)): 1 for a square, larger for thin or ragged shapes."""
    return p.length / (4.0 * math.sqrt(p.area)) if p.area > 0 else math.inf


def _cut(rot: Polygon, fractions: Sequence[float]) -> list[Polygon] | None:
    """Cut ``rot`` with lines x = const into parts of the given area fractions.
    Returns None when a part is not one polygon."""
    minx, miny, maxx, maxy = rot.bounds
    pad = 1.0 + (maxx - minx + maxy - miny)
    total = rot.area
    parts = []
    rest = rot
    acc = 0.0
    lo_x = minx
    for f in fractions[:-1]:
        acc += f
        target = acc * total
        lo, hi = lo_x, maxx
        for _ in range(_BISECT_ITERS):
            mid = 0.5 * (lo + hi)
            if rot.intersection(box(minx - pad, miny - pad, mid, maxy + pad)).area < target:
                lo = mid
            else:
                hi = mid
        x = 0.5 * (lo + hi)
        left = rest.intersection(box(minx - pad, miny - pad, x, maxy + pad))
        rest = rest.intersection(box(x, miny - pad, maxx + pad, maxy + pad))
        lo_x = x
        parts.append(left)
    parts.append(rest)
    out = []
    for p in parts:
        if not isinstance(p, Polygon):
            polys = [g for g in getattr(p, "geoms", []) if isinstance(g, Polygon) and g.area > 1e-6 * total]
            if len(polys) != 1:
                return None
            p = polys[0]
        if p.is_empty or p.area <= 0:
            return None
        out.append(p)
    return out


def _split(poly: Polygon, n: int) -> list[Polygon]:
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
    long_edge = e0 if np.hypot(*e0) >= np.hypot(*e1) else e1
    long_axis = math.atan2(long_edge[1], long_edge[0]) % math.pi
    angles = [long_axis, (long_axis + math.pi / 2) % math.pi] + list(_ANGLES)
    origin = poly.centroid
    best: tuple[float, list[Polygon]] | None = None
    for a in angles:
        rot = affinity.rotate(poly, -a, origin=origin, use_radians=True)
        parts = _cut(rot, fractions)
        if parts is None:
            continue
        # score: worst compactness weighted by the parts' future split
        score = max(_compactness(p) for p in parts)
        if best is None or score < best[0] - 1e-3:
            best = (score, [affinity.rotate(p, a, origin=origin, use_radians=True) for p in parts])
    if best is None:
        raise PlanningError(f"cannot cut the region into {len(counts)} connected parts")
    out: list[Polygon] = []
    for p, c in zip(best[1], counts):
        out += _split(p, c)
    return out


def decompose(region: Polygon, n: int, camera: Camera | None = None, altitude_m: float | None = None,
              gimbal_pitch_from_nadir_rad: float = 0.0) -> list[Polygon]:
    """Split ``region`` (holes = keep-out zones) into ``n`` connected sub-areas of
    equal area. With ``camera`` and ``altitude_m`` given, refuses a region smaller
    than one footprint and more UAVs than footprints that fit."""
    validate_area(region)
    if not isinstance(n, int) or not 1 <= n <= MAX_UAVS:
        raise PlanningError(f"number of sub-areas n={n!r} must be an integer in 1..{MAX_UAVS}")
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
    return [p.buffer(0) if not p.is_valid else p for p in _split(region, n)]


def transit_cost(starts_xy: Sequence[tuple[float, float]], subareas: Sequence[Polygon]) -> np.ndarray:
    """(n_uav, n_area) distance [m] from each start to the nearest point of each sub-area."""
    return np.array([[a.distance(Point(s)) for a in subareas] for s in starts_xy], dtype=float)


def assign(starts_xy: Sequence[tuple[float, float]], subareas: Sequence[Polygon]) -> list[int]:
    """Sub-area index for each UAV (one each), minimising the summed transit distance."""
    if len(starts_xy) != len(subareas):
        raise PlanningError(f"{len(starts_xy)} start positions for {len(subareas)} sub-areas")
    cost = transit_cost(starts_xy, subareas)
    try:
        from scipy.optimize import linear_sum_assignment
    except ImportError:
        return _assign_fallback(cost)
    rows, cols = linear_sum_assignment(cost)
    out = [0] * len(rows)
    for r, c in zip(rows, cols):
        out[int(r)] = int(c)
    return out


def _assign_fallback(cost: np.ndarray) -> list[int]:
    """Exact for n <= 8 (permutations), else greedy followed by pairwise swaps."""
    n = cost.shape[0]
    if n <= 8:
        best = min(itertools.permutations(range(n)), key=lambda p: sum(cost[i, p[i]] for i in range(n)))
        return list(best)
    out = [-1] * n
    free = set(range(n))
    for i, j in sorted(((i, j) for i in range(n) for j in range(n)), key=lambda ij: cost[ij]):
        if out[i] < 0 and j in free:
            out[i] = j
            free.discard(j)
    improved = True
    while improved:
        improved = False
        for a in range(n):
            for b in range(a + 1, n):
                if cost[a, out[b]] + cost[b, out[a]] < cost[a, out[a]] + cost[b, out[b]] - 1e-9:
                    out[a], out[b] = out[b], out[a]
                    improved = True
    return out


@dataclass(frozen=True)
class UavTask:
    uav_index: int
    subarea: Polygon
    plan: Plan


def plan_mission(region: Polygon, starts_xy: Sequence[tuple[float, float]], camera: Camera,
                 altitude_m: float, speed_m_s: float, planner: Planner | None = None,
                 gimbal_pitch_from_nadir_rad: float = 0.0) -> list[UavTask]:
    """Decompose ``region`` into one sub-area per start position, assign them and
    plan each UAV's coverage path (ordered by UAV index)."""
    planner = planner or CoveragePlanner()
    subs = decompose(region, len(starts_xy), camera, altitude_m, gimbal_pitch_from_nadir_rad)
    idx = assign(starts_xy, subs)
    tasks = []
    for i, (s, j) in enumerate(zip(starts_xy, idx)):
        p = planner.plan(subs[j], s, camera, altitude_m, speed_m_s, gimbal_pitch_from_nadir_rad)
        tasks.append(UavTask(uav_index=i, subarea=subs[j], plan=p))
    log.info("planned %d sub-areas: makespan %.1f s", len(tasks), max(t.plan.time_s for t in tasks))
    return tasks

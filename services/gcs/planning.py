"""Coverage path planners for one sub-area (pure functions, no I/O).

Two planners share one interface, :class:`Planner.plan`:

* :class:`PaperPlanner`: the paper's lawnmower (section 4, eqs. (5)-(10)),
  reproduced as written so its figures can be checked.
* :class:`CoveragePlanner` (default): lanes spaced from the true footprint
  width with overlap, sweep along the polygon's minimum-width direction, leg
  ends that bring the footprint to the border, turns outside the area, and a
  time estimate that slows down in turns to respect a lateral acceleration bound.

All coordinates are world ENU [m]; waypoints are (x, y) at ``altitude_m``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import Polygon
from shapely.validation import explain_validity

from shared.camera import Camera, FootprintExtent, footprint_extent
from shared.nofly import NoFly, NoFlyError

log = logging.getLogger("mtst.gcs.planning")

XY = tuple[float, float]

#: ArduCopter's default WPNAV_ACCEL (250 cm/s^2), used as the lateral bound in turns.
DEFAULT_LATERAL_ACCEL_M_S2 = 2.5
_TURN_SEGMENTS = 8  # polyline segments per half-circle turn
_POLYGON_TYPE_ID = 3  # shapely.get_type_id of a Polygon
SEEN_TOLERANCE = 0.002  # with no-fly zones: sweep directions seeing this much less than the best are not taken


class PlanningError(ValueError):
    """The planning request cannot be satisfied; the message says why."""


@dataclass(frozen=True)
class Plan:
    """A coverage path for one UAV.

    ``length_m``/``time_s``: planned length [m] and estimated flight time [s]
    of the coverage path (from the first to the last waypoint, transit from the
    start position excluded; ``transit_m`` gives that distance, routed around
    the no-fly zones). For :class:`PaperPlanner` these are the paper's eq. (6)
    and (5) values, and ``path_length_m`` is the length of the waypoint polyline
    actually produced. With no-fly zones, ``extras["detour_m"]`` is what routing
    around them added to the path [m] (``length_m`` and ``time_s`` include it).
    """

    waypoints: list[XY]
    length_m: float
    time_s: float
    path_length_m: float
    lanes: int
    turns: int
    spacing_m: float
    sweep_angle_rad: float
    altitude_m: float
    speed_m_s: float
    turn_speed_m_s: float
    transit_m: float = 0.0
    max_outside_m: float = 0.0
    planner: str = ""
    extras: dict = field(default_factory=dict)


def validate_area(area: Polygon) -> Polygon:
    """Raise :class:`PlanningError` unless ``area`` is one valid, non-empty polygon."""
    if not isinstance(area, Polygon):
        raise PlanningError(f"area must be a shapely Polygon, got {type(area).__name__}")
    if not area.is_empty and not area.is_valid:
        raise PlanningError(f"area polygon is invalid (self-intersecting?): {explain_validity(area)}")
    if area.is_empty or area.area <= 0:
        raise PlanningError("area is empty (zero area)")
    return area


def polyline_length(pts) -> float:
    a = np.asarray(pts, dtype=float)
    if len(a) < 2:
        return 0.0
    return float(np.hypot(*np.diff(a, axis=0).T).sum())


_ARC_SIN_COS = tuple((math.sin(math.pi * k / _TURN_SEGMENTS), math.cos(math.pi * k / _TURN_SEGMENTS))
                     for k in range(1, _TURN_SEGMENTS))


def _arc(c_u: float, c_v: float, r: float, v_from: float, bulge: float) -> list[XY]:
    """Half circle in (u, v) from (c_u, v_from) to (c_u, 2*c_v - v_from) through
    (c_u + bulge*r, c_v); interior points only."""
    br = bulge * r
    sr = r if v_from > c_v else -r
    return [(c_u + br * sn, c_v + sr * cs) for sn, cs in _ARC_SIN_COS]


def _time_estimate(straight_m: float, turn_arcs_m: list[float], turn_radii_m: list[float],
                   speed: float, a_lat: float) -> tuple[float, float]:
    """Time [s] for straight parts at ``speed`` and turns at the speed allowed by
    ``a_lat`` (v = sqrt(a r)), with slow-down/speed-up at ``a_lat`` and a start
    from and stop to rest. Returns (time_s, slowest turn speed)."""
    t = straight_m / speed + speed / a_lat  # start + stop penalty: v/(2a) each
    v_min = speed
    for arc, r in zip(turn_arcs_m, turn_radii_m):
        vt = min(speed, math.sqrt(a_lat * r)) if r > 0 else speed
        v_min = min(v_min, vt)
        t += arc / vt + (speed - vt) ** 2 / (a_lat * speed)  # two speed changes
    return t, v_min


def corner_time_s(path: list[XY], new: set[XY], speed_m_s: float, accel_m_s2: float) -> float:
    """Time [s] lost at the corners of ``path`` that are in ``new`` (a route's corners): each is
    passed at ``speed * cos(turn)^2`` (the autopilot's corner speed, 0 from 90 degrees), slowing
    down and speeding up again at ``accel_m_s2``."""
    t = 0.0
    for k in range(1, len(path) - 1):
        if path[k] not in new:
            continue
        (ax, ay), (bx, by), (cx, cy) = path[k - 1], path[k], path[k + 1]
        u, w = (bx - ax, by - ay), (cx - bx, cy - by)
        nu, nw = math.hypot(*u), math.hypot(*w)
        if nu < 1e-9 or nw < 1e-9:
            continue
        v = speed_m_s * max(0.0, (u[0] * w[0] + u[1] * w[1]) / (nu * nw)) ** 2
        t += (speed_m_s - v) ** 2 / (accel_m_s2 * speed_m_s)
    return t


def _pick_start(variants: list[list[XY]], start_xy: XY | None) -> tuple[list[XY], float]:
    if start_xy is None:
        return variants[0], 0.0
    best = min(variants, key=lambda w: math.dist(w[0], start_xy))
    return best, math.dist(best[0], start_xy)


class Planner:
    """Coverage pattern for one sub-area.

    ``nofly`` (optional): zones the path never enters (keep-outs, and with an inclusion zone the
    region it stays inside); the pattern is laid out as without them, then every leg, turn or
    gap crossing that breaks their clearance is replaced by the shortest route around them
    (:meth:`shared.nofly.NoFly.avoid`).
    """

    name = "planner"
    nofly: NoFly | None = None

    def _avoid(self, pts: list[XY], start_xy: XY | None, speed_m_s: float = 1.0,
               accel_m_s2: float = DEFAULT_LATERAL_ACCEL_M_S2) -> tuple[list[XY], float, float, float]:
        """(path, detour [m], transit [m], detour time [s]) of ``pts`` routed around ``self.nofly``:
        the detour flown at ``speed_m_s``, and the time its new corners cost (:func:`corner_time_s`)."""
        nf = self.nofly
        if nf is None or nf.empty:
            return pts, 0.0, (math.dist(pts[0], start_xy) if start_xy is not None else 0.0), 0.0
        try:
            out = nf.avoid(pts)
            transit = nf.route_length(start_xy, out[0]) if start_xy is not None else 0.0
        except NoFlyError as exc:
            raise PlanningError(str(exc)) from None
        detour = polyline_length(out) - polyline_length(pts)
        new = set(out) - set(map(tuple, pts))
        return out, detour, transit, detour / speed_m_s + corner_time_s(out, new, speed_m_s, accel_m_s2)

    def plan(self, area: Polygon, start_xy: XY | None, camera: Camera, altitude_m: float,
             speed_m_s: float, gimbal_pitch_from_nadir_rad: float = 0.0) -> Plan:
        raise NotImplementedError


def _check_common(altitude_m: float, speed_m_s: float) -> None:
    if not altitude_m > 0:
        raise PlanningError(f"altitude_m={altitude_m!r} must be > 0")
    if not speed_m_s > 0:
        raise PlanningError(f"speed_m_s={speed_m_s!r} must be > 0")


class PaperPlanner(Planner):
    """The paper's lawnmower, eqs. (5)-(10), on the sub-area's bounding rectangle.

    The paper assumes rectangular sub-RoIs; a polygon is replaced by its
    axis-aligned bounding box. Legs run along the longer side.

    * (7)  m = min(RoI_width, RoI_height) / GDX, plus 1 if not a whole number;
    * (8)  SL = max(RoI_width, RoI_height) - 2 * GDY;
    * (9)  XTA = GDX * pi / 2;   (10) YTA = GDY * pi / 2;
    * (6)  L = m * SL + (m - 1) * (XTA + YTA);
    * (5)  T = L / V.

    ``Plan.length_m``/``time_s`` are eqs. (6)/(5). The waypoints realise the
    pattern geometrically: lanes GDX apart starting GDX/2 from the border, legs
    of length SL from GDY to side - GDY, and half-circle turns of diameter GDX
    (which is what a lane change of GDX needs; the paper's XTA + YTA is longer),
    so legs stop short of the border as in the paper's Fig. 3 green path.
    """

    name = "paper"

    def __init__(self, nofly: NoFly | None = None) -> None:
        self.nofly = nofly

    def plan(self, area: Polygon, start_xy: XY | None, camera: Camera, altitude_m: float,
             speed_m_s: float, gimbal_pitch_from_nadir_rad: float = 0.0) -> Plan:
        validate_area(area)
        _check_common(altitude_m, speed_m_s)
        ext = footprint_extent(camera, altitude_m, gimbal_pitch_from_nadir_rad)
        gdx, gdy = ext.far_width_m, ext.far_m - ext.near_m
        minx, miny, maxx, maxy = area.bounds
        w, h = maxx - minx, maxy - miny
        short, long_ = min(w, h), max(w, h)
        m = int(short // gdx)                                   # (7)
        if m == 0 or short - m * gdx > 1e-9 * short:
            m += 1
        sl = long_ - 2.0 * gdy                                  # (8)
        if sl <= 0:
            raise PlanningError(
                f"sub-area {w:.1f}x{h:.1f} m is shorter than 2*GDY={2 * gdy:.1f} m: "
                "eq. (8) gives no straight line")
        xta = gdx * math.pi / 2.0                               # (9)
        yta = gdy * math.pi / 2.0                               # (10)
        length = m * sl + (m - 1) * (xta + yta)                 # (6)
        t = length / speed_m_s                                  # (5)
        # Geometry in (u along legs, v across), then to world.
        along_x = w >= h
        u0 = (minx if along_x else miny) + gdy
        u1 = u0 + sl
        v_base = miny if along_x else minx
        r = gdx / 2.0
        uv: list[XY] = []
        for i in range(m):
            v = v_base + gdx / 2.0 + i * gdx
            a, b = (u0, u1) if i % 2 == 0 else (u1, u0)
            uv += [(a, v), (b, v)]
            if i < m - 1:
                uv += _arc(b, v + r, r, v, 1.0 if i % 2 == 0 else -1.0)
        wp = [(p[0], p[1]) if along_x else (p[1], p[0]) for p in uv]
        variants = _mirror_variants(wp, area.bounds)
        wp, transit = _pick_start(variants, start_xy)
        extras = {}
        if self.nofly is not None and not self.nofly.empty:
            wp, detour, transit, dt = self._avoid(wp, start_xy, speed_m_s)
            length += detour
            t += dt
            extras["detour_m"] = detour
        return Plan(waypoints=wp, length_m=length, time_s=t, path_length_m=polyline_length(wp),
                    lanes=m, turns=m - 1, spacing_m=gdx, sweep_angle_rad=0.0 if along_x else math.pi / 2,
                    altitude_m=altitude_m, speed_m_s=speed_m_s, turn_speed_m_s=speed_m_s,
                    transit_m=transit, max_outside_m=max(0.0, r - gdy), planner=self.name,
                    extras={"GDX": gdx, "GDY": gdy, "SL": sl, "XTA": xta, "YTA": yta, **extras})


def _mirror_variants(wp: list[XY], bounds) -> list[list[XY]]:
    """The path, reversed, and mirrored about the bounding box centre lines: the
    same pattern entered from each corner."""
    minx, miny, maxx, maxy = bounds
    cx, cy = minx + maxx, miny + maxy
    out = []
    for fx in (False, True):
        for fy in (False, True):
            p = [(cx - x if fx else x, cy - y if fy else y) for x, y in wp]
            out += [p, p[::-1]]
    return out


def min_width_angle(area: Polygon) -> tuple[float, float]:
    """(angle [rad], width [m]): direction of the convex-hull edge across which
    the polygon is narrowest (rotating calipers); lanes parallel to it need the
    fewest turns."""
    hull = np.asarray(area.convex_hull.exterior.coords)[:-1]
    best = (0.0, math.inf)
    for i in range(len(hull)):
        d = hull[(i + 1) % len(hull)] - hull[i]
        n = float(np.hypot(*d))
        if n < 1e-9:
            continue
        normal = np.array([-d[1], d[0]]) / n
        proj = hull @ normal
        width = float(proj.max() - proj.min())
        if width < best[1] - 1e-9:
            best = (math.atan2(d[1], d[0]) % math.pi, width)
    return best


class CoveragePlanner(Planner):
    """Boustrophedon lanes that see every point of any simple polygon.

    * lanes parallel to the minimum-width direction (fewest turns), evenly
      spaced at no more than ``swath * (1 - overlap)``, the outer ones half a
      swath inside the border; swath = footprint width (narrow edge when tilted);
    * each lane is responsible for a strip; the strip is clipped with the
      polygon (shapely), and every connected piece gives a leg whose ends put
      the footprint's rear/front edge on the piece's first/last point;
    * a concave polygon can give several pieces per lane: they are flown in
      order along the lane (straight over the gap, unless ``nofly`` forbids
      the gap: then by the shortest route around it);
    * turns are half circles of diameter equal to the lane spacing outside the
      area; ``margin_m`` bounds how far outside they may go; a turn that
      would break ``nofly``'s clearance is replaced by a route around it;
    * the time estimate flies turns at sqrt(a_lat * r) at most.

    ``band``: plan for this footprint instead of the camera's (e.g. the part of
    the image where the detector finds the target: the lanes then make that
    band, not the whole image, sweep the area).
    """

    name = "coverage"

    def __init__(self, overlap: float = 0.08, lateral_accel_m_s2: float = DEFAULT_LATERAL_ACCEL_M_S2,
                 margin_m: float = 30.0, sweep_angle_rad: float | None = None,
                 band: FootprintExtent | None = None, nofly: NoFly | None = None) -> None:
        if not 0.0 <= overlap < 0.9:
            raise PlanningError(f"overlap={overlap!r} must be in [0, 0.9)")
        if not lateral_accel_m_s2 > 0:
            raise PlanningError(f"lateral_accel_m_s2={lateral_accel_m_s2!r} must be > 0")
        self.overlap = overlap
        self.a_lat = lateral_accel_m_s2
        self.margin_m = margin_m
        self.sweep_angle_rad = sweep_angle_rad
        self.band = band
        self.nofly = nofly

    def plan(self, area: Polygon, start_xy: XY | None, camera: Camera, altitude_m: float,
             speed_m_s: float, gimbal_pitch_from_nadir_rad: float = 0.0) -> Plan:
        validate_area(area)
        _check_common(altitude_m, speed_m_s)
        ext = self.band or footprint_extent(camera, altitude_m, gimbal_pitch_from_nadir_rad)
        if self.sweep_angle_rad is not None:
            return self._plan_at(area, start_xy, ext, altitude_m, speed_m_s, self.sweep_angle_rad)
        # Minimum-width direction first; for concave polygons another hull-edge
        # direction can need fewer or shorter turns, so the quickest one wins.
        # Candidates are compared on lanes and turn statistics only; the
        # waypoints are built for the winner.
        angle0, _ = min_width_angle(area)
        cands = [angle0] + [a for a in _hull_edge_angles(area) if abs(a - angle0) > 1e-6]
        ranked: list[tuple[float, int, _Sweep]] = []
        for k, a in enumerate(cands):
            try:
                sw = self._sweep(area, ext, a)
            except PlanningError:
                continue
            if sw.max_out_m > self.margin_m:
                continue
            t = _time_estimate(sw.straight_m, sw.arcs_m, sw.radii_m, speed_m_s, self.a_lat)[0]
            ranked.append((t, k, sw))
        if not ranked:
            raise PlanningError("no sweep direction gives a valid plan (turns outside margin_m?)")
        ranked.sort(key=lambda r: (r[0], r[1]))
        if self.nofly is None or self.nofly.empty:
            return self._to_plan(ranked[0][2], start_xy, ext, altitude_m, speed_m_s)
        # Routing round no-fly zones costs each direction differently, and can leave part of the
        # area unseen (a route round a keep-out on the far side of the strip it should sweep, a
        # lane oblique to the border of an inclusion zone losing its end): every direction is
        # planned in full, and the quickest (detours and their corners included) of those that
        # see within SEEN_TOLERANCE of the most of the area wins.
        plans = []
        last: PlanningError | None = None
        for _, k, sw in ranked:
            try:
                p = self._to_plan(sw, start_xy, ext, altitude_m, speed_m_s)
            except PlanningError as exc:
                last = exc
                continue
            plans.append((_swept_fraction(area, p.waypoints, ext), p.time_s, k, p))
        if not plans:
            raise last
        most = max(r[0] for r in plans)
        return min((r for r in plans if r[0] >= most - SEEN_TOLERANCE), key=lambda r: (r[1], r[2]))[3]

    def _plan_at(self, area: Polygon, start_xy: XY | None, ext, altitude_m: float,
                 speed_m_s: float, angle: float) -> Plan:
        """Plan with lanes along ``angle`` [rad, from +x]."""
        return self._to_plan(self._sweep(area, ext, angle), start_xy, ext, altitude_m, speed_m_s)

    def _sweep(self, area: Polygon, ext, angle: float) -> _Sweep:
        """Lanes along ``angle`` and the route through them, without waypoints."""
        swath = ext.swath_m
        # Rotate so that lanes run along +u (x') and lanes are stacked along v (y').
        origin = area.centroid
        rot = affinity.rotate(area, -angle, origin=origin, use_radians=True)
        minu, minv, maxu, maxv = rot.bounds
        width = maxv - minv
        s_max = swath * (1.0 - self.overlap)
        if width <= swath:
            vs = [0.5 * (minv + maxv)]
        else:
            n = int(math.ceil((width - swath) / s_max - 1e-9)) + 1
            s = (width - swath) / (n - 1)
            vs = [minv + swath / 2.0 + i * s for i in range(n)]
        spacing = (vs[1] - vs[0]) if len(vs) > 1 else swath
        big = (maxu - minu) + 10.0
        # Each lane's strip clipped with the area (GEOS rectangle clipping is
        # several times faster than a general intersection; only bounds are used).
        lo = [v - spacing / 2.0 for v in vs]
        hi = [v + spacing / 2.0 for v in vs]
        lo[0], hi[-1] = minv - 1.0, maxv + 1.0
        pieces = np.array([shapely.clip_by_rect(rot, minu - big, a, maxu + big, b) for a, b in zip(lo, hi)],
                          dtype=object)
        parts, lane_of = shapely.get_parts(pieces, return_index=True)
        keep = (shapely.get_type_id(parts) == _POLYGON_TYPE_ID) & (shapely.area(parts) > 1e-6)
        pb = shapely.bounds(parts[keep])
        ua, ub = pb[:, 0] - ext.near_m, pb[:, 2] - ext.far_m
        short = ua > ub
        ua[short] = ub[short] = 0.5 * (ua[short] + ub[short])
        by_lane: dict[int, list[tuple[float, float]]] = {}
        for i, a, b in zip(lane_of[keep].tolist(), ua.tolist(), ub.tolist()):
            by_lane.setdefault(i, []).append((a, b))
        legs: list[tuple[float, list[tuple[float, float]]]] = []  # per lane: (v, [(u_start, u_end)]), u increasing
        for i, v in enumerate(vs):
            if i in by_lane:
                legs.append((v, _merge(sorted(by_lane[i]))))
        if not legs:
            raise PlanningError("area produced no lanes")
        sw = _Sweep(angle=angle, origin_xy=(origin.x, origin.y), min_u=minu, max_u=maxu,
                    spacing_m=spacing, legs=legs, split_gaps=self.nofly is not None and not self.nofly.empty)
        _route(sw, None)
        return sw

    def _to_plan(self, sw: _Sweep, start_xy: XY | None, ext, altitude_m: float, speed_m_s: float) -> Plan:
        if sw.max_out_m > self.margin_m:
            raise PlanningError(
                f"turns reach {sw.max_out_m:.1f} m outside the area, more than margin_m={self.margin_m} m")
        uv: list[XY] = []
        _route(sw, uv)
        ca, sa = math.cos(sw.angle), math.sin(sw.angle)
        ox, oy = sw.origin_xy
        d = np.asarray(uv) - (ox, oy)
        pts = _dedupe(np.column_stack([ox + ca * d[:, 0] - sa * d[:, 1], oy + sa * d[:, 0] + ca * d[:, 1]]))
        variants = [pts, pts[::-1]]
        pts, transit = _pick_start(variants, start_xy)
        t, vt = _time_estimate(sw.straight_m, sw.arcs_m, sw.radii_m, speed_m_s, self.a_lat)
        length = sw.straight_m + sum(sw.arcs_m)
        extras = {"swath_m": ext.swath_m, "overlap": self.overlap}
        if self.nofly is not None and not self.nofly.empty:
            pts, detour, transit, dt = self._avoid(pts, start_xy, speed_m_s, self.a_lat)
            length += detour
            t += dt
            extras["detour_m"] = detour
        return Plan(waypoints=pts, length_m=length, time_s=t, path_length_m=polyline_length(pts),
                    lanes=len(sw.legs), turns=len(sw.arcs_m), spacing_m=sw.spacing_m, sweep_angle_rad=sw.angle,
                    altitude_m=altitude_m, speed_m_s=speed_m_s, turn_speed_m_s=vt,
                    transit_m=transit, max_outside_m=sw.max_out_m, planner=self.name, extras=extras)


@dataclass
class _Sweep:
    """Boustrophedon layout in the sweep frame (u along the lanes, v across,
    rotated by ``angle`` [rad] about ``origin_xy`` [m, world]) and its route
    statistics (filled by :func:`_route`): straight length [m], turn arc
    lengths and radii [m], furthest turn excursion beyond the area [m].
    ``split_gaps``: waypoints at both ends of every piece of a lane, so that
    routing around no-fly zones replaces only the gaps between the pieces."""

    angle: float
    origin_xy: XY
    min_u: float
    max_u: float
    spacing_m: float
    legs: list[tuple[float, list[tuple[float, float]]]]
    straight_m: float = 0.0
    arcs_m: list[float] = field(default_factory=list)
    radii_m: list[float] = field(default_factory=list)
    max_out_m: float = 0.0
    split_gaps: bool = False  # waypoints at every piece's ends, not only at the lane's ends


def _route(sw: _Sweep, uv: list[XY] | None) -> None:
    """Fly the legs alternately forward and back, with half-circle turns between
    lanes; sets the route statistics of ``sw`` and, when ``uv`` is a list,
    appends the (u, v) waypoints to it."""
    straight = 0.0
    arcs: list[float] = []
    radii: list[float] = []
    forward = True
    max_out = 0.0
    prev_end: tuple[float, float] | None = None  # (u, v)
    for v, segs in sw.legs:
        if forward:
            u_first, u_last = segs[0][0], segs[-1][1]
        else:
            u_first, u_last = segs[-1][1], segs[0][0]
        if prev_end is not None:
            pu, pv = prev_end
            r = abs(v - pv) / 2.0
            bulge = 1.0 if not forward else -1.0  # previous lane went +u if now going -u
            u_t = max(pu, u_first) if bulge > 0 else min(pu, u_first)
            if abs(u_t - pu) > 1e-9:
                straight += abs(u_t - pu)
                if uv is not None:
                    uv.append((u_t, pv))
            if uv is not None:
                uv += _arc(u_t, 0.5 * (pv + v), r, pv, bulge)
            arcs.append(math.pi * r)
            radii.append(r)
            if abs(u_t - u_first) > 1e-9:
                straight += abs(u_t - u_first)
                if uv is not None:
                    uv.append((u_t, v))
            edge = sw.max_u if bulge > 0 else sw.min_u
            max_out = max(max_out, bulge * (u_t + bulge * r - edge))
        if uv is not None:
            if sw.split_gaps and len(segs) > 1:
                ends = [u for seg in segs for u in seg]  # every piece's ends, so a route replaces only the gaps
                uv += [(u, v) for u in (ends if forward else ends[::-1])]
            else:
                uv.append((u_first, v))
                uv.append((u_last, v))
        straight += abs(u_last - u_first)
        prev_end = (u_last, v)
        forward = not forward
    sw.straight_m, sw.arcs_m, sw.radii_m, sw.max_out_m = straight, arcs, radii, max_out


def _swept_fraction(area: Polygon, pts: list[XY], ext) -> float:
    """Share of ``area`` the footprint ``ext`` sweeps flying the path with the camera ahead
    (each straight segment sweeps a rectangle a swath wide, from ``near_m`` past its start to
    ``far_m`` past its end): a quick estimate of what the camera sees, to compare sweep
    directions."""
    a = np.asarray(pts, dtype=float)
    if len(a) < 2:
        return 0.0
    d = np.diff(a, axis=0)
    n = np.hypot(d[:, 0], d[:, 1])
    keep = n > 1e-6
    a0, d, n = a[:-1][keep], d[keep], n[keep]
    u = d / n[:, None]
    w = np.column_stack([-u[:, 1], u[:, 0]]) * (ext.swath_m / 2.0)
    p0 = a0 + u * ext.near_m
    p1 = a0 + d + u * ext.far_m
    rings = np.stack([p0 - w, p1 - w, p1 + w, p0 + w], axis=1)
    swept = shapely.union_all(shapely.polygons(rings))
    return float(area.intersection(swept).area / area.area)


def _hull_edge_angles(area: Polygon, limit: int = 16) -> list[float]:
    """Distinct hull-edge directions [rad, mod pi], longest edges first."""
    hull = np.asarray(area.convex_hull.exterior.coords)
    d = np.diff(hull, axis=0)
    lens = np.hypot(d[:, 0], d[:, 1])
    out: list[float] = []
    for k in np.argsort(-lens):
        if lens[k] < 1e-9:
            continue
        a = math.atan2(d[k, 1], d[k, 0]) % math.pi
        if all(min(abs(a - b), math.pi - abs(a - b)) > 1e-6 for b in out):
            out.append(a)
        if len(out) >= limit:
            break
    return out


def _merge(segs: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for a, b in segs:
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _dedupe(pts: np.ndarray) -> list[XY]:
    """(k, 2) points [m] without consecutive repeats (closer than 1 um), as tuples."""
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-6
    return list(map(tuple, pts[keep].tolist()))

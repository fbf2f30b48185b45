"""No-fly geometry: where a UAV may not fly, and the shortest way around it (pure, no I/O).

One :class:`NoFly` describes the horizontal plane (world ENU x, y [m]) as the planner and the
autopilot both see it:

* **exclusion zones** (keep-outs, ArduPilot's exclusion polygons and circles): never entered;
* **inclusion zones** (optional; ArduPilot's inclusion polygons and circles): flight stays inside
  all of them (``search.stay_inside`` makes the search region one).

``clearance_m`` is the distance routes keep from every exclusion zone and from the border of
the inclusion zones (the autopilot's OA_MARGIN_MAX). A point closer than that to a zone, but
outside it, is *in the clearance band*: allowed, but routes leave it by the shortest way.

Routing is the shortest path on a visibility graph: its nodes are the vertices of the free
space shrunk by the clearance (exclusion zones grown by ``clearance_m`` with mitred corners,
inclusion zones shrunk by it), its edges the node pairs whose straight segment stays clear of
the zones grown by ``CHECK_FRACTION * clearance_m`` with round corners (a mitred grown polygon
contains the round one, so edges along a grown zone's side are clear). The graph over the
nodes is built once; a query adds its two ends. Everything is a deterministic function of the
zones and the query.
"""

from __future__ import annotations

import heapq
import math
from typing import Sequence

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import nearest_points, unary_union

XY = tuple[float, float]

CHECK_FRACTION = 0.9  # segments must clear the zones grown by this share of the clearance
STOP_FACTOR = 1.3  # avoid(): a leg running into a zone stops this many clearances short of it
CIRCLE_SEGMENTS = 16  # polygon vertices per quarter circle for circular zones
_EPS = 1e-6


class NoFlyError(ValueError):
    """No route exists (the free space is split), or the zones are unusable; the message says why."""


def circle(center_xy: XY, radius_m: float) -> Polygon:
    """A circular zone as a polygon (``CIRCLE_SEGMENTS`` per quarter), circumscribing the circle
    so that the polygon contains it."""
    grow = 1.0 / math.cos(math.pi / (4 * CIRCLE_SEGMENTS))
    return Point(center_xy).buffer(radius_m * grow, quad_segs=CIRCLE_SEGMENTS)


class NoFly:
    """Exclusion and inclusion zones with a clearance, and routes around them (see the module docstring).

    ``exclusions``: polygons never entered. ``inclusions``: polygons flight stays inside (all of
    them at once); empty means unbounded. ``clearance_m`` >= 0 [m] from the exclusion zones,
    ``inclusion_clearance_m`` (default: the same) from the inclusion zones' border. Raises :class:`NoFlyError`
    for an invalid polygon or when the zones leave no free space.
    """

    def __init__(self, exclusions: Sequence[Polygon] = (), inclusions: Sequence[Polygon] = (),
                 clearance_m: float = 5.0, inclusion_clearance_m: float | None = None) -> None:
        if not clearance_m >= 0 or not math.isfinite(clearance_m):
            raise NoFlyError(f"clearance_m={clearance_m!r} must be a finite number >= 0")
        mi = float(clearance_m) if inclusion_clearance_m is None else float(inclusion_clearance_m)
        if not mi >= 0 or not math.isfinite(mi):
            raise NoFlyError(f"inclusion_clearance_m={inclusion_clearance_m!r} must be a finite number >= 0")
        self.inclusion_clearance_m = mi
        for what, zones in (("exclusion", exclusions), ("inclusion", inclusions)):
            for i, z in enumerate(zones):
                if not isinstance(z, Polygon) or z.is_empty or not z.is_valid or z.area <= 0:
                    raise NoFlyError(f"{what} zone {i} is not a valid polygon with area")
        self.exclusions = tuple(exclusions)
        self.inclusions = tuple(inclusions)
        self.clearance_m = float(clearance_m)
        self._margins: dict[float, tuple] = {}
        self._blocked_edge = self._inside_edge = None
        m = self.clearance_m
        self.blocked = unary_union(self.exclusions) if self.exclusions else Polygon()
        self.inside = None
        if self.inclusions:
            inside = self.inclusions[0]
            for z in self.inclusions[1:]:
                inside = inside.intersection(z)
            self.inside = inside
            if inside.is_empty or inside.area <= 0:
                raise NoFlyError("the inclusion zones do not overlap: nowhere to fly")
        allowed = self.inside.difference(self.blocked) if self.inside is not None else None
        if allowed is not None and allowed.area <= 0:
            raise NoFlyError("the exclusion zones cover the whole inclusion zone: nowhere to fly")
        # Segment checks: zones grown by CHECK_FRACTION * m (round corners), inclusion shrunk by it.
        mc = CHECK_FRACTION * m
        self._obst = self.blocked.buffer(mc, quad_segs=8) if not self.blocked.is_empty else Polygon()
        self._room = self.inside.buffer(-CHECK_FRACTION * mi, quad_segs=8) if self.inside is not None else None
        self._blocked_edge = self.blocked.boundary if not self.blocked.is_empty else None
        self._inside_edge = self.inside.boundary if self.inside is not None else None
        shapely.prepare(self._obst)
        shapely.prepare(self.blocked)
        if self._room is not None:
            shapely.prepare(self._room)
            shapely.prepare(self.inside)
        # Free space at the full clearance (mitred corners): its boundary vertices are the nodes.
        grown = self.blocked.buffer(m, join_style="mitre", mitre_limit=2.0) if not self.blocked.is_empty \
            else Polygon()
        if self.inside is not None:
            free = self.inside.buffer(-mi, join_style="mitre", mitre_limit=2.0).difference(grown)
        else:
            free = grown  # unbounded: the nodes are on the grown zones' outer rings
        self.free = free if self.inside is not None else None
        # What avoid() clips legs to: the zones grown by STOP_FACTOR times the clearance, so a leg
        # that runs into one stops short enough for the vehicle's overshoot to keep the clearance.
        ms, mis = STOP_FACTOR * m, STOP_FACTOR * mi
        self._clip_grown = self.blocked.buffer(ms, join_style="mitre", mitre_limit=2.0) \
            if not self.blocked.is_empty else Polygon()
        self._clip_free = self.inside.buffer(-mis, join_style="mitre", mitre_limit=2.0).difference(
            self._clip_grown) if self.inside is not None else None
        nodes: list[XY] = []
        for poly in getattr(free, "geoms", [free]):
            if poly.is_empty or not isinstance(poly, Polygon):
                continue
            for ring in (poly.exterior, *poly.interiors):
                nodes += [(float(x), float(y)) for x, y in list(ring.coords)[:-1]]
        self.nodes = np.asarray([p for p in nodes if self.is_clear_point(p)], dtype=float).reshape(-1, 2)
        self._adj = self._graph(self.nodes)

    # ----- queries on points and segments -----
    @property
    def empty(self) -> bool:
        """No zones at all: every route is the straight line."""
        return not self.exclusions and not self.inclusions

    def violates(self, p: XY) -> bool:
        """``p`` is inside an exclusion zone or outside the inclusion zones (no clearance)."""
        pt = Point(p)
        if not self.blocked.is_empty and self.blocked.contains(pt):
            return True
        return self.inside is not None and not self.inside.covers(pt)

    def gap(self, p: XY) -> float:
        """Signed distance [m] from ``p`` to the nearest zone border: positive where ``p`` is
        allowed (outside every exclusion zone, inside the inclusion zones), negative inside an
        exclusion zone or outside the inclusion zones; inf with no zones."""
        pt = Point(p)
        g = math.inf
        if not self.blocked.is_empty:
            d = self._blocked_edge.distance(pt)
            g = -d if self.blocked.contains(pt) else d
        if self.inside is not None:
            d = self._inside_edge.distance(pt)
            g = min(g, d if self.inside.covers(pt) else -d)
        return float(g)

    def within(self, p: XY, margin_m: float) -> bool:
        """``p`` is inside an exclusion zone grown by ``margin_m`` [m] or outside the inclusion zones
        shrunk by it (the geometry of each margin is kept)."""
        g = self._margins.get(margin_m)
        if g is None:
            blocked = self.blocked.buffer(margin_m, quad_segs=4) if not self.blocked.is_empty else Polygon()
            room = self.inside.buffer(-margin_m, quad_segs=4) if self.inside is not None else None
            shapely.prepare(blocked)
            if room is not None:
                shapely.prepare(room)
            g = self._margins[margin_m] = (blocked, room)
        pt = Point(p)
        return (not g[0].is_empty and g[0].intersects(pt)) or (g[1] is not None and not g[1].covers(pt))

    def crosses(self, a: XY, b: XY) -> bool:
        """The straight segment a -> b enters an exclusion zone or leaves the inclusion zones (no
        clearance)."""
        seg = LineString([a, b]) if math.dist(a, b) > _EPS else Point(a)
        if not self.blocked.is_empty and self.blocked.relate_pattern(seg, "T********"):  # interiors meet
            return True
        return self.inside is not None and not self.inside.covers(seg)

    def is_clear_point(self, p: XY) -> bool:
        """``p`` is outside the clearance band (free for routing)."""
        pt = Point(p)
        if not self._obst.is_empty and self._obst.intersects(pt):
            return False
        return self._room is None or self._room.covers(pt)

    def _clear_lines(self, lines: np.ndarray) -> np.ndarray:
        ok = np.ones(len(lines), dtype=bool)
        if len(lines) == 0:
            return ok
        if not self._obst.is_empty:
            ok &= ~shapely.intersects(self._obst, lines)
        if self._room is not None:
            ok &= shapely.covers(self._room, lines)
        return ok

    def is_clear(self, a: XY, b: XY) -> bool:
        """The straight segment a -> b keeps the clearance (a point segment: the point does)."""
        if math.dist(a, b) < _EPS:
            return self.is_clear_point(a)
        return bool(self._clear_lines(np.array([LineString([a, b])], dtype=object))[0])

    def _graph(self, nodes: np.ndarray) -> np.ndarray:
        """(k, k) edge lengths [m] between visible nodes, inf elsewhere."""
        k = len(nodes)
        adj = np.full((k, k), np.inf)
        if k < 2:
            return adj
        i, j = np.triu_indices(k, 1)
        lines = shapely.linestrings(np.stack([nodes[i], nodes[j]], axis=1))
        ok = self._clear_lines(lines)
        d = np.hypot(*(nodes[i] - nodes[j]).T)
        adj[i[ok], j[ok]] = d[ok]
        adj[j[ok], i[ok]] = d[ok]
        return adj

    def keeps_clearance(self, p: XY) -> bool:
        """``p`` is at least ``clearance_m`` from every exclusion zone and ``inclusion_clearance_m``
        inside the inclusion zones (the full clearance; :meth:`is_clear_point` asks only
        ``CHECK_FRACTION`` of it)."""
        pt = Point(p)
        if not self.blocked.is_empty and self.blocked.distance(pt) < self.clearance_m:
            return False
        return self.inside is None or (self.inside.covers(pt)
                                       and self._inside_edge.distance(pt) >= self.inclusion_clearance_m)

    def clear_goal(self, p: XY) -> XY:
        """Where to aim for a goal ``p``: ``p`` itself when it :meth:`keeps_clearance`, else the
        nearest point that does (a goal inside a keep-out, or nearer to one than the clearance, e.g.
        a tracked target walking into a building)."""
        return p if self.keeps_clearance(p) else self._nearest_clear(p, self.keeps_clearance)

    def escape(self, p: XY) -> XY:
        """The nearest point from which routing can start: ``p`` itself when it is clear, else the
        nearest point at the full clearance (inside the inclusion zones)."""
        if self.is_clear_point(p):
            return p
        return self._nearest_clear(p, self.is_clear_point)

    def _nearest_clear(self, p: XY, test) -> XY:
        """The nearest point to ``p`` just beyond the full clearance that passes ``test`` (else the
        nearest clear node)."""
        pt = Point(p)
        cands = []
        m, mi = self.clearance_m, self.inclusion_clearance_m
        if not self.blocked.is_empty:
            ring = self.blocked.buffer(m * (1 + 1e-3) + 1e-3, join_style="mitre", mitre_limit=2.0).boundary
            cands.append(nearest_points(ring, pt)[0])
        if self.inside is not None:
            cands.append(nearest_points(self.inside.buffer(-(mi * (1 + 1e-3) + 1e-3)).boundary, pt)[0])
        best = None
        for q in sorted(cands, key=lambda q: q.distance(pt)):
            if test((q.x, q.y)):
                best = (float(q.x), float(q.y))
                break
        if best is None:  # nearest clear node
            if len(self.nodes) == 0:
                raise NoFlyError(f"no clear point near ({p[0]:.1f}, {p[1]:.1f})")
            d = np.hypot(*(self.nodes - np.asarray(p)).T)
            best = tuple(map(float, self.nodes[int(np.argmin(d))]))
        return best

    # ----- routes -----
    def route(self, a: XY, b: XY) -> list[XY]:
        """Shortest polyline from ``a`` to ``b`` keeping the clearance, both ends included.

        An end in the clearance band is joined by the straight line to its :meth:`escape` point.
        Raises :class:`NoFlyError` when no route exists.
        """
        a = (float(a[0]), float(a[1]))
        b = (float(b[0]), float(b[1]))
        if self.empty or self.is_clear(a, b):
            return [a, b]
        sa, sb = self.escape(a), self.escape(b)
        core = [sa, sb] if self.is_clear(sa, sb) else self._shortest(sa, sb)
        out = [a] if math.dist(a, sa) > _EPS else []
        out += core
        if math.dist(b, sb) > _EPS:
            out.append(b)
        return _dedupe(out)

    def _shortest(self, a: XY, b: XY) -> list[XY]:
        nodes = self.nodes
        k = len(nodes)
        if k == 0:
            raise NoFlyError(f"no route from ({a[0]:.1f}, {a[1]:.1f}) to ({b[0]:.1f}, {b[1]:.1f}): "
                             "no free space around the zones")
        ends = np.asarray([a, b], dtype=float)
        lines = shapely.linestrings(np.stack([np.repeat(ends, k, axis=0), np.tile(nodes, (2, 1))], axis=1))
        ok = self._clear_lines(lines).reshape(2, k)
        d = np.hypot(*(np.repeat(ends, k, axis=0) - np.tile(nodes, (2, 1))).T).reshape(2, k)
        from_a = np.where(ok[0], d[0], np.inf)
        to_b = np.where(ok[1], d[1], np.inf)
        # Dijkstra from a over the nodes; b is reached from any node that sees it.
        dist = from_a.copy()
        prev = np.full(k, -1)
        done = np.zeros(k, dtype=bool)
        heap = [(float(dist[i]), i) for i in np.flatnonzero(np.isfinite(dist))]
        heapq.heapify(heap)
        best, best_i = math.inf, -1
        while heap:
            du, u = heapq.heappop(heap)
            if done[u] or du > dist[u]:
                continue
            if du >= best:
                break
            done[u] = True
            if du + to_b[u] < best:
                best, best_i = du + to_b[u], u
            row = self._adj[u]
            nd = du + row
            better = (nd < dist) & ~done
            for v in np.flatnonzero(better):
                dist[v] = nd[v]
                prev[v] = u
                heapq.heappush(heap, (float(nd[v]), int(v)))
        if best_i < 0:
            raise NoFlyError(f"no route from ({a[0]:.1f}, {a[1]:.1f}) to ({b[0]:.1f}, {b[1]:.1f}) that keeps "
                             f"{self.clearance_m:g} m from the zones (the free space is split there)")
        path = []
        u = best_i
        while u >= 0:
            path.append((float(nodes[u, 0]), float(nodes[u, 1])))
            u = int(prev[u])
        return [a, *path[::-1], b]

    def route_length(self, a: XY, b: XY) -> float:
        """Length [m] of :meth:`route`."""
        return polyline_length(self.route(a, b))

    def avoid(self, path: Sequence[XY]) -> list[XY]:
        """``path`` clipped to the free space, its pieces joined by routes.

        Every segment keeps only its parts that hold ``STOP_FACTOR`` times the clearance: a leg
        that runs into a keep-out stops that far short of it (room for the vehicle's overshoot; the
        footprint still reaches the keep-out), a leg's end
        beyond an oblique border or the part of a turn's arc that reaches into a keep-out is cut
        off. Consecutive parts are joined by their straight segment where it is clear, else by the
        shortest route round the zones. A path that never keeps the clearance is returned as its
        two ends joined by a route.
        """
        pts = [(float(x), float(y)) for x, y in path]
        if self.empty or len(pts) < 2:
            return pts
        a = np.asarray(pts, dtype=float)
        keep = np.ones(len(a), dtype=bool)
        keep[1:] = np.hypot(*np.diff(a, axis=0).T) > _EPS
        a = a[keep]
        if len(a) < 2:
            return [tuple(map(float, a[0]))]
        lines = shapely.linestrings(np.stack([a[:-1], a[1:]], axis=1))
        if self._clip_free is not None:
            clipped = shapely.intersection(lines, self._clip_free)
        elif not self._clip_grown.is_empty:
            clipped = shapely.difference(lines, self._clip_grown)
        else:
            clipped = lines
        parts: list[XY] = []
        for k, geom in enumerate(clipped):
            p0, d = a[k], a[k + 1] - a[k]
            dd = float(d @ d)
            segs = []
            for g in shapely.get_parts(geom):
                if shapely.get_type_id(g) != 1 or g.length < _EPS:  # LineString pieces only
                    continue
                c = np.asarray(g.coords, dtype=float)[[0, -1]]
                t = (c - p0) @ d / dd
                if t[0] > t[1]:
                    t, c = t[::-1], c[::-1]
                segs.append((float(t[0]), c))
            for _, c in sorted(segs, key=lambda s: s[0]):
                parts += [tuple(map(float, c[0])), tuple(map(float, c[1]))]
        parts = _dedupe(parts)
        if not parts:
            return self.route(pts[0], pts[-1])
        out = [parts[0]]
        for p in parts[1:]:
            if self.is_clear(out[-1], p):
                out.append(p)
            else:
                out += self.route(out[-1], p)[1:]
        return _dedupe(out)

    # ----- measures -----
    def length_inside(self, path: Sequence[XY]) -> float:
        """Length [m] of ``path`` inside the exclusion zones (no clearance)."""
        if self.blocked.is_empty or len(path) < 2:
            return 0.0
        return float(LineString(path).intersection(self.blocked).length)

    def length_outside(self, path: Sequence[XY], margin_m: float = 0.0) -> float:
        """Length [m] of ``path`` outside the inclusion zones grown by ``margin_m``."""
        if self.inside is None or len(path) < 2:
            return 0.0
        return float(LineString(path).difference(self.inside.buffer(margin_m)).length)


REGION_CLEARANCE_M = 2.0  # search.stay_inside: distance plans keep from the region's border (ArduPilot's FENCE_MARGIN)


def scenario_nofly(sc, clearance_factor: float = 1.0) -> NoFly:
    """What flight in a search scenario (:class:`shared.scenario.Scenario`) avoids: every keep-out
    (``search.keep_out_m``), kept ``search.keep_out_clearance_m`` away from, and with
    ``search.stay_inside`` the outside of the region, kept ``REGION_CLEARANCE_M`` (at most the
    keep-out clearance) inside its border; both clearances times ``clearance_factor``. Empty for
    other missions."""
    s = sc.search
    if getattr(sc.mission.kind, "value", sc.mission.kind) != "search":
        return NoFly()
    inside = [Polygon(s.region_m)] if s.stay_inside else []
    f = float(clearance_factor)
    return NoFly([Polygon(z) for z in s.keep_out_m], inside, f * s.keep_out_clearance_m,
                 f * min(s.keep_out_clearance_m, REGION_CLEARANCE_M))


TRACK_CLEARANCE_FACTOR = 1.2  # tracking routes keep this many clearances (the autopilot refuses targets within one)


def track_setpoint(nf: NoFly, here: XY, position_m: Sequence[float], velocity_m_s: Sequence[float] | None,
                   speed_m_s: float, gain_per_s: float = 0.8) -> tuple[tuple, tuple | None, str]:
    """A tracking setpoint (position and velocity feed-forward, world ENU [m], [m/s]) that the
    vehicle at ``here`` can fly straight without entering a zone; returns (position, velocity,
    what) with ``what`` 'direct', 'held' or 'routed':

    * 'held': the position does not keep the clearance (:meth:`NoFly.keeps_clearance`; a target
      walking into a keep-out): it becomes the nearest one that does, and the horizontal
      feed-forward is dropped (the vehicle waits there);
    * 'routed': the straight way from ``here`` to that position breaks the clearance (a target on
      the far side of a keep-out): the setpoint is ``here`` with a velocity towards the next
      corner of the shortest route round the zones, min(``speed_m_s``, ``gain_per_s`` x the
      route's length), as the cooperative layer's flights to a point do;
    * 'direct': otherwise, the setpoint unchanged.

    Heights and vertical velocity pass through. No route (:class:`NoFlyError`): 'direct' (the
    autopilot's fence refuses what it must). Build ``nf`` with a clearance above the autopilot's
    FENCE_MARGIN (``TRACK_CLEARANCE_FACTOR``), or it may refuse a target on the route's edge."""
    pos = tuple(float(c) for c in position_m)
    vel = None if velocity_m_s is None else tuple(float(c) for c in velocity_m_s)
    if nf.empty:
        return pos, vel, "direct"
    here = (float(here[0]), float(here[1]))
    try:
        goal = nf.clear_goal((pos[0], pos[1]))
        held = goal != (pos[0], pos[1])
        if held:
            pos = (goal[0], goal[1], *pos[2:])
            vel = None if vel is None else (0.0, 0.0, *vel[2:])
        if nf.is_clear(here, goal):
            return pos, vel, "held" if held else "direct"
        path = nf.route(here, goal)
    except NoFlyError:
        return pos, vel, "direct"
    aim = path[1]
    dx, dy = aim[0] - here[0], aim[1] - here[1]
    d = math.hypot(dx, dy)
    scale = min(max(0.5, speed_m_s), gain_per_s * polyline_length(path)) / d if d > _EPS else 0.0
    vz = vel[2] if vel is not None and len(vel) > 2 else 0.0
    return (here[0], here[1], *pos[2:]), (dx * scale, dy * scale, vz), "routed"


def point(p: XY) -> Point:
    """A shapely point at ``p`` (for callers that import no shapely)."""
    return Point(p)


def polyline_length(pts: Sequence[XY]) -> float:
    """Length [m] of a polyline."""
    a = np.asarray(pts, dtype=float).reshape(-1, 2)
    return float(np.hypot(*np.diff(a, axis=0).T).sum()) if len(a) > 1 else 0.0


def _dedupe(pts: list[XY]) -> list[XY]:
    out: list[XY] = []
    for p in pts:
        if not out or math.dist(out[-1], p) > _EPS:
            out.append(p)
    return out

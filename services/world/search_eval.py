"""Search coverage of a run, from the world's true UAV poses and the camera model.

The world feeds the evaluation as the run goes (:meth:`SearchEvaluation.advance` every
``COVERAGE_EVERY_S`` of simulated time, services/world/server.py), so after the last tick only the
last frames, the metrics and the pictures remain; the result is the same as evaluating the whole
trajectory at once (:meth:`SearchEvaluation.run`) or frame by frame (``run_reference``).

Camera frames are taken at the camera's frame rate (frame j at j / fps of
simulated time); each frame's pose is interpolated linearly between the two
ticks around it (position; heading on the shorter arc). The gimbal is taken
as stabilised: the camera looks along the vehicle's heading, pitched from
nadir by the commanded gimbal pitch, whatever the body's roll and pitch.
Footprints are rasterised by :class:`services.world.coverage.CoverageGrid`
at ``search.cell_m`` (<= 0.5 m).

Per UAV, from the true trajectory and its plan: the sweep starts when the
UAV first passes within ``SWEEP_RADIUS_M`` of its plan's first point and ends
when it then first passes within that radius of the last point;
``search_time_s`` is the time between, ``flown_length_m`` the horizontal
path length between. Written: metrics ``coverage``, ``DIR/coverage.png``,
and the coverage maps in the Rerun recording (``map/coverage``, logged by the world as the
run goes, every ``snapshot_every_s``).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import Polygon

from shared import plotting
from shared.camera import ground_footprint
from shared.plotting import COLORS
from shared.pod import PodCurve
from shared.scenario import Target
from services.world.coverage import CoverageGrid, DetectableFootprint

if TYPE_CHECKING:  # the plan's type only: the world is handed the GCS's plan (services/world/server.py)
    from services.gcs.search import SearchPlan

log = logging.getLogger("mtst.world.search_eval")

SWEEP_RADIUS_M = 3.0  # WPNAV_RADIUS (2 m) plus margin for a waypoint passed at speed
SNAPSHOT_EVERY_S = 30.0  # coverage map into Rerun this often (simulated time)


def _yaw(quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = (quat_wxyz[..., i] for i in range(4))
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def sweep_windows(t_ns: np.ndarray, pos: np.ndarray, plan: SearchPlan) -> list[tuple[int, int] | None]:
    """(start, end) tick indices of each UAV's sweep (None: never started or never finished)."""
    out: list[tuple[int, int] | None] = []
    for i, task in enumerate(plan.tasks):
        w0 = np.asarray(task.plan.waypoints[0])
        w1 = np.asarray(task.plan.waypoints[-1])
        xy = pos[:, i, :2]
        near0 = np.flatnonzero(np.hypot(*(xy - w0).T) < SWEEP_RADIUS_M)
        if not len(near0):
            out.append(None)
            continue
        s = int(near0[0])
        near1 = np.flatnonzero(np.hypot(*(xy[s + 1:] - w1).T) < SWEEP_RADIUS_M)
        # The last point must be reached after flying the sweep, not at its start (a one-lane plan
        # can end near where it began): require at least half of the planned length in between.
        ok = None
        if len(near1):
            steps = np.hypot(*np.diff(xy[s:], axis=0).T)
            flown = np.concatenate([[0.0], np.cumsum(steps)])
            for j in near1:
                if flown[j + 1] >= 0.5 * task.plan.path_length_m:
                    ok = (s, s + 1 + int(j))
                    break
        out.append(ok)
    return out


# A flown pass counts towards the POD map at the geometry the curve was measured at:
PASS_ALT_TOL_M = 1.5  # altitude within this of the mission altitude [m]
PASS_SPEED_MAX = 1.2  # horizontal speed at most this times the search speed
PASS_PITCH_TOL_RAD = math.radians(3.0)  # gimbal within this of the search pitch
PASS_STEP_S = 0.5  # path points this far apart before simplification [s]
PASS_SIMPLIFY_M = 0.25  # path simplification tolerance [m]


def search_geometry(t_ns: np.ndarray, pos: np.ndarray, gimbal: np.ndarray, plan: SearchPlan) -> np.ndarray:
    """(T, n) bool: ticks at which a UAV flew at the search geometry the POD curve holds for:
    altitude within ``PASS_ALT_TOL_M`` of the mission altitude, horizontal speed at most
    ``PASS_SPEED_MAX`` times the search speed (slower passes take more frames, not fewer) and
    the gimbal within ``PASS_PITCH_TOL_RAD`` of the search pitch (a tracking UAV's camera is not)."""
    t = np.asarray(t_ns, dtype=np.float64) / 1e9
    p = np.asarray(pos, dtype=np.float64)
    v = np.zeros(p.shape[:2])
    if len(t) >= 2:
        dt = np.maximum(np.diff(t), 1e-9)[:, None]
        v[1:] = np.hypot(*np.moveaxis(np.diff(p[..., :2], axis=0), -1, 0)) / dt
        v[0] = v[1]
    return ((np.abs(p[..., 2] - plan.altitude_m) <= PASS_ALT_TOL_M)
            & (v <= PASS_SPEED_MAX * plan.speed_m_s)
            & (np.abs(np.asarray(gimbal, dtype=np.float64) - plan.gimbal_pitch_rad) <= PASS_PITCH_TOL_RAD))


def pass_segments(t_ns: np.ndarray, xy: np.ndarray, ok: np.ndarray, window: tuple[int, int]):
    """One UAV's flown passes as segments (a (k, 2), b (k, 2)) [m, world ENU]: its path ``xy``
    (T, 2) within ``window`` (start, end) tick indices, at points ``PASS_STEP_S`` apart, split
    where ``ok`` (T,) is false, each run simplified to ``PASS_SIMPLIFY_M``."""
    s, e = window
    t = np.asarray(t_ns[s:e + 1], dtype=np.float64) / 1e9
    if len(t) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    dt = float(np.median(np.diff(t)))
    step = max(1, int(round(PASS_STEP_S / max(dt, 1e-9))))
    idx = np.arange(s, e + 1, step)
    if idx[-1] != e:
        idx = np.append(idx, e)
    good = np.asarray(ok)[idx]
    a_out, b_out = [], []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], good.astype(np.int8), [0]])))
    for r0, r1 in zip(edges[::2], edges[1::2]):
        pts = np.asarray(xy)[idx[r0:r1]]
        if len(pts) < 2:
            continue
        line = shapely.LineString(pts).simplify(PASS_SIMPLIFY_M)
        c = np.asarray(line.coords)
        if len(c) >= 2:
            a_out.append(c[:-1])
            b_out.append(c[1:])
    if not a_out:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(a_out), np.concatenate(b_out)


def keep_out_flight(t_ns: np.ndarray, pos: np.ndarray, plan: SearchPlan) -> dict:
    """Flight where it should not be, per UAV (keys "1".."n"), from the true trajectory (``t_ns``
    (T,), ``pos`` (T, n, 3) world ENU [m]): ``inside_keep_out_m`` / ``_s``, distance [m] and time [s]
    flown inside any keep-out (a step counts when its midpoint is inside), ``entries`` (how often
    it went in) and ``entry_xy`` (where, [m]); ``outside_region_m`` / ``_s``, the same for flight
    more than ``margin_m`` outside the region (search.turn_margin_m; 0 with search.stay_inside),
    and ``outside_region_max_m``, how far beyond that margin it went at most [m]."""
    import shapely

    n = pos.shape[1] if pos.ndim == 3 else 0
    out: dict = {"margin_m": plan.margin_m, "inside_keep_out_m": {}, "inside_keep_out_s": {}, "entries": {},
                 "entry_xy": {}, "outside_region_m": {}, "outside_region_s": {}, "outside_region_max_m": {}}
    holes = [Polygon(r.coords) for r in plan.region.interiors]
    blocked = shapely.union_all(holes) if holes else None
    allowed = Polygon(plan.region.exterior.coords).buffer(plan.margin_m) if plan.margin_m > 0 \
        else Polygon(plan.region.exterior.coords)
    dt = np.diff(np.asarray(t_ns, dtype=np.int64)) / 1e9 if len(t_ns) > 1 else np.zeros(0)
    for u in range(n):
        uid = str(u + 1)
        xy = pos[:, u, :2]
        if len(xy) < 2:
            for k in ("inside_keep_out_m", "inside_keep_out_s", "outside_region_m", "outside_region_s",
                      "outside_region_max_m"):
                out[k][uid] = 0.0
            out["entries"][uid], out["entry_xy"][uid] = 0, []
            continue
        step = np.hypot(*np.diff(xy, axis=0).T)
        mid = 0.5 * (xy[1:] + xy[:-1])
        ins = shapely.contains_xy(blocked, mid[:, 0], mid[:, 1]) if blocked is not None else np.zeros(len(mid), bool)
        outside = ~shapely.intersects_xy(allowed, mid[:, 0], mid[:, 1])
        starts = np.flatnonzero(ins & ~np.concatenate([[False], ins[:-1]]))
        out["inside_keep_out_m"][uid] = float(step[ins].sum())
        out["inside_keep_out_s"][uid] = float(dt[ins].sum())
        out["entries"][uid] = int(len(starts))
        out["entry_xy"][uid] = [[round(float(mid[k, 0]), 2), round(float(mid[k, 1]), 2)] for k in starts[:20]]
        out["outside_region_m"][uid] = float(step[outside].sum())
        out["outside_region_s"][uid] = float(dt[outside].sum())
        far = mid[outside]
        out["outside_region_max_m"][uid] = float(shapely.distance(allowed, shapely.points(far)).max()) \
            if len(far) else 0.0
    return out


def detectable_footprint(sc, camera) -> DetectableFootprint | None:
    """The scenario's detectable-footprint model (``search.detect_min_px``), sized for its first
    target (:attr:`shared.scenario.Target.extent_m`)."""
    if sc.search.detect_min_px is None:
        return None
    height, width = sc.targets[0].extent_m if sc.targets else Target().extent_m
    return DetectableFootprint(camera, sc.search.detect_min_px, height, width)


def pod_curve(sc) -> PodCurve | None:
    """The scenario's measured POD curve (``search.pod_curve``), or None."""
    return None if sc.search.pod_curve is None else PodCurve.from_pairs(sc.search.pod_curve)


class SearchEvaluation:
    """Accumulates camera frames over the run's true trajectory and reports coverage.

    Frames may come all at once (:meth:`run`) or as the run goes (:meth:`advance` with the ticks
    recorded so far, then once more with ``final=True``): the result is the same. The core is pure
    (arrays in, grids and numbers out); the world decides when to call it and writes the files.
    """

    FRAMES_PER_CALL = 1024  # frames of one UAV rasterised in one call (bounds the window and temporaries)

    def __init__(self, plan: SearchPlan, cell_m: float, detectable: DetectableFootprint | None = None,
                 snapshot_every_s: float = SNAPSHOT_EVERY_S, snapshot_max_side_px: int = 500,
                 pod_curve: PodCurve | None = None):
        self.plan = plan
        self.pod_curve = pod_curve  # measured POD per pass (None: not evaluated)
        self.grid = CoverageGrid(plan.region, cell_m, [t.subarea for t in plan.tasks])
        # Coverage counted only where a target would have been detectable (None: not evaluated).
        self.detectable = detectable
        self.detect_grid = self.grid.empty_like() if detectable is not None else None
        self.snapshot_every_ns = snapshot_every_s * 1e9
        # Coverage maps for the Rerun recording, every snapshot_every_s of simulated time, kept
        # at most snapshot_max_side_px on a side: (sim_time_ns, (covered & inside)[::s, ::s]).
        self.snapshot_stride = max(1, math.ceil(max(self.grid.inside.shape) / snapshot_max_side_px))
        self.snapshots: list[tuple[int, np.ndarray]] = []
        self._next_frame = 0  # index of the next camera frame (frame j at j / fps of simulated time)
        self._next_snap = self.snapshot_every_ns
        self._finished = False

    def run(self, t_ns: np.ndarray, pos: np.ndarray, quat: np.ndarray, gimbal: np.ndarray) -> None:
        """Every camera frame of a whole trajectory: ``t_ns`` (T,) tick times [ns] from 0,
        ``pos`` (T, n, 3) [m, world ENU], ``quat`` (T, n, 4) wxyz, ``gimbal`` (T, n) pitch from
        nadir [rad]."""
        self.advance(t_ns, pos, quat, gimbal, final=True)

    def advance(self, t_ns: np.ndarray, pos: np.ndarray, quat: np.ndarray, gimbal: np.ndarray,
                final: bool = False) -> int:
        """Add the camera frames that lie before the last of these ticks (``final``: up to and at it,
        and the last snapshot; nothing can be added after). The arrays are as for :meth:`run`, for
        a window of consecutive ticks that starts at or before the next frame's time (the first
        call: at tick 0). Returns how many leading ticks of the window the next call no longer needs.
        """
        if self._finished:
            raise RuntimeError("advance after the final frames")
        self._finished = final
        if len(t_ns) < 2:
            if final and len(t_ns):
                self._snapshot(int(t_ns[-1]))
            return 0
        t = np.asarray(t_ns).astype(np.float64)
        step = 1e9 / self.plan.camera.fps
        # The frames the per-frame definition takes: np.arange(0.0, t[-1] + 1.0, step), that is
        # frame j at j * step for j < ceil((t[-1] + 1) / step); before the final call, those before t[-1].
        n_frames = int(math.ceil((t[-1] + 1.0) / step))
        frames = np.arange(self._next_frame, n_frames, dtype=np.float64) * step
        if not final:
            frames = frames[frames < t[-1]]
        if len(frames) and frames[0] < t[0]:
            raise ValueError(f"the window starts at {t[0]:.0f} ns, after the next frame at {frames[0]:.0f} ns")
        if len(frames):
            idx = np.clip(np.searchsorted(t, frames, side="right") - 1, 0, len(t) - 2)
            i0 = int(idx[0])
            # Snapshot after the first frame at or past each snapshot time, as the frames go.
            done = 0
            while done < len(frames):
                upto = len(frames)
                if frames[-1] >= self._next_snap:
                    upto = int(np.searchsorted(frames, self._next_snap, side="left")) + 1
                self._add(t, pos, quat, gimbal, frames[done:upto], idx[done:upto])
                done = upto
                if frames[upto - 1] >= self._next_snap:
                    self._snapshot(int(frames[upto - 1]))
                    self._next_snap += self.snapshot_every_ns
            self._next_frame += len(frames)
            keep_from = i0 if final else int(np.searchsorted(t, (self._next_frame) * step, side="right") - 1)
        else:
            keep_from = max(0, len(t) - 2)
        if final:
            self._snapshot(int((self._next_frame - 1) * step) if self._next_frame else 0)
        return max(0, min(keep_from, len(t) - 2))

    def _add(self, t, pos, quat, gimbal, frames: np.ndarray, idx: np.ndarray) -> None:
        """Frames at ``frames`` [ns], each between ticks idx and idx + 1 of the window: pose
        interpolated linearly (position; heading on the shorter arc), gimbal pitch of tick idx."""
        cam = self.plan.camera
        lo, hi = int(idx[0]), int(idx[-1]) + 2
        yaw = _yaw(np.asarray(quat[lo:hi]))
        p_w = np.asarray(pos[lo:hi])
        g_w = np.asarray(gimbal[lo:hi])
        i = idx - lo
        w = (frames - t[idx]) / (t[idx + 1] - t[idx])
        p = p_w[i] + w[:, None, None] * (p_w[i + 1] - p_w[i])
        dy = (yaw[i + 1] - yaw[i] + math.pi) % (2.0 * math.pi) - math.pi
        y = yaw[i] + w[:, None] * dy
        g = g_w[i]
        for u in range(p.shape[1]):
            for a in range(0, len(frames), self.FRAMES_PER_CALL):
                sl = slice(a, a + self.FRAMES_PER_CALL)
                self.grid.add_frames(p[sl, u], y[sl, u], g[sl, u], cam)
                if self.detect_grid is not None:
                    self.detectable.add_frames_to(self.detect_grid, p[sl, u], y[sl, u], g[sl, u])

    def _snapshot(self, t_ns: int) -> None:
        s = self.snapshot_stride
        self.snapshots.append((t_ns, (self.grid.covered & self.grid.inside)[::s, ::s].copy()))

    def run_reference(self, t_ns: np.ndarray, pos: np.ndarray, quat: np.ndarray, gimbal: np.ndarray) -> None:
        """The per-frame definition :meth:`run` computes (one :meth:`CoverageGrid.add_sample` and
        :meth:`CoverageGrid.add_edges` call per UAV and frame): for tests and benchmarks. Adds to
        the same grids; no snapshots."""
        cam = self.plan.camera
        if len(t_ns) < 2:
            return
        yaw = _yaw(quat)
        t = t_ns.astype(np.float64)
        frame_ns = np.arange(0.0, t[-1] + 1.0, 1e9 / cam.fps)
        idx = np.clip(np.searchsorted(t, frame_ns, side="right") - 1, 0, len(t) - 2)
        a = (frame_ns - t[idx]) / (t[idx + 1] - t[idx])
        for f in range(len(frame_ns)):
            i, w = idx[f], a[f]
            p = pos[i] + w * (pos[i + 1] - pos[i])
            dy = (yaw[i + 1] - yaw[i] + math.pi) % (2.0 * math.pi) - math.pi
            y = yaw[i] + w * dy
            g = gimbal[i]
            for u in range(pos.shape[1]):
                self.grid.add_sample(p[u], float(y[u]), float(g[u]), cam)
                if self.detect_grid is not None:
                    self.detect_grid.add_edges(self.detectable.edges_world(p[u], float(y[u]), float(g[u])))

    def metrics(self, t_ns: np.ndarray, pos: np.ndarray, gimbal: np.ndarray | None = None) -> dict:
        """The coverage metrics of the run: ``t_ns`` (T,) [ns], ``pos`` (T, n, 3) [m, world ENU],
        ``gimbal`` (T, n) pitch from nadir [rad] (the POD map needs it; None: not evaluated)."""
        res = self.grid.result()
        windows = sweep_windows(t_ns, pos, self.plan)
        search_time, flown, per_uav, planned, planned_time = {}, {}, {}, {}, {}
        for i, (task, win) in enumerate(zip(self.plan.tasks, windows)):
            uid = str(i + 1)
            per_uav[uid] = res.per_subarea[i]
            planned[uid] = task.plan.length_m
            planned_time[uid] = task.plan.time_s
            if win is None:
                search_time[uid] = None
                flown[uid] = None
                continue
            s, e = win
            search_time[uid] = (int(t_ns[e]) - int(t_ns[s])) / 1e9
            flown[uid] = float(np.hypot(*np.diff(pos[s:e + 1, i, :2], axis=0).T).sum())
        done = [v for v in search_time.values() if v is not None]
        return {
            "planner": self.plan.planner,
            "fraction": res.total,
            "per_uav": per_uav,
            "search_time_s": search_time,
            "search_time_s_max": max(done) if done and len(done) == len(search_time) else None,
            "sweeps_completed": len(done),
            "planned_length_m": planned,
            "planned_time_s": planned_time,
            "flown_length_m": flown,
            "cell_m": res.cell_m,
            "camera_frames": res.samples,
            "frames_without_footprint": res.rejected_samples,
            "region_m2": self.plan.region.area,
            "detectable": self._detectable_metrics(t_ns, pos, gimbal),
            "keep_out": keep_out_flight(t_ns, pos, self.plan),
        }

    def pod_map(self, t_ns: np.ndarray, pos: np.ndarray, gimbal: np.ndarray) -> np.ndarray:
        """Per cell, the probability that the flown search passes detected a target standing there
        (float32 (ny, nx)), from :attr:`pod_curve`: each UAV's passes are its path wherever it flew
        at the search geometry (:func:`search_geometry`: in its sweep, in transit or on the way
        home, never while tracking or climbing); a cell's POD from one UAV is the curve at its distance to that
        UAV's nearest pass, and UAVs count as independent looks: 1 - prod(1 - POD_u). A UAV's own
        second pass near a cell (its neighbouring lane) is not counted: the map is conservative."""
        curve, grid = self.pod_curve, self.grid
        miss = np.ones((grid.ny, grid.nx), dtype=np.float32)
        ok = search_geometry(t_ns, pos, gimbal, self.plan)
        for i in range(pos.shape[1]):
            a, b = pass_segments(t_ns, pos[:, i, :2], ok[:, i], (0, len(t_ns) - 1))
            if len(a):
                d = grid.distance_to_segments(a, b, curve.max_offset_m)
                miss *= (1.0 - curve.at(d)).astype(np.float32)
        return 1.0 - miss

    def _pod_metrics(self, t_ns, pos, gimbal) -> dict | None:
        if self.pod_curve is None or gimbal is None or len(t_ns) < 2:
            return None
        pod = self.pod_map(t_ns, pos, gimbal)
        g = self.grid
        inside = pod[g.inside]
        return {
            "mean": float(inside.mean()) if inside.size else 0.0,
            "fraction_ge_0_95": float((inside >= 0.95).mean()) if inside.size else 0.0,
            "per_uav": {str(i + 1): float(pod[m].mean()) if m.any() else 0.0 for i, m in enumerate(g.sub_masks)},
            "curve": [[e, p] for e, p in zip(self.pod_curve.edges_m, self.pod_curve.pod)],
        }

    def _detectable_metrics(self, t_ns=None, pos=None, gimbal=None) -> dict | None:
        """Coverage counted only where the target would have been detectable, and the detectable
        part of one frame at the mission altitude and search gimbal pitch beside the footprint;
        ``pod``: the measured POD curve mapped over the flown passes (:meth:`pod_map`): its mean
        over the region and the share of the region at POD >= 0.95."""
        pod = self._pod_metrics(t_ns, pos, gimbal) if t_ns is not None else None
        if self.detect_grid is None:
            return None if pod is None else {"pod": pod}
        d, res = self.detectable, self.detect_grid.result()
        plan = self.plan
        _, area = d.local(plan.altitude_m, plan.gimbal_pitch_rad)
        return {
            "pod": pod,
            "fraction": res.total,
            "per_uav": {str(i + 1): f for i, f in enumerate(res.per_subarea)},
            "min_px": d.min_px,
            "target_height_m": d.height_m,
            "target_width_m": d.width_m,
            "frame_area_m2": area,
            "footprint_area_m2": float(ground_footprint((0.0, 0.0, plan.altitude_m), 0.0, plan.gimbal_pitch_rad,
                                                        plan.camera).area),
        }

    # ----- pictures -----
    def map_rgb(self, covered: np.ndarray | None = None, stride: int = 1, outlines: bool = True) -> np.ndarray:
        """RGB picture of the coverage map at every ``stride``-th cell, north up: seen (green),
        detectable (dark green, when evaluated and ``covered`` is None), missed (red), outside the
        region (grey), sub-area outlines (dark, ``outlines``). ``covered``: a map already taken at
        that stride."""
        import cv2

        g = self.grid
        s = stride
        inside = g.inside[::s, ::s]
        cov = (g.covered & g.inside)[::s, ::s] if covered is None else covered
        img = np.empty(cov.shape + (3,), dtype=np.uint8)
        img[:] = _rgb(COLORS["outside"])
        img[inside] = _rgb(COLORS["missed"])
        img[cov] = _rgb(COLORS["seen"])
        if covered is None and self.detect_grid is not None:
            img[(self.detect_grid.covered & g.inside)[::s, ::s]] = _rgb(COLORS["detectable"])
        for task in self.plan.tasks if outlines else ():
            q = (np.asarray(task.subarea.exterior.coords) - (g.x0, g.y0)) / (g.cell_m * s)
            cv2.polylines(img, [np.round(q).astype(np.int32)], True, _rgb(COLORS["region"]), 1)
        return img[::-1].copy()  # row 0 is the south edge: flip so north is up

    def write_png(self, path: Path, pos: np.ndarray | None = None, title: str = "Search coverage",
                  subtitle: str = "") -> Path:
        """coverage.png: the map in world ENU metres (north up, scale bar, north arrow), the
        region, its keep-out zones, each UAV's sub-area and flown path (``pos`` (T, n, 3) [m]; the
        paths are drawn above the keep-outs, so a path through one shows, and every entry into a
        keep-out is marked with a red cross), and a legend with the covered fractions."""
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch
        from matplotlib.patches import Polygon as MplPolygon

        g = self.grid
        res = g.result()
        det = self.detect_grid.result() if self.detect_grid is not None else None
        x0, y0 = g.x0, g.y0
        x1, y1 = x0 + g.nx * g.cell_m, y0 + g.ny * g.cell_m
        # The view: the region and whatever of the paths lies around it (take-off, turns outside),
        # with room at the top and bottom for the north arrow and the scale bar.
        span = max(x1 - x0, y1 - y0)
        lo, hi = np.array([x0, y0]), np.array([x1, y1])
        if pos is not None and len(pos):
            lo = np.minimum(lo, pos[:, :, :2].reshape(-1, 2).min(axis=0))
            hi = np.maximum(hi, pos[:, :, :2].reshape(-1, 2).max(axis=0))
        lo, hi = lo - (0.03 * span, 0.09 * span), hi + (0.03 * span, 0.09 * span)
        aspect = (hi[1] - lo[1]) / (hi[0] - lo[0])
        width = 7.5
        fig, ax = plotting.new_figure(width, min(11.0, max(3.5, (width - 1.0) * aspect + 1.9)))
        # The cell map, at most about 1600 cells a side (a finer one only costs drawing time).
        stride = max(1, math.ceil(max(g.nx, g.ny) / 1600))
        ax.imshow(self.map_rgb(stride=stride, outlines=False), extent=(x0, x1, y0, y1), origin="upper",
                  interpolation="nearest", zorder=1)
        region = self.plan.region
        for ring in region.interiors:  # keep-out zones
            ax.add_patch(MplPolygon(np.asarray(ring.coords), closed=True, facecolor=COLORS["keep_out"],
                                    edgecolor="black", hatch="///", lw=0.8, alpha=0.85, zorder=3))
        ax.add_patch(MplPolygon(np.asarray(region.exterior.coords), closed=True, fill=False,
                                edgecolor=COLORS["region"], lw=1.6, zorder=4))
        for i, task in enumerate(self.plan.tasks):
            xy = np.asarray(task.subarea.exterior.coords)
            ax.plot(xy[:, 0], xy[:, 1], color=COLORS["region"], lw=0.8, ls=(0, (4, 3)), zorder=4)
            c = task.subarea.representative_point()
            ax.annotate(f"UAV {i + 1}", (c.x, c.y), ha="center", va="center", fontsize=plotting.FONT_SIZE - 1,
                        color="#111111", zorder=6,
                        bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none",
                              "alpha": 0.6})
        handles = [Patch(facecolor=COLORS["seen"], edgecolor="#777777", label=f"seen: {100 * res.total:.2f} %")]
        if det is not None:
            handles.append(Patch(facecolor=COLORS["detectable"], edgecolor="#777777",
                                 label=f"target detectable: {100 * det.total:.2f} %"))
        handles.append(Patch(facecolor=COLORS["missed"], edgecolor="#777777",
                             label=f"missed: {100 * (1 - res.total):.2f} %"))
        if len(region.interiors):
            handles.append(Patch(facecolor=COLORS["keep_out"], edgecolor="black", hatch="///", label="keep-out"))
        handles.append(Line2D([], [], color=COLORS["region"], lw=1.6, label="region"))
        handles.append(Line2D([], [], color=COLORS["region"], lw=0.8, ls=(0, (4, 3)), label="sub-area"))
        if pos is not None and len(pos):
            every = max(1, len(pos) // 20000)
            for u in range(pos.shape[1]):
                col = plotting.uav_color(u + 1)
                ax.plot(pos[::every, u, 0], pos[::every, u, 1], color=col, lw=0.9, alpha=0.95, zorder=5)
                ax.plot(pos[0, u, 0], pos[0, u, 1], marker="o", ms=3.5, color=col, zorder=6)
            n = pos.shape[1]
            handles.append(Line2D([], [], color=plotting.uav_color(1), lw=1.2, marker="o", ms=3.5,
                                  label="flown path, start" + (f" (UAV 1-{n}, one colour each)" if n > 1 else "")))
            if len(region.interiors):
                ko = keep_out_flight(np.arange(len(pos)), pos, self.plan)
                entries = [xy for v in ko["entry_xy"].values() for xy in v]
                if entries:
                    e = np.asarray(entries)
                    ax.plot(e[:, 0], e[:, 1], ls="none", marker="X", ms=9, mfc="#ff2020", mec="black", mew=0.8,
                            zorder=7)
                total = sum(ko["inside_keep_out_m"].values())
                handles.append(Line2D([], [], ls="none", marker="X", ms=8, mfc="#ff2020", mec="black",
                                      label=f"keep-out entries: {sum(ko['entries'].values())} ({total:.1f} m inside)"))
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_facecolor(COLORS["outside"])
        ax.set_xlabel("East [m]")
        ax.set_ylabel("North [m]")
        ax.grid(True, color="white", lw=0.5, alpha=0.7, zorder=2)
        plotting.scale_bar(ax, float(hi[0] - lo[0]), loc="lower right")
        plotting.north_arrow(ax)
        if not subtitle:
            subtitle = f"{res.samples} camera frames, {g.cell_m:g} m cells"
            if det is not None:
                subtitle += f"; detectable: the target's image box >= {self.detectable.min_px:g} px"
        plotting.title(ax, title, subtitle)
        plotting.legend(ax, handles, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, borderaxespad=0.0)
        return plotting.save(fig, path)

    def map_px(self, xy: np.ndarray) -> np.ndarray:
        """World x/y (k, 2) [m, ENU] to the pixel coordinates (k, 2) of the map pictures
        (:meth:`map_rgb` at ``snapshot_stride``, north up: x right, y down from the north edge)."""
        g = self.grid
        m_px = g.cell_m * self.snapshot_stride
        rows = g.inside[::self.snapshot_stride].shape[0]
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.column_stack([(xy[:, 0] - g.x0) / m_px, rows - (xy[:, 1] - g.y0) / m_px])

    def log_snapshots(self, viz) -> None:
        """The coverage maps taken since the last call, each at its time (then dropped here)."""
        if not viz.enabled:
            return
        s = self.snapshot_stride
        n_in = max(1, int(self.grid.inside[::s, ::s].sum()))
        for t_ns, cov in self.snapshots:
            viz.at(t_ns)
            viz.coverage_map(np.ascontiguousarray(self.map_rgb(covered=cov, stride=s, outlines=False)),
                             float(cov.sum()) / n_in)
        self.snapshots.clear()

    def log_rerun(self, viz) -> None:
        """Sub-areas and planned paths (static, in 3D and on the map), and the coverage maps not
        logged yet (:meth:`log_snapshots`), at most ``snapshot_max_side_px`` a side (a full 0.5 m
        map of 1 km is 12 MB a picture)."""
        if not viz.enabled:
            return
        viz.search_plan([np.asarray(t.subarea.exterior.coords) for t in self.plan.tasks],
                        [np.asarray(t.plan.waypoints) for t in self.plan.tasks], self.plan.altitude_m, self.map_px)
        self.log_snapshots(viz)


def _rgb(hex_color: str) -> tuple[int, int, int]:
    h = hex_color.lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)

"""Search coverage of a finished run, from the world's true UAV poses and the camera model.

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
and a coverage layer in the Rerun recording.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from shared.camera import ground_footprint
from shared.scenario import Target
from services.gcs.search import SearchPlan
from services.world.coverage import CoverageGrid, DetectableFootprint

log = logging.getLogger(__name__)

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


def detectable_footprint(sc, camera) -> DetectableFootprint | None:
    """The scenario's detectable-footprint model (``search.detect_min_px``), sized for its first
    target (:attr:`shared.scenario.Target.extent_m`)."""
    if sc.search.detect_min_px is None:
        return None
    height, width = sc.targets[0].extent_m if sc.targets else Target().extent_m
    return DetectableFootprint(camera, sc.search.detect_min_px, height, width)


class SearchEvaluation:
    """Accumulates camera frames over the run's true trajectory and reports coverage."""

    def __init__(self, plan: SearchPlan, cell_m: float, detectable: DetectableFootprint | None = None):
        self.plan = plan
        self.grid = CoverageGrid(plan.region, cell_m, [t.subarea for t in plan.tasks])
        # Coverage counted only where a target would have been detectable (None: not evaluated).
        self.detectable = detectable
        self.detect_grid = (CoverageGrid(plan.region, cell_m, [t.subarea for t in plan.tasks])
                            if detectable is not None else None)
        self.snapshots: list[tuple[int, np.ndarray]] = []  # (sim_time_ns, covered & inside)

    def run(self, t_ns: np.ndarray, pos: np.ndarray, quat: np.ndarray, gimbal: np.ndarray,
            snapshot_every_s: float = SNAPSHOT_EVERY_S) -> None:
        cam = self.plan.camera
        fps = cam.fps
        if len(t_ns) < 2:
            return
        yaw = _yaw(quat)
        t = t_ns.astype(np.float64)
        frame_ns = np.arange(0.0, t[-1] + 1.0, 1e9 / fps)
        idx = np.clip(np.searchsorted(t, frame_ns, side="right") - 1, 0, len(t) - 2)
        a = (frame_ns - t[idx]) / (t[idx + 1] - t[idx])
        next_snap = snapshot_every_s * 1e9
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
            if frame_ns[f] >= next_snap:
                self.snapshots.append((int(frame_ns[f]), self.grid.covered & self.grid.inside))
                next_snap += snapshot_every_s * 1e9
        self.snapshots.append((int(frame_ns[-1]), self.grid.covered & self.grid.inside))

    def metrics(self, t_ns: np.ndarray, pos: np.ndarray) -> dict:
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
            "detectable": self._detectable_metrics(),
        }

    def _detectable_metrics(self) -> dict | None:
        """Coverage counted only where the target would have been detectable, and the detectable
        part of one frame at the mission altitude and search gimbal pitch beside the footprint."""
        if self.detect_grid is None:
            return None
        d, res = self.detectable, self.detect_grid.result()
        plan = self.plan
        _, area = d.local(plan.altitude_m, plan.gimbal_pitch_rad)
        return {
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
    def image(self, covered: np.ndarray | None = None, pos: np.ndarray | None = None) -> np.ndarray:
        """BGR picture of the coverage map, north up: seen (green), missed (red), outside (grey),
        sub-area outlines (white) and flown paths (blue)."""
        import cv2

        g = self.grid
        cov = (g.covered & g.inside) if covered is None else covered
        img = np.empty(cov.shape + (3,), dtype=np.uint8)
        img[:] = (70, 70, 70)
        img[g.inside] = (60, 60, 220)
        img[cov] = (90, 190, 90)

        def px(xy: np.ndarray) -> np.ndarray:
            q = (np.asarray(xy, dtype=float) - (g.x0, g.y0)) / g.cell_m
            return np.round(q).astype(np.int32)

        if pos is not None:
            for u in range(pos.shape[1]):
                cv2.polylines(img, [px(pos[::5, u, :2])], False, (200, 120, 40), 1)
        for task in self.plan.tasks:
            cv2.polylines(img, [px(np.asarray(task.subarea.exterior.coords))], True, (255, 255, 255), 2)
        return img[::-1].copy()  # row 0 is the south edge: flip so north is up

    def write_png(self, path: Path, pos: np.ndarray | None = None) -> None:
        import cv2

        if not cv2.imwrite(str(path), self.image(pos=pos)):
            raise OSError(f"cannot write {path}")

    def log_rerun(self, viz, max_side_px: int = 500) -> None:
        """Sub-areas and planned paths (static), and the coverage map every SNAPSHOT_EVERY_S,
        downsampled to at most ``max_side_px`` (a full 0.5 m map of 1 km is 12 MB a picture)."""
        if not viz.enabled:
            return
        viz.search_plan([np.asarray(t.subarea.exterior.coords) for t in self.plan.tasks],
                        [np.asarray(t.plan.waypoints) for t in self.plan.tasks], self.plan.altitude_m)
        n_in = max(1, int(self.grid.inside.sum()))
        stride = max(1, math.ceil(max(self.grid.inside.shape) / max_side_px))
        for t_ns, cov in self.snapshots:
            viz.at(t_ns)
            rgb = self.image(covered=cov)[::stride, ::stride, ::-1]
            viz.coverage_map(np.ascontiguousarray(rgb), float(cov.sum()) / n_in)

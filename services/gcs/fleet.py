"""Fleet-wide targets: the UAVs' track reports fused into one list of targets, one tracking UAV each.

Pure (no Zenoh, no files, no clock but the reports' ``sim_time_ns``); the GCS
feeds it what it hears (services/gcs/service.py). Frames and units: world ENU
(x, y) [m], velocities [m/s], covariances [m^2], times integer [ns].

* A :class:`TrackReport` is one UAV's estimate of one of its tracks
  (``track_id``; 0 for the single-target tracker's one target), with its
  covariance (None: ``default_std_m`` per axis).
* Fusion: a report of a (UAV, track) pair already bound to a fleet target
  updates that target. Another one is gated against every fleet target
  predicted to the report's time (constant velocity; the covariance grows by
  ``speed_std_mps`` per second per axis): squared Mahalanobis distance of the
  difference with covariance S = P_target + P_report, gate ``gate_d2`` (the
  chi-square 2-dof 0.99 quantile). The nearest in-gate target of the same
  kind that the reporting UAV does not already hold under another track takes
  it (the same walker seen by two UAVs is one target); none: a new fleet
  target (its id counts from 1, never reused). The target's estimate is the
  information-weighted mean of each holder's latest report predicted to now.
* Holders: a (UAV, track) pair holds a target while its latest report is at
  most ``hold_s`` old and not 'lost'.
* Assignment (:meth:`FleetTargets.assign`): at most one tracking UAV per
  target, at most one target per UAV. The UAV already assigned keeps its
  target while it holds it; otherwise the holder that has held it longest
  (then the lower UAV id); a target no UAV holds (found, then given up, or
  seen by a UAV busy with another) goes to the nearest free UAV (not assigned,
  in the candidates the caller names: its searching UAVs); a UAV already sent
  for it keeps it while it is free or holds only targets other UAVs keep. Every other holder
  is to release the target (:attr:`Assignment.release`) and go back to search.
* Orders (:meth:`FleetTargets.orders`): what the GCS tells each UAV after an
  assignment (shared.messages.FleetOrder): its target and its own track of it,
  or the estimate to fly to when dispatched; the tracks it is to let go.
* ``found``: fleet targets ever reported; :meth:`FleetTargets.all_found` says
  whether they number the expected count (``search.expected_targets``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

_NS = 1_000_000_000


@dataclass(frozen=True)
class TrackReport:
    """One UAV's estimate of one of its tracks at ``sim_time_ns``; ``status`` 'tracking' or 'lost'."""

    uav_id: int
    track_id: int
    sim_time_ns: int
    position_xy_m: tuple[float, float]
    velocity_xy_mps: tuple[float, float] = (0.0, 0.0)
    cov_m2: tuple[tuple[float, float], tuple[float, float]] | None = None
    kind: str = ""
    status: str = "tracking"


@dataclass
class FleetTarget:
    """One fleet target: its id, kind, when it was first reported, and each holder's latest report."""

    target_id: int
    kind: str
    found_ns: int
    reports: dict[tuple[int, int], TrackReport] = field(default_factory=dict)
    held_since_ns: dict[tuple[int, int], int] = field(default_factory=dict)
    assigned_uav: int | None = None
    last_ns: int = 0


@dataclass(frozen=True)
class Assignment:
    """The result of :meth:`FleetTargets.assign`: {target id: UAV} (``tracker``), the UAVs newly given a
    target they do not hold (``dispatch``: {UAV: target id}, to fly to it) and the (UAV, target id)
    holders that are to let go (``release``)."""

    tracker: dict[int, int]
    dispatch: dict[int, int]
    release: tuple[tuple[int, int], ...]


class FleetTargets:
    """The fleet's targets from the UAVs' track reports (module docstring)."""

    def __init__(self, gate_d2: float = 9.21, default_std_m: float = 2.0, speed_std_mps: float = 1.0,
                 hold_s: float = 5.0):
        if not (gate_d2 > 0 and default_std_m > 0 and speed_std_mps >= 0 and hold_s > 0):
            raise ValueError("gate_d2, default_std_m and hold_s must be positive, speed_std_mps >= 0")
        self.gate_d2 = gate_d2
        self.default_std_m = default_std_m
        self.speed_std_mps = speed_std_mps
        self.hold_ns = int(hold_s * _NS)
        self.targets: dict[int, FleetTarget] = {}
        self._bound: dict[tuple[int, int], int] = {}  # (uav, track) -> fleet target id
        self._next = 1

    # ------------------------------------------------------------------ fusion
    def _cov(self, r: TrackReport) -> np.ndarray:
        if r.cov_m2 is None:
            return self.default_std_m ** 2 * np.eye(2)
        c = np.array(r.cov_m2, dtype=float)
        return 0.5 * (c + c.T) + 1e-6 * np.eye(2)

    def _predict(self, r: TrackReport, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        dt = max(0.0, (t_ns - r.sim_time_ns) / _NS)
        x = np.array(r.position_xy_m) + dt * np.array(r.velocity_xy_mps)
        return x, self._cov(r) + (self.speed_std_mps * dt) ** 2 * np.eye(2)

    def estimate(self, target_id: int, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """(position (2,) [m], covariance (2, 2) [m^2]) of a fleet target at ``t_ns``: the
        information-weighted mean of its holders' latest reports (of every report it had when none
        holds it now), each predicted to ``t_ns``."""
        tg = self.targets[target_id]
        live = [r for k, r in tg.reports.items() if self._holds(k, tg, t_ns)] or list(tg.reports.values())
        info = np.zeros((2, 2))
        vec = np.zeros(2)
        for r in live:
            x, p = self._predict(r, t_ns)
            i = np.linalg.inv(p)
            info += i
            vec += i @ x
        cov = np.linalg.inv(info)
        return cov @ vec, cov

    def _holds(self, key: tuple[int, int], tg: FleetTarget, t_ns: int) -> bool:
        r = tg.reports.get(key)
        return r is not None and r.status != "lost" and t_ns - r.sim_time_ns <= self.hold_ns

    def update(self, r: TrackReport) -> int:
        """Fuse one report; the id of the fleet target it went to."""
        key = (r.uav_id, r.track_id)
        tid = self._bound.get(key)
        if tid is None:
            tid = self._gate(r)
        if tid is None:
            tid = self._next
            self._next += 1
            self.targets[tid] = FleetTarget(tid, r.kind, r.sim_time_ns)
        tg = self.targets[tid]
        self._bound[key] = tid
        if r.status == "lost":
            tg.held_since_ns.pop(key, None)
        elif not self._holds(key, tg, r.sim_time_ns):
            tg.held_since_ns[key] = r.sim_time_ns
        tg.reports[key] = r
        tg.last_ns = max(tg.last_ns, r.sim_time_ns)
        if not tg.kind:
            tg.kind = r.kind
        return tid

    def _gate(self, r: TrackReport) -> int | None:
        if r.status == "lost":
            return None
        best, best_d2 = None, self.gate_d2
        z, pz = np.array(r.position_xy_m), self._cov(r)
        for tid in sorted(self.targets):
            tg = self.targets[tid]
            if tg.kind and r.kind and tg.kind != r.kind:
                continue
            # a UAV's two tracks are two targets as far as it can tell: not fused onto one
            if any(k[0] == r.uav_id and self._holds(k, tg, r.sim_time_ns) for k in tg.reports):
                continue
            x, p = self.estimate(tid, r.sim_time_ns)
            y = z - x
            d2 = float(y @ np.linalg.solve(p + pz, y))
            if d2 <= best_d2:
                best, best_d2 = tid, d2
        return best

    # ------------------------------------------------------------------ queries
    @property
    def found(self) -> int:
        """Fleet targets ever reported [count]."""
        return len(self.targets)

    def all_found(self, expected: int | None) -> bool:
        """Whether ``expected`` targets have been found (never when unknown, None)."""
        return expected is not None and self.found >= expected

    def holders(self, target_id: int, t_ns: int) -> list[int]:
        """UAVs holding fleet target ``target_id`` at ``t_ns``, longest-held first."""
        tg = self.targets[target_id]
        keys = [k for k in tg.reports if self._holds(k, tg, t_ns)]
        keys.sort(key=lambda k: (tg.held_since_ns.get(k, tg.reports[k].sim_time_ns), k))
        out = []
        for k in keys:
            if k[0] not in out:
                out.append(k[0])
        return out

    def assign(self, t_ns: int, free_uavs: Mapping[int, tuple[float, float]] | None = None) -> Assignment:
        """Assign at most one tracking UAV per target (module docstring); ``free_uavs``: {UAV: (x, y)
        [m]} that may be sent to a target nobody holds (searching UAVs)."""
        free = dict(free_uavs or {})
        busy: set[int] = set()
        tracker: dict[int, int] = {}
        dispatch: dict[int, int] = {}
        release: list[tuple[int, int]] = []
        order = sorted(self.targets, key=lambda i: (self.targets[i].found_ns, i))
        for tid in order:  # keep or give targets to their holders first
            tg = self.targets[tid]
            hs = [u for u in self.holders(tid, t_ns) if u not in busy]
            keep = tg.assigned_uav if tg.assigned_uav in hs else (hs[0] if hs else None)
            if keep is not None:
                tracker[tid] = keep
                busy.add(keep)
        # A UAV holding only targets others keep is free for its own dispatch (on its way to it, its
        # tracker took up another UAV's target first).
        holding = {u for tid in order for u in self.holders(tid, t_ns)}
        for tid in order:  # targets nobody holds: the nearest free UAV
            if tid in tracker:
                continue
            cand = {u: xy for u, xy in free.items() if u not in busy}
            tg = self.targets[tid]
            if tg.assigned_uav is not None and tg.assigned_uav not in busy and \
                    (tg.assigned_uav in cand or tg.assigned_uav in holding) and \
                    t_ns - tg.last_ns <= self.hold_ns * 12:
                tracker[tid] = tg.assigned_uav  # already on its way
                busy.add(tg.assigned_uav)
                continue
            if not cand:
                continue
            x, _ = self.estimate(tid, t_ns)
            u = min(cand, key=lambda v: (math.dist(cand[v], (float(x[0]), float(x[1]))), v))
            tracker[tid] = u
            dispatch[u] = tid
            busy.add(u)
        for tid in order:
            tg = self.targets[tid]
            tg.assigned_uav = tracker.get(tid, tg.assigned_uav)
            for u in self.holders(tid, t_ns):
                if tracker.get(tid) != u:
                    release.append((u, tid))
        return Assignment(tracker, dispatch, tuple(release))

    def orders(self, a: Assignment, t_ns: int, uavs) -> dict[int, dict]:
        """Each of ``uavs``' order after assignment ``a`` (the fields of shared.messages.FleetOrder
        but ``uav_id`` and ``sim_time_ns``): its target (``target_id``, None: search), its own track
        of it (``track_id``: the latest report among its holding tracks; None: dispatched), the
        fleet estimate at ``t_ns`` and the velocity of the target's latest report, and its holding
        tracks of targets assigned to others (``release_track_ids``, ascending)."""
        mine = {u: tid for tid, u in a.tracker.items()}
        out = {}
        for u in sorted(uavs):
            order = {"target_id": None, "track_id": None, "target_position_m": None, "target_velocity_m_s": None,
                     "release_track_ids": ()}
            tid = mine.get(u)
            if tid is not None:
                tg = self.targets[tid]
                held = [r for k, r in tg.reports.items() if k[0] == u and self._holds(k, tg, t_ns)]
                x, _ = self.estimate(tid, t_ns)
                last = max(tg.reports.values(), key=lambda r: (r.sim_time_ns, r.uav_id, r.track_id))
                order.update(target_id=tid, target_position_m=(float(x[0]), float(x[1]), 0.0),
                             target_velocity_m_s=(float(last.velocity_xy_mps[0]), float(last.velocity_xy_mps[1]), 0.0))
                if held:
                    order["track_id"] = max(held, key=lambda r: (r.sim_time_ns, r.track_id)).track_id
            rel = set()
            for ru, rtid in a.release:
                if ru == u and rtid != tid:
                    tg = self.targets[rtid]
                    rel.update(k[1] for k in tg.reports if k[0] == u and self._holds(k, tg, t_ns))
            order["release_track_ids"] = tuple(sorted(rel))
            out[u] = order
        return out

    def summary(self, t_ns: int) -> list[dict]:
        """JSON-ready: per fleet target its id, kind, when found [s], estimate at ``t_ns`` [m], the
        (UAV, track) pairs that ever reported it, its holders now and its assigned UAV."""
        out = []
        for tid in sorted(self.targets):
            tg = self.targets[tid]
            x, p = self.estimate(tid, t_ns)
            out.append({"target_id": tid, "kind": tg.kind, "found_s": tg.found_ns / _NS,
                        "position_m": [float(x[0]), float(x[1])], "std_m": float(math.sqrt(max(np.linalg.eigvalsh(p)))),
                        "reported_by": [list(k) for k in sorted(tg.reports)], "holders": self.holders(tid, t_ns),
                        "assigned_uav": tg.assigned_uav})
        return out


def reports_from_briefs(uav_id: int, sim_time_ns: int, briefs: Sequence) -> list[TrackReport]:
    """TrackReports of a TrackerReport's / TracksReport's ``tracks`` (shared.messages.TrackBrief)."""
    out = []
    for b in briefs:
        xx, xy, yy = b.position_cov_m2
        out.append(TrackReport(uav_id, int(b.track_id), int(b.last_update_ns or sim_time_ns),
                               (float(b.position_m[0]), float(b.position_m[1])),
                               (float(b.velocity_m_s[0]), float(b.velocity_m_s[1])), ((xx, xy), (xy, yy)), b.kind))
    return out

"""Multi-target tracking on the ground plane, built from small roles (after Stone Soup's).

Frames and units as in :mod:`services.tracker.estimator`: world ENU [m, m/s] on
z = 0, integer ``sim_time_ns``; nothing random, no wall clock. A frame of
ground measurements goes through four roles, each a small class that can be
replaced on its own (Stone Soup names the same split predictor, data
associator, initiator and deleter):

* :class:`KalmanPredictor` moves every track to the frame time with the
  estimator's motion model (:class:`services.tracker.estimator.Track`, the
  single-target tracker's filter, unchanged).
* :class:`GnnAssociator` is global nearest neighbour: among the pairs whose
  squared Mahalanobis distance is within the chi-square gate (2 dof,
  ``gate_probability``), the one-to-one assignment of measurements to tracks
  that minimises the summed d^2, a track left without one costing the gate
  (so a far measurement is never taken when leaving the track unassigned is
  cheaper). It is solved exactly by the Hungarian method
  (``scipy.optimize.linear_sum_assignment``, or :func:`hungarian` without
  scipy). Measurements and tracks of different ``kind`` never pair. Confirmed
  tracks are associated first, tentative tracks with what is left.
  *Ambiguity* (where two walkers cross): when swapping what two confirmed
  tracks got (a measurement each, or one and none, or one measurement between
  them) would cost less than ``ambiguity_d2`` more in summed d^2, neither
  track is updated in that frame: both coast on their velocities through the
  crossing instead of being pulled onto the other walker (a GNN that commits
  on noise swaps identities about a third of the time at a right-angle
  crossing with 0.3 m measurement noise; JPDA would blend instead). The
  measurements they left start no track.
* :class:`MofNInitiator` starts a tentative track on every measurement left
  over that is not inside a confirmed track's gate (a duplicate detection of
  a target already tracked) and confirms it after ``confirm_hits`` (M) hits in
  its last ``confirm_window`` (N) frames, once it is ``confirm_min_age_s``
  old, in a frame in which it took a measurement; it drops a tentative track
  as soon as it can no longer reach M in the window.
* :class:`CoastDeleter` deletes a confirmed track after ``max_coast_s``
  without an update, or when its larger position std exceeds
  ``max_position_std_m``.

Identity: a confirmed track keeps its id for its whole life; ids are never
reused. Re-acquisition as in the single-target tracker: a confirmed track that
has coasted for more than ``reacquire_after_s`` takes no single measurement
(its gate is wide: clutter or the other walker would pull it); the first
tentative track to reach M hits inside its gate is taken over by it: the
confirmed track keeps its id, and its state becomes the fusion of its own
(predicted) and the tentative track's (:func:`fuse_into`, so it keeps the
velocity it had: after two walkers crossed, the young track's velocity is not
yet known and would swap them); the closest coasting track (d^2) first when
several could take it.

With one target in view and no clutter :class:`MultiTargetTracker` confirms
its track in the same frame as :class:`services.tracker.estimator.TargetTracker`
and follows it with the same filter; it is a separate class, and the
single-target tracker, which single-target scenarios run, is untouched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from shared.assignment import hungarian  # noqa: F401 (re-exported)
from shared.assignment import solve as _solve
from services.tracker.detector import Detection, FrameContext, TargetExtent
from services.tracker.estimator import (EstimatorConfig, Measurement, Track, TrackStatus, _cov, _xyz,
                                        measurement_from_detection)

_NS = 1_000_000_000
#: Cost of a pair outside the gate in the assignment problem: never chosen while a dummy is cheaper.
_FORBIDDEN = 1.0e12


def fuse_into(track: Track, other: Track) -> None:
    """Replace ``track``'s state by the information-weighted fusion of it and ``other``'s (both at the
    same time): P = (P1^-1 + P2^-1)^-1, x = P (P1^-1 x1 + P2^-1 x2). Right for a coasting track and a
    tentative track started after its last update (their errors are independent): the fused track
    keeps the velocity its history gave it, which the young track does not know yet."""
    p1, p2 = track.kf.P, other.kf.P
    try:
        i1, i2 = np.linalg.inv(p1), np.linalg.inv(p2)
        p = np.linalg.inv(i1 + i2)
    except np.linalg.LinAlgError:
        track.kf.x, track.kf.P = other.kf.x.copy(), other.kf.P.copy()
        return
    track.kf.x = p @ (i1 @ track.kf.x + i2 @ other.kf.x)
    track.kf.P = 0.5 * (p + p.T)


class MTrack(Track):
    """A :class:`Track` with what several targets need: its ``kind`` (None: any), the estimator
    configuration of its motion model (``model_config``, the process noise of its kind) and the time
    it was confirmed (``confirmed_ns``, None while tentative)."""

    def __init__(self, track_id: int, meas: Measurement, sim_time_ns: int, config: EstimatorConfig,
                 kind: str | None = None):
        super().__init__(track_id, meas, sim_time_ns, config)
        self.kind = kind
        self.model_config = config
        self.confirmed_ns: int | None = None


def _kinds_match(a: str | None, b: str | None) -> bool:
    return a is None or b is None or a == b


@dataclass(frozen=True)
class KalmanPredictor:
    """Moves tracks to a frame time with ``config``'s motion model (the estimator's Kalman filter)."""

    config: EstimatorConfig

    def predict(self, tracks: Sequence[Track], sim_time_ns: int) -> None:
        for tr in tracks:
            tr.predict_to(sim_time_ns, getattr(tr, "model_config", self.config))


@dataclass(frozen=True)
class GnnAssociator:
    """Global nearest neighbour with Mahalanobis gating (module docstring); ``gate_d2`` is the gate on
    the squared Mahalanobis distance (the chi-square 2-dof quantile)."""

    gate_d2: float

    def distances(self, tracks: Sequence[Track], meas: Sequence[Measurement],
                  kinds: Sequence[str | None] | None = None) -> np.ndarray:
        """d^2 (n_tracks, n_meas) of each measurement from each track's prediction; inf where the kinds
        differ (``kinds``: one per measurement, None: any)."""
        d2 = np.full((len(tracks), len(meas)), np.inf)
        for a, tr in enumerate(tracks):
            for b, mm in enumerate(meas):
                if kinds is None or _kinds_match(getattr(tr, "kind", None), kinds[b]):
                    d2[a, b] = tr.mahalanobis2(mm)
        return d2

    def associate(self, tracks: Sequence[Track], meas: Sequence[Measurement],
                  kinds: Sequence[str | None] | None = None) -> dict[int, int]:
        """{track index: measurement index}: the gated assignment of least summed d^2, a track left
        unassigned costing ``gate_d2`` (module docstring)."""
        n, m = len(tracks), len(meas)
        if n == 0 or m == 0:
            return {}
        d2 = self.distances(tracks, meas, kinds)
        cost = np.full((n, m + n), _FORBIDDEN)
        cost[:, :m] = np.where(d2 <= self.gate_d2, d2, _FORBIDDEN)
        cost[np.arange(n), m + np.arange(n)] = self.gate_d2  # "no measurement" for track a
        rows, cols = _solve(cost)
        return {int(r): int(c) for r, c in zip(rows, cols) if c < m and cost[r, c] < _FORBIDDEN}

    def ambiguous(self, tracks: Sequence[Track], meas: Sequence[Measurement], pairs: dict[int, int],
                  margin_d2: float, kinds: Sequence[str | None] | None = None) -> set[int]:
        """Track indices whose assignment in ``pairs`` is ambiguous: swapping what two tracks got (a
        measurement, or none at the gate's cost) costs less than ``margin_d2`` more in summed d^2,
        the swapped pairs in their gates. Both tracks of such a swap are returned (0: none)."""
        if margin_d2 <= 0 or len(tracks) < 2 or not pairs:
            return set()
        d2 = self.distances(tracks, meas, kinds)
        g = self.gate_d2

        def c(a: int, b: int | None) -> float:
            if b is None:
                return g
            return float(d2[a, b]) if d2[a, b] <= g else math.inf

        out: set[int] = set()
        n = len(tracks)
        for a in range(n):
            for b in range(a + 1, n):
                ma, mb = pairs.get(a), pairs.get(b)
                if ma is None and mb is None:
                    continue
                if c(a, mb) + c(b, ma) - (c(a, ma) + c(b, mb)) < margin_d2:
                    out.update((a, b))
        return out


@dataclass(frozen=True)
class MofNInitiator:
    """M-of-N confirmation of tentative tracks (module docstring)."""

    confirm_hits: int
    confirm_window: int
    confirm_min_age_s: float

    def ready(self, track: Track, sim_time_ns: int, updated: bool) -> bool:
        """Whether tentative ``track`` may be confirmed now (``updated``: it took a measurement this frame)."""
        return (updated and sum(track.hits) >= self.confirm_hits
                and sim_time_ns - track.born_ns >= int(self.confirm_min_age_s * _NS))

    def hopeless(self, track: Track) -> bool:
        """Whether tentative ``track`` can no longer reach M hits in its window."""
        return sum(1 for h in track.hits if not h) > self.confirm_window - self.confirm_hits


@dataclass(frozen=True)
class CoastDeleter:
    """Deletes confirmed tracks that coasted too long or grew too uncertain (module docstring)."""

    max_coast_s: float
    max_position_std_m: float

    def delete(self, track: Track, sim_time_ns: int) -> bool:
        return ((sim_time_ns - track.last_update_ns) / _NS > self.max_coast_s
                or track.position_std_max_m() > self.max_position_std_m)


@dataclass(frozen=True)
class TrackEstimate:
    """One confirmed track in one frame. World ENU [m, m/s], z = 0; covariances of x, y only;
    ``status`` TRACKING (updated this frame) or COASTING; boxes (x, y, w, h) [px] in this frame's
    image when the frame's camera was given: ``measured_box_px`` the detection that updated it,
    ``estimated_box_px`` the track projected at its posterior position. ``confirmed_ns``: when the
    track was confirmed; ``last_update_ns``: its latest measurement update."""

    track_id: int
    status: TrackStatus
    position_enu: tuple[float, float, float]
    velocity_enu: tuple[float, float, float]
    position_cov_m2: tuple[tuple[float, float], tuple[float, float]]
    velocity_cov_m2ps2: tuple[tuple[float, float], tuple[float, float]]
    last_update_ns: int
    confirmed_ns: int
    kind: str | None = None
    measured_position_enu: tuple[float, float, float] | None = None
    measured_box_px: tuple[float, float, float, float] | None = None
    predicted_box_px: tuple[float, float, float, float] | None = None
    estimated_box_px: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class MultiTrackerOutput:
    """The confirmed tracks of one frame, by id (``tracks``), the ids of the confirmed tracks deleted in
    it (``lost_ids``) and the number of tentative tracks (``n_candidates``)."""

    sim_time_ns: int
    tracks: tuple[TrackEstimate, ...] = ()
    lost_ids: tuple[int, ...] = ()
    n_candidates: int = 0

    def track(self, track_id: int | None) -> TrackEstimate | None:
        return next((t for t in self.tracks if t.track_id == track_id), None)

    @property
    def status(self) -> TrackStatus:
        """The frame's status as the single-target tracker states it: TRACKING when any confirmed track
        was updated, COASTING when all coasted, LOST when one was deleted and none is left, else
        CANDIDATE or NONE."""
        if any(t.status is TrackStatus.TRACKING for t in self.tracks):
            return TrackStatus.TRACKING
        if self.tracks:
            return TrackStatus.COASTING
        if self.lost_ids:
            return TrackStatus.LOST
        return TrackStatus.CANDIDATE if self.n_candidates else TrackStatus.NONE


@dataclass(frozen=True)
class MultiTargetConfig:
    """Tuning of :class:`MultiTargetTracker`: the filter, gate and M-of-N of ``estimator`` (the
    single-target tracker's, :class:`EstimatorConfig`), ``max_confirmed`` confirmed tracks at
    most (a further one waits tentative), the ambiguity margin ``ambiguity_d2`` on the summed
    squared Mahalanobis distance (module docstring; 0: never coast on ambiguity), and per target
    kind the process noise's ``accel_std_mps2`` [m/s^2] (``accel_by_kind``; a track of no kind, or
    of a kind not named, has the pedestrian's: a walker turns gently, which keeps two crossing
    walkers' velocities through the crossing, while a car brakes and turns corners).

    Default ``estimator``: the single-target tracker's with the pedestrian's acceleration."""

    def model_config(self, kind: str | None) -> EstimatorConfig:
        """The estimator configuration of a track of ``kind`` (its process noise)."""
        acc = dict(self.accel_by_kind)
        a = acc.get(kind) if kind is not None else None
        a = acc.get("pedestrian", self.estimator.accel_std_mps2) if a is None else a
        return self.estimator if a == self.estimator.accel_std_mps2 else replace(self.estimator, accel_std_mps2=a)

    estimator: EstimatorConfig = field(default_factory=lambda: EstimatorConfig(accel_std_mps2=0.5))
    max_confirmed: int = 16
    ambiguity_d2: float = 9.0
    accel_by_kind: tuple[tuple[str, float], ...] = (("pedestrian", 0.5), ("vehicle", 2.0))

    def __post_init__(self) -> None:
        if self.max_confirmed < 1:
            raise ValueError(f"max_confirmed={self.max_confirmed!r} must be >= 1")
        if not (math.isfinite(self.ambiguity_d2) and self.ambiguity_d2 >= 0):
            raise ValueError(f"ambiguity_d2={self.ambiguity_d2!r} must be >= 0 and finite")


class MultiTargetTracker:
    """Several targets: detections -> ground measurements -> predictor, associator, initiator, deleter.

    Call :meth:`step` once per camera frame with non-decreasing ``sim_time_ns`` (or
    :meth:`step_measurements` on ground measurements). ``extents``: the target shape per kind, used
    to turn a detection of that kind (``kinds`` beside the detections) into a ground measurement;
    with one extent and no kinds it is the single-target tracker's measurement.
    """

    def __init__(self, config: MultiTargetConfig = MultiTargetConfig(),
                 extent: TargetExtent = TargetExtent(), extents: dict[str, TargetExtent] | None = None):
        self.config = config
        cfg = config.estimator
        self.extent = extent
        self.extents = dict(extents or {})
        self.predictor = KalmanPredictor(cfg)
        self.associator = GnnAssociator(cfg.gate_d2)
        self.initiator = MofNInitiator(cfg.confirm_hits, cfg.confirm_window, cfg.confirm_min_age_s)
        self.deleter = CoastDeleter(cfg.max_coast_s, cfg.max_position_std_m)
        self._tracks: list[MTrack] = []
        self._next_id = 1
        self._time_ns: int | None = None

    @property
    def tracks(self) -> tuple[MTrack, ...]:
        return tuple(self._tracks)

    @property
    def confirmed_tracks(self) -> tuple[MTrack, ...]:
        return tuple(t for t in self._tracks if t.confirmed)

    def predicted(self, track_id: int, sim_time_ns: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(position (2,) [m], covariance (2, 2) [m^2]) of confirmed track ``track_id`` predicted to
        ``sim_time_ns`` without changing it; None when there is no such track."""
        from services.tracker.estimator import _model_matrices

        tr = next((t for t in self._tracks if t.confirmed and t.track_id == track_id), None)
        if tr is None:
            return None
        dt_ns = max(0, int(sim_time_ns) - tr.time_ns)
        if dt_ns == 0:
            return tr.position_xy_m, tr.position_cov_m2
        f, q = _model_matrices(tr.model_config, dt_ns)
        return (f @ tr.kf.x)[:2].copy(), (f @ tr.kf.P @ f.T + q)[:2, :2].copy()

    def extent_of(self, kind: str | None) -> TargetExtent:
        return self.extents.get(kind, self.extent) if kind is not None else self.extent

    def step(self, ctx: FrameContext, detections: Sequence[Detection],
             kinds: Sequence[str | None] | None = None) -> MultiTrackerOutput:
        """One frame's detections at camera pose ``ctx``; ``kinds`` (one per detection) names each one's
        target kind (None: the default extent, any track)."""
        kinds = list(kinds) if kinds is not None else [None] * len(detections)
        if len(kinds) != len(detections):
            raise ValueError(f"{len(kinds)} kinds for {len(detections)} detections")
        meas, mk = [], []
        for d, k in zip(detections, kinds):
            mm = measurement_from_detection(d, ctx, self.config.estimator, self.extent_of(k))
            if mm is not None:
                meas.append(mm)
                mk.append(k)
        return self._step(ctx.sim_time_ns, meas, mk, ctx)

    def step_measurements(self, sim_time_ns: int, measurements: Sequence[Measurement],
                          kinds: Sequence[str | None] | None = None,
                          ctx: FrameContext | None = None) -> MultiTrackerOutput:
        """One frame of ground measurements (``kinds`` as in :meth:`step`)."""
        meas = list(measurements)
        kinds = list(kinds) if kinds is not None else [None] * len(meas)
        if len(kinds) != len(meas):
            raise ValueError(f"{len(kinds)} kinds for {len(meas)} measurements")
        return self._step(sim_time_ns, meas, kinds, ctx)

    # ------------------------------------------------------------------ internals
    def _step(self, t_ns: int, meas: list[Measurement], kinds: list[str | None],
              ctx: FrameContext | None) -> MultiTrackerOutput:
        cfg = self.config.estimator
        if not isinstance(t_ns, (int, np.integer)) or isinstance(t_ns, bool):
            raise TypeError(f"sim_time_ns={t_ns!r} must be an integer count of nanoseconds")
        if self._time_ns is not None and t_ns < self._time_ns:
            raise ValueError(f"sim_time_ns={t_ns} goes back in time (previous frame {self._time_ns})")
        t_ns = int(t_ns)
        self._time_ns = t_ns
        self.predictor.predict(self._tracks, t_ns)
        prior = {t.track_id: t.position_xy_m for t in self._tracks}
        gate = cfg.gate_d2
        assigned: dict[int, int] = {}  # track id -> measurement index
        confirmed = [t for t in self._tracks if t.confirmed]
        reacq = [t for t in confirmed if (t_ns - t.last_update_ns) / _NS > cfg.reacquire_after_s]
        active = [t for t in confirmed if t not in reacq]
        # 1. confirmed tracks that are not re-acquiring, jointly; ambiguous pairs coast
        pairs = self.associator.associate(active, meas, kinds)
        ambiguous = self.associator.ambiguous(active, meas, pairs, self.config.ambiguity_d2, kinds)
        for a, b in pairs.items():
            if a not in ambiguous:
                active[a].update(meas[b])
                assigned[active[a].track_id] = b
        held = {pairs[a] for a in ambiguous if a in pairs}  # measurements nobody took: not new tracks
        for t in confirmed:
            t.hits.append(t.track_id in assigned)
        used = set(assigned.values()) | held
        rest = [i for i in range(len(meas)) if i not in used]
        # 2. tentative tracks with what is left
        tentative = [t for t in self._tracks if not t.confirmed]
        for a, b in self.associator.associate(tentative, [meas[i] for i in rest], [kinds[i] for i in rest]).items():
            i = rest[b]
            tentative[a].update(meas[i])
            assigned[tentative[a].track_id] = i
            used.add(i)
        for t in tentative:
            t.hits.append(t.track_id in assigned)
        # 3. leftovers start tentative tracks, unless duplicates of an active confirmed track
        for i, mm in enumerate(meas):
            if i in used:
                continue
            if any(_kinds_match(t.kind, kinds[i]) and t.mahalanobis2(mm) <= gate for t in active):
                continue
            self._tracks.append(MTrack(self._next_id, mm, t_ns, self.config.model_config(kinds[i]), kinds[i]))
            assigned[self._next_id] = i
            self._next_id += 1
        # 4. re-acquisition: a ready tentative track in a long-coasting track's gate takes its id
        taken: set[int] = set()
        if reacq:
            ready = [t for t in self._tracks if not t.confirmed and t.track_id in assigned
                     and sum(t.hits) >= cfg.confirm_hits]
            pairs = sorted((c.mahalanobis2(Measurement(r.position_xy_m, r.position_cov_m2)), c.track_id, r.track_id)
                           for c in reacq for r in ready if _kinds_match(c.kind, r.kind))
            by_id = {t.track_id: t for t in self._tracks}
            done_c: set[int] = set()
            for d2, cid, rid in pairs:
                if d2 > gate or cid in done_c or rid in taken:
                    continue
                c, r = by_id[cid], by_id[rid]
                fuse_into(c, r)
                c.last_update_ns = t_ns
                c.n_updates += r.n_updates
                c.hits = r.hits
                if c.kind is None:
                    c.kind, c.model_config = r.kind, r.model_config
                assigned[cid] = assigned.pop(rid)
                done_c.add(cid)
                taken.add(rid)
            self._tracks = [t for t in self._tracks if t.track_id not in taken]
        # 5. deletion: hopeless tentative tracks, confirmed tracks that coasted out
        lost = [t.track_id for t in self._tracks if t.confirmed and self.deleter.delete(t, t_ns)]
        self._tracks = [t for t in self._tracks if t.track_id not in lost
                        and (t.confirmed or not self.initiator.hopeless(t))]
        # 6. confirmation, oldest and most hits first, up to max_confirmed
        n_conf = sum(1 for t in self._tracks if t.confirmed)
        ready = sorted((t for t in self._tracks if not t.confirmed
                        and self.initiator.ready(t, t_ns, t.track_id in assigned)),
                       key=lambda t: (-sum(t.hits), t.born_ns, t.track_id))
        for t in ready:
            if n_conf >= self.config.max_confirmed:
                break
            t.confirmed = True
            t.confirmed_ns = t_ns
            n_conf += 1
        # 7. cap the tentative tracks (oldest dropped first)
        tent = sorted((t for t in self._tracks if not t.confirmed), key=lambda t: (t.born_ns, t.track_id))
        if len(tent) > cfg.max_tentative:
            drop = {t.track_id for t in tent[:len(tent) - cfg.max_tentative]}
            self._tracks = [t for t in self._tracks if t.track_id not in drop]
        n_cand = sum(1 for t in self._tracks if not t.confirmed)
        out = []
        for t in sorted((t for t in self._tracks if t.confirmed), key=lambda t: t.track_id):
            mm = meas[assigned[t.track_id]] if t.track_id in assigned else None
            ext = self.extent_of(t.kind)
            meas_box = pred_box = est_box = None
            if ctx is not None:
                if mm is not None and mm.detection is not None:
                    meas_box = mm.detection.box_px
                p = prior.get(t.track_id)
                pred_box = ext.box_px(p, ctx) if p is not None else None
                est_box = ext.box_px(t.position_xy_m, ctx)
            out.append(TrackEstimate(
                track_id=t.track_id, status=TrackStatus.TRACKING if t.last_update_ns == t_ns else TrackStatus.COASTING,
                position_enu=_xyz(t.position_xy_m), velocity_enu=_xyz(t.velocity_xy_mps),
                position_cov_m2=_cov(t.position_cov_m2), velocity_cov_m2ps2=_cov(t.velocity_cov_m2ps2),
                last_update_ns=t.last_update_ns, confirmed_ns=t.confirmed_ns, kind=t.kind,
                measured_position_enu=_xyz(mm.position_xy_m) if mm is not None else None,
                measured_box_px=meas_box, predicted_box_px=pred_box, estimated_box_px=est_box))
        return MultiTrackerOutput(t_ns, tuple(out), tuple(sorted(lost)), n_cand)


def as_single(out: MultiTrackerOutput, track_id: int | None):
    """The frame as the single-target tracker's :class:`services.tracker.estimator.TrackerOutput` of
    confirmed track ``track_id`` (what the tracking guidance takes); LOST when it was deleted in this
    frame, CANDIDATE / NONE when it is not there."""
    from services.tracker.estimator import TrackerOutput

    te = out.track(track_id)
    if te is None:
        if track_id is not None and track_id in out.lost_ids:
            return TrackerOutput(out.sim_time_ns, TrackStatus.LOST, track_id=track_id, n_candidates=out.n_candidates)
        return TrackerOutput(out.sim_time_ns, TrackStatus.CANDIDATE if out.n_candidates else TrackStatus.NONE,
                             n_candidates=out.n_candidates)
    return TrackerOutput(
        out.sim_time_ns, te.status, track_id=te.track_id, measured_box_px=te.measured_box_px,
        predicted_box_px=te.predicted_box_px, estimated_box_px=te.estimated_box_px, position_enu=te.position_enu,
        velocity_enu=te.velocity_enu, position_cov_m2=te.position_cov_m2, velocity_cov_m2ps2=te.velocity_cov_m2ps2,
        measured_position_enu=te.measured_position_enu, last_update_ns=te.last_update_ns,
        n_candidates=out.n_candidates)

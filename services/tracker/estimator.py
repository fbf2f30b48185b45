"""Target motion estimation: a Kalman filter on the ground plane with gating and track management.

Frames and units: state in world ENU [m, m/s] on the flat ground z = 0, times
integer ``sim_time_ns`` (no wall clock; nothing random).

Motion models (``EstimatorConfig.motion_model``), both driven by continuous
white noise so that the process noise does not depend on the frame rate:

* ``"cv"`` constant velocity, state (x, y, vx, vy): white acceleration with
  power spectral density ``q = accel_std_mps2**2 * accel_time_s``, i.e. the
  acceleration averaged over ``accel_time_s`` has std ``accel_std_mps2``.
* ``"ca"`` constant acceleration, state (x, y, vx, vy, ax, ay): white jerk
  with ``q = accel_std_mps2**2 / accel_time_s``, i.e. the acceleration
  changes by ``accel_std_mps2`` (std) over ``accel_time_s``.

Measurement (projection rule): the ground point g of a detection is the point
where a target standing on z = 0 (:class:`TargetExtent`) projects to a box
whose *centre* is the detected box's centre. It is found by Gauss-Newton from
the ray through the box centre cut at half the target height (``pixel_to_ground``
at z = height/2), which alone is already right at nadir to about 1 % of the
horizontal range. The box centre is used, not its bottom edge, because it is
the most stable part of a cascade box (insensitive to the scale jitter) and
because the feet are not at the box bottom for a target imaged below the
nadir point of a tilted camera. Covariance: ``pixel_std_px`` (isotropic, per
axis) on the box centre through the inverse of the numerical Jacobian
d(centre)/d(g), plus ``min_meas_std_m`` per axis.

Tracking: Mahalanobis gating of each measurement against a track's predicted
position (chi-square, 2 degrees of freedom, probability ``gate_probability``;
0.99 -> d^2 <= 9.21). At most one confirmed track (the target); it takes the
in-gate measurement with the smallest d^2. The other measurements go, nearest
first, to tentative tracks or start new ones (not inside the confirmed track's
gate: duplicates of the target). A tentative track is confirmed after
``confirm_hits`` (M) hits in its last ``confirm_window`` (N) frames, once it is
``confirm_min_age_s`` old (at 30 frames/s, M-of-N alone takes a third of a
second, which a patch of clutter can pass; detections whose size does not fit
a target at their ground point are not measurements at all), in a frame in
which it took a measurement (so a blob that fired for under that age and
went is never confirmed), while no
confirmed track exists, and deleted as soon as it can no longer reach M in
the window (more than N - M misses in it). The confirmed track coasts on
prediction through missed frames and is deleted after ``max_coast_s`` without
an update or when the larger position std exceeds ``max_position_std_m``.

Re-acquisition: once the confirmed track has coasted for more than
``reacquire_after_s``, its gate has grown wide and a single detection in it
(clutter: a trunk, a crown's edge) would drag the estimate away and, every few
seconds, keep a track on nothing alive. So a long-coasting track takes no
single measurement: the measurements in its gate feed tentative tracks instead,
and the first of those to reach ``confirm_hits`` in its window while inside the
confirmed track's gate is taken over by it (its filter state, the confirmed
track's id): the target has been re-acquired on the same evidence that
confirms a new track.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, replace
from enum import Enum
from typing import Sequence

import numpy as np
from filterpy.kalman import KalmanFilter

from services.tracker.detector import Box, Detection, FrameContext, TargetExtent
from shared.camera import pixel_to_ground

_NS = 1_000_000_000
_GN_ITERATIONS = 6
_GN_TOL_PX = 1e-3
_JAC_STEP_M = 0.01


class MotionModel(str, Enum):
    CV = "cv"
    CA = "ca"


class TrackStatus(str, Enum):
    """Status of the target estimate in one frame."""

    NONE = "none"            # no track at all
    CANDIDATE = "candidate"  # only tentative tracks
    TRACKING = "tracking"    # confirmed track, updated by a measurement this frame
    COASTING = "coasting"    # confirmed track, predicted only this frame
    LOST = "lost"            # the confirmed track was deleted this frame


@dataclass(frozen=True)
class EstimatorConfig:
    """Tuning of :class:`TargetTracker` (see the module docstring for the meaning)."""

    motion_model: MotionModel = MotionModel.CV
    accel_std_mps2: float = 1.0
    accel_time_s: float = 1.0
    pixel_std_px: float = 3.0
    min_meas_std_m: float = 0.05
    init_speed_std_mps: float = 2.0
    gate_probability: float = 0.99
    confirm_hits: int = 5
    confirm_window: int = 10
    max_coast_s: float = 5.0
    max_position_std_m: float = 8.0
    max_tentative: int = 16
    size_ratio: tuple[float, float] = (0.5, 2.0)
    confirm_min_age_s: float = 0.5
    reacquire_after_s: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "motion_model", MotionModel(self.motion_model))
        for name in ("accel_std_mps2", "accel_time_s", "pixel_std_px", "init_speed_std_mps",
                     "max_coast_s", "max_position_std_m", "reacquire_after_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name}={v!r} must be positive and finite")
        if not (math.isfinite(self.min_meas_std_m) and self.min_meas_std_m >= 0.0):
            raise ValueError(f"min_meas_std_m={self.min_meas_std_m!r} must be >= 0 [m]")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability={self.gate_probability!r} must be in (0, 1)")
        if not 1 <= self.confirm_hits <= self.confirm_window:
            raise ValueError(f"confirm_hits={self.confirm_hits!r} must be in 1..confirm_window "
                             f"({self.confirm_window!r})")
        if self.max_tentative < 1:
            raise ValueError(f"max_tentative={self.max_tentative!r} must be >= 1")

    @property
    def gate_d2(self) -> float:
        """Gate on the squared Mahalanobis distance: chi-square 2-dof quantile, -2 ln(1 - p)."""
        return -2.0 * math.log(1.0 - self.gate_probability)

    @property
    def dim_x(self) -> int:
        return 4 if self.motion_model is MotionModel.CV else 6


def transition(model: MotionModel, dt_s: float) -> np.ndarray:
    """State transition F over ``dt_s`` [s], state order (x, y, vx, vy[, ax, ay])."""
    i2 = np.eye(2)
    if MotionModel(model) is MotionModel.CV:
        return np.block([[i2, dt_s * i2], [0 * i2, i2]])
    return np.block([[i2, dt_s * i2, 0.5 * dt_s ** 2 * i2], [0 * i2, i2, dt_s * i2], [0 * i2, 0 * i2, i2]])


def process_noise(config: EstimatorConfig, dt_s: float) -> np.ndarray:
    """Process noise Q over ``dt_s`` [s] of the continuous white-noise model (module docstring)."""
    t = dt_s
    i2 = np.eye(2)
    if config.motion_model is MotionModel.CV:
        q = config.accel_std_mps2 ** 2 * config.accel_time_s
        return q * np.block([[t ** 3 / 3 * i2, t ** 2 / 2 * i2], [t ** 2 / 2 * i2, t * i2]])
    q = config.accel_std_mps2 ** 2 / config.accel_time_s
    return q * np.block([[t ** 5 / 20 * i2, t ** 4 / 8 * i2, t ** 3 / 6 * i2],
                         [t ** 4 / 8 * i2, t ** 3 / 3 * i2, t ** 2 / 2 * i2],
                         [t ** 3 / 6 * i2, t ** 2 / 2 * i2, t * i2]])


def coasting_position_std_m(config: EstimatorConfig, coast_s: float) -> float:
    """The larger position std [m] a track's prediction gains from the process noise alone over
    ``coast_s`` [s] of coasting (from an exactly known state; frame-rate independent)."""
    q = process_noise(config, coast_s)
    return float(math.sqrt(np.linalg.eigvalsh(q[:2, :2]).max()))


def for_coasting(config: EstimatorConfig, coast_s: float, margin: float = 1.2) -> EstimatorConfig:
    """``config`` with ``max_coast_s`` = ``coast_s`` and ``max_position_std_m`` raised, where
    needed, to ``margin`` times the std that coasting that long gives
    (:func:`coasting_position_std_m`), so that a track is given up after ``coast_s`` without an
    update, not earlier on the covariance the coast itself grew."""
    std = margin * coasting_position_std_m(config, coast_s)
    return replace(config, max_coast_s=coast_s, max_position_std_m=max(config.max_position_std_m, std))


@functools.lru_cache(maxsize=64)
def _model_matrices(config: EstimatorConfig, dt_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q) over ``dt_ns``, cached: frames mostly repeat the same interval."""
    dt = dt_ns / _NS
    f, q = transition(config.motion_model, dt), process_noise(config, dt)
    f.flags.writeable = False
    q.flags.writeable = False
    return f, q


@dataclass(frozen=True)
class Measurement:
    """A target position measurement on the ground: ``position_xy_m`` [m, world ENU], its
    covariance ``cov_m2`` (2, 2) [m^2], and the detection it came from (None if not a box)."""

    position_xy_m: np.ndarray
    cov_m2: np.ndarray
    detection: Detection | None = None


def ground_from_box(box_px: Box, ctx: FrameContext, extent: TargetExtent = TargetExtent()
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """Ground point (2,) [m, world ENU] of a target whose projected box has the centre of
    ``box_px``, and the Jacobian (2, 2) [px/m] of the box centre with respect to that point.
    None when the box centre's ray does not reach the ground or the solve does not converge."""
    x, y, w, h = (float(c) for c in box_px)
    c = np.array([x + w / 2.0, y + h / 2.0])
    g0 = pixel_to_ground(c, ctx.position_enu, ctx.yaw_rad, ctx.gimbal_pitch_rad, ctx.camera,
                         ground_z_m=extent.height_m / 2.0)[0]
    if np.isnan(g0).any():
        return None
    g = g0[:2].copy()

    def centre_and_jac(p: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        pts = np.array([p, p + (_JAC_STEP_M, 0.0), p + (0.0, _JAC_STEP_M)])
        b = extent.boxes_px(pts, ctx)
        if np.isnan(b).any():
            return None
        ctr = b[:, :2] + b[:, 2:] / 2.0
        return ctr[0], np.column_stack([ctr[1] - ctr[0], ctr[2] - ctr[0]]) / _JAC_STEP_M

    for _ in range(_GN_ITERATIONS):
        r = centre_and_jac(g)
        if r is None:
            return None
        ctr, jac = r
        err = ctr - c
        if float(np.hypot(*err)) < _GN_TOL_PX:
            return g, jac
        try:
            g = g - np.linalg.solve(jac, err)
        except np.linalg.LinAlgError:
            return None
    r = centre_and_jac(g)
    if r is None or float(np.hypot(*(r[0] - c))) > 0.5:
        return None
    return g, r[1]


def measurement_from_detection(det: Detection, ctx: FrameContext, config: EstimatorConfig,
                               extent: TargetExtent = TargetExtent()) -> Measurement | None:
    """Ground measurement of ``det`` with its covariance (module docstring), or None; also None when
    the box's size does not fit a target standing at that ground point (its longer side outside
    ``config.size_ratio`` times the longer side of the target's projected box there): a window
    much larger or smaller than the target would look there is clutter."""
    r = ground_from_box(det.box_px, ctx, extent)
    if r is None:
        return None
    g, jac = r
    expected = extent.box_px(g, ctx)
    if expected is None:
        return None
    ratio = max(det.box_px[2], det.box_px[3]) / max(expected[2], expected[3], 1e-6)
    if not config.size_ratio[0] <= ratio <= config.size_ratio[1]:
        return None
    try:
        jinv = np.linalg.inv(jac)
    except np.linalg.LinAlgError:
        return None
    cov = config.pixel_std_px ** 2 * (jinv @ jinv.T) + config.min_meas_std_m ** 2 * np.eye(2)
    return Measurement(g, 0.5 * (cov + cov.T), det)


class Track:
    """One track: its Kalman filter (filterpy) and bookkeeping. State times in sim_time_ns."""

    def __init__(self, track_id: int, meas: Measurement, sim_time_ns: int, config: EstimatorConfig):
        n = config.dim_x
        kf = KalmanFilter(dim_x=n, dim_z=2)
        kf.x = np.zeros(n)
        kf.x[:2] = meas.position_xy_m
        p = np.zeros((n, n))
        p[:2, :2] = meas.cov_m2
        p[2:4, 2:4] = config.init_speed_std_mps ** 2 * np.eye(2)
        if n == 6:
            p[4:, 4:] = config.accel_std_mps2 ** 2 * np.eye(2)
        kf.P = p
        kf.H = np.zeros((2, n))
        kf.H[0, 0] = kf.H[1, 1] = 1.0
        self.kf = kf
        self.track_id = track_id
        self.confirmed = False
        self.born_ns = sim_time_ns
        self.time_ns = sim_time_ns
        self.last_update_ns = sim_time_ns
        self.n_updates = 1
        self.hits: deque[bool] = deque([True], maxlen=config.confirm_window)

    @property
    def position_xy_m(self) -> np.ndarray:
        return self.kf.x[:2].copy()

    @property
    def velocity_xy_mps(self) -> np.ndarray:
        return self.kf.x[2:4].copy()

    @property
    def position_cov_m2(self) -> np.ndarray:
        return self.kf.P[:2, :2].copy()

    @property
    def velocity_cov_m2ps2(self) -> np.ndarray:
        return self.kf.P[2:4, 2:4].copy()

    def position_std_max_m(self) -> float:
        """Square root of the largest eigenvalue of the position covariance [m]."""
        return math.sqrt(max(float(np.linalg.eigvalsh(self.position_cov_m2)[-1]), 0.0))

    def predict_to(self, sim_time_ns: int, config: EstimatorConfig) -> None:
        dt_ns = sim_time_ns - self.time_ns
        if dt_ns < 0:
            raise ValueError(f"sim_time_ns={sim_time_ns} is before the track's time {self.time_ns}")
        if dt_ns > 0:
            f, q = _model_matrices(config, dt_ns)
            self.kf.predict(F=f, Q=q)
            self.time_ns = sim_time_ns

    def mahalanobis2(self, meas: Measurement) -> float:
        """Squared Mahalanobis distance of ``meas`` from the predicted position."""
        y = meas.position_xy_m - self.kf.x[:2]
        s = self.kf.P[:2, :2] + meas.cov_m2
        return float(y @ np.linalg.solve(s, y))

    def update(self, meas: Measurement) -> None:
        self.kf.update(meas.position_xy_m, R=meas.cov_m2)
        self.kf.P = 0.5 * (self.kf.P + self.kf.P.T)
        self.last_update_ns = self.time_ns
        self.n_updates += 1


@dataclass(frozen=True)
class TrackerOutput:
    """The target estimate of one frame.

    Boxes (x, y, w, h) [px] in this frame's image: ``measured_box_px`` the
    detection that updated the confirmed track, ``predicted_box_px`` the target
    projected at the predicted (prior) position, ``estimated_box_px`` at the
    updated (posterior) position; None when not available. World ENU [m, m/s],
    z = 0: ``position_enu``, ``velocity_enu``, ``measured_position_enu``; the
    covariances are of x, y only. ``last_update_ns``: time of the confirmed
    track's latest measurement update. ``n_candidates``: tentative tracks.
    """

    sim_time_ns: int
    status: TrackStatus
    track_id: int | None = None
    measured_box_px: Box | None = None
    predicted_box_px: Box | None = None
    estimated_box_px: Box | None = None
    position_enu: tuple[float, float, float] | None = None
    velocity_enu: tuple[float, float, float] | None = None
    position_cov_m2: tuple[tuple[float, float], tuple[float, float]] | None = None
    velocity_cov_m2ps2: tuple[tuple[float, float], tuple[float, float]] | None = None
    measured_position_enu: tuple[float, float, float] | None = None
    last_update_ns: int | None = None
    n_candidates: int = 0

    @property
    def confirmed(self) -> bool:
        """Whether a confirmed track gave this frame's estimate."""
        return self.status in (TrackStatus.TRACKING, TrackStatus.COASTING)


def _xyz(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), 0.0


def _cov(c: np.ndarray) -> tuple[tuple[float, float], tuple[float, float]]:
    return (float(c[0, 0]), float(c[0, 1])), (float(c[1, 0]), float(c[1, 1]))


class TargetTracker:
    """Single-target tracker: detections -> ground measurements -> gated Kalman tracks.

    Call :meth:`step` once per camera frame, with non-decreasing ``sim_time_ns``.
    :meth:`step_measurements` is the same on ready-made ground measurements.
    """

    def __init__(self, config: EstimatorConfig = EstimatorConfig(), extent: TargetExtent = TargetExtent()):
        self.config = config
        self.extent = extent
        self._tracks: list[Track] = []
        self._next_id = 1
        self._time_ns: int | None = None

    @property
    def tracks(self) -> tuple[Track, ...]:
        return tuple(self._tracks)

    @property
    def confirmed_track(self) -> Track | None:
        return next((t for t in self._tracks if t.confirmed), None)

    def predicted_target(self, sim_time_ns: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(position (2,) [m], position covariance (2, 2) [m^2]) of the confirmed track predicted to
        ``sim_time_ns`` without changing it; None without a confirmed track."""
        conf = self.confirmed_track
        if conf is None:
            return None
        dt_ns = max(0, int(sim_time_ns) - conf.time_ns)
        if dt_ns == 0:
            return conf.position_xy_m, conf.position_cov_m2
        f, q = _model_matrices(self.config, dt_ns)
        x = f @ conf.kf.x
        p = f @ conf.kf.P @ f.T + q
        return x[:2].copy(), p[:2, :2].copy()

    def reset(self) -> None:
        """Forget all tracks (track ids keep counting)."""
        self._tracks.clear()
        self._time_ns = None

    def step(self, ctx: FrameContext, detections: Sequence[Detection]) -> TrackerOutput:
        """Process one frame's detections taken at camera pose ``ctx``."""
        meas = [m for m in (measurement_from_detection(d, ctx, self.config, self.extent) for d in detections)
                if m is not None]
        return self._step(ctx.sim_time_ns, meas, ctx)

    def step_measurements(self, sim_time_ns: int, measurements: Sequence[Measurement],
                          ctx: FrameContext | None = None) -> TrackerOutput:
        """Process one frame of ground measurements; boxes are given only when ``ctx`` is."""
        return self._step(sim_time_ns, list(measurements), ctx)

    # ------------------------------------------------------------------ internals
    def _step(self, t_ns: int, meas: list[Measurement], ctx: FrameContext | None) -> TrackerOutput:
        cfg = self.config
        if not isinstance(t_ns, (int, np.integer)) or isinstance(t_ns, bool):
            raise TypeError(f"sim_time_ns={t_ns!r} must be an integer count of nanoseconds")
        if self._time_ns is not None and t_ns < self._time_ns:
            raise ValueError(f"sim_time_ns={t_ns} goes back in time (previous frame {self._time_ns})")
        self._time_ns = int(t_ns)
        for tr in self._tracks:
            tr.predict_to(t_ns, cfg)
        gate = cfg.gate_d2
        prior = {t.track_id: t.position_xy_m for t in self._tracks}
        assigned: dict[int, int] = {}  # track id -> index of the measurement that updated it
        conf = self.confirmed_track
        in_conf_gate = [False] * len(meas)
        # A confirmed track that has coasted long takes no single measurement (module docstring).
        reacquiring = conf is not None and (t_ns - conf.last_update_ns) / _NS > cfg.reacquire_after_s
        if conf is not None:
            d2 = [conf.mahalanobis2(m) for m in meas]
            in_conf_gate = [d <= gate for d in d2]
            best = None
            if not reacquiring:
                best = min((i for i in range(len(meas)) if in_conf_gate[i]), key=lambda i: (d2[i], i), default=None)
            if best is not None:
                conf.update(meas[best])
                assigned[conf.track_id] = best
            conf.hits.append(best is not None)
        # Tentative tracks: greedy nearest-first association on the rest.
        tentative = [t for t in self._tracks if not t.confirmed]
        used = set(assigned.values())
        pairs = sorted((tr.mahalanobis2(m), tr.track_id, i)
                       for tr in tentative for i, m in enumerate(meas) if i not in used)
        by_id = {t.track_id: t for t in tentative}
        for d2, tid, i in pairs:
            if d2 > gate or i in used or tid in assigned:
                continue
            by_id[tid].update(meas[i])
            assigned[tid] = i
            used.add(i)
        for tr in tentative:
            tr.hits.append(tr.track_id in assigned)
        # Leftover measurements start candidates (not duplicates of the target).
        for i, m in enumerate(meas):
            if i not in used and (reacquiring or not in_conf_gate[i]):
                self._tracks.append(Track(self._next_id, m, t_ns, cfg))
                assigned[self._next_id] = i
                self._next_id += 1
        # Re-acquisition: a tentative track in the coasting track's gate that has reached M hits.
        if reacquiring:
            ready = [t for t in self._tracks if not t.confirmed and sum(t.hits) >= cfg.confirm_hits
                     and t.track_id in assigned
                     and conf.mahalanobis2(Measurement(t.position_xy_m, t.position_cov_m2)) <= gate]
            if ready:
                new = min(ready, key=lambda t: (-sum(t.hits), t.born_ns, t.track_id))
                conf.kf = new.kf
                conf.last_update_ns = t_ns
                conf.n_updates += new.n_updates
                conf.hits = new.hits
                assigned[conf.track_id] = assigned.pop(new.track_id)
                self._tracks.remove(new)
        # Tentative deletion: can no longer reach M hits in the window.
        max_miss = cfg.confirm_window - cfg.confirm_hits
        self._tracks = [t for t in self._tracks
                        if t.confirmed or sum(1 for h in t.hits if not h) <= max_miss]
        # Confirmed-track deletion.
        lost_id = None
        if conf is not None and ((t_ns - conf.last_update_ns) / _NS > cfg.max_coast_s
                                 or conf.position_std_max_m() > cfg.max_position_std_m):
            lost_id = conf.track_id
            self._tracks.remove(conf)
            conf = None
        # Confirmation (not in the frame that lost the previous target).
        if conf is None and lost_id is None:
            min_age = int(cfg.confirm_min_age_s * _NS)
            # Confirmed on a detection (updated this frame), not on a miss: a blob of clutter that
            # fired for a few frames and went is not confirmed when it comes of age.
            ready = [t for t in self._tracks if sum(t.hits) >= cfg.confirm_hits and t_ns - t.born_ns >= min_age
                     and t.track_id in assigned]
            if ready:
                conf = min(ready, key=lambda t: (-sum(t.hits), t.born_ns, t.track_id))
                conf.confirmed = True
        # Cap the candidates (drop the oldest first).
        tent = sorted((t for t in self._tracks if not t.confirmed), key=lambda t: (t.born_ns, t.track_id))
        if len(tent) > cfg.max_tentative:
            drop = {t.track_id for t in tent[:len(tent) - cfg.max_tentative]}
            self._tracks = [t for t in self._tracks if t.track_id not in drop]
        n_cand = sum(1 for t in self._tracks if not t.confirmed)
        if lost_id is not None:
            return TrackerOutput(t_ns, TrackStatus.LOST, track_id=lost_id, n_candidates=n_cand)
        if conf is None:
            return TrackerOutput(t_ns, TrackStatus.CANDIDATE if n_cand else TrackStatus.NONE, n_candidates=n_cand)
        measured = meas[assigned[conf.track_id]] if conf.track_id in assigned else None
        prior_xy = prior.get(conf.track_id)  # None: born this frame
        updated = conf.last_update_ns == t_ns
        status = TrackStatus.TRACKING if updated else TrackStatus.COASTING
        meas_box = pred_box = est_box = None
        if ctx is not None:
            if measured is not None and measured.detection is not None:
                meas_box = measured.detection.box_px
            pred_box = self.extent.box_px(prior_xy, ctx) if prior_xy is not None else None
            est_box = self.extent.box_px(conf.position_xy_m, ctx)
        return TrackerOutput(
            t_ns, status, track_id=conf.track_id, measured_box_px=meas_box, predicted_box_px=pred_box,
            estimated_box_px=est_box, position_enu=_xyz(conf.position_xy_m),
            velocity_enu=_xyz(conf.velocity_xy_mps), position_cov_m2=_cov(conf.position_cov_m2),
            velocity_cov_m2ps2=_cov(conf.velocity_cov_m2ps2),
            measured_position_enu=_xyz(measured.position_xy_m) if measured is not None else None,
            last_update_ns=conf.last_update_ns, n_candidates=n_cand)

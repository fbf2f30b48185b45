"""The onboard tracker process: camera images, detection, motion estimation and tracking guidance.

One process carries the trackers of one or more UAVs (``--uav-id 1-5``); each
is barrier participant ``tracker<i>`` of the UAV phase. Per tick k, once it
holds the world's ``UavStates(k)`` and every target's ``TargetTruth(k)``:

  1. for each of its UAVs whose next camera frame falls in [t_k, t_k+1): pose
     the scene (truth is used *only* to render the camera image and to score
     it), render that UAV's gimbal camera, run the detector, step the Kalman
     tracker and the tracking guidance;
  2. publish ``TrackerReport(k)`` to the UAV's agent on ``uav/<i>/tracker``
     (onboard wiring: the agent reads it at the start of tick k+1), then
     ``PhaseDone(k, tracker<i>)``.

Frames are taken at ``tracking.search_fps`` without a track and at
``tracking.track_fps`` (default the camera's rate) with one or with a
candidate (a tentative track) to confirm; with a confirmed track the detector
looks only inside a window around its prediction. The frame time
is quantised to the tick that contains it (the pose is the tick's). Nothing
reads the wall clock.

Results: ``DIR/tracking.json`` (per UAV: the ``detection`` and ``tracking``
metrics of :func:`services.tracker.metrics.evaluate_tracking`),
``DIR/camera_frames_uav<i>.csv`` (one row per frame: status, track id, the
true, measured, predicted and estimated boxes, true and estimated positions), the
precision and success plots of the UAV with the most frames with the target
in view (``DIR/precision.png``, ``DIR/success.png``), and in Rerun
(``DIR/tracker_<ids>.rrd``, merged into ``DIR/run.rrd`` by the launcher; live when
asked) each UAV's camera at its pose with its image and the detector's (green),
predicted (blue), estimated (red) and true (white) boxes at ``tracking.record_hz``
(the live viewer: every ``rerun.live_camera_every``-th of them, scaled by
``rerun.live_camera_scale``), the running continuity, and the estimated and
measured target paths.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from shared import codec, messages as m
from shared.bus import BusSettings, open_session
from shared.heartbeat import ProgressHeartbeat
from shared.keys import Keys
from shared.lifecycle import on_stop_signals
from shared.scenario import Scenario, Target
from shared.mot import MotFrame, evaluate_mot, write_timeline
from shared.participant import Participant
from shared.viz import Viz
from services.tracker.detector import (CascadeDetector, Detector, FrameContext, SearchWindow, TargetExtent,
                                       ViewSwitchingDetector)
from services.tracker.estimator import EstimatorConfig, TargetTracker, TrackStatus, for_coasting
from services.tracker.guidance import GuidanceConfig, GuidanceMode, TargetEstimate, TrackingGuidance, UavState
from services.tracker.metrics import FrameRecord, evaluate_tracking, match_detections, write_frames_csv, write_plots
from services.tracker.mtt import MultiTargetConfig, MultiTargetTracker, MultiTrackerOutput, as_single
from services.tracker.verifier import BoxVerifier, VerifiedDetector

log = logging.getLogger("mtst.tracker.service")

ROOT = Path(__file__).resolve().parents[2]
# The frame logs so far are appended to DIR/camera_frames_uav<i>.csv this often [s of wall time].
CHECKPOINT_S = 5.0


def participant(uav_id: int) -> str:
    return f"tracker{int(uav_id)}"


def cascade_path(sc: Scenario, which: str = "cascade") -> Path | None:
    """The scenario's cascade file ``tracking.<which>`` ('cascade' or 'cascade_oblique'), absolute
    (relative paths are from the repository root); None when not set."""
    value = getattr(sc.tracking, which)
    if not value:
        return None
    p = Path(value)
    return p if p.is_absolute() else ROOT / p


def target_extent(sc: Scenario) -> TargetExtent:
    """The tracked target's shape (the scenario's first target, :attr:`shared.scenario.Target.extent_m`):
    the one size the detector's scale bounds, the box-to-ground projection and the ground-truth
    metrics all use."""
    t = sc.targets[0] if sc.targets else Target()
    return TargetExtent(*t.extent_m)


def make_detector(sc: Scenario) -> Detector:
    """The scenario's detector: ``tracking.cascade`` alone, or with ``tracking.cascade_oblique`` the
    pair switched by gimbal pitch (:class:`ViewSwitchingDetector`), sized for :func:`target_extent`;
    with ``tracking.verifier`` the oblique view's detector (or the single one) is verified
    (:class:`services.tracker.verifier.VerifiedDetector`), and ``tracking.search_stages`` cuts its
    whole-frame scans to the cascade's first stages. ``tracking.detector: learned``: the learned
    detector of ``tracking.learned_model`` instead (:func:`learned_detector`)."""
    if sc.tracking.detector == "learned":
        return learned_detector(sc)
    paths = {}
    for which in ("cascade", "cascade_oblique"):
        path = cascade_path(sc, which)
        if path is not None and not path.is_file():
            raise FileNotFoundError(f"tracking.{which}={getattr(sc.tracking, which)!r}: no such file ({path})")
        paths[which] = path
    tr = sc.tracking
    kw = dict(min_neighbors=tr.min_neighbors, extent=target_extent(sc), search_range_m=tr.search_range_m,
              search_ahead_min_m=tr.search_ahead_min_m, search_min_neighbors=tr.search_min_neighbors,
              search_scale_factor=tr.search_scale_factor)
    verified_kw = dict(kw, search_stages=tr.search_stages)
    if paths["cascade_oblique"] is None:
        if paths["cascade"] is None:
            raise ValueError("tracking.cascade and tracking.cascade_oblique are both null: no detector")
        return _verified(sc, _cascade(sc, "cascade", paths, verified_kw))
    nadir = CascadeDetector(paths["cascade"], **kw) if paths["cascade"] is not None else None
    oblique = _cascade(sc, "cascade_oblique", paths, verified_kw)
    return ViewSwitchingDetector(nadir, _verified(sc, oblique), math.radians(sc.tracking.oblique_from_deg))


def learned_detector(sc: Scenario) -> Detector:
    """The scenario's learned detector: ``tracking.learned_model`` (relative to the repository root or
    absolute) with ``tracking.learned_threshold``, for the scenario camera and the first target's
    kind and size (:func:`target_extent`)."""
    from services.tracker.learned import LearnedDetector

    value = sc.tracking.learned_model
    path = Path(value) if Path(value).is_absolute() else ROOT / value
    if not path.is_file():
        raise FileNotFoundError(f"tracking.learned_model={value!r}: no such file ({path})")
    kind = sc.targets[0].kind.value if sc.targets else "pedestrian"
    try:
        return LearnedDetector(sc.camera.model(), target_extent(sc), sc.tracking.learned_threshold, kind=kind,
                               model_path=path)
    except ValueError as exc:
        raise ValueError(f"tracking.learned_model={value!r}: {exc}") from exc


def kind_detectors(sc: Scenario, detector: Detector) -> dict[str | None, Detector]:
    """``tracking.multi_target``: a detector per target kind of the scenario's targets, by kind
    ('pedestrian', 'vehicle'): ``detector`` (the scenario's, for the first target's kind) and, with
    the learned detector, one more of the same model for each other kind. The cascades detect one
    kind: {None: detector} (detections of no kind, measured with the first target's shape)."""
    if sc.tracking.detector != "learned" or not sc.targets:
        return {None: detector}
    from services.tracker.learned import LearnedDetector

    first = sc.targets[0].kind.value
    out: dict[str | None, Detector] = {first: detector}
    value = sc.tracking.learned_model
    path = Path(value) if Path(value).is_absolute() else ROOT / value
    for t in sc.targets:
        k = t.kind.value
        if k not in out:
            out[k] = LearnedDetector(sc.camera.model(), TargetExtent(*t.extent_m), sc.tracking.learned_threshold,
                                     kind=k, model_path=path)
    return out


def second_stages(det: Detector | None) -> list:
    """The second stages inside ``det`` (through view switching): each :class:`VerifiedDetector`, and a
    learned detector with a second stage; each has ``verify_cpu_s``."""
    if isinstance(det, VerifiedDetector) or getattr(det, "second_stage", None) is not None:
        return [det]
    if isinstance(det, ViewSwitchingDetector):
        return second_stages(det.nadir) + second_stages(det.oblique)
    return []


def _cascade(sc: Scenario, which: str, paths: dict, kw: dict) -> CascadeDetector:
    """``tracking.<which>``'s detector, a bad ``tracking.search_stages`` named."""
    try:
        return CascadeDetector(paths[which], **kw)
    except ValueError as exc:
        if "search_stages" in str(exc):
            raise ValueError(f"tracking.search_stages={sc.tracking.search_stages!r} for tracking.{which}: {exc}") from exc
        raise


def _verified(sc: Scenario, det: Detector) -> Detector:
    """``det`` behind the scenario's ``tracking.verifier``, if any (:class:`VerifiedDetector`)."""
    value = sc.tracking.verifier
    if not value:
        return det
    path = Path(value) if Path(value).is_absolute() else ROOT / value
    if not path.is_file():
        raise FileNotFoundError(f"tracking.verifier={value!r}: no such file ({path})")
    try:
        return VerifiedDetector(det, BoxVerifier(path, sc.tracking.verifier_threshold))
    except ValueError as exc:
        raise ValueError(f"tracking.verifier={value!r}: {exc}") from exc


def search_window(tracker: TargetTracker, now_ns: int, ctx: FrameContext) -> SearchWindow | None:
    """With a confirmed track, where to detect: around its prediction, the expected box twice its
    size plus the 3-sigma position uncertainty in pixels (None without one: the whole image)."""
    pred = tracker.predicted_target(now_ns)
    if pred is None:
        return None
    xy, cov = pred
    box = tracker.extent.box_px(xy, ctx)
    if box is None:
        return None
    sigma = math.sqrt(max(float(np.linalg.eigvalsh(cov)[-1]), 0.0))
    dist = math.dist((xy[0], xy[1], 0.0), ctx.position_enu)
    cam = ctx.camera
    fx = cam.width_px / 2.0 / math.tan(cam.hfov_rad / 2.0)
    return SearchWindow.around(box, ctx, margin_px=3.0 * sigma * fx / max(dist, 1.0) + 8.0)


def _yaw(q) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class OnboardTracker:
    """One UAV's camera pipeline: detector, Kalman tracker, guidance, and its frame records.

    With ``tracking.multi_target`` the tracker is :class:`MultiTargetTracker` over the detections of
    every kind (``detectors``: :func:`kind_detectors`), whole frames always (a UAV following one
    target still finds others); the guidance follows one confirmed track (``followed``: the oldest
    when it has none, kept until that track is deleted), and ``mot_frames`` records, per frame, the
    targets in view, their detections and the confirmed tracks (:mod:`shared.mot`)."""

    def __init__(self, sc: Scenario, uav_id: int, detector: Detector,
                 detectors: dict[str | None, Detector] | None = None):
        self.sc = sc
        self.uav_id = uav_id
        self.detector = detector
        self.camera = sc.camera.model()
        t = sc.tracking
        self.multi = t.multi_target
        # A track coasts for lost_after_s (at least 5 s) before it is given up, whatever the
        # covariance the coast grows in that time.
        est = for_coasting(EstimatorConfig(confirm_min_age_s=t.confirm_min_age_s), max(5.0, t.lost_after_s))
        if self.multi:
            self.detectors = detectors or {None: detector}
            extents = {tg.kind.value: TargetExtent(*tg.extent_m) for tg in reversed(sc.targets)}
            self.mtt = MultiTargetTracker(MultiTargetConfig(estimator=replace(est, accel_std_mps2=0.5)),
                                          target_extent(sc), extents)
            self.followed: int | None = None
            self.last_multi: MultiTrackerOutput | None = None
            self.mot_frames: list[MotFrame] = []
        self.tracker = TargetTracker(est, target_extent(sc))
        self.guidance = TrackingGuidance(GuidanceConfig(
            altitude_m=t.altitude_m or sc.mission.altitude_m, standoff_m=t.standoff_m,
            max_speed_mps=t.max_speed_m_s, lost_after_s=t.lost_after_s))
        self.search_period_ns = int(round(1e9 / t.search_fps))
        self.track_period_ns = int(round(1e9 / (t.track_fps or self.camera.fps)))
        self.next_frame_ns = 0
        self.min_altitude_m = 0.8 * min(sc.mission.altitude_m, t.altitude_m or sc.mission.altitude_m)
        self.frames: list[FrameRecord] = []
        self.last_out = None
        self.setpoint = None
        self.engaged = False  # guidance is steering the UAV
        self.record_period_ns = int(round(1e9 / t.record_hz)) if t.record_hz > 0 else None
        self.next_record_ns = 0
        self._viz_first_hit = False  # the running continuity in Rerun: a true detection seen,
        self._viz_after = [0, 0]  # frames since, of them with the target in view and confirmed
        self.detect_cpu_s = 0.0  # thread CPU in the detector, second stage included [s] (benchmarks only)

    def frame(self, now_ns: int, state: m.UavState, image: np.ndarray | None, gt_box, true_xy, viz: Viz | None,
              all_gt: dict | None = None, all_true: dict | None = None):
        """Process the frame taken at ``now_ns`` (``image`` None: camera below the ground); multi-target:
        ``all_gt`` {target id: true box or None} and ``all_true`` {target id: (x, y, z)} for the records."""
        pos = tuple(state.position_m)
        yaw = _yaw(state.quaternion_wxyz)
        pitch = float(state.gimbal_pitch_rad)
        dets = []
        out = None
        # Detection runs from the search altitude on: during take-off and landing the target
        # (and the clutter) would be imaged at sizes the cascade was not trained for.
        if image is not None and pos[2] >= self.min_altitude_m:
            ctx = FrameContext(sim_time_ns=now_ns, position_enu=pos, yaw_rad=yaw, gimbal_pitch_rad=pitch,
                               camera=self.camera)
            c0 = time.thread_time()
            if self.multi:
                kinds = []
                for kind, det in self.detectors.items():
                    found = det.detect(image, ctx, None)
                    dets.extend(found)
                    kinds.extend([kind] * len(found))
                self.detect_cpu_s += time.thread_time() - c0
                out = self._multi_step(ctx, dets, kinds)
            else:
                dets = self.detector.detect(image, ctx, self._search_window(now_ns, ctx))
                self.detect_cpu_s += time.thread_time() - c0
                out = self.tracker.step(ctx, dets)
        if self.multi:
            self._mot_record(now_ns, dets, all_gt or {}, all_true or {})
        self.last_out = out
        confirmed = bool(out is not None and out.confirmed)
        uav = UavState(position_enu=pos, velocity_enu=tuple(state.velocity_m_s), yaw_rad=yaw, gimbal_pitch_rad=pitch)
        est = TargetEstimate.from_tracker(out) if out is not None else None
        # After giving up, a coasting track does not take the UAV back: only a fresh update does.
        fresh = est is not None and (now_ns - est.last_update_ns) <= self.sc.tracking.lost_after_s * 1e9
        if self.engaged or fresh:
            self.setpoint = self.guidance.step(now_ns, uav, est)
            self.engaged = self.setpoint.mode != GuidanceMode.LOST
            if not self.engaged:
                log.info("UAV %d: target lost for %.1f s: back to searching", self.uav_id,
                         self.sc.tracking.lost_after_s)
                self.guidance.reset()
        self.frames.append(FrameRecord(
            sim_time_ns=now_ns, gt_box_px=gt_box, detections_px=tuple(d.box_px for d in dets),
            measured_box_px=out.measured_box_px if out else None,
            predicted_box_px=out.predicted_box_px if out else None,
            estimated_box_px=out.estimated_box_px if out else None, confirmed=confirmed,
            true_position_enu=true_xy, estimated_position_enu=out.position_enu if confirmed else None,
            status=out.status.value if out else "", track_id=out.track_id if confirmed else None))
        # A candidate (tentative track) is looked at at the full rate, so that it is confirmed or
        # dropped within a fraction of a second while it is still in view of the moving camera.
        candidate = out is not None and out.n_candidates > 0
        period = self.track_period_ns if (confirmed or self.engaged or candidate) else self.search_period_ns
        self.next_frame_ns = max(self.next_frame_ns + period, now_ns + 1)
        if viz is not None and viz.enabled:
            self._viz_frame(now_ns, viz, image, dets, out, gt_box, pos, yaw, pitch)

    def _multi_step(self, ctx: FrameContext, dets, kinds):
        """Step the multi-target tracker; the followed track's view of the frame (:func:`as_single`)."""
        mo = self.mtt.step(ctx, dets, kinds)
        self.last_multi = mo
        if self.followed is not None and mo.track(self.followed) is None and self.followed not in mo.lost_ids:
            self.followed = None  # deleted in an earlier frame
        if self.followed is None and mo.tracks:
            self.followed = min(mo.tracks, key=lambda te: (te.confirmed_ns, te.track_id)).track_id
        out = as_single(mo, self.followed)
        if self.followed in mo.lost_ids:
            self.followed = None
        return out

    def _mot_record(self, now_ns: int, dets, all_gt: dict, all_true: dict) -> None:
        """This frame for the multi-target metrics: the targets in view (a true box in the image), those a
        detection matches, and the confirmed tracks (none when the tracker did not run)."""
        boxes = [d.box_px for d in dets]
        in_view = {j: tuple(all_true[j][:2]) for j, b in all_gt.items() if b is not None and j in all_true}
        detected = frozenset(j for j in in_view if match_detections(boxes, all_gt[j])[0])
        mo = self.last_multi if self.last_multi is not None and self.last_multi.sim_time_ns == now_ns else None
        tracks = {te.track_id: te.position_enu[:2] for te in mo.tracks} if mo is not None else {}
        self.mot_frames.append(MotFrame(now_ns, in_view, tracks, detected))

    def _viz_frame(self, now_ns: int, viz: Viz, image, dets, out, gt_box, pos, yaw: float, pitch: float) -> None:
        """The frame in Rerun at ``tracking.record_hz``: the camera at its pose with its image and
        boxes, the target estimate, and the running continuity (frames with the target in view
        and a confirmed track, over all frames since the first true detection: the metric of
        services/tracker/metrics.py). Reads the frame's results only."""
        f = self.frames[-1]
        if not self._viz_first_hit and f.gt_box_px is not None and match_detections(f.detections_px, f.gt_box_px)[0]:
            self._viz_first_hit = True
        if self._viz_first_hit:
            self._viz_after[0] += 1
            self._viz_after[1] += int(f.gt_box_px is not None and f.confirmed)
        if not (self.record_period_ns and now_ns >= self.next_record_ns and image is not None):
            return
        self.next_record_ns = now_ns + self.record_period_ns
        viz.at(now_ns)
        viz.camera_pose(self.uav_id, pos, yaw, pitch, self.camera)
        viz.camera_frame(self.uav_id, image, [d.box_px for d in dets],
                         out.predicted_box_px if out else None, out.estimated_box_px if out else None, gt_box)
        if f.confirmed:
            viz.target_estimate(self.uav_id, out.position_enu, out.measured_position_enu)
        if self._viz_after[0]:
            viz.continuity(self.uav_id, self._viz_after[1] / self._viz_after[0])

    def _search_window(self, now_ns: int, ctx: FrameContext) -> SearchWindow | None:
        return search_window(self.tracker, now_ns, ctx)

    def track_briefs(self) -> tuple[m.TrackBrief, ...]:
        """Multi-target: the confirmed tracks of the latest frame, for the report (empty otherwise)."""
        mo = self.last_multi if self.multi else None
        if mo is None:
            return ()
        return tuple(m.TrackBrief(track_id=te.track_id, kind=te.kind or "", position_m=te.position_enu,
                                  velocity_m_s=te.velocity_enu,
                                  position_cov_m2=(te.position_cov_m2[0][0], te.position_cov_m2[0][1],
                                                   te.position_cov_m2[1][1]),
                                  last_update_ns=te.last_update_ns, confirmed_ns=te.confirmed_ns)
                     for te in mo.tracks[:64])

    def report(self, tick: int, now_ns: int) -> m.TrackerReport:
        out, sp = self.last_out, self.setpoint
        status = out.status.value if out is not None else TrackStatus.NONE.value
        tracking = self.engaged and sp is not None and sp.mode != GuidanceMode.LOST
        lost = sp is not None and sp.mode == GuidanceMode.LOST
        pos = out.position_enu if (out is not None and out.confirmed) else None
        vel = out.velocity_enu if (out is not None and out.confirmed) else None
        return m.TrackerReport(
            uav_id=self.uav_id, tick=tick, sim_time_ns=now_ns, status=status,
            guidance="track" if tracking else ("lost" if lost else "idle"),
            target_position_m=pos, target_velocity_m_s=vel,
            setpoint_position_m=sp.position_enu if tracking else None,
            setpoint_velocity_m_s=sp.velocity_enu if tracking else None,
            setpoint_yaw_rad=sp.yaw_rad if tracking else None,
            gimbal_pitch_rad=sp.gimbal_pitch_rad if tracking else None, frames=len(self.frames),
            tracks=self.track_briefs())


class TrackerService:
    def __init__(self, sc: Scenario, uav_ids: list[int], run_id: str, bus: BusSettings, out_dir: Path | None,
                 rerun_mode: str = "none", rerun_url: str | None = None):
        tracked = set(sc.tracking.tracked(sc.uavs.count))
        bad = [u for u in uav_ids if u not in tracked]
        if bad:
            raise ValueError(f"--uav-id {bad}: not tracked by the scenario (tracking.enabled / tracking.uavs)")
        from services.tracker.render import SceneRenderer

        self.sc = sc
        self.keys = Keys(run_id)
        self.bus = bus
        self.out_dir = out_dir
        self.uav_ids = sorted(uav_ids)
        self.host_name = "trackers-" + "_".join(str(u) for u in self.uav_ids)
        self.hb = ProgressHeartbeat(lambda _busy: None)  # replaced by a beating one in run()
        self._frames_flushed: dict[int, int] = {}  # frames already in each camera_frames_uav<i>.csv
        self._ckpt_at = time.monotonic()
        detector = make_detector(sc)
        detectors = kind_detectors(sc, detector) if sc.tracking.multi_target else None
        self.onboard = {u: OnboardTracker(sc, u, detector, detectors) for u in self.uav_ids}
        self.renderer = SceneRenderer(sc)
        self.events: "queue.SimpleQueue[tuple]" = queue.SimpleQueue()
        self.states: dict[int, m.UavStates] = {}
        self.truth: dict[int, dict[int, m.TargetTruth]] = {}
        self.n_targets = len(sc.targets)
        self.bad: dict[str, int] = {}
        name = f"tracker_{self.uav_ids[0]}" + (f"-{self.uav_ids[-1]}" if len(self.uav_ids) > 1 else "")
        self.viz = Viz(run_id, rerun_mode, rerun_url, (out_dir / f"{name}.rrd") if out_dir else None,
                       process=name, live_camera_every=sc.rerun.live_camera_every,
                       live_camera_scale=sc.rerun.live_camera_scale)
        self.ticks = 0
        self.render_cpu_s = 0.0  # thread CPU posing and rendering the cameras [s] (benchmarks only)
        self.cpu_ticks0: float | None = None  # process CPU when the first tick began [s]

    # ----- bus callbacks -----
    def _on_states(self, states: m.UavStates) -> None:
        self.states[states.tick] = states

    def _on_truth(self, truth: m.TargetTruth) -> None:
        self.truth.setdefault(truth.tick, {})[truth.target_id] = truth

    # ----- one tick -----
    def _ready(self, tick: int) -> bool:
        return tick in self.states and len(self.truth.get(tick, {})) == self.n_targets

    def step(self, tick: int, pubs: dict, pub_done) -> None:
        if self.cpu_ticks0 is None:
            self.cpu_ticks0 = time.process_time()
        st = self.states.pop(tick)
        by_id = self.truth.pop(tick, {})  # (popped once: a pop per target lost the second target's truth)
        truths = [by_id[j] for j in range(1, self.n_targets + 1)]
        now = st.sim_time_ns
        t1 = now + self.sc.period_ns
        posed = False
        for uid in self.uav_ids:
            ob = self.onboard[uid]
            if not ob.next_frame_ns < t1:
                continue
            s = st.states[uid - 1]
            c0 = time.thread_time()
            if not posed:
                self.renderer.set_state(np.array([x.position_m for x in st.states]),
                                        np.array([x.quaternion_wxyz for x in st.states]),
                                        np.array([x.gimbal_pitch_rad for x in st.states]), truths)
                posed = True
            image = self.renderer.render(uid) if s.position_m[2] > 0.5 else None
            gt = self.renderer.gt_box(uid, 1) if self.n_targets and image is not None else None
            self.render_cpu_s += time.thread_time() - c0
            true_xy = tuple(truths[0].position_m) if truths else None
            all_gt = all_true = None
            if ob.multi:
                all_gt = {j: (self.renderer.gt_box(uid, j) if image is not None else None)
                          for j in range(1, self.n_targets + 1)}
                all_true = {j: tuple(truths[j - 1].position_m) for j in range(1, self.n_targets + 1)}
            ob.frame(now, s, image, gt, true_xy, self.viz, all_gt, all_true)
            self.hb.advance()
        dones = []
        for uid in self.uav_ids:
            pubs[uid].put(codec.encode(self.onboard[uid].report(tick, now)))
            dones.append(m.PhaseDone(participant=participant(uid), phase=m.Phase.UAV, tick=tick, sim_time_ns=now))
        if len(dones) == 1:
            pub_done.put(codec.encode(dones[0]))
        else:
            pub_done.put(codec.encode(m.PhaseDoneBatch(host=self.host_name, reports=tuple(dones))))
        self.ticks += 1

    def run(self) -> int:
        k = self.keys
        code = 0
        try:
            with open_session(self.bus) as session:
                p = Participant(session, k, self.host_name, events=self.events, malformed=self.bad)
                p.subscribe(k.uav_states(), m.UavStates, self._on_states)
                p.subscribe(k.target_truth("*"), m.TargetTruth, self._on_truth)
                pubs = {u: session.declare_publisher(k.tracker_report(u)) for u in self.uav_ids}
                if len(self.uav_ids) == 1:
                    pub_done = session.declare_publisher(k.phase_done(participant(self.uav_ids[0])))
                else:  # one PhaseDoneBatch for all the UAVs this process serves
                    pub_done = session.declare_publisher(k.phase_done_batch(self.host_name))
                p.start(m.Phase.UAV, [participant(u) for u in self.uav_ids])
                self.hb = p.hb  # step() reports progress through a long frame

                def step_ready() -> None:
                    for t in sorted(self.states):
                        if not self._ready(t):
                            break
                        self.step(t, pubs, pub_done)
                    self._checkpoint()

                try:
                    code = p.run(step_ready)
                finally:
                    p.close()
        finally:
            self._log_cpu()
            self.renderer.close()
            self.write_results()
            self.viz.close()
        return code

    def _log_cpu(self) -> None:
        """One line with where this process's CPU went (benchmarks/bench_paper.py reads it)."""
        now = time.process_time()
        setup = self.cpu_ticks0 if self.cpu_ticks0 is not None else now
        total = now - setup
        detect = sum(ob.detect_cpu_s for ob in self.onboard.values())
        second = sum(v.verify_cpu_s for ob in self.onboard.values() for v in second_stages(ob.detector))
        frames = sum(len(ob.frames) for ob in self.onboard.values())
        log.info("tracker CPU [s]: render %.3f detection %.3f second_stage %.3f other %.3f; %d frames; "
                 "setup %.3f; process CPU %.1f us per tick", self.render_cpu_s, detect - second, second,
                 total - self.render_cpu_s - detect, frames, setup, total * 1e6 / max(1, self.ticks))

    # ----- results -----
    def metrics(self) -> dict:
        out = {}
        for uid, ob in self.onboard.items():
            if not ob.frames:
                out[str(uid)] = {"frames": 0}
                continue
            res = evaluate_tracking(ob.frames)
            if ob.multi:
                res["mot"] = evaluate_mot(ob.mot_frames, self.sc.tracking.mot_match_m)
            res["frames"] = len(ob.frames)
            res["frames_with_target"] = sum(1 for f in ob.frames if f.gt_box_px is not None)
            out[str(uid)] = res
        return out

    def _flush_frames(self, uid: int, ob) -> None:
        """Append the frames since the last flush to camera_frames_uav<uid>.csv."""
        lo = self._frames_flushed.get(uid, 0)
        write_frames_csv(ob.frames[lo:], self.out_dir / f"camera_frames_uav{uid}.csv", append=lo > 0)
        self._frames_flushed[uid] = len(ob.frames)

    def _checkpoint(self) -> None:
        """The frame logs so far, every CHECKPOINT_S of wall time: a tracker killed mid-run keeps them."""
        if self.out_dir is None or time.monotonic() - self._ckpt_at < CHECKPOINT_S:
            return
        self._ckpt_at = time.monotonic()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        try:
            for uid, ob in self.onboard.items():
                self._flush_frames(uid, ob)
        except OSError as exc:
            log.error("frame log checkpoint failed: %s", exc)

    def write_results(self) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        met = self.metrics()
        name = "tracking" + ("" if len(self.uav_ids) == self.sc.uavs.count else
                             f"_{self.uav_ids[0]}-{self.uav_ids[-1]}")
        (self.out_dir / f"{name}.json").write_text(json.dumps(met, indent=2, default=float))
        for uid, ob in self.onboard.items():
            self._flush_frames(uid, ob)
        for uid, ob in self.onboard.items():
            if ob.multi and any(f.truth for f in ob.mot_frames):
                try:
                    write_timeline(ob.mot_frames, self.sc.tracking.mot_match_m,
                                   self.out_dir / f"targets_timeline_uav{uid}.png",
                                   title=f"UAV {uid}: targets in view and its tracks",
                                   subtitle=f"{self.sc.name}, seed {self.sc.seed}; grey: in view, colour: "
                                            f"the track within {self.sc.tracking.mot_match_m:g} m")
                except Exception:
                    log.exception("target timeline of UAV %d failed", uid)
        best = max(self.onboard.values(), key=lambda ob: sum(1 for f in ob.frames if f.gt_box_px is not None))
        if best.frames and any(f.gt_box_px is not None for f in best.frames):
            try:
                write_plots(evaluate_tracking(best.frames), self.out_dir)
            except Exception:  # the numbers above are already on disk
                log.exception("precision/success plots failed")


def serve(sc: Scenario, uav_ids: list[int], run_id: str, bus: BusSettings, out_dir: Path | None,
          rerun_mode: str = "none", rerun_url: str | None = None) -> int:
    svc = TrackerService(sc, uav_ids, run_id, bus, out_dir, rerun_mode, rerun_url)
    on_stop_signals(lambda _name: svc.events.put(("stop",)))
    return svc.run()

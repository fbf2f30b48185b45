"""The one place that talks to Rerun.

Every process that logs opens a :class:`Viz` with the run id as recording id, so all of them land
in one recording (application ``cf-uavs-mtst``), on the ``sim_time`` timeline (a duration,
simulated seconds from the run's start). A process writes its part to a file (``save``) and, when
asked, streams to a live viewer (``mode`` spawn or connect). The two are separate recording
streams of the same recording: the file gets every camera frame at full size, the live stream
every ``live_camera_every``-th recorded frame, scaled by ``live_camera_scale``, so that a viewer
keeps up. The launcher merges the parts into ``DIR/run.rrd`` after the run
(:func:`merge_recordings`).

Entities (world ENU, metres; see :func:`blueprint` for the views that show them):

- ``world/ground``, ``world/uav/<i>`` (pose: Transform3D) with ``/body`` and ``/marker``,
  ``world/paths/uav<i>/<piece>`` (the flown path, one piece per ``PATH_PIECE_S``),
  ``world/truth/target/<j>``, ``world/search/subarea/<k>``, ``world/search/plan/<k>``,
  ``world/network/links``, ``world/tracking/uav<i>`` (estimated and measured target positions);
- ``world/camera/uav<i>``: the camera's pose (Transform3D, world frame) and Pinhole, its
  ``image`` and its boxes ``image/boxes`` [px] (class ids: measured, predicted, estimated, truth);
- ``map/``: the coverage raster (``map/coverage``, north up, one pixel per
  ``map_m_per_px`` metres) with the sub-areas, lanes and UAVs drawn in its pixel coordinates;
- time series ``fleet/rtf``, ``fleet/battery/uav<i>`` [%], ``coverage/fraction``,
  ``network/pdr``, ``tracking/continuity/uav<i>``; the text log ``timeline/uav<i>``.

Nothing here feeds back into the simulation: it only reads what the services hand it.
"""

from __future__ import annotations

import logging
import math
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger("mtst.shared.viz")

APP_ID = "cf-uavs-mtst"
TIMELINE = "sim_time"
# The flown path is drawn in pieces of this much simulated time [s]: a piece is re-logged whole as
# it grows, so the viewer holds a few entities per UAV, not one per logged sample.
PATH_PIECE_S = 60.0
# The live stream gets the growing piece this often [s, simulated] (the file every time it grows):
# a re-logged path costs the web viewer far more than its bytes (benchmarks/rerun_viewer_replay.py).
PATH_LIVE_EVERY_S = 10.0
# Screen size of the UAV and target markers in the 3D view [UI points]: visible at any zoom.
MARKER_UI_PT = 7.0
UAV_COLORS = ((0, 114, 178), (230, 159, 0), (0, 158, 115), (204, 121, 167), (86, 180, 233), (213, 94, 0),
              (240, 228, 66), (136, 34, 85), (127, 127, 127), (140, 86, 75), (188, 189, 34), (23, 190, 207))
BOX_COLORS = {"measured": (40, 220, 40), "predicted": (60, 120, 255), "estimated": (230, 40, 40),
              "truth": (255, 255, 255)}
BOX_CLASSES = ("measured", "predicted", "estimated", "truth")  # class ids 1..4 of image/boxes


def uav_rgb(uav_id: int) -> tuple[int, int, int]:
    """UAV ``uav_id``'s colour (1-based), the same as in the plots (shared/plotting.py)."""
    return UAV_COLORS[(int(uav_id) - 1) % len(UAV_COLORS)]


def _encode_jpeg(image_bgr: np.ndarray, quality: int) -> bytes | None:
    import cv2

    ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(image_bgr), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return jpg.tobytes() if ok else None


class Viz:
    """A process's part of the run's Rerun recording, or a no-op when visualisation is off.

    ``mode``: ``none``, ``spawn`` (start a native viewer and stream to it) or ``connect`` (stream
    to ``url``, a ``rerun+http://HOST:PORT/relay`` or a viewer's gRPC URL; None: the default
    local viewer). ``save``: the file this process writes its part to (None: no file).
    """

    def __init__(self, run_id: str, mode: str = "none", url: str | None = None, save: Path | None = None,
                 process: str = "world", live_camera_every: int = 2, live_camera_scale: float = 0.5):
        self.enabled = mode != "none" or save is not None
        self.rr = None
        self.streams: list = []
        self.live = None
        self.live_camera_every = max(1, int(live_camera_every))
        self.live_camera_scale = float(live_camera_scale)
        self._camera_frames: dict[int, int] = {}  # per UAV: camera frames logged so far
        self._frame_live: dict[int, bool] = {}  # per UAV: whether its current frame goes live
        self._posed: set[int] = set()  # UAVs whose current frame's pose is logged, the image not yet
        self._pinholes: set[int] = set()
        if not self.enabled:
            return
        import rerun as rr

        self.rr = rr
        if save is not None:
            f = rr.RecordingStream(APP_ID, recording_id=run_id)
            f.set_sinks(rr.FileSink(str(save)))
            self.streams.append(f)
        if mode == "spawn":  # this environment's viewer, found without the venv on PATH
            rr.spawn(connect=False, executable_path=rerun_exe())
        if mode in ("spawn", "connect"):
            self.live = rr.RecordingStream(APP_ID, recording_id=run_id)
            self.live.set_sinks(rr.GrpcSink(url) if (url and mode == "connect") else rr.GrpcSink())
            self.streams.append(self.live)
        log.info("rerun: recording %s from %s (%s%s)", run_id, process, mode, f", saving {save}" if save else "")

    # ----- plumbing -----
    def _streams(self, live: bool = True, file: bool = True) -> list:
        """The streams to log to: the live one with ``live``, the file's with ``file``."""
        return [s for s in self.streams if (live if s is self.live else file)]

    def _log(self, path: str, *archetypes, static: bool = False, live: bool = True, file: bool = True) -> None:
        for s in self._streams(live, file):
            s.log(path, *archetypes, static=static)

    def _columns(self, path: str, sim_time_ns, columns) -> None:
        times = self.rr.TimeColumn(TIMELINE, duration=np.asarray(sim_time_ns) * 1e-9)
        for s in self.streams:
            s.send_columns(path, indexes=[times], columns=columns)

    def at(self, sim_time_ns: int) -> None:
        for s in self.streams:
            s.set_time(TIMELINE, duration=sim_time_ns * 1e-9)

    def send_blueprint(self, bp) -> None:
        """Make ``bp`` (a ``rerun.blueprint.Blueprint``, see :func:`blueprint`) the recording's
        active and default layout, in the file and the live viewer."""
        for s in self.streams:
            s.send_blueprint(bp, make_active=True, make_default=True)

    # ----- world scene -----
    def ground(self, half_size_m: float) -> None:
        if not self.rr:
            return
        rr = self.rr
        self._log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log("world/ground", rr.Boxes3D(centers=[[0, 0, -0.05]], half_sizes=[[half_size_m, half_size_m, 0.05]],
                                             colors=[[90, 120, 70]], fill_mode="solid"), static=True)

    def uav_poses(self, sim_time_ns: np.ndarray, positions: np.ndarray, quats_wxyz: np.ndarray) -> None:
        """Poses of all UAVs at several instants, sent as columns (one call per UAV, not per sample).

        ``positions`` is (T, n, 3) [m, world ENU], ``quats_wxyz`` (T, n, 4), ``sim_time_ns`` (T,).
        """
        if not self.rr or len(sim_time_ns) == 0:
            return
        xyzw = np.asarray(quats_wxyz)[..., [1, 2, 3, 0]]
        for i in range(positions.shape[1]):
            self._columns(f"world/uav/{i + 1}", sim_time_ns,
                          self.rr.Transform3D.columns(translation=positions[:, i, :], quaternion=xyzw[:, i, :]))

    def targets(self, sim_time_ns: np.ndarray, positions: np.ndarray) -> None:
        """Target markers at several instants; ``positions`` is (T, m, 3) [m, world ENU]."""
        if not self.rr or len(sim_time_ns) == 0:
            return
        for j in range(positions.shape[1]):
            centers = positions[:, j, :] + np.array([0.0, 0.0, 0.875])
            self._columns(f"world/truth/target/{j + 1}", sim_time_ns, self.rr.Points3D.columns(positions=centers))

    def uav_body(self, uav_id: int, arm_m: float) -> None:
        """The airframe at its true size (a box and a heading arrow) and a marker of constant
        screen size with the UAV's number, so a fleet over a kilometre is visible unzoomed."""
        if not self.rr:
            return
        rr = self.rr
        col = uav_rgb(uav_id)
        self._log(f"world/uav/{uav_id}/body", rr.Boxes3D(half_sizes=[[arm_m, arm_m, 0.05]], colors=[col]),
                  static=True)
        self._log(f"world/uav/{uav_id}/heading", rr.Arrows3D(vectors=[[arm_m * 2, 0, 0]], colors=[[255, 80, 80]]),
                  static=True)
        self._log(f"world/uav/{uav_id}/marker", rr.Points3D([[0, 0, 0]], radii=[-MARKER_UI_PT], colors=[col],
                                                            labels=[str(uav_id)], show_labels=True), static=True)

    def uav_path(self, uav_id: int, piece: int, points: np.ndarray, live: bool = True, file: bool = True) -> None:
        """Piece ``piece`` of the flown path so far (it replaces the piece's earlier state);
        earlier pieces stay as they were logged. To the live stream with ``live``, to the file
        with ``file``."""
        if not self.rr or len(points) < 2:
            return
        self._log(f"world/paths/uav{uav_id}/{piece}",
                  self.rr.LineStrips3D([points], colors=[uav_rgb(uav_id)], radii=[-1.5]), live=live, file=file)

    def target_body(self, target_id: int) -> None:
        if not self.rr:
            return
        self._log(f"world/truth/target/{target_id}",
                  self.rr.Points3D.from_fields(radii=[-MARKER_UI_PT], colors=[[220, 40, 40]],
                                               labels=[f"T{target_id}"], show_labels=True), static=True)

    def fleet(self, sim_time_ns: np.ndarray, soc: np.ndarray, rtf: float | None) -> None:
        """Each UAV's battery charge [%] at several instants (``soc`` (T, n), 0..1), and the
        real-time factor of the last stretch of the run (simulated over wall time), at the last."""
        if not self.rr or len(sim_time_ns) == 0:
            return
        for i in range(soc.shape[1]):
            self._columns(f"fleet/battery/uav{i + 1}", sim_time_ns,
                          self.rr.Scalars.columns(scalars=100.0 * np.asarray(soc[:, i], dtype=float)))
        if rtf is not None:
            self.at(int(sim_time_ns[-1]))
            self._log("fleet/rtf", self.rr.Scalars(rtf))

    def series_styles(self, n_uavs: int, tracked: list[int]) -> None:
        """Names and colours of the time series (static)."""
        if not self.rr:
            return
        rr = self.rr
        for i in range(1, n_uavs + 1):
            self._log(f"fleet/battery/uav{i}", rr.SeriesLines(names=[f"UAV {i}"], colors=[uav_rgb(i)]), static=True)
        for i in tracked:
            self._log(f"tracking/continuity/uav{i}", rr.SeriesLines(names=[f"UAV {i}"], colors=[uav_rgb(i)]),
                      static=True)
        self._log("fleet/rtf", rr.SeriesLines(names=["RTF"], colors=[[60, 60, 60]]), static=True)
        self._log("coverage/fraction", rr.SeriesLines(names=["covered"], colors=[[46, 139, 62]]), static=True)
        self._log("network/pdr", rr.SeriesLines(names=["PDR"], colors=[[80, 80, 200]]), static=True)

    # ----- search -----
    def search_plan(self, subareas: list[np.ndarray], paths: list[np.ndarray], altitude_m: float,
                    to_px=None) -> None:
        """Sub-area outlines on the ground and each UAV's planned path at its altitude (static, 3D);
        with ``to_px`` (world x/y [m] (k, 2) -> map pixels (k, 2)) also on the 2D map, labelled."""
        if not self.rr:
            return
        rr = self.rr
        for i, (poly, path) in enumerate(zip(subareas, paths)):
            col = uav_rgb(i + 1)
            ring = np.column_stack([poly[:, :2], np.full(len(poly), 0.05)])
            self._log(f"world/search/subarea/{i + 1}", rr.LineStrips3D([ring], colors=[[255, 255, 255]], radii=[-1.0]),
                      static=True)
            wp = np.column_stack([path[:, :2], np.full(len(path), altitude_m)])
            self._log(f"world/search/plan/{i + 1}", rr.LineStrips3D([wp], colors=[col], radii=[-0.75]), static=True)
        if to_px is None:
            return
        rings = [to_px(np.asarray(p)[:, :2]) for p in subareas]
        self._log("map/subareas", rr.LineStrips2D(rings, colors=[[30, 30, 30]], radii=[-1.5],
                                                  draw_order=20.0), static=True)
        centres = [r[:-1].mean(axis=0) if len(r) > 1 else r[0] for r in rings]
        self._log("map/labels", rr.Points2D(centres, radii=[-0.1], colors=[[0, 0, 0]],
                                            labels=[f"sub-area {i + 1}" for i in range(len(rings))],
                                            show_labels=True, draw_order=40.0), static=True)
        self._log("map/lanes", rr.LineStrips2D([to_px(np.asarray(p)[:, :2]) for p in paths],
                                               colors=[uav_rgb(i + 1) for i in range(len(paths))], radii=[-0.75],
                                               draw_order=30.0), static=True)

    def map_frame(self, origin_px, px_per_m) -> None:
        """The map's world frame (static): ``map/world`` carries the transform from world x/y [m,
        ENU] to the map's pixels (``origin_px``: the pixel of world (0, 0); ``px_per_m``: pixels
        per metre along x and y, y negative for north up), so that a process without the map
        raster (the GCS) draws on the map in metres under it."""
        if self.rr:
            self._log("map/world", self.rr.Transform3D(translation=[float(origin_px[0]), float(origin_px[1]), 0.0],
                                                       scale=[float(px_per_m[0]), float(px_per_m[1]), 1.0]),
                      static=True)

    def open_sweep(self, uav_id: int, waypoints_xy: np.ndarray | None, altitude_m: float, text: str) -> None:
        """The unflown rest of UAV ``uav_id``'s abandoned sweep (grey, on the map and in 3D) while
        it waits for a UAV, at the current time; None clears it (taken over). ``text`` goes to
        the event log (``timeline/gcs``)."""
        if not self.rr:
            return
        rr = self.rr
        if waypoints_xy is None:
            self._log(f"world/search/open/{uav_id}", rr.Clear(recursive=False))
            self._log(f"map/world/open/{uav_id}", rr.Clear(recursive=False))
        else:
            wp = np.asarray(waypoints_xy, dtype=float)[:, :2]
            self._log(f"world/search/open/{uav_id}", rr.LineStrips3D(
                [np.column_stack([wp, np.full(len(wp), altitude_m)])], colors=[[150, 150, 150]], radii=[-1.5]))
            self._log(f"map/world/open/{uav_id}", rr.LineStrips2D([wp], colors=[[120, 120, 120]], radii=[-2.0],
                                                                  draw_order=35.0))
        if text:
            self._log("timeline/gcs", rr.TextLog(text))

    def replan(self, n: int, uav_id: int, waypoints_xy: np.ndarray, altitude_m: float, text: str) -> None:
        """Re-plan ``n`` (1-based) at the current time: UAV ``uav_id`` flies ``waypoints_xy``
        (k, 2) [m, world ENU], drawn in its colour on the map (``map/world/replan/<n>``, labelled)
        and in 3D (``world/search/replan/<n>``); ``text`` goes to the event log."""
        if not self.rr:
            return
        rr = self.rr
        wp = np.asarray(waypoints_xy, dtype=float)[:, :2]
        col = uav_rgb(uav_id)
        self._log(f"world/search/replan/{n}", rr.LineStrips3D([np.column_stack([wp, np.full(len(wp), altitude_m)])],
                                                               colors=[col], radii=[-2.0]))
        self._log(f"map/world/replan/{n}", rr.LineStrips2D([wp], colors=[col], radii=[-2.0], draw_order=36.0,
                                                           labels=[f"re-plan {n}: UAV {uav_id}"], show_labels=True))
        self._log("timeline/gcs", rr.TextLog(text))

    def map_uavs(self, sim_time_ns: np.ndarray, px: np.ndarray) -> None:
        """The UAVs on the 2D map at several instants: ``px`` (T, n, 2) map pixels."""
        if not self.rr or len(sim_time_ns) == 0:
            return
        for i in range(px.shape[1]):
            self._columns(f"map/uav/{i + 1}", sim_time_ns, self.rr.Points2D.columns(positions=px[:, i, :]))

    def map_uav_styles(self, n_uavs: int) -> None:
        if not self.rr:
            return
        for i in range(1, n_uavs + 1):
            self._log(f"map/uav/{i}", self.rr.Points2D.from_fields(radii=[-5.0], colors=[uav_rgb(i)],
                                                                   labels=[str(i)], show_labels=True,
                                                                   draw_order=50.0), static=True)

    def coverage_map(self, rgb: np.ndarray, fraction: float) -> None:
        """The coverage raster (north up, RGB) at the current time, and the covered fraction."""
        if not self.rr:
            return
        rr = self.rr
        import cv2

        ok, png = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))  # a few kB: big flat areas
        img = rr.EncodedImage(contents=png.tobytes(), media_type="image/png", draw_order=0.0) if ok else \
            rr.Image(np.ascontiguousarray(rgb), draw_order=0.0)
        self._log("map/coverage", img)
        self._log("coverage/fraction", rr.Scalars(fraction))

    # ----- tracking -----
    def _next_frame(self, uav_id: int) -> bool:
        """Count a camera frame of UAV ``uav_id``; whether it goes to the live stream too."""
        n = self._camera_frames.get(uav_id, 0)
        self._camera_frames[uav_id] = n + 1
        self._frame_live[uav_id] = self.live is not None and n % self.live_camera_every == 0
        return self._frame_live[uav_id]

    def _camera_static(self, uav_id: int, camera=None) -> None:
        """Once per camera: the box classes (colours and names, an annotation context) and, with
        ``camera``, the pinhole (the live stream's for the scaled image)."""
        if uav_id in self._pinholes:
            return
        rr = self.rr
        base = f"world/camera/uav{uav_id}"
        self._log(f"{base}/image/boxes", rr.AnnotationContext(
            [rr.AnnotationInfo(id=i + 1, label=name, color=BOX_COLORS[name]) for i, name in enumerate(BOX_CLASSES)]),
            static=True)
        if camera is None:
            return
        self._pinholes.add(uav_id)
        from shared.camera import intrinsics

        w, h = camera.width_px, camera.height_px
        for s in self.streams:
            k = self.live_camera_scale if s is self.live else 1.0
            kk = intrinsics(camera) * np.array([[k], [k], [1.0]])
            s.log(base, rr.Pinhole(image_from_camera=kk, resolution=[round(w * k), round(h * k)],
                                   camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=4.0,
                                   color=uav_rgb(uav_id), line_width=0.05), static=True)

    def camera_pose(self, uav_id: int, position_enu, yaw_rad: float, gimbal_pitch_rad: float,
                    camera) -> None:
        """The camera of UAV ``uav_id`` at its pose (world ENU [m], look direction and pitch from
        nadir [rad]) with its pinhole (``camera``: shared.camera.Camera), so its image and boxes sit
        in the 3D view as well as in its own 2D view. Starts a camera frame: the live stream gets
        this pose, the image and the boxes of every ``live_camera_every``-th frame only (the
        pinhole of the scaled image)."""
        if not self.rr:
            return
        from shared.camera import camera_rotation

        rr = self.rr
        live = self._next_frame(uav_id)
        self._posed.add(uav_id)
        self._camera_static(uav_id, camera)
        # The camera frame of shared/camera.py is RDF (x right, y down the image, z forward).
        self._log(f"world/camera/uav{uav_id}", rr.Transform3D(translation=[float(c) for c in position_enu],
                                                              mat3x3=camera_rotation(yaw_rad, gimbal_pitch_rad)),
                  live=live)

    def camera_frame(self, uav_id: int, image_bgr: np.ndarray, detections, predicted, estimated, truth) -> None:
        """A UAV's camera image with the detector's (green), predicted (blue), estimated (red) and
        true (white) boxes, (x, y, w, h) [px] (paper Fig. 8), as one entity ``image/boxes`` whose
        class ids name them (1 measured, 2 predicted, 3 estimated, 4 truth). Call
        :meth:`camera_pose` first (else this frame counts as a frame of its own)."""
        if not self.rr:
            return
        rr = self.rr
        if uav_id not in self._posed:
            self._next_frame(uav_id)
            self._camera_static(uav_id)
        self._posed.discard(uav_id)
        live = self._frame_live[uav_id]
        base = f"world/camera/uav{uav_id}/image"
        boxes, cls = [], []
        for i, bx in enumerate((list(detections), [predicted] if predicted else [], [estimated] if estimated else [],
                                [truth] if truth else [])):
            boxes += bx
            cls += [i + 1] * len(bx)
        arr = np.array(boxes, dtype=float).reshape(-1, 4)
        for s in self._streams(live):
            k = 1.0
            img = image_bgr
            if s is self.live and self.live_camera_scale != 1.0:
                import cv2

                k = self.live_camera_scale
                img = cv2.resize(image_bgr, (round(image_bgr.shape[1] * k), round(image_bgr.shape[0] * k)),
                                 interpolation=cv2.INTER_AREA)
            # JPEG: a raw 640 x 480 frame is 0.9 MB; encoded it is about 30 KB (1 ms with OpenCV).
            jpg = _encode_jpeg(img, 85 if s is not self.live else 70)
            s.log(base, rr.EncodedImage(contents=jpg, media_type="image/jpeg") if jpg is not None
                  else rr.Image(np.ascontiguousarray(img[..., ::-1])))
            s.log(f"{base}/boxes", rr.Boxes2D(array=arr * k, array_format=rr.Box2DFormat.XYWH, class_ids=cls,
                                              show_labels=False))

    def target_estimate(self, uav_id: int, estimated, measured) -> None:
        """The estimated (red) and measured (green) target ground positions (paper Fig. 9), one
        entity ``world/tracking/uav<i>``; live with the frame (after :meth:`camera_frame`)."""
        if not self.rr:
            return
        pts = [estimated] + ([measured] if measured is not None else [])
        self._log(f"world/tracking/uav{uav_id}", self.rr.Points3D(pts, colors=[[230, 40, 40], [40, 220, 40]][:len(pts)],
                                                                  radii=[0.3, 0.2][:len(pts)]),
                  live=self._frame_live.get(uav_id, True))

    def continuity(self, uav_id: int, value: float) -> None:
        """UAV ``uav_id``'s running tracking continuity; live with the frame."""
        if self.rr:
            self._log(f"tracking/continuity/uav{uav_id}", self.rr.Scalars(value),
                      live=self._frame_live.get(uav_id, True))

    # ----- network -----
    def links(self, segments: list, colors: list, pdr: float | None) -> None:
        """Radio links that carried traffic in the last window, coloured by quality (``network/``)."""
        if not self.rr:
            return
        rr = self.rr
        self._log("world/network/links", rr.LineStrips3D(segments, colors=colors, radii=[-1.5]))
        if pdr is not None:
            self._log("network/pdr", rr.Scalars(pdr))

    ROLE_COLORS = {"search": (90, 160, 255), "track": (230, 60, 60), "assist": (250, 170, 40),
                   "relieve": (170, 90, 230), "return": (140, 140, 140)}

    def coop_event(self, uav_id: int, role: str, text: str) -> None:
        """A UAV's cooperative event on the mission timeline (set the time with :meth:`at` first)."""
        if self.enabled:
            self._log(f"timeline/uav{uav_id}", self.rr.TextLog(f"UAV {uav_id} [{role}] {text}"))
            self._log(f"timeline/role/uav{uav_id}",
                      self.rr.Scalars(float(list(self.ROLE_COLORS).index(role)) if role in self.ROLE_COLORS
                                      else -1.0))

    def scalar(self, path: str, value: float) -> None:
        if self.rr:
            self._log(path, self.rr.Scalars(value))

    def close(self) -> None:
        for s in self.streams:
            s.flush()
            s.disconnect()


# --------------------------------------------------------------------------- the layout
@dataclass
class ViewSpec:
    """What a run's recording holds, for :func:`blueprint`: the region's bounding box
    (x0, y0, x1, y1) [m, world ENU], whether there is a search map, the tracked UAVs, whether
    the radio is emulated, whether cooperation is on and whether the GCS re-plans (its events
    go to the event log with the cooperation's)."""

    bounds: tuple[float, float, float, float]
    n_uavs: int
    search_map: bool = False
    cameras: list[int] = field(default_factory=list)
    network: bool = False
    coop: bool = False
    replans: bool = False


def blueprint(spec: ViewSpec):
    """The viewer's layout for a run: the 3D world framed on the region (left, large), the 2D
    map of sub-areas, lanes and coverage, a grid of camera views (one per tracked UAV), the time
    series (RTF, battery per UAV, coverage, PDR, continuity) and the text log of cooperation
    events. Panels are collapsed so the views get the window; the time panel shows ``sim_time``."""
    import rerun.blueprint as rrb

    x0, y0, x1, y1 = spec.bounds
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    span = max(x1 - x0, y1 - y0, 20.0)
    eye = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=[cx - 0.15 * span, cy - 1.0 * span, 0.75 * span],
                            look_target=[cx, cy, 0.0], eye_up=[0.0, 0.0, 1.0])
    world = rrb.Spatial3DView(origin="world", name="World (3D)", eye_controls=eye,
                              line_grid=rrb.LineGrid3D(visible=False))
    series = [rrb.TimeSeriesView(origin="fleet/rtf", name="RTF"),
              rrb.TimeSeriesView(origin="fleet/battery", name="Battery [%]")]
    if spec.search_map:
        series.append(rrb.TimeSeriesView(origin="coverage", name="Coverage fraction"))
    if spec.network:
        series.append(rrb.TimeSeriesView(origin="network", name="Packet delivery ratio"))
    if spec.cameras:
        series.append(rrb.TimeSeriesView(origin="tracking/continuity", name="Tracking continuity"))
    right: list = []
    if spec.search_map:
        right.append(rrb.Spatial2DView(origin="map", name="Map: sub-areas, lanes, coverage"))
    if spec.cameras:
        right.append(rrb.Grid(*[rrb.Spatial2DView(origin=f"world/camera/uav{i}", name=f"Camera UAV {i}")
                                for i in spec.cameras],
                              grid_columns=max(1, math.ceil(math.sqrt(len(spec.cameras)))), name="Cameras"))
    if spec.coop or spec.replans:
        right.append(rrb.TextLogView(origin="timeline", name="Events: cooperation, re-plans" if spec.coop and
                                     spec.replans else "Cooperation events" if spec.coop else "Re-plans"))
    top = rrb.Horizontal(world, rrb.Vertical(*right), column_shares=[3, 2]) if right else world
    bottom = rrb.Grid(*series, grid_columns=len(series) if len(series) <= 3 else math.ceil(len(series) / 2),
                      name="Time series")
    # The time panel collapsed to its play controls, on the simulated timeline (not log_time).
    return rrb.Blueprint(rrb.Vertical(top, bottom, row_shares=[3, 1]),
                         rrb.TimePanel(state="collapsed", timeline=TIMELINE), auto_views=False, collapse_panels=True)


# --------------------------------------------------------------------------- merging
def rerun_exe() -> str | None:
    """The ``rerun`` command of this Python environment (rerun-sdk ships it), or the PATH's."""
    here = Path(sys.executable).with_name("rerun")
    return str(here) if here.exists() else shutil.which("rerun")


def merge_recordings(out: Path, parts: list[Path], timeout_s: float = 600.0) -> bool:
    """Merge ``parts`` (.rrd files of one recording id) into ``out`` with ``rerun rrd merge`` (each
    part's blueprint included), then remove the parts other than ``out``. Returns False, leaving
    every file as it was, when there is nothing to merge or the merge fails."""
    parts = [p for p in parts if p.exists() and p.stat().st_size > 0]
    exe = rerun_exe()
    if len(parts) < 2 or exe is None:
        return False
    tmp = out.with_name(out.name + ".merging")
    try:
        r = subprocess.run([exe, "rrd", "merge", *map(str, parts), "-o", str(tmp)], capture_output=True,
                           text=True, timeout=timeout_s)
    except (OSError, subprocess.TimeoutExpired) as exc:
        log.error("rerun rrd merge failed: %s", exc)
        tmp.unlink(missing_ok=True)
        return False
    if r.returncode != 0 or not tmp.exists() or tmp.stat().st_size == 0:
        log.error("rerun rrd merge failed (%s): %s", r.returncode, r.stderr.strip()[-2000:])
        tmp.unlink(missing_ok=True)
        return False
    tmp.replace(out)
    for p in parts:
        if p != out:
            p.unlink(missing_ok=True)
    return True

"""The one place that talks to Rerun.

Every process that logs calls :func:`init` with the run id as recording id, so
all of them land in one recording, on the ``sim_time`` timeline, with entity
paths that mirror the Zenoh keys (``world/uav/3``...).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

APP_ID = "cf-uavs-mtst"
TIMELINE = "sim_time"


class Viz:
    """A Rerun recording stream, or a no-op when visualisation is off."""

    def __init__(self, run_id: str, mode: str = "none", url: str | None = None, save: Path | None = None,
                 process: str = "world"):
        self.enabled = mode != "none" or save is not None
        self.rr = None
        if not self.enabled:
            return
        import rerun as rr

        self.rr = rr
        self.stream = rr.RecordingStream(APP_ID, recording_id=run_id)
        sinks = []
        if save is not None:
            sinks.append(rr.FileSink(str(save)))
        if mode == "spawn":
            rr.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        elif mode == "connect":
            sinks.append(rr.GrpcSink(url) if url else rr.GrpcSink())
        self.stream.set_sinks(*sinks)
        log.info("rerun: recording %s from %s (%s%s)", run_id, process, mode, f", saving {save}" if save else "")

    def at(self, sim_time_ns: int) -> None:
        if self.rr:
            self.stream.set_time(TIMELINE, duration=sim_time_ns * 1e-9)

    # ----- world scene -----
    def ground(self, half_size_m: float) -> None:
        if not self.rr:
            return
        rr = self.rr
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.stream.log(
            "world/ground",
            rr.Boxes3D(centers=[[0, 0, -0.05]], half_sizes=[[half_size_m, half_size_m, 0.05]],
                       colors=[[90, 120, 70]], fill_mode="solid"),
            static=True,
        )

    def uav_poses(self, sim_time_ns: np.ndarray, positions: np.ndarray, quats_wxyz: np.ndarray) -> None:
        """Poses of all UAVs at several instants, sent as columns (one call per UAV, not per sample).

        ``positions`` is (T, n, 3), ``quats_wxyz`` (T, n, 4), ``sim_time_ns`` (T,).
        """
        if not self.rr or len(sim_time_ns) == 0:
            return
        rr = self.rr
        times = rr.TimeColumn(TIMELINE, duration=np.asarray(sim_time_ns) * 1e-9)
        xyzw = np.asarray(quats_wxyz)[..., [1, 2, 3, 0]]
        for i in range(positions.shape[1]):
            self.stream.send_columns(
                f"world/uav/{i + 1}", indexes=[times],
                columns=rr.Transform3D.columns(translation=positions[:, i, :], quaternion=xyzw[:, i, :]))

    def targets(self, sim_time_ns: np.ndarray, positions: np.ndarray) -> None:
        """Target markers at several instants; ``positions`` is (T, m, 3)."""
        if not self.rr or len(sim_time_ns) == 0:
            return
        rr = self.rr
        times = rr.TimeColumn(TIMELINE, duration=np.asarray(sim_time_ns) * 1e-9)
        for j in range(positions.shape[1]):
            centers = positions[:, j, :] + np.array([0.0, 0.0, 0.875])
            self.stream.send_columns(f"world/truth/target/{j + 1}", indexes=[times],
                                     columns=rr.Boxes3D.columns(centers=centers))

    def uav_body(self, uav_id: int, arm_m: float) -> None:
        if not self.rr:
            return
        rr = self.rr
        self.stream.log(f"world/uav/{uav_id}/body",
                        rr.Boxes3D(half_sizes=[[arm_m, arm_m, 0.05]], colors=[[230, 180, 40]],
                                   labels=[f"UAV {uav_id}"]), static=True)
        self.stream.log(f"world/uav/{uav_id}/heading",
                        rr.Arrows3D(vectors=[[arm_m * 2, 0, 0]], colors=[[255, 80, 80]]), static=True)

    def uav_path_chunk(self, uav_id: int, chunk: int, points: np.ndarray) -> None:
        """A piece of the flown path; pieces stay visible once logged."""
        if not self.rr or len(points) < 2:
            return
        self.stream.log(f"world/paths/uav{uav_id}/{chunk}",
                        self.rr.LineStrips3D([points], colors=[[240, 200, 60]], radii=[0.15]))

    def target_body(self, target_id: int) -> None:
        if not self.rr:
            return
        rr = self.rr
        self.stream.log(f"world/truth/target/{target_id}",
                        rr.Boxes3D(half_sizes=[[0.25, 0.25, 0.875]], colors=[[220, 40, 40]],
                                   labels=[f"target {target_id}"]), static=True)

    # ----- search -----
    def search_plan(self, subareas: list[np.ndarray], paths: list[np.ndarray], altitude_m: float) -> None:
        """Sub-area outlines on the ground and each UAV's planned path at its altitude (static)."""
        if not self.rr:
            return
        rr = self.rr
        for i, (poly, path) in enumerate(zip(subareas, paths)):
            ring = np.column_stack([poly[:, :2], np.full(len(poly), 0.05)])
            self.stream.log(f"world/search/subarea/{i + 1}",
                            rr.LineStrips3D([ring], colors=[[255, 255, 255]], radii=[0.5],
                                            labels=[f"sub-area {i + 1}"]), static=True)
            wp = np.column_stack([path[:, :2], np.full(len(path), altitude_m)])
            self.stream.log(f"world/search/plan/{i + 1}",
                            rr.LineStrips3D([wp], colors=[[80, 160, 255]], radii=[0.2]), static=True)

    def coverage_map(self, rgb: np.ndarray, fraction: float) -> None:
        """The coverage raster (north up) at the current time, and the covered fraction."""
        if not self.rr:
            return
        self.stream.log("coverage/map", self.rr.Image(rgb))
        self.stream.log("coverage/fraction", self.rr.Scalars(fraction))

    # ----- tracking -----
    def camera_frame(self, uav_id: int, image_bgr: np.ndarray, detections, predicted, estimated, truth) -> None:
        """A UAV's camera image with the detector's (green), predicted (blue), estimated (red) and
        true (white) boxes, (x, y, w, h) [px] (paper Fig. 8)."""
        if not self.rr:
            return
        import cv2  # the tracker's dependency; this sink is used by other services too

        rr = self.rr
        base = f"camera/uav{uav_id}"
        # JPEG: a raw 640 x 480 frame is 0.9 MB, so nine cameras at 2 Hz filled 10 MB per simulated
        # second; encoded it is about 30 KB (1 ms with OpenCV).
        ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(image_bgr), [cv2.IMWRITE_JPEG_QUALITY, 85])
        if ok:
            self.stream.log(f"{base}/image", rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
        else:
            self.stream.log(f"{base}/image", rr.Image(np.ascontiguousarray(image_bgr[..., ::-1])))
        for name, boxes, color in (("measured", list(detections), (40, 220, 40)),
                                   ("predicted", [predicted] if predicted else [], (60, 120, 255)),
                                   ("estimated", [estimated] if estimated else [], (230, 40, 40)),
                                   ("truth", [truth] if truth else [], (255, 255, 255))):
            if boxes:
                self.stream.log(f"{base}/image/{name}", rr.Boxes2D(array=np.array(boxes, dtype=float),
                                                                   array_format=rr.Box2DFormat.XYWH,
                                                                   colors=[color]))
            else:
                self.stream.log(f"{base}/image/{name}", rr.Clear(recursive=False))

    def target_estimate(self, uav_id: int, estimated, measured) -> None:
        """The estimated (red) and measured (green) target ground positions (paper Fig. 9)."""
        if not self.rr:
            return
        rr = self.rr
        self.stream.log(f"world/tracking/uav{uav_id}/estimated", rr.Points3D([estimated], colors=[[230, 40, 40]],
                                                                             radii=[0.3]))
        if measured is not None:
            self.stream.log(f"world/tracking/uav{uav_id}/measured", rr.Points3D([measured], colors=[[40, 220, 40]],
                                                                                radii=[0.2]))

    # ----- network -----
    def links(self, segments: list, colors: list, pdr: float | None) -> None:
        """Radio links that carried traffic in the last window, coloured by quality (``network/``)."""
        if not self.rr:
            return
        rr = self.rr
        self.stream.log("world/network/links", rr.LineStrips3D(segments, colors=colors, radii=[0.4]))
        if pdr is not None:
            self.stream.log("network/pdr", rr.Scalars(pdr))

    ROLE_COLORS = {"search": (90, 160, 255), "track": (230, 60, 60), "assist": (250, 170, 40),
                   "relieve": (170, 90, 230), "return": (140, 140, 140)}

    def coop_event(self, uav_id: int, role: str, text: str) -> None:
        """A UAV's cooperative event on the mission timeline (set the time with :meth:`at` first)."""
        if self.enabled:
            self.stream.log(f"timeline/uav{uav_id}", self.rr.TextLog(f"[{role}] {text}"))
            self.stream.log(f"timeline/role/uav{uav_id}",
                            self.rr.Scalars(float(list(self.ROLE_COLORS).index(role)) if role in self.ROLE_COLORS
                                            else -1.0))

    def scalar(self, path: str, value: float) -> None:
        if self.rr:
            self.stream.log(path, self.rr.Scalars(value))

    def close(self) -> None:
        if self.rr:
            self.stream.flush()
            self.stream.disconnect()

"""Onboard gimbal-camera images of the scenario's world, and their ground truth.

:class:`SceneRenderer` builds its own MuJoCo model from the scenario
(:func:`shared.scene.build_mjcf` with ``render=True``: articulated
targets, trees, buildings, ground marks, the seeded grass texture) and never
steps it: :meth:`SceneRenderer.set_state` writes the poses the world published
and runs kinematics only.

Camera: a stabilised gimbal at the UAV's body origin, looking along the
vehicle's heading (the yaw of its body quaternion) and pitched from nadir by
the gimbal pitch; body roll and pitch do not move it. Its pose and intrinsics
are those of :mod:`shared.camera` (``camera_rotation``, ``intrinsics``), so a
world point drawn in an image lies where :func:`shared.camera.project` puts it
(``tests/test_render.py`` measures the agreement). Each UAV's own geoms are
hidden in its own images; other UAVs are visible.

Images are BGR uint8 (H, W, 3), row 0 at the top, in OpenCV's pixel frame
(pixel (0, 0) covers [0, 1) x [0, 1)). Boxes are ``(x, y, w, h)`` [px], top-left
corner, the same frame.

OpenGL: the renderer opens its own context (``gl_backend``: ``egl`` for headless
rendering, on the GPU or Mesa's llvmpipe; ``osmesa``; ``glfw`` with a display),
so it does not depend on ``MUJOCO_GL`` having been set before the first
``import mujoco``.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Callable, Sequence
from typing import Literal

import cv2
import mujoco
import numpy as np

from shared.camera import Camera, camera_rotation, project
from shared.messages import TargetTruth
from shared.scenario import Scenario, TargetKind
from shared.scene import (GROUND_TEXTURE, GROUP_TARGET, PEDESTRIAN_JOINTS, RENDER_CAMERA, build_mjcf,
                          gait_pose, ground_texture, target_body, uav_body)

Box = tuple[float, float, float, float]  # (x, y, w, h) [px], top-left corner, OpenCV image frame

MIN_DEPTH_M = 0.1  # sample points nearer the image plane than this (the near clip plane) are left out
_OBJ_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)  # a plain int: numpy compares enum members one by one
_MJ_FROM_CV = np.array([1.0, -1.0, -1.0])  # MuJoCo camera axes (x right, y up, looks along -z) from OpenCV's


def _fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


_SPHERE = _fibonacci_sphere(64)
_RING = np.column_stack([np.cos(np.linspace(0, 2 * math.pi, 24, endpoint=False)),
                         np.sin(np.linspace(0, 2 * math.pi, 24, endpoint=False))])


def _geom_samples(model: mujoco.MjModel, gid: int) -> np.ndarray:
    """(k, 3) points on geom ``gid``'s surface in its own frame [m] (box: its 8 corners)."""
    size = model.geom_size[gid]
    kind = model.geom_type[gid]
    g = mujoco.mjtGeom
    if kind == g.mjGEOM_BOX:
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size
    if kind == g.mjGEOM_SPHERE:
        return _SPHERE * size[0]
    if kind == g.mjGEOM_ELLIPSOID:
        return _SPHERE * size
    if kind == g.mjGEOM_CAPSULE:
        r, hl = size[0], size[1]
        return np.vstack([_SPHERE * r + (0.0, 0.0, hl), _SPHERE * r - (0.0, 0.0, hl)])
    if kind == g.mjGEOM_CYLINDER:
        r, hl = size[0], size[1]
        ring = np.column_stack([_RING * r, np.zeros(len(_RING))])
        return np.vstack([ring + (0.0, 0.0, hl), ring - (0.0, 0.0, hl)])
    raise ValueError(f"geom {model.geom(gid).name!r}: no sample points for geom type {int(kind)}")


def yaw_from_quaternion(quat_wxyz: np.ndarray) -> np.ndarray:
    """Heading [rad, CCW from East] of body quaternions (..., 4) (w, x, y, z), world_from_body."""
    q = np.asarray(quat_wxyz, dtype=float)
    w, x, y, z = (q[..., i] for i in range(4))
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


GlBackend = Literal["egl", "osmesa", "glfw"]


def _gl_context(backend: GlBackend | None, width: int, height: int):
    """An OpenGL context of ``backend`` (None: ``MUJOCO_GL`` when it names one of these, else egl)."""
    if backend is None:
        env = os.environ.get("MUJOCO_GL", "").strip().lower()
        backend = env if env in ("egl", "osmesa", "glfw") else "egl"
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend == "glfw":
        from mujoco.glfw import GLContext
    else:
        raise ValueError(f"gl_backend={backend!r} must be 'egl', 'osmesa' or 'glfw'")
    return GLContext(width, height)


class SceneRenderer:
    """Renders each UAV's gimbal camera and the targets' true image boxes.

    ``width`` / ``height`` [px] default to the scenario camera's; the fields of
    view stay the scenario's (``self.camera`` is the resulting camera model).
    ``fast``: no shadows, no multisampling, no reflections, no skybox; ``fast=False``
    keeps MuJoCo's defaults (4096 px shadow map, 4x multisampling, skybox).
    ``skybox`` overrides the sky either way: only tilted gimbals see it (without it
    the sky is black); it costs 1-2 ms of a ~15 ms frame on llvmpipe
    (benchmarks/bench_render.py). Holds an OpenGL context (``gl_backend``, see
    the module notes): call :meth:`close` (or use it as a context manager).
    ``mjcf_edit``: a function of the render model's MJCF text that returns the text to compile
    (the training renders add scenery and change light and shadow settings with it); it must
    keep the scenario's bodies, joints, the camera and the ground texture by their names.
    """

    def __init__(self, sc: Scenario, width: int | None = None, height: int | None = None, fast: bool = True,
                 skybox: bool | None = None, gl_backend: GlBackend | None = None,
                 mjcf_edit: Callable[[str], str] | None = None):
        w = sc.camera.width_px if width is None else int(width)
        h = sc.camera.height_px if height is None else int(height)
        if not (16 <= w <= 8192):
            raise ValueError(f"width={width!r} must be in 16..8192 px")
        if not (16 <= h <= 8192):
            raise ValueError(f"height={height!r} must be in 16..8192 px")
        base = sc.camera.model()
        if (w, h) == (base.width_px, base.height_px):
            self.camera = base
        elif sc.camera.focal_length_mm is not None:
            self.camera = Camera(hfov_rad=base.hfov_rad, vfov_rad=base.vfov_rad, width_px=w, height_px=h,
                                 fps=base.fps)
        else:
            self.camera = Camera(hfov_rad=base.hfov_rad, width_px=w, height_px=h, fps=base.fps)
        self.sc = sc
        self.width, self.height = w, h
        self.fast = fast
        xml = build_mjcf(sc, render=True, fast=fast, camera=self.camera)
        m = mujoco.MjModel.from_xml_string(xml if mjcf_edit is None else mjcf_edit(xml))
        if sc.scene.ground == "grass":
            tid = m.texture(GROUND_TEXTURE).id
            adr, n = m.tex_adr[tid], m.tex_width[tid] * m.tex_height[tid] * m.tex_nchannel[tid]
            m.tex_data[adr:adr + n] = ground_texture(sc, int(m.tex_width[tid])).reshape(-1)
        self.model = m
        self.data = mujoco.MjData(m)
        self.n_uavs = sc.uavs.count
        self.n_targets = len(sc.targets)
        self._cam = m.camera(RENDER_CAMERA).id
        self._uav_qadr = np.array([m.jnt_qposadr[m.joint(f"{uav_body(i)}_free").id]
                                   for i in range(1, self.n_uavs + 1)], dtype=np.intp)
        body_root = m.body_rootid
        uav_bodies = [m.body(uav_body(i)).id for i in range(1, self.n_uavs + 1)]
        self._uav_geoms = [np.flatnonzero(body_root[m.geom_bodyid] == b) for b in uav_bodies]
        self._tgt_qadr = []
        self._tgt_joint_qadr: list[dict[str, int]] = []
        self._tgt_geoms = []
        self._tgt_samples: list[tuple[np.ndarray, np.ndarray]] = []
        self.geom_target = np.zeros(m.ngeom, dtype=np.int32)  # 1-based target id of each geom, 0 = none
        for j, t in enumerate(sc.targets, start=1):
            tb = target_body(j)
            self._tgt_qadr.append(int(m.jnt_qposadr[m.joint(f"{tb}_free").id]))
            self._tgt_joint_qadr.append({
                name: int(m.jnt_qposadr[m.joint(f"{tb}_{name}").id]) for name in PEDESTRIAN_JOINTS
            } if t.kind == TargetKind.PEDESTRIAN else {})
            geoms = np.flatnonzero(body_root[m.geom_bodyid] == m.body(tb).id)
            self._tgt_geoms.append(geoms)
            self.geom_target[geoms] = j
            pts = [_geom_samples(m, int(g)) for g in geoms]
            self._tgt_samples.append((np.repeat(geoms, [len(p) for p in pts]), np.vstack(pts)))
        self.uav_pos = np.array([[x, y, 0.12] for x, y in sc.start_positions()], dtype=float)
        self.uav_yaw = np.zeros(self.n_uavs)
        self.gimbal_pitch = np.zeros(self.n_uavs)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = 1
        self._opt.sitegroup[:] = 0  # rotor and IMU sites are not part of the world
        self._opt_target = mujoco.MjvOption()
        self._opt_target.geomgroup[:] = 0
        self._opt_target.geomgroup[GROUP_TARGET] = 1
        self._opt_target.sitegroup[:] = 0
        self._scene = mujoco.MjvScene(m, maxgeom=m.ngeom + 16)
        flags = self._scene.flags
        if fast:
            flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = int(not fast if skybox is None else skybox)
        self._mjv_cam = mujoco.MjvCamera()
        self._mjv_cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._mjv_cam.fixedcamid = self._cam
        self._rect = mujoco.MjrRect(0, 0, w, h)
        self._rgb = np.empty((h, w, 3), dtype=np.uint8)
        self._gl = _gl_context(gl_backend, w, h)
        self._mjr = None
        try:
            self._gl.make_current()
            self._mjr = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        except Exception:
            self.close()
            raise
        self._kinematics()

    # ----- lifecycle -----
    def close(self) -> None:
        """Free the MuJoCo render context and the OpenGL context (idempotent)."""
        gl, self._gl = self._gl, None
        if gl is None:
            return
        if self._mjr is not None:
            gl.make_current()
            self._mjr.free()
            self._mjr = None
        gl.free()

    def __del__(self) -> None:
        # At interpreter exit the EGL display is already terminated (mujoco.egl's atexit hook), and
        # a module's globals (``sys`` here) may already be None.
        if getattr(self, "_gl", None) is not None and sys is not None and not sys.is_finalizing():
            self.close()

    def __enter__(self) -> "SceneRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----- state -----
    def set_state(self, uav_pos, uav_quat, gimbal_pitch, targets: Sequence[TargetTruth] = ()) -> None:
        """Pose every UAV and the given targets; kinematics only (nothing is stepped).

        ``uav_pos`` (n, 3) body origins [m, world ENU]; ``uav_quat`` (n, 4) world_from_body
        (w, x, y, z); ``gimbal_pitch`` (n,) from nadir [rad]; ``targets``: truths to apply
        (others keep their last pose); a pedestrian's limbs follow its ``gait_phase`` and
        ground speed (:func:`shared.scene.gait_pose`).
        """
        n = self.n_uavs
        pos = np.asarray(uav_pos, dtype=float)
        quat = np.asarray(uav_quat, dtype=float)
        pitch = np.asarray(gimbal_pitch, dtype=float).reshape(-1)
        if pos.shape != (n, 3) or not np.isfinite(pos).all():
            raise ValueError(f"uav_pos must be ({n}, 3) finite values [m], got shape {pos.shape}")
        if quat.shape != (n, 4) or not np.isfinite(quat).all():
            raise ValueError(f"uav_quat must be ({n}, 4) finite (w, x, y, z), got shape {quat.shape}")
        norm = np.linalg.norm(quat, axis=1)
        if (norm < 1e-9).any():
            raise ValueError(f"uav_quat rows {np.flatnonzero(norm < 1e-9).tolist()} are zero")
        if pitch.shape != (n,) or not np.isfinite(pitch).all():
            raise ValueError(f"gimbal_pitch must be ({n},) finite values [rad], got shape {pitch.shape}")
        quat = quat / norm[:, None]
        qpos = self.data.qpos
        qpos[self._uav_qadr[:, None] + np.arange(3)] = pos
        qpos[self._uav_qadr[:, None] + np.arange(3, 7)] = quat
        self.uav_pos = pos.copy()
        self.uav_yaw = yaw_from_quaternion(quat)
        self.gimbal_pitch = pitch.copy()
        for tt in targets:
            self._pose_target(tt)
        self._kinematics()

    def _pose_target(self, tt: TargetTruth) -> None:
        j = tt.target_id
        if not 1 <= j <= self.n_targets:
            raise ValueError(f"targets: target_id={j} is not in the scenario (1..{self.n_targets})")
        t = self.sc.targets[j - 1]
        x, y, z = tt.position_m
        sink = 0.0
        if t.kind == TargetKind.PEDESTRIAN:
            q, sink = gait_pose(tt.gait_phase, math.hypot(tt.velocity_m_s[0], tt.velocity_m_s[1]), t.height_m)
            for name, adr in self._tgt_joint_qadr[j - 1].items():
                self.data.qpos[adr] = q[name]
        a = self._tgt_qadr[j - 1]
        h = tt.heading_rad
        self.data.qpos[a:a + 7] = (x, y, z - sink, math.cos(h / 2), 0.0, 0.0, math.sin(h / 2))

    def _kinematics(self) -> None:
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def camera_pose(self, uav_id: int) -> tuple[np.ndarray, float, float]:
        """(position [m, world ENU], yaw [rad], gimbal pitch from nadir [rad]) of a UAV's camera,
        as :func:`shared.camera.project` takes them."""
        i = self._uav_index(uav_id)
        return self.uav_pos[i].copy(), float(self.uav_yaw[i]), float(self.gimbal_pitch[i])

    def _uav_index(self, uav_id: int) -> int:
        if not 1 <= uav_id <= self.n_uavs:
            raise ValueError(f"uav_id={uav_id} is not in the scenario (1..{self.n_uavs})")
        return uav_id - 1

    # ----- images -----
    def _draw(self, uav_id: int, option: mujoco.MjvOption, hide: np.ndarray, segment: bool) -> np.ndarray:
        """Render UAV ``uav_id``'s view with the ``hide`` geoms left out; the RGB buffer, bottom row first."""
        if self._gl is None:
            raise RuntimeError("SceneRenderer is closed")
        i = self._uav_index(uav_id)
        rot = camera_rotation(self.uav_yaw[i], self.gimbal_pitch[i]) * _MJ_FROM_CV
        self.data.cam_xpos[self._cam] = self.uav_pos[i]
        self.data.cam_xmat[self._cam] = rot.reshape(-1)
        rgba = self.model.geom_rgba
        alpha = rgba[hide, 3].copy()
        rgba[hide, 3] = 0.0  # MuJoCo leaves fully transparent geoms out of the scene
        try:
            mujoco.mjv_updateScene(self.model, self.data, option, None, self._mjv_cam,
                                   mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        finally:
            rgba[hide, 3] = alpha
        flags = self._scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = int(segment)
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = int(segment)
        self._gl.make_current()
        mujoco.mjr_render(self._rect, self._scene, self._mjr)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._mjr)
        return self._rgb

    def render(self, uav_id: int) -> np.ndarray:
        """UAV ``uav_id``'s camera image, BGR uint8 (H, W, 3)."""
        rgb = self._draw(uav_id, self._opt, self._uav_geoms[self._uav_index(uav_id)], segment=False)
        return cv2.flip(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), 0)  # 0.1 ms; numpy's [::-1, :, ::-1] copy 2 ms

    def segmentation(self, uav_id: int, target_only: int | None = None) -> np.ndarray:
        """(H, W) int32 id of the geom seen at each pixel, -1 where none (sky).

        ``target_only``: render that target alone (everything else hidden), for its
        unoccluded silhouette. Costs one full render pass.
        """
        if target_only is None:
            option, hide = self._opt, self._uav_geoms[self._uav_index(uav_id)]
        else:
            if not 1 <= target_only <= self.n_targets:
                raise ValueError(f"target_only={target_only} is not in the scenario (1..{self.n_targets})")
            option = self._opt_target
            hide = np.flatnonzero((self.geom_target != 0) & (self.geom_target != target_only))
        rgb = self._draw(uav_id, option, hide, segment=True)[::-1]
        # Segmentation colours encode the scene geom index + 1 (0: background).
        seg = rgb[..., 0].astype(np.int32) | rgb[..., 1].astype(np.int32) << 8 | rgb[..., 2].astype(np.int32) << 16
        scn = self._scene
        lut = np.full(scn.ngeom + 1, -1, dtype=np.int32)
        for k in range(scn.ngeom):
            g = scn.geoms[k]
            if g.objtype == _OBJ_GEOM and g.segid >= 0:
                lut[g.segid + 1] = g.objid
        return lut[np.minimum(seg, scn.ngeom)]

    def target_mask(self, uav_id: int, target_id: int, seg: np.ndarray | None = None) -> np.ndarray:
        """(H, W) bool: pixels where target ``target_id`` is seen (occlusion included)."""
        seg = self.segmentation(uav_id) if seg is None else seg
        return (seg >= 0) & (self.geom_target[np.maximum(seg, 0)] == target_id)

    def airframe_mask(self, uav_id: int, seg: np.ndarray | None = None) -> np.ndarray:
        """(H, W) bool: pixels where another UAV of the fleet is seen in UAV ``uav_id``'s camera."""
        seg = self.segmentation(uav_id) if seg is None else seg
        others = [g for j, g in enumerate(self._uav_geoms) if j != self._uav_index(uav_id)]
        return np.isin(seg, np.concatenate(others)) if others else np.zeros(seg.shape, bool)

    def visible_fraction(self, uav_id: int, target_id: int) -> float | None:
        """Share of the target's unoccluded silhouette pixels that are seen in the image
        (None when no part of it is in the image). Two segmentation passes."""
        alone = self.segmentation(uav_id, target_only=target_id) >= 0
        total = int(alone.sum())
        if total == 0:
            return None
        seen = int(self.target_mask(uav_id, target_id).sum())
        return seen / total

    # ----- ground truth -----
    def target_points(self, target_id: int) -> np.ndarray:
        """(k, 3) points on the posed target's surface [m, world ENU] (its true 3D extent)."""
        if not 1 <= target_id <= self.n_targets:
            raise ValueError(f"target_id={target_id} is not in the scenario (1..{self.n_targets})")
        gid, local = self._tgt_samples[target_id - 1]
        rot = self.data.geom_xmat[gid].reshape(-1, 3, 3)
        return self.data.geom_xpos[gid] + np.einsum("kij,kj->ki", rot, local)

    def gt_box(self, uav_id: int, target_id: int) -> Box | None:
        """Image box (x, y, w, h) [px] of the target's true 3D extent in UAV ``uav_id``'s camera,
        clipped to the image; None when it is behind the camera or outside the image.
        Occlusion is ignored (see :meth:`visible_fraction`)."""
        pos, yaw, pitch = self.camera_pose(uav_id)
        uv, depth = project(self.target_points(target_id), pos, yaw, pitch, self.camera)
        uv = uv[depth > MIN_DEPTH_M]
        if not len(uv):
            return None
        x0, y0 = np.maximum(uv.min(axis=0), 0.0)
        x1 = min(float(uv[:, 0].max()), float(self.width))
        y1 = min(float(uv[:, 1].max()), float(self.height))
        if x1 <= x0 or y1 <= y0:
            return None
        return float(x0), float(y0), float(x1 - x0), float(y1 - y0)

"""The onboard camera pipeline's cost per frame: render, detect, filter, guide (and frames/s per core).

A UAV flies a straight line at 10 m over the track_small scene with the target
walking under it; each frame is rendered (fast settings), run through the
detector (the scenario's pair: the oblique cascade at this 26 degree gimbal; inside the
search window around the prediction once a track is confirmed), the Kalman tracker
and the guidance, as `mtst tracker` does.

    python benchmarks/bench_camera_pipeline.py [--frames 300] [--cascade PATH] [--scenario PATH]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from shared import messages as m  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402
from services.tracker.detector import CascadeDetector, FrameContext  # noqa: E402
from services.tracker.estimator import TargetTracker  # noqa: E402
from services.tracker.guidance import TargetEstimate, TrackingGuidance, UavState  # noqa: E402
from services.tracker.render import SceneRenderer  # noqa: E402
from services.tracker.service import make_detector, search_window  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "track_small.yaml"))
    ap.add_argument("--cascade", default=None, help="one cascade XML for every view (default: the scenario's pair)")
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    renderer = SceneRenderer(sc)
    det = CascadeDetector(Path(a.cascade), min_neighbors=sc.tracking.min_neighbors) if a.cascade \
        else make_detector(sc)
    xml = a.cascade or f"{sc.tracking.cascade} / {sc.tracking.cascade_oblique}"
    trk = TargetTracker()
    gd = TrackingGuidance()
    cam = renderer.camera
    t_render, t_det, t_filt, cpu = [], [], [], time.process_time()
    n_conf = 0
    wall0 = time.perf_counter()
    n = sc.uavs.count
    for k in range(a.frames):
        t_ns = int(k * 1e9 / cam.fps)
        x = 40.0 + 1.4 * t_ns / 1e9
        tt = m.TargetTruth(target_id=1, tick=k, sim_time_ns=t_ns, position_m=(x, 40.0, 0.0),
                           velocity_m_s=(1.4, 0.0, 0.0), heading_rad=0.0, gait_phase=(x / 1.4) % 1.0)
        pos = np.tile([x - 5.0, 40.0, 10.1], (n, 1))
        quat = np.tile([math.cos(0.0), 0.0, 0.0, 0.0], (n, 1))
        quat[:, 0] = 1.0
        t0 = time.perf_counter()
        renderer.set_state(pos, quat, np.full(n, 0.46), [tt])
        img = renderer.render(1)
        t1 = time.perf_counter()
        ctx = FrameContext(sim_time_ns=t_ns, position_enu=tuple(pos[0]), yaw_rad=0.0, gimbal_pitch_rad=0.46,
                           camera=cam)
        dets = det.detect(img, ctx, search_window(trk, t_ns, ctx))
        t2 = time.perf_counter()
        out = trk.step(ctx, dets)
        n_conf += out.confirmed
        est = TargetEstimate.from_tracker(out)
        gd.step(t_ns, UavState(position_enu=tuple(pos[0])), est)
        t3 = time.perf_counter()
        t_render.append(t1 - t0)
        t_det.append(t2 - t1)
        t_filt.append(t3 - t2)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu
    renderer.close()
    med = lambda v: 1e3 * float(np.median(v))  # noqa: E731
    print(f"{a.frames} frames, 640x480, cascade {xml}")
    print(f"render {med(t_render):.2f} ms | detect {med(t_det):.2f} ms | filter+guidance {med(t_filt):.3f} ms "
          f"(medians, wall)")
    total = med(t_render) + med(t_det) + med(t_filt)
    print(f"confirmed in {n_conf} of {a.frames} frames")
    print(f"pipeline {total:.2f} ms/frame wall; {1e3 * cpu / a.frames:.2f} ms CPU/frame -> "
          f"{a.frames / cpu:.1f} frames/s per core ({a.frames / wall:.1f} frames/s wall)")


if __name__ == "__main__":
    main()

"""Render a UAV's camera again from a finished run and count what whole-frame scans would detect.

For a false track in a run (metrics.json, camera_frames_uav<i>.csv): the frames of the
``--seconds`` before ``--until`` are rendered from the run's trajectory.npz (every UAV, the
target, the gimbals where they were) and scanned by the scenario's own detector (``make_detector``,
as the tracker scans without a track) and by the same with ``tracking.search_stages`` and
``tracking.search_scale_factor`` set to ``--stages`` and ``--scale-factor``: the oblique
cascade's detections, and those its verifier passes.

    python benchmarks/replay_detections.py --run OUT --scenario scenarios/paper.yaml --uav 4 --until 682.12
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.tracker.detector import FrameContext, ViewSwitchingDetector  # noqa: E402
from services.tracker.render import SceneRenderer  # noqa: E402
from services.tracker.service import make_detector  # noqa: E402
from shared import messages as m  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="the run's output directory (trajectory.npz)")
    ap.add_argument("--scenario", type=Path, required=True)
    ap.add_argument("--uav", type=int, required=True)
    ap.add_argument("--until", type=float, required=True, help="last frame's simulated time [s]")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--fps", type=float, default=5.0, help="frames per second (tracking.search_fps)")
    ap.add_argument("--stages", type=int, default=12)
    ap.add_argument("--scale-factor", type=float, default=1.05)
    a = ap.parse_args()
    sc = load_scenario(a.scenario)
    if not sc.tracking.verifier:
        sys.exit(f"{a.scenario}: tracking.verifier is not set")
    other = sc.model_copy(update={"tracking": sc.tracking.model_copy(
        update={"search_stages": a.stages, "search_scale_factor": a.scale_factor})})
    scans = {"the scenario's": make_detector(sc), f"{a.stages} stages at {a.scale_factor:g}": make_detector(other)}
    with np.load(a.run / "trajectory.npz") as z:
        t, pos, quat = z["t_ns"] / 1e9, z["uav_pos"], z["uav_quat"]
        gimbal, target = z["gimbal_pitch"], z["target_pos"]
    found = {k: [0, 0] for k in scans}
    times = np.arange(a.until - a.seconds, a.until + 1e-6, 1.0 / a.fps)
    u = a.uav - 1
    with SceneRenderer(sc) as r:
        for ts in times:
            i = min(int(np.searchsorted(t, ts)), len(t) - 1)
            truths = [m.TargetTruth(target_id=j + 1, tick=0, sim_time_ns=0, position_m=tuple(map(float, p)),
                                    velocity_m_s=(0.0, 0.0, 0.0), heading_rad=0.0) for j, p in enumerate(target[i])]
            r.set_state(pos[i].tolist(), quat[i].tolist(), gimbal[i].tolist(), truths)
            img = r.render(a.uav).copy()
            w, x, y, zq = quat[i, u]
            yaw = math.atan2(2 * (w * zq + x * y), 1 - 2 * (y * y + zq * zq))
            ctx = FrameContext(0, pos[i, u], yaw, gimbal[i, u], r.camera)
            for name, det in scans.items():
                oblique = det.oblique if isinstance(det, ViewSwitchingDetector) else det
                found[name][0] += len(oblique.base.detect(img, ctx))  # the cascade alone
                found[name][1] += len(det.detect(img, ctx))
    print(f"UAV {a.uav}, {len(times)} frames from {times[0]:.2f} to {times[-1]:.2f} s:")
    for name, (n, v) in found.items():
        print(f"  {name + ' scan':<24} {n:>4} cascade detections, {v:>4} verified")


if __name__ == "__main__":
    main()

"""Onboard camera rendering cost: fast settings against MuJoCo's defaults, 1 and 9 UAVs.

    MUJOCO_GL=egl python benchmarks/bench_render.py [--frames 10] [--rounds 5] [--size 640x480]

Scene: UAVs at 10 m in a 3 x 3 grid 6 m apart over a walking pedestrian, a
parked car, 6 trees and a building near them, 200 ground marks. Every
configuration is timed in the same process, interleaved round by round; each
number is the best round (the least disturbed by other load on the machine).

- ``ms/frame``: wall time of ``render(uav_id)`` (BGR image read back), cycling
  through the UAVs' cameras (tilted 0.2 rad, headings spread: the 9-UAV images
  show other UAVs); "fast": no shadows, multisampling, reflections or skybox;
  "default": MuJoCo's (4096 px shadows from the sun, 4x multisampling, skybox);
- ``cpu ms``: process CPU time per frame, every thread (the GL rasteriser's
  too); ``fps/core`` = 1000 / cpu ms;
- the segmentation pass, ``visible_fraction`` (two passes), ``gt_box`` and
  ``set_state`` alone.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from shared.messages import TargetTruth  # noqa: E402
from shared.scenario import parse_scenario  # noqa: E402
from services.tracker.render import SceneRenderer  # noqa: E402


def scenario(n_uavs: int, width: int, height: int):
    return parse_scenario({
        "name": "bench_render",
        "uavs": {"count": n_uavs, "layout": {"kind": "grid", "spacing_m": 6.0, "origin_m": [-6.0, -6.0]}},
        "camera": {"width_px": width, "height_px": height},
        "targets": [{"motion": "still", "start_m": [0.0, 0.0]},
                    {"motion": "still", "kind": "vehicle", "start_m": [8.0, 5.0]}],
        "scene": {
            "trees": [{"position_m": list(p), "height_m": 9.0, "crown_radius_m": 2.5}
                      for p in ((-8, 6), (10, -6), (-12, -9), (4, 12), (15, 9), (-3, -14))],
            "buildings": [{"position_m": [-18.0, 12.0], "size_m": [10.0, 7.0, 6.0], "yaw_rad": 0.3}],
            "ground_marks": 200,
        },
    })


def pose(r: SceneRenderer, phase: float) -> None:
    n = r.n_uavs
    pos = np.array([[x, y, 10.0] for x, y in r.sc.start_positions()])
    yaw = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    quat = np.column_stack([np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)])
    targets = [TargetTruth(target_id=1, tick=0, sim_time_ns=0, position_m=(0.0, 0.0, 0.0),
                           velocity_m_s=(1.4, 0.0, 0.0), heading_rad=0.0, gait_phase=phase % 1.0),
               TargetTruth(target_id=2, tick=0, sim_time_ns=0, position_m=(8.0, 5.0, 0.0),
                           velocity_m_s=(0.0, 0.0, 0.0), heading_rad=0.5)]
    r.set_state(pos, quat, np.full(n, 0.2), targets)


def timed(fn, count: int) -> tuple[float, float]:
    """(wall ms, process CPU ms) per call."""
    w0, c0 = time.perf_counter(), time.process_time()
    for k in range(count):
        fn(k)
    return (time.perf_counter() - w0) / count * 1e3, (time.process_time() - c0) / count * 1e3


def gl_renderer_name() -> str:
    try:
        from OpenGL import GL

        return GL.glGetString(GL.GL_RENDERER).decode()
    except Exception as exc:  # diagnostics only: the benchmark runs without PyOpenGL's query
        return f"unknown ({type(exc).__name__})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10, help="frames per configuration per round")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (best one reported)")
    ap.add_argument("--size", default="640x480", help="image size WxH [px]")
    args = ap.parse_args()
    width, height = (int(v) for v in args.size.lower().split("x"))

    configs = {}
    for n in (1, 9):
        sc = scenario(n, width, height)
        configs[f"{n} UAV fast"] = SceneRenderer(sc, fast=True)
        configs[f"{n} UAV fast + sky"] = SceneRenderer(sc, fast=True, skybox=True)
        configs[f"{n} UAV default"] = SceneRenderer(sc, fast=False)
    renderer = gl_renderer_name()
    for r in configs.values():
        pose(r, 0.0)
        r.render(1)  # warm-up: shaders, texture upload

    best: dict[str, tuple[float, float]] = {}
    extra: dict[str, float] = {}

    def keep(key: str, value: tuple[float, float]) -> None:
        best[key] = min(best.get(key, value), value)

    for _ in range(args.rounds):
        for name, r in configs.items():
            keep(name, timed(lambda k, r=r: r.render(k % r.n_uavs + 1), args.frames))
        for n in (1, 9):
            r = configs[f"{n} UAV fast"]
            keep(f"{n} UAV segmentation", timed(lambda k, r=r: r.segmentation(k % r.n_uavs + 1), args.frames))
            keep(f"{n} UAV visible_fraction", timed(lambda k, r=r: r.visible_fraction(k % r.n_uavs + 1, 1),
                                                    max(2, args.frames // 2)))
    for n in (1, 9):
        r = configs[f"{n} UAV fast"]
        pose(r, 0.0)
        extra[f"{n} UAV gt_box us"] = min(timed(lambda k, r=r: r.gt_box(k % r.n_uavs + 1, 1), 2000)[0]
                                          for _ in range(3)) * 1e3
        extra[f"{n} UAV set_state us"] = min(timed(lambda k, r=r: pose(r, 0.01 * k), 500)[0]
                                             for _ in range(3)) * 1e3

    print(f"GL renderer: {renderer}; {os.cpu_count()} CPUs; {width}x{height}; best of {args.rounds} rounds "
          f"x {args.frames} frames")
    print(f"{'configuration':<28} {'ms/frame':>9} {'cpu ms':>8} {'fps/core':>9}")
    for name, (wall, cpu) in best.items():
        print(f"{name:<28} {wall:>9.2f} {cpu:>8.2f} {1000.0 / cpu:>9.1f}")
    for n in (1, 9):
        fast, default = best[f"{n} UAV fast"][0], best[f"{n} UAV default"][0]
        sky = best[f"{n} UAV fast + sky"][0] - fast
        print(f"{n} UAV: default / fast = {default / fast:.2f}; skybox costs {sky:+.2f} ms/frame")
    for key, us in extra.items():
        print(f"{key:<28} {us:>9.1f}")
    for r in configs.values():
        r.close()


if __name__ == "__main__":
    main()

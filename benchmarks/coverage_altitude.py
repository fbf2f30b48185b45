"""Coverage of the planned paths against altitude, for both planners (markdown table).

    python benchmarks/coverage_altitude.py [--altitudes 5,10,15,20,30] [--cell 0.5]
                                           [--uavs 9] [--jobs 2] [--json OUT]

Paper scenario: region (0,0)-(1000,1000) m, UAVs starting on an 8 m grid at the
origin, 8 m/s, default camera (640x480, 2.0 rad HFOV, nadir, 30 fps). For each
altitude and planner ("paper": eqs. (5)-(10); "coverage": the default
boustrophedon planner) the mission is planned, each UAV's planned path is
sampled at the camera frame rate (:func:`services.world.coverage.sample_path`)
and rasterised with :class:`CoverageGrid` (whole region and per sub-area).

This samples the *planned* waypoint path flown at constant speed, transit from
the start excluded; the figure for the *flown* trajectory (autopilot tracking,
turns, altitude holds) comes from whole runs.

Columns: coverage of the region [%]; the worst UAV's sub-area coverage [%]
(seen by any UAV); planned sweep time = max over UAVs of the planner's estimate
[s] (eq. (5) for "paper", turn-aware for "coverage"); lanes and turns summed
over the UAVs; wall time of the evaluation [s].
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shapely.geometry import box  # noqa: E402

from shared.camera import Camera  # noqa: E402
from services.gcs.decomposition import plan_mission  # noqa: E402
from services.gcs.planning import CoveragePlanner, PaperPlanner  # noqa: E402
from services.world.coverage import MAX_CELL_M, CoverageGrid, sample_path  # noqa: E402

REGION_M = 1000.0
SPEED_M_S = 8.0
START_SPACING_M = 8.0
PLANNERS = {"paper": PaperPlanner, "coverage": CoveragePlanner}


def grid_starts(n: int) -> list[tuple[float, float]]:
    """n starts [m, world ENU x/y] on a square grid at the origin: (0,0), (8,0), (16,0), (0,8), ..."""
    cols = max(1, int(round(n ** 0.5)))
    return [(START_SPACING_M * (i % cols), START_SPACING_M * (i // cols)) for i in range(n)]


def evaluate(altitude_m: float, planner_name: str, n_uavs: int, cell_m: float) -> dict:
    """One table row: plan the mission and rasterise the planned paths."""
    camera = Camera()
    region = box(0.0, 0.0, REGION_M, REGION_M)
    t0 = time.perf_counter()
    tasks = plan_mission(region, grid_starts(n_uavs), camera, altitude_m, SPEED_M_S, PLANNERS[planner_name]())
    t1 = time.perf_counter()
    grid = CoverageGrid(region, cell_m, [t.subarea for t in tasks])
    t2 = time.perf_counter()
    for t in tasks:
        grid.add_samples(sample_path(t.plan.waypoints, altitude_m, SPEED_M_S, camera.fps), camera)
    res = grid.result()
    t3 = time.perf_counter()
    return {
        "altitude_m": altitude_m, "planner": planner_name, "uavs": n_uavs, "cell_m": cell_m,
        "coverage_pct": 100.0 * res.total, "min_uav_pct": 100.0 * min(res.per_subarea),
        "sweep_time_s": max(t.plan.time_s for t in tasks),
        "lanes": sum(t.plan.lanes for t in tasks), "turns": sum(t.plan.turns for t in tasks),
        "samples": res.samples, "plan_s": t1 - t0, "grid_s": t2 - t1, "raster_s": t3 - t2,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--altitudes", default="5,10,15,20,30", help="comma-separated altitudes [m]")
    ap.add_argument("--cell", type=float, default=MAX_CELL_M, help=f"raster cell [m], <= {MAX_CELL_M}")
    ap.add_argument("--uavs", type=int, default=9, help="number of UAVs")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--json", type=Path, metavar="OUT", help="also write the rows as JSON to OUT")
    args = ap.parse_args()
    try:
        altitudes = [float(a) for a in args.altitudes.split(",") if a.strip()]
    except ValueError:
        ap.error(f"--altitudes={args.altitudes!r} must be comma-separated numbers [m]")
    if not altitudes or min(altitudes) <= 0:
        ap.error(f"--altitudes={args.altitudes!r} must be positive")
    if not 0 < args.cell <= MAX_CELL_M:
        ap.error(f"--cell={args.cell} must be in (0, {MAX_CELL_M}] m")
    if args.uavs < 1 or args.jobs < 1:
        ap.error(f"--uavs={args.uavs} and --jobs={args.jobs} must be >= 1")

    configs = [(alt, name, args.uavs, args.cell) for alt in altitudes for name in PLANNERS]
    t0 = time.perf_counter()
    if args.jobs == 1:
        rows = [evaluate(*c) for c in configs]
    else:
        with ProcessPoolExecutor(args.jobs) as pool:
            rows = list(pool.map(evaluate, *zip(*configs)))
    wall = time.perf_counter() - t0

    print(f"{args.uavs} UAVs, {REGION_M:.0f} x {REGION_M:.0f} m, {SPEED_M_S} m/s, planned paths sampled at "
          f"30 fps, {args.cell} m cells")
    print()
    print("| altitude [m] | planner | coverage [%] | min per-UAV [%] | sweep time max [s] | lanes | turns "
          "| samples | eval [s] |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['altitude_m']:g} | {r['planner']} | {r['coverage_pct']:.2f} | {r['min_uav_pct']:.2f} "
              f"| {r['sweep_time_s']:.1f} | {r['lanes']} | {r['turns']} | {r['samples']} "
              f"| {r['plan_s'] + r['grid_s'] + r['raster_s']:.1f} |")
    print()
    print(f"wall {wall:.1f} s with {args.jobs} job(s); per row: plan {sum(r['plan_s'] for r in rows):.2f} s, "
          f"grid set-up {sum(r['grid_s'] for r in rows):.1f} s, rasterising {sum(r['raster_s'] for r in rows):.1f} s "
          "(summed)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()

"""Coverage of the planned paths against altitude, for both planners (markdown table).

    python benchmarks/coverage_altitude.py [--altitudes 5,10,15,20,30] [--cell 0.5]
                                           [--uavs 9] [--jobs 2] [--json OUT]
    python benchmarks/coverage_altitude.py --flown [--altitudes ...] [--json OUT]

Paper scenario: region (0,0)-(1000,1000) m, UAVs starting on an 8 m grid at the
origin, 8 m/s, default camera (640x480, 2.0 rad HFOV, nadir, 30 fps). For each
altitude and planner ("paper": eqs. (5)-(10); "coverage": the default
boustrophedon planner) the mission is planned, each UAV's planned path is
sampled at the camera frame rate (:func:`services.world.coverage.sample_path`)
and rasterised with :class:`CoverageGrid` (whole region and per sub-area).

This samples the *planned* waypoint path flown at constant speed, transit from
the start excluded. ``--flown`` instead runs the whole paper scenario
(`mtst run scenarios/paper_search.yaml`, the GCS uploading the missions over
MAVLink) once per altitude and planner and reports the world's coverage of the
*flown* trajectories and each UAV's measured sweep time (slow: one whole search
run per altitude and planner, longer the lower the altitude).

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


def flown(altitudes: list[float], json_out: Path | None, keep: Path | None = None,
          planners: tuple[str, ...] = tuple(PLANNERS)) -> None:
    import os
    import subprocess
    import tempfile

    import yaml

    root = Path(__file__).resolve().parents[1]
    base = yaml.safe_load((root / "scenarios" / "paper_search.yaml").read_text())
    rows = []
    with tempfile.TemporaryDirectory() as td:
        if keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
            td = str(keep)
        for alt in altitudes:
            for name in planners:
                data = json.loads(json.dumps(base))
                data["name"] = f"alt{alt:g}{name}"
                data["mission"]["altitude_m"] = alt
                data["search"]["planner"] = name
                data["timing"]["duration_s"] = 2400
                sc = Path(td) / f"{data['name']}.yaml"
                sc.write_text(yaml.safe_dump(data))
                out = Path(td) / data["name"]
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "services.cli", "run", str(sc), "--out", str(out), "--quiet",
                                "--rerun", "none"], cwd=root, check=False, env={**os.environ, "MUJOCO_GL": "egl"})
                met = json.loads((out / "metrics.json").read_text())
                cov = met.get("coverage", {})
                times = [t for t in cov.get("search_time_s", {}).values() if t is not None]
                rows.append({"altitude_m": alt, "planner": name, "end_reason": met["end_reason"],
                             "coverage_pct": 100 * cov.get("fraction", float("nan")),
                             "min_uav_pct": 100 * min(cov.get("per_uav", {"": float("nan")}).values()),
                             "sweep_time_s_max": max(times) if times else None,
                             "sweeps": cov.get("sweeps_completed"), "sim_s": met["sim_time_s"],
                             "wall_s": time.perf_counter() - t0})
                print(rows[-1], flush=True)
    print("\n9 UAVs, 1000 x 1000 m, 8 m/s, flown trajectories (whole runs), camera frames at 30 fps, 0.5 m cells\n")
    print("| altitude [m] | planner | coverage [%] | min per-UAV [%] | sweep time max [s] | sweeps | run end |")
    print("|---:|---|---:|---:|---:|---:|---|")
    for r in rows:
        st = f"{r['sweep_time_s_max']:.1f}" if r["sweep_time_s_max"] is not None else "-"
        print(f"| {r['altitude_m']:g} | {r['planner']} | {r['coverage_pct']:.2f} | {r['min_uav_pct']:.2f} | {st} "
              f"| {r['sweeps']} | {r['end_reason']} |")
    if json_out:
        json_out.write_text(json.dumps(rows, indent=2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--altitudes", default="5,10,15,20,30", help="comma-separated altitudes [m]")
    ap.add_argument("--cell", type=float, default=MAX_CELL_M, help=f"raster cell [m], <= {MAX_CELL_M}")
    ap.add_argument("--uavs", type=int, default=9, help="number of UAVs")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--json", type=Path, metavar="OUT", help="also write the rows as JSON to OUT")
    ap.add_argument("--flown", action="store_true", help="whole runs of the paper scenario instead (slow)")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="--flown: keep each run's folder here")
    ap.add_argument("--planners", default=",".join(PLANNERS), help="--flown: planners to run")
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

    if args.flown:
        flown(altitudes, args.json, args.keep, tuple(p for p in args.planners.split(",") if p))
        return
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

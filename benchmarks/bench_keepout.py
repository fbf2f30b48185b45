"""Keep-outs as no-fly zones (issue 28): what routing round them costs the plan.

For concave regions with keep-outs (the planner tests' U, L, E and square shapes, and
scenarios/search_keepout5.yaml), plans each region twice with the coverage planner: without
no-fly zones (the earlier planner, which flies straight across holes) and with them. Prints, for
each: planned length, the length the unconstrained plan flies inside keep-outs, the extra length
of the constrained plan against it, coverage of the allowed area (region less keep-outs) from the
planned paths, and the planning time. Paths include the transit from each UAV's start (straight
for the unconstrained plan, routed for the other). Numbers only, never asserted.

    python benchmarks/bench_keepout.py [--record docs/data/bench-keepout-<date>.json]
    python benchmarks/bench_keepout.py --flown [--record docs/data/bench-keepout-flown-<date>.json]

``--flown`` flies each shape instead, with ``stay_inside`` (the UAVs start in the region's
south-west corner), as a whole run of scenarios/search_keepout5.yaml with that region, its
keep-outs and UAV count (``mtst run``, a minute or two each), and prints what the world
measured from the true trajectories: coverage of the allowed area, distance flown inside a
keep-out, the closest approach to one, flight outside the region.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shapely.geometry import LineString, Polygon  # noqa: E402

from services.gcs.decomposition import plan_mission  # noqa: E402
from services.gcs.planning import CoveragePlanner  # noqa: E402
from services.gcs.search import REGION_CLEARANCE_M, make_planner, region_polygon  # noqa: E402
from services.world.coverage import evaluate_coverage, sample_path  # noqa: E402
from shared.camera import Camera  # noqa: E402
from shared.nofly import NoFly  # noqa: E402
from shared.scenario import load_scenario  # noqa: E402

ALT, SPEED, CLEARANCE = 10.0, 8.0, 5.0


def cases():
    """(name, region with holes, keep-outs, starts, stay_inside)."""
    from tests.test_keepout_planning import SHAPES

    for name, (outer, holes, n) in SHAPES.items():
        region = Polygon(outer, holes=[h.exterior.coords for h in holes])
        yield name, region, holes, [(4.0 + 5 * i, -10.0) for i in range(n)], False
        yield name + " (stay_inside)", region, holes, [(4.0 + 5 * i, 4.0) for i in range(n)], True


def measure(region, holes, starts, stay_inside, camera, planner_free, planner_nofly, nofly):
    t0 = time.perf_counter()
    free = plan_mission(region, starts, camera, ALT, SPEED, planner_free)
    t1 = time.perf_counter()
    cons = plan_mission(region, starts, camera, ALT, SPEED, planner_nofly)
    t2 = time.perf_counter()
    out = {}
    for label, tasks, routed in (("free", free, False), ("no-fly", cons, True)):
        paths = []
        for t in tasks:
            s = starts[t.uav_index]
            head = nofly.route(s, t.plan.waypoints[0]) if routed else [s, t.plan.waypoints[0]]
            paths.append(head + list(t.plan.waypoints[1:]))
        samples = list(itertools.chain.from_iterable(sample_path(t.plan.waypoints, ALT, SPEED, camera.fps)
                                                     for t in tasks))
        out[label] = {
            "length_m": sum(LineString(p).length for p in paths),
            "inside_m": sum(nofly.length_inside(p) for p in paths),
            "outside_m": sum(nofly.length_outside(p) for p in paths) if stay_inside else 0.0,
            "coverage": evaluate_coverage(region, samples, camera, 0.5).total,
            "time_s": max(t.plan.time_s for t in tasks),
        }
    out["plan_s"] = (t1 - t0, t2 - t1)
    return out


def flown(args) -> None:
    """Whole runs of each shape (see the module docstring)."""
    import subprocess
    import tempfile

    import numpy as np

    from tests.helpers import write_scenario
    from tests.test_keepout_planning import SHAPES

    figures = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, (outer, holes, n) in SHAPES.items():
            zones = [[list(map(float, c)) for c in list(h.exterior.coords)[:-1]] for h in holes]
            path = write_scenario(Path(tmp), name, "search_keepout5", uavs__count=n,
                                  uavs__layout={"kind": "line", "spacing_m": 5.0, "origin_m": [4.0, 4.0]},
                                  search__region_m=[list(map(float, c)) for c in outer], search__keep_out_m=zones,
                                  search__stay_inside=True, timing__duration_s=600)
            out = Path(tmp) / f"run-{name}"
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "services.cli", "run", str(path), "--out", str(out), "--quiet"],
                               cwd=ROOT, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            met = json.loads((out / "metrics.json").read_text())
            cov = met["coverage"]
            ko = cov["keep_out"]
            pos = np.load(out / "trajectory.npz")["uav_pos"]
            closest = min(LineString(pos[:, u, :2]).distance(h) for u in range(pos.shape[1]) for h in holes)
            fig = (f"{n} UAVs, {met['end_reason']} (exit {r.returncode}) after {met['sim_time_s']:.0f} s simulated, "
                   f"{wall:.0f} s wall: coverage {100 * cov['fraction']:.3f} %, inside keep-outs "
                   f"{sum(ko['inside_keep_out_m'].values()):.2f} m ({sum(ko['entries'].values())} entries), closest "
                   f"approach {closest:.2f} m, outside the region {sum(ko['outside_region_m'].values()):.1f} m "
                   f"(at most {max(ko['outside_region_max_m'].values()):.2f} m out)")
            print(f"{name:28s} {fig}", flush=True)
            figures.append([name + " (stay_inside, flown)", fig])
    if args.record:
        _record(args, figures, "Keep-outs as no-fly zones: whole runs of the planner tests' shapes",
                "scenarios/search_keepout5.yaml with each shape's region, keep-outs and UAV count, "
                "search.stay_inside, UAVs starting in the region's south-west corner; the world's coverage "
                "and keep-out measures from the true trajectories (0.5 m cells); closest approach from "
                "trajectory.npz (shapely, every tick)")


def _record(args, figures, title: str, configuration: str) -> None:
    rec = {
        "title": title,
        "section": "runs" if args.flown else "performance",
        "date": time.strftime("%Y-%m-%d"),
        "date_source": "the day the benchmark ran (2-core machine shared with two other sessions)",
        "command": "python benchmarks/bench_keepout.py " + ("--flown " if args.flown else "")
                   + "--record " + str(args.record),
        "configuration": configuration,
        "source": "raw",
        "raw_files": ["bench_keepout.py output"],
        "figures": figures,
    }
    args.record.write_text(json.dumps(rec, indent=2) + "\n")
    print(f"wrote {args.record}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", type=Path, help="also write the figures as a docs/data record")
    ap.add_argument("--flown", action="store_true", help="fly each shape as a whole run instead of planning it")
    args = ap.parse_args()
    if args.flown:
        flown(args)
        return
    cam = Camera()
    rows = []
    for name, region, holes, starts, stay in cases():
        nf = NoFly(holes, [Polygon(region.exterior.coords)] if stay else [], CLEARANCE, REGION_CLEARANCE_M)
        rows.append((name, measure(region, holes, starts, stay, cam, CoveragePlanner(), CoveragePlanner(nofly=nf),
                                   nf)))
    sc = load_scenario(ROOT / "scenarios" / "search_keepout5.yaml")
    planner = make_planner(sc)
    free = CoveragePlanner(overlap=sc.search.overlap, lateral_accel_m_s2=sc.search.lateral_accel_m_s2,
                           margin_m=sc.search.turn_margin_m)
    rows.append(("scenarios/search_keepout5.yaml", measure(
        region_polygon(sc), [Polygon(z) for z in sc.search.keep_out_m], sc.start_positions(), False,
        sc.camera.model(), free, planner, planner.nofly)))
    figures = []
    print(f"{'case':38s} {'free m':>8s} {'in keep-out':>11s} {'no-fly m':>9s} {'extra':>14s} {'in':>4s} "
          f"{'cov free':>9s} {'cov no-fly':>10s} {'makespan':>15s} {'plan s':>11s}")
    for name, r in rows:
        f, c = r["free"], r["no-fly"]
        extra = c["length_m"] - f["length_m"]
        line = (f"{name:38s} {f['length_m']:8.0f} {f['inside_m']:9.1f} m {c['length_m']:9.0f} "
                f"{extra:+7.0f} {100 * extra / f['length_m']:+5.1f} % {c['inside_m']:4.1f} "
                f"{100 * f['coverage']:8.3f}% {100 * c['coverage']:9.3f}% "
                f"{f['time_s']:6.0f}->{c['time_s']:5.0f} s {r['plan_s'][0]:5.2f}/{r['plan_s'][1]:4.2f}")
        print(line)
        figures.append([name, (f"free plan {f['length_m']:.0f} m ({f['inside_m']:.1f} m inside keep-outs, "
                               f"coverage {100 * f['coverage']:.3f} %); no-fly plan {c['length_m']:.0f} m "
                               f"({c['inside_m']:.1f} m inside, {c['outside_m']:.1f} m outside the region; "
                               f"coverage {100 * c['coverage']:.3f} %): extra {extra:+.0f} m "
                               f"({100 * extra / f['length_m']:+.1f} %), makespan {f['time_s']:.0f} -> "
                               f"{c['time_s']:.0f} s, planned in {r['plan_s'][1]:.2f} s")])
    if args.record:
        _record(args, figures, "Keep-outs as no-fly zones: extra path length against the unconstrained plan",
                f"coverage planner, paper camera at {ALT:g} m and {SPEED:g} m/s, clearance {CLEARANCE:g} m from "
                f"keep-outs ({REGION_CLEARANCE_M:g} m from the region's border with stay_inside); paths include the "
                "transit from each start; coverage of the region less its keep-outs from the planned paths at 0.5 m")


if __name__ == "__main__":
    main()

"""Mission planning time: decomposition, assignment and per-UAV coverage planning.

    python benchmarks/bench_planning.py [--repeats 20]

Scenarios: the paper's (1000 x 1000 m box, 9 UAVs on an 8 m grid at the
origin, 10 m altitude, 8 m/s, default camera) and a 7-UAV U-shaped region
(1000 x 1000 m with a 300 x 650 m notch). Times are medians over the repeats
[ms], wall clock; the first call in the process is shown apart (it includes
lazy imports and warm-up). The baseline, run in the same process, is the
earlier decomposition (``cut_method="bisect"``: shapely bisection of every cut
and shapely clipping of every candidate angle); "ratio" = baseline / current.
Numbers only: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shapely.geometry import Polygon, box  # noqa: E402

from shared.camera import Camera  # noqa: E402
from services.gcs.decomposition import assign, decompose, plan_mission  # noqa: E402
from services.gcs.planning import CoveragePlanner  # noqa: E402

ALTITUDE_M = 10.0
SPEED_M_S = 8.0
CAMERA = Camera()


def grid_starts(n: int, spacing_m: float = 8.0) -> list[tuple[float, float]]:
    """n start positions [m, world ENU x/y] on a square grid at the origin: (0,0), (8,0), (16,0), (0,8), ..."""
    cols = max(1, int(round(n ** 0.5)))
    return [(spacing_m * (i % cols), spacing_m * (i // cols)) for i in range(n)]


SCENARIOS: dict[str, tuple[Polygon, int]] = {
    "paper 1000x1000 m, 9 UAVs": (box(0, 0, 1000, 1000), 9),
    "U-shape 1000x1000 m, 7 UAVs": (
        Polygon([(0, 0), (1000, 0), (1000, 1000), (650, 1000), (650, 350), (350, 350), (350, 1000), (0, 1000)]), 7),
}


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(out)


def bench(region: Polygon, n: int, repeats: int) -> dict[str, float]:
    starts = grid_starts(n)
    planner = CoveragePlanner()
    t0 = time.perf_counter()
    plan_mission(region, starts, CAMERA, ALTITUDE_M, SPEED_M_S, planner)
    first_ms = 1e3 * (time.perf_counter() - t0)
    subs = decompose(region, n, CAMERA, ALTITUDE_M)
    idx = assign(starts, subs)

    def plan_all() -> None:
        for s, j in zip(starts, idx):
            planner.plan(subs[j], s, CAMERA, ALTITUDE_M, SPEED_M_S)

    reps_base = max(3, repeats // 5)
    return {
        "first call": first_ms,
        "total": median_ms(lambda: plan_mission(region, starts, CAMERA, ALTITUDE_M, SPEED_M_S, planner), repeats),
        "decompose": median_ms(lambda: decompose(region, n, CAMERA, ALTITUDE_M), repeats),
        "assign": median_ms(lambda: assign(starts, subs), repeats),
        "plan UAVs": median_ms(plan_all, repeats),
        "baseline total": median_ms(lambda: plan_mission(region, starts, CAMERA, ALTITUDE_M, SPEED_M_S, planner,
                                                         cut_method="bisect"), reps_base),
        "baseline decompose": median_ms(lambda: decompose(region, n, CAMERA, ALTITUDE_M, cut_method="bisect"),
                                        reps_base),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20, help="timed repeats per figure (median)")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error(f"--repeats={args.repeats} must be >= 1")
    cols = ["first call", "total", "decompose", "assign", "plan UAVs", "baseline total", "baseline decompose"]
    print(f"median of {args.repeats} repeats (baseline: {max(3, args.repeats // 5)}), ms")
    heads = [*cols, "ratio total", "ratio decompose"]
    print(f"| {'scenario':<28} | " + " | ".join(heads) + " |")
    print("|" + "-" * 30 + "|" + "|".join("-" * (len(h) + 2) + ":" for h in heads).replace("-:", ":") + "|")
    for name, (region, n) in SCENARIOS.items():
        r = bench(region, n, args.repeats)
        r["ratio total"] = r["baseline total"] / r["total"]
        r["ratio decompose"] = r["baseline decompose"] / r["decompose"]
        print(f"| {name:<28} | " + " | ".join(f"{r[h]:>{len(h)}.{1 if h.startswith('ratio') else 2}f}"
                                               for h in heads) + " |")


if __name__ == "__main__":
    main()

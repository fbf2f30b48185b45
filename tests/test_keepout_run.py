"""A whole search run over a concave region with a keep-out (issue 28): the GCS uploads the keep-out
as an exclusion fence before the mission, the planned paths go round it, and the flown trajectories
(world truth) enter no keep-out while coverage of the allowed area stays >= 99.5 %."""

from __future__ import annotations

import numpy as np
import pytest

# A small U (140 x 100 m, a 40 x 60 m notch from the north), a keep-out in its west arm and one
# 6 m from the southern border: two UAVs, about a minute of simulated flight.
REGION = [[0, 0], [140, 0], [140, 100], [90, 100], [90, 40], [50, 40], [50, 100], [0, 100]]
KEEP_OUTS = [[[12, 60], [32, 60], [32, 80], [12, 80]], [[60, 6], [80, 6], [80, 22], [60, 22]]]


def test_keep_outs_are_fenced_planned_round_and_never_flown_into(tmp_path, make_scenario, run_to_end):
    from shapely.geometry import LineString, Polygon

    from services.gcs.search import INCLUSION_FENCE_MARGIN_M, fence_items, plan_search
    from services.uav_agent.mission_layer import load_qgc_wpl
    from shared.scenario import load_scenario

    path = make_scenario("ko", base="search_keepout5", uavs__count=2, search__region_m=REGION,
                         search__keep_out_m=KEEP_OUTS, timing__duration_s=150,
                         targets=[{"motion": "still", "start_m": [120.0, 80.0]}])
    sc = load_scenario(path)
    plan = plan_search(sc)
    for t in plan.tasks:  # the plan itself: transit from home and sweep clear of the keep-outs
        route = plan.nofly.route(sc.start_positions()[t.uav_index], t.plan.waypoints[0]) + list(t.plan.waypoints)
        assert all(LineString(route).distance(Polygon(z)) >= 4.5 - 1e-6 for z in KEEP_OUTS)
    met = run_to_end(path, tmp_path / "run")
    assert met["end_reason"] == "completed", met["_output"]
    cov = met["coverage"]
    ko = cov["keep_out"]
    print(f"coverage {cov['fraction']:.5f}; inside keep-outs {ko['inside_keep_out_m']} m, "
          f"outside the region {ko['outside_region_m']} m (at most {ko['outside_region_max_m']} m out); "
          f"flown {cov['flown_length_m']}")
    assert ko["inside_keep_out_m"] == {"1": 0.0, "2": 0.0} and ko["entries"] == {"1": 0, "2": 0}
    assert ko["inside_keep_out_s"] == {"1": 0.0, "2": 0.0}
    # stay_inside: the plans keep 2 m inside the region; a turn's overshoot may go a little beyond it,
    # never as far as the inclusion fence (the region grown by 5 m), which would have sent it home.
    assert all(d < INCLUSION_FENCE_MARGIN_M for d in ko["outside_region_max_m"].values()), ko
    assert all(g["times_s"].get("left_auto") is None for g in met["gcs"]["uavs"].values())
    assert cov["fraction"] >= 0.995, cov  # the region less its keep-outs, from the true trajectories
    # Every tick of the true trajectories: they keep most of the 5 m clearance (the planned legs stop
    # 6.5 m short of a keep-out they run into; the autopilot brakes for that stop a leg ahead).
    pos = np.load(tmp_path / "run" / "trajectory.npz")["uav_pos"]
    closest = min(LineString(pos[:, u, :2]).distance(Polygon(z)) for u in range(pos.shape[1]) for z in KEEP_OUTS)
    print(f"closest flown approach to a keep-out: {closest:.2f} m")
    assert closest > 2.5
    # The GCS put the keep-outs up as exclusion fences first, and wrote them for MAVProxy's fence load.
    for uid, g in met["gcs"]["uavs"].items():
        assert g["error"] is None and "fence" in g["times_s"], g
        assert g["times_s"]["fence"] <= g["times_s"]["upload"], g
        assert g["fence_items"] == 16, g
    assert sum(abs(g["planned_detour_m"]) for g in met["gcs"]["uavs"].values()) > 0.0
    fence = load_qgc_wpl(tmp_path / "run" / "missions" / "fence.waypoints")
    assert [(i.command, i.param1, i.x, i.y) for i in fence] == [(i.command, i.param1, i.x, i.y)
                                                                  for i in fence_items(sc)]
    assert [i.command for i in fence] == [5002] * 8 + [5001] * 8  # the keep-outs, then the region
    assert sc.search.stay_inside


def test_keep_out_flight_measures_distance_time_entries_and_flight_outside():
    """metrics.json coverage.keep_out from a trajectory: a pass through a keep-out, and a flight more
    than the margin outside the region."""
    from services.gcs.search import plan_search
    from services.world.search_eval import keep_out_flight
    from shared.scenario import parse_scenario

    sc = parse_scenario({"uavs": {"count": 1, "layout": {"kind": "line", "spacing_m": 6.0, "origin_m": [0.0, -10.0]}},
                         "mission": {"kind": "search", "altitude_m": 10, "speed_m_s": 8},
                         "search": {"region_m": [[0, 0], [120, 0], [120, 80], [0, 80]],
                                    "keep_out_m": [[[40, 20], [60, 20], [60, 40], [40, 40]]]}})
    plan = plan_search(sc)
    t = np.arange(101, dtype=np.int64) * 10**9  # 1 m/s for 100 s
    pos = np.zeros((101, 1, 3))
    pos[:, 0, 0] = np.linspace(0.0, 100.0, 101)
    pos[:, 0, 1] = 30.0  # straight through the keep-out, x 40..60
    ko = keep_out_flight(t, pos, plan)
    assert ko["inside_keep_out_m"] == {"1": 20.0} and ko["inside_keep_out_s"] == {"1": 20.0}
    assert ko["entries"] == {"1": 1} and ko["entry_xy"]["1"] == [[40.5, 30.0]]
    assert ko["outside_region_m"] == {"1": 0.0} and ko["margin_m"] == 30.0
    pos[:, 0, 0], pos[:, 0, 1] = 10.0, np.linspace(-100.0, 0.0, 101)  # from 100 m south of the region
    ko = keep_out_flight(t, pos, plan)
    assert ko["inside_keep_out_m"] == {"1": 0.0} and ko["entries"] == {"1": 0}
    assert ko["outside_region_m"]["1"] == pytest.approx(70.0) and ko["outside_region_s"]["1"] == pytest.approx(70.0)
    assert ko["outside_region_max_m"]["1"] == pytest.approx(69.5)

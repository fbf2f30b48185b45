"""The paper's scenario with every service on (scenarios/paper.yaml, its first 450 s): search,
detection, tracking for two minutes and a forced low-battery handover among 9 UAVs over the
emulated radio.

It takes about 40 minutes on 2 cores (9 onboard cameras: docs/detection.md), so the
default test run deselects it (marker ``paper``); ``make test-paper`` (``pytest -m paper``) runs it.
The whole run, until every sweep is flown (marker ``paper_full``; about 80 minutes here with five
UAVs per process, which gives the same run as one process each), runs with ``make test-paper-full``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.helpers import false_tracks, frames

pytestmark = [pytest.mark.slow]

# The UAV that finds the walker first on the learned detector (at 74 s, in its first lane). The
# cascade's finder was UAV 5, which paper.yaml starts on 70 % charge; the 450 s test gives UAV 7
# that charge instead so that its low-battery handover comes within the 450 s (with a full battery
# it comes at about 577 s, which the whole run checks).
FINDER = 7
LOW_CHARGE = tuple(0.70 if uid == FINDER else 1.0 for uid in range(1, FINDER + 1))


def _box(r, which):
    return None if not r[f"{which}_x"] else tuple(float(r[f"{which}_{k}"]) for k in "xywh")


@pytest.mark.paper
def test_paper_scenario_search_track_and_hand_over(tmp_path, make_scenario, run_to_end):
    out = tmp_path / "out"
    met = run_to_end(make_scenario("paper", base="paper", timing__duration_s=450,
                                   uavs__battery_initial=list(LOW_CHARGE)), out, timeout=3600)
    check_paper_run(met, out)


@pytest.mark.paper_full
def test_full_paper_scenario_end_to_end(tmp_path, make_scenario, run_to_end):
    """``scenarios/paper.yaml`` as shipped, to its end (about 80 minutes here; ``make test-paper-full``):
    the run completes with every sweep flown, besides everything the 450 s test checks."""
    out = tmp_path / "out"
    met = run_to_end(make_scenario("paper", base="paper"), out, "--agents-per-process", "5",
                     timeout=6 * 3600)
    check_full_paper_run(met, out)


def check_full_paper_run(met: dict, out) -> None:
    check_paper_run(met, out)
    assert met["end_reason"] == "completed", met["_output"]
    assert not met["lost"], met["lost"]
    cov = met["coverage"]
    assert cov["fraction"] >= 0.99, cov
    gcs = json.loads((out / "gcs.json").read_text())
    for uid, g in gcs["uavs"].items():
        assert g["error"] is None and g["phase"] not in ("failed", "lost"), (uid, g)
    # Every recovery dispatch (if one was needed) was answered.
    assert all(d["outcome"] == "handed_over" for d in gcs.get("recovery", [])), gcs.get("recovery")


def check_paper_run(met: dict, out) -> None:
    from services.tracker.metrics import iou

    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    assert met["uavs"] == 9
    det, trk = met["detection"][str(FINDER)], met["tracking"][str(FINDER)]
    # Detected during the search (the first detection, while the UAV still flew its lanes).
    assert det["time_to_first_detection_s"] is not None, det
    assert trk["time_to_first_confirmation_s"] is not None, trk
    coop = met["coop"]
    ho = coop["handover"]
    assert ho["attempted"] >= 1 and ho["succeeded"] >= 1, json.dumps(coop["requests"], indent=1)
    first = next(h for h in ho["list"] if h["outcome"] == "handed_over")
    assert first["requester"] == FINDER and first["gap_s"] <= 5.0, first
    # The finder tracked the target for at least 120 s before it handed it over, and the track met
    # issue 5's figures against the ground truth over that time.
    rows = frames(out / f"camera_frames_uav{FINDER}.csv")
    hits = [r for r in rows if iou(_box(r, "meas"), _box(r, "gt")) >= 0.5]
    assert hits, "the finder never detected the target"
    t_det = float(hits[0]["sim_time_s"])
    t_hand = float(first["closed_s"])
    assert t_hand - t_det >= 120.0, (t_det, t_hand)
    # Continuity as metrics.json counts it (target in view and the track confirmed), from the
    # first detection to the handover.
    span = [r for r in rows if t_det <= float(r["sim_time_s"]) <= t_hand]
    continuity = sum(1 for r in span if r["gt_x"] and r["confirmed"] == "1") / len(span)
    assert continuity >= 0.95, continuity
    # No false track anywhere in the fleet (a false one would also spoil the world RMSE below).
    false = false_tracks(out, range(1, 10))
    assert not false, ("false tracks ((UAV, track id): confirmed at [s], estimate E, N [m], distance to the "
                       f"target then and median [m]): {false}")
    assert trk["estimated_vs_gt_precision_at_20px"] >= 0.9, trk
    assert trk["estimated_vs_gt_success_auc"] >= 0.6, trk
    assert trk["world_rmse_m"] <= 1.5, trk
    # Tracking went on with the relieving UAV; the finder landed at home with charge left.
    assert coop["in_view_s_by_uav"][str(first["by"])] >= 20.0, coop["in_view_s_by_uav"]
    # (At its first disarm after the handover: in the whole run it may fly again later, a fresh
    # battery in, to finish its sweep.)
    status = json.loads((out / "status_log.json").read_text())
    t_land = next((s["sim_time_ns"] / 1e9 for s in status if s["uav_id"] == FINDER and not s["armed"]
                   and s["sim_time_ns"] / 1e9 > t_hand), None)
    assert t_land is not None, "the finder did not land after the handover"
    with np.load(out / "trajectory.npz") as z:
        i = min(int(np.searchsorted(z["t_ns"], round(t_land * 1e9))), len(z["t_ns"]) - 1)
        start, end = z["uav_pos"][0, FINDER - 1], z["uav_pos"][i, FINDER - 1]
        soc = float(z["battery_soc"][i, FINDER - 1])
    assert np.hypot(*(end[:2] - start[:2])) < 3.0 and end[2] < 0.5, (t_land, start, end)
    assert soc > 0.10, (t_land, soc)
    # Everything went through the emulated radio. (The GCS, at home, is 510 m from the park: out
    # of the 250 m range, it hears no detection report from there.)
    assert met["network"]["sent"] > 0 and met["network"]["delivered"] > 0

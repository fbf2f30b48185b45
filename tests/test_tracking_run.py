"""Whole tracking runs: search, detection with the shipped cascade, Kalman tracking, guidance over MAVLink."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.helpers import frames, rerun_print

# Each is minutes of rendering on 2 cores (a tracking camera renders and searches 30 frames/s):
# make test-long runs them; the tracker's whole run in make test is a cooperative one (tests/test_coop_run.py).
pytestmark = [pytest.mark.slow, pytest.mark.long]


def test_one_uav_finds_and_tracks_a_walking_target(tmp_path, make_scenario, run_to_end):
    met = run_to_end(make_scenario("t", base="track_small"), tmp_path / "out", timeout=1500)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    det, trk = met["detection"]["1"], met["tracking"]["1"]
    assert det["time_to_first_detection_s"] is not None, det
    assert det["detector_recall"] >= 0.75, det  # 0.80 measured (held-out, in the search window: 0.72)
    assert trk["time_to_first_confirmation_s"] is not None, trk
    assert trk["estimated_vs_gt_precision_at_20px"] >= 0.9, trk
    assert trk["estimated_vs_gt_success_auc"] >= 0.6, trk
    assert trk["continuity"] >= 0.95, trk
    assert trk["world_rmse_m"] <= 1.5, trk
    # The mission layer took the UAV over (GUIDED) and the GCS heard the detection report.
    status = json.loads((tmp_path / "out" / "status_log.json").read_text())
    assert any(s["mission_phase"].startswith("tracking:track") for s in status), status[-5:]
    assert met["gcs"]["detections"]["reports"] >= 1 and met["gcs"]["detections"]["by_uav"] == [1]
    for f in ("precision.png", "success.png"):
        assert (tmp_path / "out" / f).stat().st_size > 1000
    # One recording: the camera's part merged into run.rrd (tests/test_rerun_view.py).
    assert sorted(p.name for p in (tmp_path / "out").glob("*.rrd")) == ["run.rrd"]
    printed = rerun_print(tmp_path / "out" / "run.rrd")
    for entity in ("/world/camera/uav1/image", "/world/camera/uav1/image/boxes", "/tracking/continuity/uav1",
                   "/map/coverage", "/fleet/rtf"):
        assert entity in printed, entity


def _hidden_by_crown(cam, target_xy, centre, radius, height):
    """True when the crown ellipsoid (radii r, r, 0.9 r, top at ``height``) cuts the lines of
    sight from the camera to the target's feet, waist and shoulders (0.3, 0.9 and 1.5 m)."""
    rad = np.array([radius, radius, 0.9 * radius])
    c = np.array([centre[0], centre[1], height - rad[2]])
    s = np.linspace(0.0, 1.0, 80)[:, None]
    for z in (0.3, 0.9, 1.5):
        seg = cam + (np.array([target_xy[0], target_xy[1], z]) - cam) * s
        if (((seg - c) / rad) ** 2).sum(axis=1).min() >= 1.0:
            return False
    return True


def test_track_survives_a_sharp_turn_a_stop_and_an_occlusion(tmp_path, make_scenario, run_to_end):
    """scenarios/track_occlusion.yaml: the target walks a lap with a 90 and a ~150 degree corner,
    stops now and then, and passes under a tree crown (radius 2.5 m at (32, 20), 5 m tall) that
    hides it for about 3 s, from above and from the tracking UAV behind it. Each time the crown
    hides it (line of sight from the camera, from the true trajectories) for at most 5 s while it
    was tracked, the confirmed track must coast through on its prediction (same track, no loss)
    and take measurements again within 3 s of the target coming back into sight. A stand that
    keeps it hidden longer than tracking.lost_after_s is the cooperative case (assist requests,
    tests/test_coop_run.py), not counted here."""
    out = tmp_path / "out"
    met = run_to_end(make_scenario("t", base="track_occlusion"), out, timeout=1500)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    rows = frames(out / "camera_frames_uav1.csv")
    traj = np.load(out / "trajectory.npz")
    t_traj = traj["t_ns"] / 1e9
    target = traj["target_pos"][:, 0, :2]
    cam = traj["uav_pos"][:, 0, :]

    def hidden(t):
        i = min(int(np.searchsorted(t_traj, t)), len(t_traj) - 1)
        return _hidden_by_crown(cam[i], target[i], (32.0, 20.0), 2.5, 5.0)

    passes, cur = [], None
    for r in rows:
        t = float(r["sim_time_s"])
        if hidden(t):
            cur = cur or {"t0": t, "rows": []}
            cur["rows"].append(r)
        elif cur is not None:
            cur["t1"] = t
            passes.append(cur)
            cur = None
    tracked = []
    for p in passes:
        before = [r for r in rows if p["t0"] - 1.0 <= float(r["sim_time_s"]) < p["t0"]]
        after = [r for r in rows if p["t1"] <= float(r["sim_time_s"]) < p["t1"] + 3.0]
        if before and all(r["confirmed"] == "1" for r in before) and p["t1"] - p["t0"] <= 5.0:
            tracked.append((p, before, after))
    assert tracked, f"the crown never hid the target for <= 5 s while tracked: {[(p['t0'], p['t1']) for p in passes]}"
    for p, before, after in tracked:
        assert p["t1"] - p["t0"] >= 2.5, (p["t0"], p["t1"])  # a real occlusion
        ids = {r["track_id"] for r in before + p["rows"] + after if r["track_id"]}
        assert len(ids) == 1, f"the track changed behind the crown at {p['t0']:.1f} s: ids {ids}"
        # Hidden: (almost) no measurement; the track coasted and stayed confirmed.
        measured = sum(1 for r in p["rows"] if r["meas_x"])
        assert measured <= 0.2 * len(p["rows"]), (p["t0"], measured, len(p["rows"]))
        assert all(r["confirmed"] == "1" for r in p["rows"]), p["t0"]
        assert any(r["status"] == "coasting" for r in p["rows"]), p["t0"]
        # Re-acquired: measurements again within 3 s of coming back into sight.
        assert any(r["meas_x"] for r in after), f"no measurement within 3 s after the crown at {p['t1']:.1f} s"
    trk = met["tracking"]["1"]
    assert trk["continuity"] >= 0.9, trk
    assert trk["world_rmse_m"] <= 1.5, trk


def test_the_sweep_of_a_uav_gone_tracking_is_flown_by_another(tmp_path, make_scenario, run_to_end):
    # coop_handover's field and walker with full batteries, no cooperation, and a tracker on UAV 1
    # only (the one whose sub-area holds the walker: it confirms it at about 65 s). UAV 1 leaves
    # its sweep to track; UAV 2 flies its own sweep, lands, and the GCS gives it UAV 1's unflown
    # rest, so the search completes while UAV 1 goes on tracking.
    tracker, other = 1, 2
    met = run_to_end(make_scenario("t2", base="coop_handover", uavs__battery_initial=[],
                                   cooperation__enabled=False, tracking__uavs=[tracker], timing__duration_s=360),
                     tmp_path / "out", timeout=2400)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    assert met["tracking"][str(tracker)]["time_to_first_confirmation_s"] is not None, met["tracking"]
    gcs = met["gcs"]
    (rp,) = gcs["replans"]
    assert (rp["from_uav"], rp["to_uav"], rp["why"]) == (tracker, other, "tracking"), rp
    assert gcs["uavs"][str(tracker)]["phase"] in ("reassigned", "landed"), gcs["uavs"][str(tracker)]
    assert "sweep_done" in gcs["uavs"][str(other)]["times_s"], gcs["uavs"][str(other)]  # the re-planned sweep
    assert len(gcs["uavs"][str(other)]["earlier_sorties"]) == 1  # its own sweep, flown first
    # It took over while the first UAV was still flying (the tracking UAV's sortie was reassigned).
    assert "reassigned" in gcs["uavs"][str(tracker)]["times_s"], gcs["uavs"][str(tracker)]
    assert met["coverage"]["fraction"] >= 0.99, met["coverage"]

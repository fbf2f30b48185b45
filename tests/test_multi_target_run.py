"""A whole multi-target run (scenarios/track_multi_small.yaml): one UAV, two walkers crossing and one
standing; the tracker tracks every target in view, reports them, and the GCS fuses them."""

from __future__ import annotations

import json

import pytest

# Minutes of rendering on 2 cores (whole frames at 10 frames/s while tracking): make test-long runs it.
pytestmark = [pytest.mark.slow, pytest.mark.long]


def test_one_uav_tracks_the_walkers_in_view_and_keeps_them_apart(tmp_path, make_scenario, run_to_end):
    out = tmp_path / "out"
    # 32 s: A confirmed at about 13 s, the crossing at 14 s, the standing walker by 15 s (B, in view
    # less, at about 25 s); the rest of the scenario's 90 s goes round again.
    met = run_to_end(make_scenario("m", base="track_multi_small", timing__duration_s=32.0), out, timeout=3600)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    mot = json.loads((out / "tracking.json").read_text())["1"]["mot"]
    confirmed = [g for g, r in mot["targets"].items() if r["first_confirmation_s"] is not None]
    assert len(confirmed) >= 2, mot["targets"]  # the crossing walkers (the standing one may stay out of view)
    assert mot["false_tracks"] == [], mot
    assert mot["id_switches"] <= 2, mot  # at most one swap of the two crossing walkers
    for g in confirmed:
        assert mot["targets"][g]["rmse_m"] <= 1.5, mot["targets"][g]
    assert (out / "targets_timeline_uav1.png").stat().st_size > 5000
    gcs = json.loads((out / "gcs.json").read_text())["fleet_targets"]
    assert gcs["found"] >= 2 and gcs["log"], gcs
    from services.gcs.fleet_eval import evaluate_run

    fleet = evaluate_run(out)
    assert fleet["samples"] > 0 and (out / "targets_timeline.png").exists()


def test_the_fleet_dispatches_a_searching_uav_to_a_target_another_uav_found(tmp_path, make_scenario, run_to_end):
    """scenarios/track_multi_pair.yaml: UAV 2 finds both crossing walkers; the GCS keeps one for it and
    sends UAV 1, still searching its empty half, to the other (a FleetOrder through the emulated radio);
    UAV 1 flies there and its own tracker takes the target up, the fleet binding its track to it."""
    out = tmp_path / "out"
    met = run_to_end(make_scenario("p", base="track_multi_pair"), out, timeout=3600)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    gcs = json.loads((out / "gcs.json").read_text())["fleet_targets"]
    coop = json.loads((out / "coop_log.json").read_text())
    dispatched = [e for e in coop if e["event"] == "fleet_dispatch"]
    assert dispatched, (gcs["log"][-3:], coop)
    u, tid = dispatched[0]["uav_id"], dispatched[0]["target_id"]
    assert any(r["dispatch"].get(str(u)) == tid or r["dispatch"].get(u) == tid for r in gcs["log"]), gcs["log"]
    # The dispatched UAV's tracker took the target up: its own track is bound to it and it holds it.
    t0 = dispatched[0]["t_s"]
    tracked = [e for e in coop if e["uav_id"] == u and e["event"] == "role" and e["role"] == "track"
               and e["t_s"] > t0]
    assert tracked, [e for e in coop if e["uav_id"] == u]
    target = next(t for t in gcs["targets"] if t["target_id"] == tid)
    assert any(k[0] == u for k in target["reported_by"]), target
    held = [r["t_s"] for r in gcs["log"] if str(tid) in r["targets"] and r["targets"][str(tid)][3] == u
            and u in r["targets"][str(tid)][2]]
    assert held, gcs["log"]
    # Each UAV keeps its own target from then on: the finder is let go of the dispatched UAV's target.
    assert any(r["t_s"] > held[0] and r["targets"][str(tid)][2] == [u] for r in gcs["log"]), gcs["log"]
    assert gcs["found"] == 2, gcs  # the two walkers, no false target
    from services.gcs.fleet_eval import evaluate_run

    fleet = evaluate_run(out)
    assert fleet["false_tracks"] == [] and fleet["id_switches"] <= 2, fleet

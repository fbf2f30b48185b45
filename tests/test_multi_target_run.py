"""A whole multi-target run (scenarios/track_multi_small.yaml): one UAV, two walkers crossing and one
standing; the tracker tracks every target in view, reports them, and the GCS fuses them."""

from __future__ import annotations

import json

import pytest

# Minutes of rendering on 2 cores (whole frames at 10 frames/s while tracking): make test-long runs it.
pytestmark = [pytest.mark.slow, pytest.mark.long]


def test_one_uav_tracks_the_walkers_in_view_and_keeps_them_apart(tmp_path, make_scenario, run_to_end):
    out = tmp_path / "out"
    met = run_to_end(make_scenario("m", base="track_multi_small"), out, timeout=3600)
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

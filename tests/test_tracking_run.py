"""Whole tracking runs: search, detection with the shipped cascade, Kalman tracking, guidance over MAVLink."""

from __future__ import annotations

import json

import pytest

from tests.test_run import run_to_end, write_scenario

pytestmark = pytest.mark.slow


def test_one_uav_finds_and_tracks_a_walking_target(tmp_path):
    met = run_to_end(write_scenario(tmp_path, "t", base="track_small"), tmp_path / "out", timeout=1500)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    det, trk = met["detection"]["1"], met["tracking"]["1"]
    assert det["time_to_first_detection_s"] is not None, det
    assert det["detector_recall"] >= 0.8, det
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

"""Whole cooperative runs: the handover protocol over the network emulator with real trackers."""

from __future__ import annotations

import json

import pytest

from tests.test_run import run_to_end, write_scenario

pytestmark = pytest.mark.slow


def test_low_battery_handover_during_a_chase(tmp_path):
    """scenarios/coop_handover.yaml: UAV 1 (36 % charge) finds and tracks the target, asks for a
    handover when its energy runs short, UAV 2 takes the track over, UAV 1 lands at home with
    charge left; every message went through the network emulator."""
    out = tmp_path / "out"
    met = run_to_end(write_scenario(tmp_path, "h", base="coop_handover"), out, timeout=1500)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    coop = met["coop"]
    ho = coop["handover"]
    assert ho["attempted"] >= 1 and ho["succeeded"] >= 1, json.dumps(coop["requests"], indent=1)
    first = next(r for r in coop["requests"] if r["purpose"] == "handover" and r["outcome"] == "handed_over")
    assert first["requester"] == 1 and first["by"] == 2, first
    assert first["gap_s"] <= 5.0, first
    # Tracking went on with UAV 2 after the handover.
    assert coop["in_view_s_by_uav"]["2"] >= 20.0, coop["in_view_s_by_uav"]
    # UAV 1 returned home and landed with charge left (above the 10 % critical level).
    status = json.loads((out / "status_log.json").read_text())
    last1 = [s for s in status if s["uav_id"] == 1][-1]
    assert not last1["armed"], last1
    assert coop["energy"]["1"]["soc_final"] > 0.10, coop["energy"]
    home = met["flight"]["per_uav"]["1"]
    assert home["landing_offset_m"] < 3.0, home
    # The protocol ran over the emulated radio: its packets are in the network statistics.
    assert met["network"]["sent"] > 0
    log = json.loads((out / "coop_log.json").read_text())
    assert any(e["event"] == "assigned" and e["uav_id"] == 2 for e in log)
    assert (out / "timeline.png").stat().st_size > 1000

"""Whole cooperative runs: the handover protocol over the network emulator with real trackers.

The assist run's first minute is ``make test``'s whole run through every service at once (launcher,
world, agents, GCS, netem, trackers, cooperation); the others are minutes of rendering each on 2
cores (marker ``long``, ``make test-long``).
"""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.slow


@pytest.mark.long
def test_low_battery_handover_during_a_chase(tmp_path, make_scenario, run_to_end):
    """scenarios/coop_handover.yaml: UAV 1 (36 % charge) finds and tracks the target, asks for a
    handover when its energy runs short, UAV 2 takes the track over, UAV 1 lands at home with
    charge left; every message went through the network emulator."""
    out = tmp_path / "out"
    met = run_to_end(make_scenario("h", base="coop_handover"), out, timeout=1500)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    coop = met["coop"]
    ho = coop["handover"]
    assert ho["attempted"] >= 1 and ho["succeeded"] >= 1, json.dumps(coop["requests"], indent=1)
    first = next(h for h in ho["list"] if h["outcome"] == "handed_over")
    assert first["requester"] == 1 and first["by"] == 2, first
    assert first["gap_s"] <= 5.0, first
    # Tracking went on with UAV 2 after the handover.
    assert coop["in_view_s_by_uav"]["2"] >= 20.0, coop["in_view_s_by_uav"]
    # UAV 1 returned home and landed with charge left (above the 10 % critical level).
    status = json.loads((out / "status_log.json").read_text())
    last1 = [s for s in status if s["uav_id"] == 1][-1]
    assert not last1["armed"], last1
    assert coop["energy"]["1"]["soc_final"] > 0.10, coop["energy"]
    import numpy as np

    with np.load(out / "trajectory.npz") as z:
        start, end = z["uav_pos"][0, 0], z["uav_pos"][-1, 0]
    assert np.hypot(*(end[:2] - start[:2])) < 3.0 and end[2] < 0.5, (start, end)  # on the ground at home
    # The protocol ran over the emulated radio: its packets are in the network statistics.
    assert met["network"]["sent"] > 0
    log = json.loads((out / "coop_log.json").read_text())
    assert any(e["event"] == "assigned" and e["uav_id"] == 2 for e in log)
    assert (out / "timeline.png").stat().st_size > 1000


@pytest.mark.long
def test_a_handover_nobody_takes_is_answered_by_a_recovery_uav(tmp_path, make_scenario, run_to_end):
    """scenarios/coop_recovery.yaml: when UAV 1's energy runs short, UAV 2 has flown its sweep and
    landed; it does not offer by itself, the request expires, the GCS activates it as a recovery
    UAV; it takes off, takes the track over, and UAV 1 lands at home with charge left."""
    out = tmp_path / "out"
    met = run_to_end(make_scenario("r", base="coop_recovery"), out, timeout=1500)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    gcs = json.loads((out / "gcs.json").read_text())
    rec = gcs["recovery"]
    assert rec and rec[0]["requester"] == 1 and rec[0]["uav"] == 2, rec
    d = rec[0]
    assert d["outcome"] == "handed_over" and d["by"] == 2, rec
    # UAV 2 stood landed after its own sweep when the GCS sent it, and took off again.
    assert "sweep_done" in gcs["uavs"]["2"]["times_s"], gcs["uavs"]["2"]
    status = json.loads((out / "status_log.json").read_text())
    s2 = [(s["sim_time_ns"] / 1e9, s["armed"]) for s in status if s["uav_id"] == 2]
    before = [a for t, a in s2 if t <= d["opened_s"]]
    assert True in before and before[-1] is False, s2
    assert any(a for t, a in s2 if t > d["opened_s"]), s2
    # Launched for the track after its sortie, it never flies its finished sweep again (AUTO).
    assert not [s for s in status if s["uav_id"] == 2 and s["sim_time_ns"] / 1e9 > d["opened_s"]
                and s["mode"] == "AUTO"]
    coop = met["coop"]
    reqs = [r for r in coop["requests"] if r["requester"] == 1 and r["purpose"] == "handover"]
    # The request the GCS acted on expired without an offer; a later one was handed over to UAV 2.
    (first,) = [r for r in reqs if r["request_id"] == d["for_request"]]
    assert first["outcome"] == "expired" and not first["offers"], first
    log = json.loads((out / "coop_log.json").read_text())
    assert not [e for e in log if e["uav_id"] == 2 and e["event"] == "offer_sent"]
    (assigned,) = [e for e in log if e["uav_id"] == 2 and e["event"] == "assigned"]
    assert assigned["by"] == "gcs" and assigned["request_id"] == d["request_id"], assigned
    ho = [h for h in coop["handover"]["list"] if h["outcome"] == "handed_over"]
    assert ho and ho[0]["by"] == 2 and ho[0]["gap_s"] <= 5.0, coop["handover"]
    assert any(e["uav_id"] == 1 and e["event"] == "recovered" for e in log)
    # Tracking went on with UAV 2; UAV 1 returned home and landed with charge left.
    assert coop["in_view_s_by_uav"]["2"] >= 20.0, coop["in_view_s_by_uav"]
    assert coop["energy"]["1"]["soc_final"] > 0.10, coop["energy"]
    import numpy as np

    with np.load(out / "trajectory.npz") as z:
        start, end = z["uav_pos"][0, 0], z["uav_pos"][-1, 0]
    assert np.hypot(*(end[:2] - start[:2])) < 3.0 and end[2] < 0.5, (start, end)


def _track_errors_after(out, uid, t0, t1):
    """Distances [m] between UAV uid's confirmed estimate and the true target over [t0, t1) s."""
    import csv

    import numpy as np

    traj = np.load(out / "trajectory.npz")
    t, target = traj["t_ns"] / 1e9, traj["target_pos"][:, 0, :2]
    errs = []
    with open(out / f"camera_frames_uav{uid}.csv") as fh:
        for r in csv.DictReader(fh):
            ts = float(r["sim_time_s"])
            if t0 <= ts < t1 and r["confirmed"] == "1" and r["est_e"]:
                i = min(int(np.searchsorted(t, ts)), len(t) - 1)
                errs.append(float(np.hypot(float(r["est_e"]) - target[i, 0], float(r["est_n"]) - target[i, 1])))
    return errs


def test_assist_when_the_target_hides_longer_than_p(tmp_path, make_scenario, run_to_end):
    """scenarios/coop_assist.yaml: the target walks through a building (x 45..55, y 25..35) and is
    hidden for about 7 s, longer than tracking.lost_after_s (4 s). The UAV tracking it asks for
    help over the emulated radio; its neighbour offers, is assigned, and the target is re-acquired
    (on the true target, not on clutter).

    The first minute of the scenario is enough: UAV 2 finds the walker at 17 s, loses it in the
    building and asks at 21 s; UAV 1 offers, is assigned and re-acquires it at 30 s; the track is
    checked for 10 s after that. (The scenario's 200 s only go round the lap twice more.)"""
    import numpy as np

    out = tmp_path / "out"
    met = run_to_end(make_scenario("a", base="coop_assist", timing__duration_s=60.0), out, timeout=1500)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    traj = np.load(out / "trajectory.npz")
    t, target = traj["t_ns"] / 1e9, traj["target_pos"][:, 0, :2]
    inside = (np.abs(target[:, 0] - 50.0) < 5.0) & (np.abs(target[:, 1] - 30.0) < 5.0)

    def hidden_between(t0, t1):
        return bool(inside[(t >= t0) & (t <= t1)].any())

    coop = met["coop"]
    answered = [r for r in coop["requests"] if r["purpose"] == "assist" and r["offers"] and r["helpers"]]
    assert answered, json.dumps(coop["requests"], indent=1)
    ok = [r for r in answered if r["outcome"] == "reacquired"
          and hidden_between(r["opened_s"] - 4.5, r["opened_s"])]  # lost because it was inside
    assert ok, json.dumps(answered, indent=1)
    r = ok[0]
    assert r["heard_by"][str(r["helpers"][0])] == "direct"
    errs = _track_errors_after(out, r["by"], r["closed_s"], r["closed_s"] + 10.0)
    assert len(errs) > 100 and float(np.median(errs)) < 1.5, (r, errs[:20])
    assert coop["assist"]["sent"] >= 1 and coop["assist"]["answered"] >= 1 and coop["assist"]["successful"] >= 1
    assert met["network"]["sent"] > 0


RADIO_RANGE_M = 250.4  # the emulator's 802.11b 11 Mb/s reception cliff (services/netem/radio.py)


def _request_hearing_by_distance(out):
    """For every request a UAV heard: (requester, request_id, hearer, via, distance [m] between requester
    and hearer when it was heard), from coop_log.json and the true trajectory."""
    import numpy as np

    z = np.load(out / "trajectory.npz")
    t, pos = z["t_ns"] / 1e9, z["uav_pos"]
    rows = []
    for e in json.loads((out / "coop_log.json").read_text()):
        if e["event"] != "request_heard":
            continue
        i = min(int(np.searchsorted(t, e["t_s"])), len(t) - 1)
        d = float(np.linalg.norm(pos[i, e["requester"] - 1] - pos[i, e["uav_id"] - 1]))
        rows.append((e["requester"], e["request_id"], e["uav_id"], e["via"], d))
    return rows


@pytest.mark.long
def test_a_target_faster_than_the_fleet_is_handed_along(tmp_path, make_scenario, run_to_end):
    """scenarios/coop_fast.yaml: a 5 m/s runner, three 4 m/s UAVs along a 300 m strip. The tracking
    UAV falls behind and asks for a hand-along; a UAV ahead on the path takes the target over; the
    one left behind goes back to its search. Continuity (fleet time with the target in view) is
    reported; two UAVs never both follow the target for long; no request crosses more than the
    radio range directly."""
    out = tmp_path / "out"
    met = run_to_end(make_scenario("f", base="coop_fast"), out, timeout=2400)
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    coop = met["coop"]
    ha = coop["hand_along"]
    done = [h for h in coop["handover"]["list"] if h["purpose"] == "outrun" and h["outcome"] == "handed_over"]
    # Handed along more than once, to more than one UAV (1 -> 2 -> 3 along the strip).
    assert ha["succeeded"] == len(done) >= 2, json.dumps(coop["requests"], indent=1)
    assert len({h["by"] for h in done}) >= 2, done
    log = json.loads((out / "coop_log.json").read_text())
    for h in done:
        # The taker was ahead of the requester on the runner's path, and the requester went back to
        # its search (it yields the target it may still see).
        assert h["by"] != h["requester"]
        back = [e for e in log if e["uav_id"] == h["requester"] and e["event"] == "role"
                and e["role"] == "search" and h["opened_s"] <= e["t_s"] <= h["closed_s"] + 5.0]
        assert back, h
    # Continuity: the fleet had the runner in view most of the time after the first sighting
    # (0.79 when this test was written; a single 4 m/s UAV loses a 5 m/s runner within seconds).
    frac = coop["fleet_in_view_fraction"]
    assert frac is not None and 0.5 <= frac <= 1.0, coop["in_view_s_by_uav"]
    # Deconfliction: the 'track' roles of different UAVs overlap only around the hand-overs.
    spans = {}
    for e in log:
        if e["event"] == "role":
            spans.setdefault(e["uav_id"], []).append((e["t_s"], e["role"]))
    end = met["sim_time_s"]

    def tracking(uid):
        ch, out_iv, start = spans.get(uid, []), [], None
        for ts, role in ch:
            if role == "track" and start is None:
                start = ts
            elif role != "track" and start is not None:
                out_iv.append((start, ts))
                start = None
        if start is not None:
            out_iv.append((start, end))
        return out_iv

    ivs = {u: tracking(u) for u in range(1, 4)}
    overlap = sum(max(0.0, min(b1, b2) - max(a1, a2)) for u in ivs for v in ivs if u < v
                  for a1, b1 in ivs[u] for a2, b2 in ivs[v])
    assert overlap <= 5.0 * max(1, len(done)) + 5.0, ivs
    # The radio: a request heard directly came from within range; the ends of the strip are out
    # of each other's range, and what reached them there came through the GCS's relay.
    heard = _request_hearing_by_distance(out)
    for req, rid, who, via, d in heard:
        if via == "direct":
            assert d <= RADIO_RANGE_M + 2.0, (req, rid, who, d)
    far = [h for h in heard if h[4] > RADIO_RANGE_M + 2.0]
    assert far and all(h[3] == "gcs" for h in far), heard
    assert coop["offers_via_gcs"] >= 1
    assert met["network"]["sent"] > 0
    assert (out / "timeline.png").stat().st_size > 1000

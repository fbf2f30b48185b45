"""Whole search runs: the GCS plans, uploads over MAVLink (through the network phase), the UAVs sweep,
the world scores coverage from their true trajectories."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.helpers import ROOT, StateWatch, agent_pid, free_port_block, rerun_print, wait_for, world_log_says

pytestmark = pytest.mark.slow


def test_search_covers_the_region_writes_missions_and_is_deterministic(tmp_path, make_scenario, run_to_end):
    import cv2

    from shared.scenario import load_scenario
    from services.gcs.search import mission_items, plan_search
    from services.uav_agent.mission_layer import load_qgc_wpl

    # A POD curve (made up for the test: 1 out to 6 m, 0.5 out to 12 m) to map over the flown passes.
    sc_path = make_scenario("s", base="search_small", search__pod_curve=[[6.0, 1.0], [12.0, 0.5]])
    a = run_to_end(sc_path, tmp_path / "a")
    assert a["end_reason"] == "completed", a["_output"]
    assert "every UAV swept" in a["end_detail"]
    assert set(a["exit_codes"].values()) == {0}, a["exit_codes"]
    assert a["exit_codes"].keys() == {"router", "world", "gcs", "uav1", "uav2"}
    cov = a["coverage"]
    assert cov["fraction"] >= 0.99, cov
    assert cov["sweeps_completed"] == 2 and cov["cell_m"] == 0.5
    sc = load_scenario(sc_path)
    plan = plan_search(sc)
    for uid in ("1", "2"):
        assert cov["per_uav"][uid] >= 0.99, cov
        t = cov["search_time_s"][uid]
        planned = cov["planned_length_m"][uid]
        # The sweep was flown near cruise speed along the planned path.
        assert planned / sc.mission.speed_m_s < t < 2.0 * cov["planned_time_s"][uid], cov
        assert 0.9 * planned < cov["flown_length_m"][uid] < 1.2 * planned, cov
    # Counted only where a 1.75 m figure would have been at least 30 px: less than the footprint
    # coverage, more than nothing (the nadir camera's detectable part is a ring, see test_coverage).
    det = cov["detectable"]
    assert det["min_px"] == 30.0 and 0.2 < det["fraction"] < cov["fraction"], det
    assert 0.3 * det["footprint_area_m2"] < det["frame_area_m2"] < det["footprint_area_m2"], det
    # The POD map: the lanes are farther apart than 12 m (the nadir footprint is about 31 m wide),
    # so part of the region lies beyond the curve's 1.0 and the mean falls between its bins.
    pod = det["pod"]
    assert 0.5 < pod["mean"] < 0.99 and 0.0 < pod["fraction_ge_0_95"] < 1.0, pod
    assert pod["curve"] == [[6.0, 1.0], [12.0, 0.5]]
    # About 30 frames/s per UAV over the whole run.
    assert cov["camera_frames"] == pytest.approx(2 * 30 * a["sim_time_s"], rel=0.02)
    # The GCS saw the same sweeps through MAVLink (MISSION_ITEM_REACHED), one network hop late.
    for uid, g in a["gcs"]["uavs"].items():
        assert g["error"] is None and g["upload_tries"] == 1, g
        assert g["sweep_time_s_seen_by_gcs"] == pytest.approx(cov["search_time_s"][uid], abs=1.0)
    # The missions the GCS uploaded, as QGC WPL 110 files.
    for uid in (1, 2):
        items = load_qgc_wpl(tmp_path / "a" / "missions" / f"uav{uid}.waypoints")
        expected = mission_items(sc, plan, uid).items
        assert [(i.command, i.x, i.y) for i in items] == [(i.command, i.x, i.y) for i in expected]
    img = cv2.imread(str(tmp_path / "a" / "coverage.png"))  # a map in metres with legend (tests/test_report.py)
    assert img is not None and img.shape[1] >= 600 and img.std() > 10
    report = (tmp_path / "a" / "report.html").read_text()  # mtst run writes it last (tests/test_report.py)
    assert "alt='coverage.png' src='data:image/png;base64," in report and "href='run.rrd'" in report
    printed = rerun_print(tmp_path / "a" / "run.rrd")
    for entity in ("/map/coverage", "/map/lanes", "/coverage/fraction", "/world/search/subarea/2",
                   "/world/search/plan/1", "/fleet/battery/uav2"):
        assert entity in printed, entity
    b = run_to_end(sc_path, tmp_path / "b")
    assert b["state_digest"] == a["state_digest"]
    assert b["coverage"] == a["coverage"]


def test_search_through_netem_and_a_gcs_out_of_range(tmp_path, make_scenario, run_to_end):
    near = run_to_end(make_scenario("near", base="search_small", network__backend="netem"),
                      tmp_path / "near")
    assert near["end_reason"] == "completed", near["_output"]
    links = near["network"]["links"]
    # The mission went up and the telemetry came down through the emulator.
    for uid in (1, 2):
        assert links[f"gcs->uav{uid}"]["delivered"] > 0, links
        assert links[f"uav{uid}->gcs"]["delivered"] > 100, links
    assert near["coverage"]["fraction"] >= 0.99
    assert near["network"]["phase_ms_p99"] >= near["network"]["phase_ms_p50"] > 0
    # netem's part of the recording is merged into run.rrd (tests/test_rerun_view.py).
    assert not (tmp_path / "near" / "network.rrd").exists()
    printed = rerun_print(tmp_path / "near" / "run.rrd")
    assert "/world/network/links" in printed and "/network/pdr" in printed and "/map/coverage" in printed
    # A GCS 600 m away is out of radio range (250 m): the upload cannot happen and the run says so.
    far = run_to_end(make_scenario("far", base="search_small", network__backend="netem",
                                   gcs__position_m=[0.0, -600.0, 2.0]), tmp_path / "far")
    assert far["end_reason"] == "error", far["_output"]
    assert "UAV 1: no heartbeat and position within gcs.link_timeout_s=30 s" in far["end_detail"], far
    assert "UAV 2" in far["end_detail"]
    assert far["sim_time_s"] < 35.0
    far_links = far["network"]["links"]
    assert far_links["gcs->uav1"]["sent"] >= 25 and far_links["gcs->uav1"]["delivered"] == 0, far_links
    assert far["network"]["dropped"].get("range", 0) > 0
    assert far["coverage"]["sweeps_completed"] == 0


@pytest.mark.parametrize("overrides, needle", [
    ({"search__region_m": [[0, 0], [100, 100], [100, 0], [0, 100]]}, "search.region_m is not a simple polygon"),
    ({"search__region_m": [[0, 0], [12, 0], [12, 12], [0, 12]]}, "smaller than one camera footprint"),
    ({"camera__gimbal_pitch_deg": 60}, "camera.gimbal_pitch_deg=60.0: corner ray does not hit the ground"),
    ({"uavs__count": 9, "search__region_m": [[0, 0], [60, 0], [60, 40], [0, 40]]}, "holds only 3 camera footprints"),
    ({"search__keep_out_m": [[[200, 0], [210, 0], [210, 10]]]}, "search.keep_out_m[0] is not inside"),
])
def test_bad_search_input_fails_before_any_process(tmp_path, overrides, needle, make_scenario, start_run):
    sc = make_scenario("bad", base="search_small", **overrides)
    r = start_run(sc, tmp_path / "out")
    assert r.wait(60) == 2
    assert needle in r.output, r.output
    assert not (tmp_path / "out" / "logs").exists()  # nothing was started
    check = subprocess.run([sys.executable, "-m", "services.cli", "check", str(sc)], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)
    assert check.returncode == 2 and needle in check.stderr, check.stderr


@pytest.mark.long  # seven UAVs; make test's search: test_search_covers_the_region_writes_missions_and_is_deterministic
def test_concave_region_with_seven_uavs_is_covered(tmp_path, make_scenario, run_to_end):
    met = run_to_end(make_scenario("c7", base="search_concave7"), tmp_path / "out")
    assert met["end_reason"] == "completed", met["_output"]
    cov = met["coverage"]
    assert cov["sweeps_completed"] == 7
    assert cov["fraction"] >= 0.99, cov
    assert min(cov["per_uav"].values()) >= 0.98, cov
    areas = [u["subarea_m2"] for u in met["gcs"]["uavs"].values()]
    assert max(areas) / min(areas) < 1.1, areas  # balanced


@pytest.mark.long  # the optional backend's whole run; its link model in make test: tests/test_netem_ns3.py
def test_search_through_the_ns3_backend(tmp_path, make_scenario, run_to_end):
    met = run_to_end(make_scenario("ns3", base="search_small", network__backend="ns3"), tmp_path / "out")
    assert met["end_reason"] == "completed", met["_output"]
    net = met["network"]
    assert net["link_model"] == "ns3" and net["links"]["gcs->uav1"]["delivered"] > 0, net
    assert 0.30 < net["latency_ms_p50"] < 0.70, net
    assert met["coverage"]["fraction"] >= 0.99


def test_run_streams_every_uav_to_a_mavlink_out_and_checks_the_key_file(tmp_path, make_scenario, start_run):
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mav

    port = free_port_block(1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.settimeout(0.5)
    sc = make_scenario("qgc", base="search_small", timing__duration_s=20.0)  # heartbeats from the first second
    r = start_run(sc, tmp_path / "out", "--mavlink-out", f"udp:127.0.0.1:{port}")
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    seen: set[int] = set()
    try:
        while r.proc.poll() is None and len(seen) < 2:
            try:
                data = sock.recv(65535)
            except socket.timeout:
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    seen.add(msg.get_srcSystem())
    finally:
        sock.close()
    assert seen == {1, 2}  # QGroundControl on one port sees both vehicles
    assert r.wait(300) == 0, r.output
    bad_key = tmp_path / "key"
    bad_key.write_text("not a key")
    r = start_run(sc, tmp_path / "bad", "--mavlink-signing-key-file", str(bad_key))
    assert r.wait(60) == 2
    assert "--mavlink-signing-key-file" in r.output and str(bad_key) in r.output, r.output
    assert not (tmp_path / "bad" / "logs").exists()


@pytest.mark.long  # a sweep flown twice over (400 s simulated)
def test_an_abandoned_sweep_is_replanned_to_a_uav_that_finished(tmp_path, make_scenario, run_to_end):
    # UAV 1 starts at 21.5 % charge: the energy-aware return (search.return_reserve 25 %) sends it
    # home as soon as it climbs out, and it lands with its sweep unflown; with no ground crew
    # (uavs.battery_swap_s null) it stays there. The GCS gives the rest of that sweep to UAV 2 once UAV 2
    # has flown its own and landed, and the region is still covered.
    sc_path = make_scenario("r", base="search_small", uavs__battery_initial=[0.215],
                            timing__duration_s=400)
    met = run_to_end(sc_path, tmp_path / "out", timeout=900)
    assert met["end_reason"] == "completed", met["_output"]
    gcs = met["gcs"]
    assert gcs["uavs"]["1"]["phase"] == "abandoned" and gcs["uavs"]["1"]["error"] is None, gcs["uavs"]["1"]
    (rp,) = gcs["replans"]
    assert rp["from_uav"] == 1 and rp["to_uav"] == 2 and rp["waypoints"] >= 2, rp
    assert "sweep_done" in gcs["uavs"]["2"]["times_s"], gcs["uavs"]["2"]  # the re-planned sweep
    # Its own sortie, kept: finished at its last lane (search.end: sweep), then seen landing home.
    (own,) = gcs["uavs"]["2"]["earlier_sorties"]
    assert own["phase"] == "done" and own["times_s"]["sweep_done"] < own["times_s"]["done"] <= rp["assigned_s"], own
    assert (tmp_path / "out" / "missions" / "uav2_replan1.waypoints").exists()
    assert met["coverage"]["fraction"] >= 0.99, met["coverage"]


@pytest.mark.long  # two sorties each on a field twice search_small's (600 s simulated)
def test_energy_aware_return_battery_swap_and_resume(tmp_path, make_scenario, run_to_end):
    # Both UAVs start at 34 % on a field twice search_small's: too little for their sweeps. Each leaves its sweep for home when its
    # charge less the energy to fly home would fall below search.return_reserve (0.25), lands home
    # before the autopilot's BATT_LOW (20 %) failsafe, gets a full battery from the ground crew
    # (uavs.battery_swap_s) and flies the rest of its own sweep: the region is still covered.
    sc_path = make_scenario("e", base="search_small", uavs__battery_initial=[0.34, 0.34],
                            search__region_m=[[0, 0], [240, 0], [240, 80], [0, 80]], uavs__battery_swap_s=20, timing__duration_s=600)
    out = tmp_path / "out"
    met = run_to_end(sc_path, out, timeout=1200)
    assert met["end_reason"] == "completed", met["_output"]
    assert sorted(s["uav_id"] for s in met["battery_swaps"]) == [1, 2], met["battery_swaps"]
    assert all(0.2 < s["soc_before"] < 0.3 for s in met["battery_swaps"]), met["battery_swaps"]
    gcs = met["gcs"]
    assert sorted((r["from_uav"], r["to_uav"]) for r in gcs["replans"]) == [(1, 1), (2, 2)], gcs["replans"]
    for uid in ("1", "2"):
        assert "sweep_done" in gcs["uavs"][uid]["times_s"], gcs["uavs"][uid]  # the resumed sweep
        log = (out / "logs" / f"uav{uid}.log").read_text()
        assert "energy-aware return" in log, log[-2000:]
        assert "Battery low" not in log  # it came home before the failsafe
    with np.load(out / "trajectory.npz") as z:
        soc = z["battery_soc"]
    assert soc.min() > 0.2, soc.min()
    assert (np.diff(soc, axis=0) > 0.5).sum() == 2  # one swap each, nothing else raises the charge
    # Energy drawn counts both batteries: what the first gave down to the swap and what the second gave.
    for i, uid in enumerate(("1", "2")):
        swap = next(s for s in met["battery_swaps"] if s["uav_id"] == i + 1)
        assert met["energy_drawn_wh"][uid] == pytest.approx((0.34 - swap["soc_before"] + 1.0 - soc[-1, i]) * 36.6,
                                                            rel=0.02), met["energy_drawn_wh"]
        first = gcs["uavs"][uid]["earlier_sorties"]  # the first sortie is kept in the metrics
        assert len(first) == 1 and first[0]["phase"] == "abandoned" and "sweep" in first[0]["times_s"], first
    assert met["coverage"]["fraction"] >= 0.99, met["coverage"]


@pytest.mark.long  # a sweep flown twice over
def test_a_uav_lost_mid_sweep_is_replanned_from_the_worlds_notice(tmp_path, make_scenario, start_run):
    # UAV 2's agent is SIGKILLed once it is up (barrier.on_participant_loss: drop, so the run goes on
    # and UAV 2 falls). The world drops it from the barrier at once (its liveliness token went) and
    # says so on every clock tick; the GCS takes that notice, marks UAV 2 lost and gives its unflown
    # sweep to UAV 1, which has flown its own and landed, within 5 s of simulated time. (Without the
    # notice, as for a UAV beyond radio range, the GCS would wait for as long as UAV 2 could still
    # have flown.)
    sc_path = make_scenario("lost", base="search_small", uavs__battery_initial=[1.0, 0.4],
                            barrier__on_participant_loss="drop", barrier__deadline_s=5.0,
                            gcs__link_timeout_s=10.0, timing__duration_s=900)
    r = start_run(sc_path, tmp_path / "out", "--agents-per-process", "1")
    victim = agent_pid(r, 2, timeout=120, poll_s=0.2)
    watch = None
    try:
        wait_for(lambda: world_log_says(tmp_path / "out", "registered"), 120, "the world")
        watch = StateWatch(r.endpoint(), r.run_id, [2])
        wait_for(lambda: watch.max_z[2] > 9.0, 300, "UAV 2 to climb to its search altitude")
        time.sleep(1.0)
        os.kill(victim, signal.SIGKILL)
    finally:
        if watch is not None:
            watch.close()
    r.wait(1500)
    met = r.metrics()
    assert met["end_reason"] == "completed", r.output[-3000:]
    assert "uav2" in met["lost"], met["lost"]
    dropped_s = int(met["lost"]["uav2"].rsplit("tick ", 1)[1].split()[0]) * 0.02
    gcs = met["gcs"]
    u2 = gcs["uavs"]["2"]
    assert u2["phase"] == "lost" and "dropped by the world" in u2["lost"], u2
    (rp,) = gcs["replans"]
    assert (rp["from_uav"], rp["to_uav"], rp["why"]) == (2, 1, "lost"), rp
    assert 0 <= u2["times_s"]["lost"] - dropped_s <= 5.0, (u2["times_s"], dropped_s)
    assert "sweep_done" in gcs["uavs"]["1"]["times_s"], gcs["uavs"]["1"]  # the re-planned sweep
    assert "UAV 2 lost: dropped by the world" in (tmp_path / "out" / "logs" / "gcs.log").read_text()
    assert met["coverage"]["fraction"] >= 0.99, met["coverage"]

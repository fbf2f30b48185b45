"""Whole runs, started as a user starts them: `mtst run`, real processes, real Zenoh, real MAVLink."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest
import yaml

from tests.helpers import (MavProxy, StateWatch, agent_pid, alive, children_of, free_port_block, rerun_print,
                           wait_for, world_log_says)

pytestmark = pytest.mark.slow


# --------------------------------------------------------------------------- hover: the full default fleet
def test_hover_nine_uavs_fly_the_square_and_land(tmp_path, make_scenario, run_to_end):
    sc = make_scenario("hover")
    met = run_to_end(sc, tmp_path / "out")
    assert met["end_reason"] == "completed", met["_output"]
    assert met["_exit"] == 0
    assert set(met["exit_codes"].values()) == {0}, met["exit_codes"]
    for key in ("scenario", "seed", "uavs", "end_reason", "sim_time_s", "wall_time_s", "rtf", "barrier",
                "state_digest"):
        assert key in met
    assert met["uavs"] == 9 and met["barrier"]["ticks"] > 0
    import mujoco

    assert met["versions"]["mujoco"] == mujoco.__version__  # what the digest depends on
    assert met["barrier"]["tick_wall_ms_p99"] >= met["barrier"]["tick_wall_ms_p50"] > 0
    flight = met["flight"]
    assert len(flight["per_uav"]) == 9
    for uid, f in flight["per_uav"].items():
        assert max(f["pass_distance_m"]) < 0.5, (uid, f)
        assert f["hover_rms_m"] < 0.2, (uid, f)
        assert f["hover_samples"] > 500, (uid, f)  # held at the points for seconds, not an instant
        assert f["final_altitude_m"] < 0.3, (uid, f)  # landed
        assert f["landing_offset_m"] < 0.5, (uid, f)
        assert f["final_phase"] == "done", (uid, f)
    # Every UAV heard its neighbours' beacons through the network phase.
    assert met["network"]["delivered"] == met["network"]["sent"] * 8
    printed = rerun_print(tmp_path / "out" / "run.rrd")
    for entity in ("/world/ground", "/world/uav/9", "/world/paths/uav9/", "/world/truth/target/1"):
        assert entity in printed, entity
    traj = np.load(tmp_path / "out" / "trajectory.npz")
    assert traj["uav_pos"].shape[1:] == (9, 3)
    assert traj["uav_pos"][:, :, 2].max() == pytest.approx(10.12, abs=0.3)


# --------------------------------------------------------------------------- determinism
def test_same_seed_same_digest_other_seed_or_parameter_differs(tmp_path, make_scenario, run_to_end):
    small = dict(uavs__count=3, timing__duration_s=25.0, mission__square_side_m=10.0, mission__hover_s=1.0)
    a = run_to_end(make_scenario("a", **small), tmp_path / "a")
    b = run_to_end(make_scenario("b", **small), tmp_path / "b")
    c = run_to_end(make_scenario("c", **small), tmp_path / "c", "--seed", "2")
    d = run_to_end(make_scenario("d", **{**small, "mission__speed_m_s": 4.0}), tmp_path / "d")
    # Three agents in one process: the same run as one process each.
    e = run_to_end(make_scenario("e", **small), tmp_path / "e", "--agents-per-process", "3")
    assert e["exit_codes"].keys() == {"router", "world", "uav1-3"}
    assert e["state_digest"] == a["state_digest"]
    for r in (a, b, c, d, e):
        assert r["end_reason"] in ("completed", "time_limit"), r["_output"]
    assert a["state_digest"] == b["state_digest"]
    assert a["barrier"]["ticks"] == b["barrier"]["ticks"]
    assert c["seed"] == 2 and c["state_digest"] != a["state_digest"]
    assert d["state_digest"] != a["state_digest"]


# --------------------------------------------------------------------------- broken input
@pytest.mark.parametrize("overrides, needle", [
    ({"uavs__cuont": 3}, "uavs.cuont: unknown key"),
    ({"mission__altitude_m": -10}, "mission.altitude_m"),
    ({"uavs__count": 0}, "uavs.count"),
    # the tracker's detector is built before any process starts: a bad cascade cut or a missing
    # verifier is named then, not by a tracker process minutes into the run
    ({"tracking__enabled": True, "tracking__detector": "cascade", "tracking__search_stages": 16},
     "tracking.search_stages=16 for tracking.cascade_oblique: search_stages=16 for"),
    ({"tracking__enabled": True, "tracking__detector": "cascade", "tracking__verifier": "missing.npz"},
     "tracking.verifier='missing.npz': no such file"),
    ({"tracking__enabled": True, "tracking__learned_model": "missing.onnx"},
     "tracking.learned_model='missing.onnx': no such file"),
])
def test_broken_scenario_fails_before_any_process(tmp_path, overrides, needle, make_scenario, start_run):
    sc = make_scenario("broken", **overrides)
    r = start_run(sc, tmp_path / "out")
    assert r.wait(60) == 2
    assert needle in r.output, r.output
    assert not (tmp_path / "out" / "logs").exists()  # nothing was started


def test_port_in_use_fails_before_any_process(tmp_path, make_scenario, start_run):
    import socket

    sc = make_scenario("ports", uavs__count=3)
    base = yaml.safe_load(sc.read_text())["uavs"]["mavlink_base_port"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", base + 2))
        r = start_run(sc, tmp_path / "out")
        assert r.wait(60) == 2
    assert f"port {base + 2} (UAV 2 MAVLink" in r.output, r.output
    assert not (tmp_path / "out" / "logs").exists()


# --------------------------------------------------------------------------- process loss
@pytest.mark.parametrize("policy", ["end", "drop"])
def test_sigkill_of_an_agent_is_named_and_results_are_written(tmp_path, policy, make_scenario, start_run):
    sc = make_scenario("kill", uavs__count=3, timing__duration_s=40.0, timing__realtime_factor_max=4.0,
                       barrier__on_participant_loss=policy, barrier__deadline_s=5.0)
    r = start_run(sc, tmp_path / "out", "--agents-per-process", "1")  # agent 2 in a process of its own
    deadline = time.monotonic() + 60
    victim = agent_pid(r, 2, timeout=60, poll_s=0.2)
    # Let the run get going, then kill the agent the hard way.
    log = tmp_path / "out" / "logs" / "world.log"
    while time.monotonic() < deadline and "registered" not in (log.read_text() if log.exists() else ""):
        time.sleep(0.2)
    time.sleep(3.0)
    children = children_of(r.proc.pid)
    os.kill(victim, signal.SIGKILL)
    r.wait(120)
    met = r.metrics()
    if policy == "end":
        assert met["end_reason"] == "participant_lost", met
        assert "uav2" in met["end_detail"]
    else:
        assert met["end_reason"] in ("completed", "time_limit"), met
        assert "uav2" in met["lost"] and "uav2" in met["lost"]["uav2"]
        assert met["sim_time_s"] > 10
    assert "state_digest" in met and met["barrier"]["ticks"] > 0
    assert not [p for p in children if alive(p)], "children left behind"


# --------------------------------------------------------------------------- external MAVLink tools during a run
def test_mavproxy_and_pymavlink_fly_uavs_during_a_run_then_ctrl_c(tmp_path, make_scenario, start_run):
    from pymavlink import mavutil

    from shared.geometry import enu_to_geodetic
    from services.uav_agent.mission_layer import load_qgc_wpl

    sc_path = make_scenario("external", uavs__count=3, mission__kind="idle",
                            timing__duration_s=600.0, timing__realtime_factor_max=1.0)
    base = yaml.safe_load(sc_path.read_text())["uavs"]["mavlink_base_port"]
    r = start_run(sc_path, tmp_path / "out", "--agents-per-process", "1")
    watch = None
    mp = None
    try:
        wait_for(lambda: (tmp_path / "out" / "logs" / "world.log").exists(), 60, "the world to start")
        time.sleep(1.0)
        watch = StateWatch(r.endpoint(), r.run_id, [2, 3])
        wait_for(lambda: 3 in watch.latest, 60, "UAV 3 state on the bus")
        # Real MAVProxy on UAV 3: GUIDED, arm, take off to 15 m.
        home = tmp_path / "mavproxy"
        home.mkdir()
        mp = MavProxy(base + 3, home)
        wait_for(lambda: mp.saw("parameters"), 60, "MAVProxy to fetch parameters")
        mp.send("mode GUIDED")
        wait_for(lambda: mp.saw("GUIDED"), 30, "GUIDED in MAVProxy")
        mp.send("arm throttle")
        wait_for(lambda: mp.saw("COMPONENT_ARM_DISARM: ACCEPTED"), 30, "arming ACK")
        mp.send("takeoff 15")
        wait_for(lambda: watch.latest[3].position_m[2] > 14.5, 60, "UAV 3 at 15 m in the world state")
        time.sleep(3.0)
        assert abs(watch.latest[3].position_m[2] - 15.12) < 0.5
        # pymavlink uploads a QGC WPL 110 mission to UAV 2 and flies it in AUTO.
        wpl = tmp_path / "square.waypoints"
        st2 = watch.latest[2]
        lat0, lon0 = 47.397742, 8.545594
        pts = [(st2.position_m[0] + dx, st2.position_m[1] + dy) for dx, dy in ((8, 0), (8, 8))]
        lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.7f}\t{lon0:.7f}\t488.0\t1",
                 "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t6.0\t1"]
        for n, (x, y) in enumerate(pts, start=2):
            lat, lon, _ = enu_to_geodetic(x, y, 0, lat0, lon0, 488.0)
            lines.append(f"{n}\t0\t3\t16\t2\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t6.0\t1")
        lines.append(f"{len(pts) + 2}\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1")
        wpl.write_text("\n".join(lines) + "\n")
        items = load_qgc_wpl(wpl)
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{base + 2}", source_system=250, source_component=190)
        gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert gcs.wait_heartbeat(timeout=20)
        gcs.mav.mission_count_send(gcs.target_system, 1, len(items), 0)
        sent = 0
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            msg = gcs.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                                 timeout=2)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                assert msg.type == mavutil.mavlink.MAV_MISSION_ACCEPTED
                break
            it = items[msg.seq]
            gcs.mav.mission_item_int_send(gcs.target_system, 1, it.seq, it.frame, it.command, 0, it.autocontinue,
                                          it.param1, it.param2, it.param3, it.param4, int(it.x), int(it.y), it.z)
            sent += 1
        assert sent == len(items)

        def cmd(c, *p):
            gcs.mav.command_long_send(gcs.target_system, 1, c, 0, *(list(p) + [0] * (7 - len(p))))
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
            assert ack is not None and ack.command == c and ack.result == 0, ack

        cmd(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, 4)   # GUIDED
        cmd(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        cmd(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, 3)   # AUTO: take-off item first
        target = np.array([pts[1][0], pts[1][1], 6.12])

        def reached():
            p = np.array(watch.latest[2].position_m)
            return np.linalg.norm(p - target) < 0.5

        wait_for(reached, 120, "UAV 2 to fly its uploaded mission to the last waypoint")
        wait_for(lambda: watch.latest[2].on_ground and watch.max_z[2] > 5.5, 120, "UAV 2 to land (last item)")
        gcs.close()
    finally:
        if mp is not None:
            mp.close()
        if watch is not None:
            watch.close()
    # Ctrl-C: the launcher stops the run, writes results and leaves no process behind.
    children = children_of(r.proc.pid)
    assert len(children) >= 5  # router, world, 3 agents
    r.proc.send_signal(signal.SIGINT)
    r.wait(60)
    met = r.metrics()
    assert met["end_reason"] == "interrupted", met
    assert met["exit_codes"]["world"] == 1, met["exit_codes"]  # ended by itself (interrupted), not killed
    assert "barrier" in met and "flight" in met, sorted(met)  # the world's own results, not the launcher's stand-in
    assert not [p for p in children if alive(p)], "children left behind after Ctrl-C"


def test_malformed_messages_are_counted_by_key_and_the_run_goes_on(tmp_path, make_scenario, start_run):
    from shared import codec, messages as m
    from shared.bus import BusSettings, open_session
    from shared.keys import Keys

    sc = make_scenario("garbage", uavs__count=2, timing__duration_s=20.0,
                       timing__realtime_factor_max=4.0, mission__square_side_m=5.0, mission__hover_s=1.0)
    r = start_run(sc, tmp_path / "out")
    wait_for(lambda: world_log_says(tmp_path / "out", "registered"), 60, "the run to start")
    k = Keys(r.run_id)
    with open_session(BusSettings(mode="client", connect=(r.endpoint(),))) as s:
        time.sleep(1.0)
        s.put(k.phase_done("uav1"), b"\xc1 not msgpack")
        s.put(k.phase_done_batch("agents-1_2"), codec.encode_fields(m.PhaseDoneBatch, ["agents-1_2", []]))
        s.put(k.run_stop(), codec.encode(m.Beacon(uav_id=1, sim_time_ns=0, position_m=(0, 0, 0),
                                                 velocity_m_s=(0, 0, 0), mode="X", battery_remaining=1.0)))
        s.put(k.uav_status(1), codec.encode(m.AgentStatus(uav_id=1, sim_time_ns=0, mode="GUIDED", armed=False,
                                                          mission_phase="x"))[:-3])
        time.sleep(1.0)
    assert r.wait(120) == 0, r.output
    met = r.metrics()
    assert met["end_reason"] in ("completed", "time_limit")
    bad = met["malformed_messages"]
    assert bad.get(k.phase_done("uav1")) == 1 and bad.get(k.run_stop()) == 1 and bad.get(k.uav_status(1)) == 1, bad
    assert bad.get(k.phase_done_batch("agents-1_2")) == 1, bad
    log = (tmp_path / "out" / "logs" / "world.log").read_text()
    assert "malformed message on " + k.run_stop() in log and "schema id 13, expected 12" in log
    assert "PhaseDoneBatch.reports" in log


@pytest.mark.long  # 200 s simulated; the radio in make test: test_search_run.py's search through netem
def test_netem_uavs_flying_apart_stop_hearing_each_other_and_hear_again(tmp_path, make_scenario, run_to_end):
    sc = make_scenario("apart", uavs__count=2, mission__idle_uavs=[2], mission__square_side_m=300.0,
                       mission__speed_m_s=12.0, mission__hover_s=1.0, timing__duration_s=200.0,
                       network__backend="netem")
    met = run_to_end(sc, tmp_path / "out")
    assert met["end_reason"] in ("completed", "time_limit"), met["_output"]
    assert met["exit_codes"].get("netem") == 0, met["exit_codes"]
    net = met["network"]
    assert net["backend"] == "netem" and net["sent"] > 0 and net["dropped"].get("range", 0) > 0, net
    traj = np.load(tmp_path / "out" / "trajectory.npz")
    t_ns, pos = traj["t_ns"], traj["uav_pos"]
    events = json.loads((tmp_path / "out" / "network_events.json").read_text())
    beacons = [e for e in events if e[1] == "uav1" and e[2] == "uav2"]
    assert beacons
    outcomes = []
    for sent_ns, _src, _dst, _seq, outcome, _t in beacons:
        k = int(np.searchsorted(t_ns, sent_ns))
        d = float(np.linalg.norm(pos[k, 0] - pos[k, 1]))
        if abs(d - 250.4) > 2.0:  # the cliff of the calibrated 802.11b link
            assert outcome == ("range" if d > 250.4 else "delivered"), (sent_ns, d, outcome)
        outcomes.append(outcome)
    # Heard, then out of range, then heard again on the way back.
    first_drop = outcomes.index("range")
    assert "delivered" in outcomes[:first_drop] and "delivered" in outcomes[first_drop:]
    # Light load, ~100-byte beacons: DIFS 50 us + long preamble 192 us + (payload + 64 B headers) at 11 Mb/s.
    assert 0.30 < met["network"]["latency_ms_p50"] < 0.40, met["network"]


def test_an_agent_dying_at_startup_ends_the_run_at_once_naming_it(tmp_path, make_scenario, start_run):
    sc = make_scenario("dies", uavs__count=2)
    r = start_run(sc, tmp_path / "out", "--agents-per-process", "1")
    victim = agent_pid(r, 2, timeout=30, poll_s=0.01)  # kill agent 2 while it is still starting
    os.kill(victim, signal.SIGKILL)
    t0 = time.monotonic()
    r.wait(120)
    met = r.metrics()
    assert met["end_reason"] == "error", met
    assert "uav2 exited with code -9 during startup" in met["end_detail"], met
    assert time.monotonic() - t0 < 30  # far below the 120 s startup timeout


def test_netem_counts_malformed_and_oversized_packets_by_sender_and_keeps_running(tmp_path, make_scenario,
                                                                                  start_run):
    from shared import codec, messages as m
    from shared.bus import BusSettings, open_session
    from shared.keys import Keys

    sc = make_scenario("netbad", uavs__count=2, timing__duration_s=15.0, timing__realtime_factor_max=4.0,
                       mission__square_side_m=5.0, mission__hover_s=1.0, network__backend="netem")
    r = start_run(sc, tmp_path / "out")
    wait_for(lambda: world_log_says(tmp_path / "out", "netem registered"), 60, "netem to register")
    k = Keys(r.run_id)
    with open_session(BusSettings(mode="client", connect=(r.endpoint(),))) as s:
        time.sleep(1.0)
        s.put(k.net_tx("uav1"), b"\x93 garbage")
        big = m.NetPacket(src="uav2", dst="*", seq=10**6, channel="coop", sim_time_ns=0, payload=bytes(5000))
        s.put(k.net_tx("uav2"), codec.encode(big))
        time.sleep(1.0)
    assert r.wait(120) == 0, r.output
    met = r.metrics()
    assert met["end_reason"] in ("completed", "time_limit")
    assert met["network"]["malformed"] == {"uav1": 1, "uav2": 1}, met["network"]
    assert met["network"]["delivered"] > 0  # beacons kept flowing
    log = (tmp_path / "out" / "logs" / "netem.log").read_text()
    assert "from uav2" in log and "exceeds 2304 B" in log


def test_the_barrier_trace_lines_up_the_world_and_a_null_agent_process(tmp_path):
    """``mtst world --barrier-trace`` and null_agent.py ``--trace`` time the same ticks on one clock:
    every step of each tick's UAV phase comes after the one before it, across the two processes,
    and the benchmark's breakdown of a tick is made of them."""
    from benchmarks import bench_lockstep as bl

    sc = bl.scenario(tmp_path, 3, 3.0, free_port_block(3))
    met = bl.null_run(sc, tmp_path / "null", 3, one_process=True)
    assert met["end_reason"] == "time_limit", met
    with np.load(tmp_path / "null" / "world_trace.npz") as z:
        ticks, reports = z["ticks"], z["reports"]
    null = np.load(tmp_path / "null" / "null_trace.npy")
    n = len(ticks)  # ticks 0..150: 3 s of 20 ms, the last one's UAV phase included
    assert n == 151 == met["barrier"]["ticks"] + 1 and list(ticks[:, 0]) == list(range(n))
    assert len(null) == n and list(null[:, 0]) == list(range(n))
    assert len(reports) == n and list(reports[:, 0]) == list(range(n))  # one batch per tick
    # world: states built, about to be put ... the null agent receives, takes, is about to reply ...
    # the world's callback receives, decodes ... the UAV phase is complete. (A put may return after
    # its message has arrived: the null agent's "put returned" is only after "about to put".)
    order = np.column_stack([ticks[:, 1], ticks[:, 2], null[:, 1], null[:, 2], null[:, 3],
                             reports[:, 1], reports[:, 2], ticks[:, 3]])
    assert (np.diff(order, axis=1) >= 0).all(), order[(np.diff(order, axis=1) < 0).any(axis=1)][:3]
    assert (null[:, 4] >= null[:, 3]).all()
    assert (ticks[1:, 1] > ticks[:-1, 3]).all()  # tick k+1 starts after tick k's UAV phase
    cp = met["_critical_path"]
    assert len(cp) == len(bl.CRITICAL_PATH) and all(np.isfinite(cp))
    # Each step's median lies within the medians of the whole UAV phase.
    assert 0 < sum(cp) <= 2 * float(np.median(ticks[50:, 3] - ticks[50:, 1])) / 1e3
    # Both processes' CPU per tick, from the lines they log at the end (the benchmark's CPU budget).
    cpu = met["_cpu_ms"]
    assert set(cpu) == {"world", "null1-3"} and all(0 < v < 50 for v in cpu.values()), cpu


def test_the_benchmarks_agent_work_flies_the_real_agents_without_the_bus(tmp_path):
    """bench_lockstep.agent_work times real agents (autopilot, MAVLink endpoint, pymavlink mission
    layer) stepped with the world's physics in one process: they arm and climb, and it counts every tick."""
    from benchmarks import bench_lockstep as bl

    sc = bl.scenario(tmp_path, 2, 5.0, free_port_block(2))
    w = bl.agent_work(sc)
    assert w["ticks"] == 250 and w["ms_per_agent_tick"] > 0.0, w
    assert w["max_alt_m"] > 1.0, w  # taken off within 5 s (10 m is the target)

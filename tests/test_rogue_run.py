"""A rogue bus client during a run: malformed-but-well-encoded messages on every key change nothing."""

from __future__ import annotations

import os
import random
import threading
import time

import pytest

from tests import helpers

pytestmark = pytest.mark.slow


def _rogue_payloads(m, codec, msgpack):
    """(key suffix builder, payload) pairs: each one decodes as msgpack, none is a valid message."""
    nan, big = float("nan"), 1e12
    state = [1, 5, 100_000_000, [nan, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
             [0.0, 0.0, 9.8], 16.0, 1.0, 0.9, 0.0, False, False]
    huge = list(state)
    huge[3] = [big, big, big]
    yield "world/uavs", msgpack.packb([m.UavStates.SCHEMA_ID, 5, 100_000_000, [state, state, state]])
    yield "world/uavs", msgpack.packb([m.UavStates.SCHEMA_ID, 5, 100_000_000, [huge, huge, huge]])
    yield "uav/2/status", msgpack.packb([m.AgentStatus.SCHEMA_ID, 2, 0, "X" * 1_000_000, True, "sweep", ""])
    yield "uav/99/status", codec.encode(m.AgentStatus(uav_id=99, sim_time_ns=0, mode="AUTO", armed=True,
                                                      mission_phase="sweep"))
    yield "uav/1/status", codec.encode(m.AgentStatus(uav_id=2, sim_time_ns=0, mode="RTL", armed=True,
                                                     mission_phase="x"))
    yield "barrier/done/uav2", msgpack.packb([m.PhaseDone.SCHEMA_ID, "uav2", "uav", 2**63 - 1, 0, 0, [], False,
                                              None])
    yield "net/tx/uav1", msgpack.packb([m.NetPacket.SCHEMA_ID, "uav1", "*", 0, "coop", 0, b"\0" * 1_100_000])
    yield "clock/uav", msgpack.packb([m.Tick.SCHEMA_ID, -1, "uav", 0, 20_000_000, [], []])
    yield "run/stop", msgpack.packb([m.StopRequest.SCHEMA_ID, "no_such_reason", "x"])
    yield "uav/1/tracker", msgpack.packb([m.TrackerReport.SCHEMA_ID, 1, 3, 0, "tracking", "track",
                                          [nan, 0, 0], None, None, None, None, None, 0])
    yield "barrier/heartbeat/uav2", msgpack.packb([m.Heartbeat.SCHEMA_ID, "uav2", ["uav2"] * 5000, True, -1])


def test_a_rogue_client_cannot_crash_or_change_a_run(make_scenario, start_run, tmp_path):
    _rogue_run(make_scenario, start_run, tmp_path, duration_s=25.0, pace=None, per_key=0)


@pytest.mark.long
def test_ten_thousand_rogue_messages_on_every_key_change_nothing(make_scenario, start_run, tmp_path):
    # The same for a minute at real time: at least 10,000 random or malformed payloads on every key.
    _rogue_run(make_scenario, start_run, tmp_path, duration_s=60.0, pace=1.0, per_key=10_000)


def _rogue_run(make_scenario, start_run, tmp_path, duration_s: float, pace: float | None, per_key: int):
    import collections

    import msgpack
    import zenoh

    from shared import codec, messages as m
    from shared.bus import BusSettings, open_session
    from shared.keys import KEY_SCHEMAS, Keys

    sc = make_scenario("rogue", uavs__count=3, timing__duration_s=duration_s, mission__square_side_m=10.0,
                       mission__hover_s=1.0 if pace is None else 20.0, timing__realtime_factor_max=pace)
    quiet = start_run(sc, tmp_path / "quiet")
    assert quiet.wait(300) == 0, quiet.output
    base = quiet.metrics()

    r = start_run(sc, tmp_path / "attacked")
    helpers.wait_for(lambda: helpers.world_log_says(tmp_path / "attacked", "registered"), 120, "the world")
    k = Keys(r.run_id)
    sent = {"n": 0}
    per = collections.Counter()
    stop = threading.Event()
    rng = random.Random(5)
    session = open_session(BusSettings(mode="client", connect=(r.endpoint(),)))
    token = session.liveliness().declare_token(k.participant_token(m.Phase.UAV, "uav7"))  # not in the scenario

    def attack():
        payloads = list(_rogue_payloads(m, codec, msgpack))
        keys = [p.replace("*", "2") for p in KEY_SCHEMAS]
        while not stop.is_set():
            for suffix, data in payloads:
                session.put(f"{k.prefix}/{suffix}", data)
                sent["n"] += 1
            for suffix in keys:  # random bytes and wrong-schema arrays on every key
                session.put(f"{k.prefix}/{suffix}", os.urandom(rng.randint(0, 64)))
                session.put(f"{k.prefix}/{suffix}", msgpack.packb([rng.randint(0, 30), *range(rng.randint(0, 9))]))
                sent["n"] += 2
                per[suffix] += 2
            if not per_key:
                time.sleep(0.002)

    t = threading.Thread(target=attack, daemon=True)
    t.start()
    try:
        code = r.wait(300)
    finally:
        stop.set()
        t.join(5)
        token.undeclare()
        session.close()
    met = r.metrics()
    assert code == 0 and met["end_reason"] == base["end_reason"], (met.get("end_detail"), r.output[-2000:])
    assert met["state_digest"] == base["state_digest"]  # nothing the rogue sent reached the simulation
    assert not met.get("lost")
    assert sent["n"] >= 10_000, sent
    assert min(per[p.replace("*", "2")] for p in KEY_SCHEMAS) >= per_key, per
    world_bad = sum(met["malformed_messages"].values())
    agents_bad = sum(n for host, c in met["rejected"].items() if host.startswith("agents") for n in c.values())
    assert world_bad > 100 and agents_bad > 10, (met["malformed_messages"], met["rejected"])
    assert any("uav7" in key for key in met["malformed_messages"]), met["malformed_messages"]
    assert set(met["exit_codes"].values()) == {0}, met["exit_codes"]


@pytest.mark.long
def test_a_minute_of_mavlink_flood_changes_nothing(make_scenario, start_run, tmp_path):
    # Over 10,000 datagrams a second on UAV 1's public MAVLink port for the whole of a run paced at
    # real time (65 s): the run keeps its digest, and the agent counts what it dropped.
    import socket

    import yaml

    sc = make_scenario("flood", uavs__count=2, timing__duration_s=65.0, timing__realtime_factor_max=1.0,
                       mission__square_side_m=10.0, mission__hover_s=20.0)
    quiet = start_run(sc, tmp_path / "quiet")
    assert quiet.wait(300) == 0, quiet.output
    port = yaml.safe_load(sc.read_text())["uavs"]["mavlink_base_port"] + 1
    r = start_run(sc, tmp_path / "flooded")
    helpers.wait_for(lambda: helpers.world_log_says(tmp_path / "flooded", "registered"), 120, "the world")
    stop, sent = threading.Event(), {"n": 0, "s": 0.0}

    def flood():
        rng = random.Random(9)
        junk = [rng.randbytes(rng.randint(8, 280)) for _ in range(64)]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            t0 = time.monotonic()
            while not stop.is_set():
                for d in junk:
                    try:
                        s.sendto(d, ("127.0.0.1", port))
                        sent["n"] += 1
                    except OSError:
                        pass
            sent["s"] = time.monotonic() - t0

    t = threading.Thread(target=flood, daemon=True)
    t.start()
    try:
        code = r.wait(400)
    finally:
        stop.set()
        t.join(5)
    met = r.metrics()
    assert code == 0, r.output[-2000:]
    assert sent["n"] / sent["s"] >= 10_000 and sent["s"] >= 60, sent
    assert met["state_digest"] == quiet.metrics()["state_digest"]
    mav = {k: n for c in met["rejected"].values() for k, n in c.items() if k.startswith("mavlink:uav1:")}
    assert mav.get("mavlink:uav1:flood_dropped", 0) > 0 and sum(mav.values()) > 100_000, met["rejected"]

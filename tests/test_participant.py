"""The participant runtime (shared/participant.py, issue 30) on a real Zenoh session: messages are
decoded and handed to their handler on the participant's thread in arrival order, a malformed
payload is counted under its key and the loop goes on, run/end and stop() end the loop with 0,
the world's token going away ends it with 1, and the counts go out on run/counts/<host>."""

from __future__ import annotations

import threading
import time

from tests.helpers import wait_for


def _open():
    from shared.bus import BusSettings, open_session

    return open_session(BusSettings())  # a lone peer: its own puts reach its own subscribers


def test_messages_reach_their_handler_malformed_are_counted_and_run_end_ends_the_loop():
    from shared import codec, messages as m
    from shared.keys import Keys
    from shared.participant import Participant

    keys = Keys(f"t-participant-{time.monotonic_ns()}")
    with _open() as session:
        counts = []
        sub = session.declare_subscriber(keys.run_counts("gcs"),
                                         lambda s: counts.append(codec.decode(m.Counts, s.payload.to_bytes())))
        world = session.liveliness().declare_token(keys.world_alive())
        p = Participant(session, keys, "gcs")
        got, after, threads = [], [], set()

        def on_tick(t):
            threads.add(threading.get_ident())
            got.append(t.tick)

        p.subscribe(keys.clock(m.Phase.UAV), m.Tick, on_tick)
        p.start(m.Phase.UAV, ["gcs"])
        tick = lambda k: codec.encode(m.Tick(tick=k, sim_time_ns=k * 20_000_000, period_ns=20_000_000))  # noqa: E731
        result = {}
        loop = threading.Thread(target=lambda: result.update(code=p.run(lambda: after.append(len(got)))))
        loop.start()
        session.put(keys.clock(m.Phase.UAV), tick(0))
        session.put(keys.clock(m.Phase.UAV), b"\x93not a tick")
        session.put(keys.clock(m.Phase.UAV), tick(1))
        wait_for(lambda: len(after) == 3, 10.0, "the ticks")  # one key keeps its order; keys between them need not
        session.put(keys.run_end(), b"\x93not an end")  # a rogue's run/end is counted and ends nothing
        wait_for(lambda: len(after) == 4, 10.0, "the malformed run/end")
        session.put(keys.run_end(), codec.encode(m.RunEnd(tick=1, sim_time_ns=20_000_000,
                                                          reason=m.EndReason.COMPLETED)))
        loop.join(10)
        assert not loop.is_alive() and result == {"code": 0}
        assert got == [0, 1] and threads == {loop.ident}, (got, after, p.malformed)
        assert after == [1, 1, 2, 2]  # after each message and each malformed one, not after run/end
        assert p.malformed == {keys.clock(m.Phase.UAV): 1, keys.run_end(): 1}
        assert p.end is not None and p.end.reason == m.EndReason.COMPLETED
        p.close({"mavlink:uav1:bad_crc": 3})
        wait_for(lambda: counts, 10.0, "the counts")
        assert dict(counts[0].counts) == {f"malformed:{keys.clock(m.Phase.UAV)}": 1,
                                          f"malformed:{keys.run_end()}": 1, "mavlink:uav1:bad_crc": 3}
        world.undeclare()
        sub.undeclare()


def test_stop_ends_the_loop_and_the_world_going_away_ends_it_with_1():
    from shared import messages as m
    from shared.keys import Keys
    from shared.participant import Participant

    keys = Keys(f"t-participant-{time.monotonic_ns()}")
    with _open() as session:
        p = Participant(session, keys, "tracker1")
        p.start(m.Phase.UAV, ["tracker1"])
        p.stop()
        assert p.run() == 0
        p.close()

    with _open() as session:
        world = session.liveliness().declare_token(keys.world_alive())
        p = Participant(session, keys, "tracker1")
        p.start(m.Phase.UAV, ["tracker1"])
        result = {}
        loop = threading.Thread(target=lambda: result.update(code=p.run()))
        loop.start()
        time.sleep(0.5)
        world.undeclare()
        loop.join(20)
        assert not loop.is_alive() and result == {"code": 1}
        p.close()


def test_a_custom_decoder_replaces_the_models_and_its_rejections_are_counted():
    from shared import codec, messages as m
    from shared.keys import Keys
    from shared.participant import Participant

    def mine(payload: bytes) -> bytes:  # e.g. only this process's entries of a fleet-wide message
        if not payload.startswith(b"uav1:"):
            raise codec.DecodeError("not for UAV 1")
        return payload[5:]

    keys = Keys(f"t-participant-{time.monotonic_ns()}")
    with _open() as session:
        p = Participant(session, keys, "agents-1")
        got = []
        p.subscribe(keys.uav_states(), m.UavStates, got.append, decode=mine)
        p.start(m.Phase.UAV, ["uav1"], heartbeat_host="uav1")
        result = {}
        loop = threading.Thread(target=lambda: result.update(code=p.run()))
        loop.start()
        session.put(keys.uav_states(), b"uav2:x")
        session.put(keys.uav_states(), b"uav1:y")
        wait_for(lambda: got and p.malformed, 10.0, "the two samples")
        p.stop()
        loop.join(10)
        assert result == {"code": 0} and got == [b"y"] and p.malformed == {keys.uav_states(): 1}
        assert p.end is None  # stopped, not ended by the world
        p.close()

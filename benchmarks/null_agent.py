"""A barrier participant that does no work: answers each UavState with a PhaseDone at once.

Used by bench_lockstep.py to measure what the barrier itself costs per tick,
apart from the autopilot's and the mission layer's compute. ``--uav-id 1-9``
carries several null agents in one process: one Zenoh session, one
PhaseDoneBatch per tick (as ``mtst run --agents-per-process`` does), which
leaves the barrier's own cost without nine processes sharing the cores.

``--stall-tick K --stall-s S`` makes it spend S s of CPU on tick K before it
answers (a participant that is slow but alive, as a tracker rendering on a
loaded machine): it sends progress heartbeats as every service does, so the
barrier waits for it however long ``barrier.deadline_s`` is.
"""

import argparse
import queue
import time

import numpy as np

from shared import codec, messages as m
from shared.bus import bus_settings, open_session
from shared.heartbeat import declare_heartbeat
from shared.keys import Keys, uav_node
from services.uav_agent.agent import done_fields

ZERO = (0.0, 0.0, 0.0, 0.0)


def parse_ids(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--uav-id", required=True, help="one id, or a range such as 1-9")
    ap.add_argument("--run-id", required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--mode", default="peer")
    ap.add_argument("--trace", default=None, metavar="FILE.npy",
                    help="per tick: states received (callback), taken by the main thread, reply about to be put, put")
    ap.add_argument("--stall-tick", type=int, default=None, help="spend --stall-s of CPU on this tick")
    ap.add_argument("--stall-s", type=float, default=0.0)
    a = ap.parse_args()
    ids = parse_ids(a.uav_id)
    k = Keys(a.run_id)
    host = "agents-" + "_".join(str(u) for u in ids)  # the host key of the agents it stands for
    q: queue.SimpleQueue = queue.SimpleQueue()
    with open_session(bus_settings(mode=a.mode, connect=[a.connect])) as s:
        s.declare_subscriber(k.uav_states(), lambda smp: q.put((time.perf_counter_ns(), smp.payload.to_bytes())))
        s.declare_subscriber(k.run_end(), lambda smp: q.put((0, None)))
        pub = s.declare_publisher(k.phase_done(uav_node(ids[0])) if len(ids) == 1 else k.phase_done_batch(host))
        hb = declare_heartbeat(s, k, host, [uav_node(u) for u in ids])
        tokens = [s.liveliness().declare_token(k.participant_token(m.Phase.UAV, uav_node(u)))  # noqa: F841 (held)
                  for u in ids]
        trace = []
        cpu0 = None
        ticks = 0
        while True:
            t_in, b = hb.get(q)
            if b is None:
                break
            t_main = time.perf_counter_ns()
            if cpu0 is None:
                cpu0 = time.process_time()  # from the first tick: not the start-up
            ticks += 1
            tick, _t, states = codec.unpack(m.UavStates, b)
            if tick == a.stall_tick:
                t_end = time.monotonic() + a.stall_s
                x = np.zeros(1000)
                while time.monotonic() < t_end:  # busy, without telling the heartbeat: it sees the CPU
                    x = np.sin(x + 1.0)
            dones = []
            for u in ids:  # validated and answered as the real agent does (its hot-path encoder)
                st = codec.from_fields(m.UavState, states[u - 1])
                dones.append(done_fields(uav_node(u), u, st.tick, st.sim_time_ns, 0, False, ZERO, 0.0))
            t_put = time.perf_counter_ns()
            if len(dones) == 1:
                pub.put(codec.encode_fields(m.PhaseDone, dones[0]))
            else:
                pub.put(codec.encode_fields(m.PhaseDoneBatch, [host, dones]))
            if a.trace:
                trace.append((tick, t_in, t_main, t_put, time.perf_counter_ns()))
        hb.close()
    if cpu0 is not None:
        # (the line the real agents log, which bench_lockstep.py reads)
        print(f"null agents {a.uav_id}: {ticks} ticks; process CPU "
              f"{(time.process_time() - cpu0) * 1e6 / max(1, ticks):.1f} us per tick", flush=True)
    if a.trace:
        np.save(a.trace, np.array(trace, dtype=np.int64).reshape(-1, 5))


if __name__ == "__main__":
    main()

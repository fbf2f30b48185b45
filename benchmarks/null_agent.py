"""A barrier participant that does no work: answers each UavState with a PhaseDone at once.

Used by bench_lockstep.py to measure what the barrier itself costs per tick,
apart from the autopilot's and the mission layer's compute.
"""

import argparse
import queue

from shared import codec, messages as m
from shared.bus import bus_settings, open_session
from shared.keys import Keys, uav_node


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--uav-id", type=int, required=True)
    ap.add_argument("--run-id", required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--mode", default="peer")
    a = ap.parse_args()
    k = Keys(a.run_id)
    node = uav_node(a.uav_id)
    q: queue.SimpleQueue = queue.SimpleQueue()
    with open_session(bus_settings(mode=a.mode, connect=[a.connect])) as s:
        s.declare_subscriber(k.uav_states(), lambda smp: q.put(smp.payload.to_bytes()))
        s.declare_subscriber(k.run_end(), lambda smp: q.put(None))
        pub = s.declare_publisher(k.phase_done(node))
        token = s.liveliness().declare_token(k.participant_token(m.Phase.UAV, node))  # noqa: F841 (held)
        while (b := q.get()) is not None:
            _tick, _t, states = codec.unpack(m.UavStates, b)
            st = codec.from_fields(m.UavState, states[a.uav_id - 1])
            cmd = m.ActuatorCommand(uav_id=a.uav_id, tick=st.tick, sim_time_ns=st.sim_time_ns,
                                    motors=(0.0, 0.0, 0.0, 0.0))
            pub.put(codec.encode(m.PhaseDone(participant=node, phase=m.Phase.UAV, tick=st.tick,
                                             sim_time_ns=st.sim_time_ns, actuators=cmd)))


if __name__ == "__main__":
    main()

"""Wire encoding of the hot payloads: positional MessagePack (ours) against pydantic JSON.

    python benchmarks/bench_codec.py
"""

from __future__ import annotations

import sys
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared import codec, messages as m  # noqa: E402

STATE = m.UavState(uav_id=3, tick=7, sim_time_ns=140_000_000, position_m=(12.5, -3.25, 10.01),
                   velocity_m_s=(4.9, 0.01, -0.02), quaternion_wxyz=(0.99, 0.01, -0.02, 0.1),
                   angular_velocity_rad_s=(0.01, 0.02, 0.0), specific_force_m_s2=(0.1, -0.2, 9.85),
                   battery_voltage_v=11.9, battery_current_a=12.4, battery_remaining=0.82,
                   gimbal_pitch_rad=0.0, on_ground=False)
CASES = {
    "UavStates(9)": m.UavStates(tick=7, sim_time_ns=140_000_000, states=tuple(
        STATE.model_copy(update={"uav_id": i}) for i in range(1, 10))),
    "UavState": STATE,
    "PhaseDone+actuators": m.PhaseDone(
        participant="uav3", phase=m.Phase.UAV, tick=7, sim_time_ns=140_000_000, net_tx=1,
        actuators=m.ActuatorCommand(uav_id=3, tick=7, sim_time_ns=140_000_000, motors=(0.51, 0.52, 0.5, 0.53))),
}


def per_call_us(fn, n: int = 5000) -> float:
    return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6


def main() -> None:
    print(f"{'payload':<22} {'msgpack B':>9} {'json B':>7} {'ratio':>6} | {'enc us':>7} {'dec us':>7} | "
          f"{'json enc':>8} {'json dec':>8}")
    for name, msg in CASES.items():
        cls = type(msg)
        b = codec.encode(msg)
        j = msg.model_dump_json()
        assert codec.decode(cls, b) == msg
        enc = per_call_us(lambda: codec.encode(msg))
        dec = per_call_us(lambda: codec.decode(cls, b))
        jenc = per_call_us(lambda: msg.model_dump_json())
        jdec = per_call_us(lambda: cls.model_validate_json(j))
        print(f"{name:<22} {len(b):>9} {len(j):>7} {len(b) / len(j):>6.2f} | {enc:>7.2f} {dec:>7.2f} | "
              f"{jenc:>8.2f} {jdec:>8.2f}")
    bundle = codec.encode(CASES["UavStates(9)"])

    def own_entry():
        _t, _s, states = codec.unpack(m.UavStates, bundle)
        return codec.from_fields(m.UavState, states[2])

    print(f"agent's own entry of UavStates(9): {per_call_us(own_entry):.2f} us (unpack all, validate one)")


if __name__ == "__main__":
    main()

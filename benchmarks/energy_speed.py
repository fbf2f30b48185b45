"""Electrical power and endurance of one UAV against airspeed, from the world's power model.

One UAV (the scenario's airframe, 36.6 Wh by default) takes off to 10 m in GUIDED, then holds a
velocity target along +x for ``--hold-s`` simulated seconds at each speed; the power is the
battery's voltage x current (what SYS_STATUS reports) averaged over the last half of the hold.
Endurance is the full pack at that power; "to BATT_LOW" is the 80 % that the autopilot flies
before its low-battery RTL. Physics and autopilot in one process, as in tests/test_autopilot.py.

    python benchmarks/energy_speed.py [--speeds 0,2,4,6,8,10,12] [--hold-s 40]
"""

from __future__ import annotations

import argparse

import numpy as np

from shared.scenario import Scenario
from services.uav_agent.agent import autopilot_config, sensors_from_state
from services.uav_agent.autopilot import ACCEPTED, Autopilot, Mode
from services.world.physics import Physics


def fly(speed: float, hold_s: float) -> tuple[float, float]:
    """Mean electrical power [W] and mean ground speed [m/s] over the last half of the hold."""
    sc = Scenario.model_validate({"uavs": {"count": 1}, "targets": []})
    phys = Physics(sc)
    ap = Autopilot(autopilot_config(sc, 1))
    ap.params["FENCE_ENABLE"] = 0.0  # the fast legs fly past the default 300 m fence
    dt = sc.period_ns / 1e9
    powers, speeds = [], []
    tick = 0

    def run(seconds: float, record: bool = False, every=None) -> None:
        nonlocal tick
        for k in range(int(round(seconds / dt))):
            now = tick * sc.period_ns
            s = phys.uav_state(1, tick, now)
            if every is not None and k % int(round(1.0 / dt)) == 0:
                every()
            motors, gimbal = ap.step(sensors_from_state(s))
            phys.apply(1, motors, gimbal)
            phys.step_tick()
            tick += 1
            if record:
                powers.append(s.battery_voltage_v * s.battery_current_a)
                speeds.append(float(np.hypot(*s.velocity_m_s[:2])))

    run(1.2)
    assert ap.set_mode(Mode.GUIDED) == (ACCEPTED, "") and ap.arm() == (ACCEPTED, "")
    assert ap.takeoff(10.0) == (ACCEPTED, "")
    run(10.0)
    ap.params["WPNAV_SPEED"] = max(ap.params["WPNAV_SPEED"], speed * 100.0 + 100.0)

    def command() -> None:  # resent every second: a GUIDED velocity target times out, as in ArduCopter
        assert ap.set_target(velocity_enu=np.array([speed, 0.0, 0.0]))[0] == ACCEPTED

    run(hold_s / 2, every=command)
    run(hold_s / 2, record=True, every=command)
    return float(np.mean(powers)), float(np.mean(speeds))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="0,2,4,6,8,10,12", help="commanded speeds [m/s], comma-separated")
    ap.add_argument("--hold-s", type=float, default=40.0, help="simulated seconds at each speed")
    a = ap.parse_args()
    capacity_wh = Scenario.model_validate({"targets": []}).uavs.airframe.battery_capacity_wh
    print(f"{'cmd m/s':>8} {'flown m/s':>10} {'power W':>8} {'endurance min':>14} {'to BATT_LOW min':>16} "
          f"{'range to BATT_LOW km':>21}")
    for v in (float(x) for x in a.speeds.split(",")):
        p, g = fly(v, a.hold_s)
        t_min = capacity_wh * 60.0 / p
        print(f"{v:8.1f} {g:10.2f} {p:8.1f} {t_min:14.1f} {0.8 * t_min:16.1f} {0.8 * t_min * 60 * g / 1000:21.2f}")


if __name__ == "__main__":
    main()

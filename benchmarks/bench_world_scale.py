"""The world's cost per tick against the fleet size, in one process without the bus.

    python benchmarks/bench_world_scale.py [--sizes 9,27,100,200] [--ticks 100]

hover.yaml with N UAVs (its grid layout) under seeded random motor commands:
CPU per tick of the physics (``Physics.step_tick``: drag, ``mj_step`` over the
tick's substeps, battery, contacts), of the states message (``uav_states_fields``
and its encoding) and of the digest update; and, per MuJoCo substep, ``mj_step``
beside ``mj_transmission`` alone (the rotors' site actuators: MuJoCo builds each
one's moment arm over every degree of freedom, so that part grows with N^2).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.world.physics import Physics  # noqa: E402
from shared import codec, messages as m  # noqa: E402
from shared.scenario import parse_scenario  # noqa: E402


def _cpu_us(f, n: int) -> float:
    c = time.process_time()
    for _ in range(n):
        f()
    return (time.process_time() - c) / n * 1e6


def world_cost(n: int, ticks: int) -> dict:
    data = yaml.safe_load((ROOT / "scenarios" / "hover.yaml").read_text())
    data["uavs"]["count"] = n
    sc = parse_scenario(data)
    ph = Physics(sc)
    rng = np.random.Generator(np.random.PCG64(5))
    acc = {"physics": 0.0, "states": 0.0, "digest": 0.0}
    h = hashlib.sha256()
    for k in range(ticks):
        u = rng.uniform(0.45, 0.75, size=(n, 4))
        ph.apply_all({i + 1: (tuple(u[i]), 0.1) for i in range(n)})
        c0 = time.process_time()
        ph.step_tick()
        c1 = time.process_time()
        codec.encode_fields(m.UavStates, ph.uav_states_fields(k, k * sc.period_ns, ()))
        c2 = time.process_time()
        ph.digest_update(h)
        c3 = time.process_time()
        acc["physics"] += c1 - c0
        acc["states"] += c2 - c1
        acc["digest"] += c3 - c2
    reps = max(20, 2000 // n)
    step_us = _cpu_us(lambda: mujoco.mj_step(ph.model, ph.data), reps)
    trn_us = _cpu_us(lambda: mujoco.mj_transmission(ph.model, ph.data), reps)
    row = {"uavs": n, "substeps": sc.substeps, **{f"{k}_ms_per_tick": round(v / ticks * 1e3, 3) for k, v in acc.items()},
           "mj_step_us_per_substep": round(step_us, 1), "mj_transmission_us_per_substep": round(trn_us, 1)}
    row["physics_ms_per_uav_tick"] = round(row["physics_ms_per_tick"] / n, 4)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="9,27,100,200")
    ap.add_argument("--ticks", type=int, default=100)
    ap.add_argument("--json", type=Path, help="write the rows here")
    a = ap.parse_args()
    print(f"{'UAVs':>4} {'physics':>9} {'per UAV':>8} {'states':>8} {'digest':>7} | {'mj_step':>9} "
          f"{'transmission':>12} (CPU ms per tick | us per substep)")
    rows = []
    for n in (int(x) for x in a.sizes.split(",")):
        r = world_cost(n, a.ticks)
        rows.append(r)
        print(f"{n:>4} {r['physics_ms_per_tick']:>9.3f} {r['physics_ms_per_uav_tick']:>8.4f} "
              f"{r['states_ms_per_tick']:>8.3f} {r['digest_ms_per_tick']:>7.3f} | {r['mj_step_us_per_substep']:>9.1f} "
              f"{r['mj_transmission_us_per_substep']:>9.1f} ({r['mj_transmission_us_per_substep'] / r['mj_step_us_per_substep']:.0%})",
              flush=True)
    if a.json:
        a.json.write_text(json.dumps({"rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()

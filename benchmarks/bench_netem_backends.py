"""The same swarm scenario on both link-model backends: DcfLinkModel and, if the
``ns3`` extra is installed, Ns3LinkModel (real ns-3.44).

    python benchmarks/bench_netem_backends.py [--duration-s 10] [--spacing-m 100] [--nodes 9 27]

Scenario: n UAVs on a square grid (``--spacing-m`` apart, 30 m up) with a ground
node ``gcs`` at its centre (2 m up); 802.11b 11 Mb/s, 250 m range. Each UAV
sends a 120-byte broadcast beacon at 1 Hz and 512-byte unicasts to ``gcs`` at
10 packets/s, both periodic with a random phase. 10 ms steps; statistics over
packets sent after a 1 s warm-up, with 0.6 s after the last send to drain.
Per backend: wall time of one step (mean, p95) and its process CPU time
(mean; robust to a loaded machine), unicast PDR and latency
(p50, p95), per-receiver broadcast PDR and latency, and the drop reasons.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.netem import DcfLinkModel, LinkModel  # noqa: E402
from services.netem.link import BROADCAST  # noqa: E402
from services.netem.traffic import Packet  # noqa: E402

STEP_NS = 10_000_000
GROUND = "gcs"


def grid(n_uav: int, spacing_m: float) -> dict[str, tuple[float, float, float]]:
    cols = math.ceil(math.sqrt(n_uav))
    rows = math.ceil(n_uav / cols)
    cx, cy = (cols - 1) * spacing_m / 2, (rows - 1) * spacing_m / 2
    pos = {f"uav{k + 1:02d}": ((k % cols) * spacing_m - cx, (k // cols) * spacing_m - cy, 30.0)
           for k in range(n_uav)}
    pos[GROUND] = (0.0, 0.0, 2.0)
    return pos


def traffic(names: list[str], duration_s: float, seed: int) -> list[Packet]:
    """1 Hz 120-B beacons and 10 pkt/s 512-B unicasts to the ground node, from every UAV."""
    rng = np.random.Generator(np.random.PCG64(seed))
    t_end = int(duration_s * 1e9)
    out = []
    for n in names:
        seq = 0
        for dst, period_ns, size in ((BROADCAST, 1_000_000_000, 120), (GROUND, 100_000_000, 512)):
            t = int(rng.integers(0, period_ns))
            while t < t_end:
                out.append(Packet(n, dst, seq, "coop", t, bytes(size)))
                seq += 1
                t += period_ns
    out.sort(key=lambda p: (p.sim_time_ns, p.src, p.seq))
    return out


def run(model: LinkModel, positions: dict, sends: list[Packet], duration_s: float, warmup_s: float) -> dict:
    warm_ns = int(warmup_s * 1e9)
    t_last = int(duration_s * 1e9) + 600_000_000
    n_rx = len(positions) - 1
    tracked = {(p.src, p.seq): p for p in sends if p.sim_time_ns >= warm_ns}
    lat = {"uni": [], "bc": []}
    reasons: Counter = Counter()
    walls, cpus, t, i = [], [], 0, 0
    while t < t_last:
        pkts = []
        while i < len(sends) and sends[i].sim_time_ns < t + STEP_NS:
            pkts.append(sends[i])
            i += 1
        w0, c0 = time.perf_counter(), time.process_time()
        res = model.step(t, t + STEP_NS, positions, pkts)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
        for d in res.deliveries:
            if (d.src, d.seq) in tracked:
                lat["bc" if d.broadcast else "uni"].append(d.delivered_ns - d.sent_ns)
        for d in res.drops:
            if (d.src, d.seq) in tracked:
                reasons[d.reason.value] += 1
        t += STEP_NS
    n_uni = sum(1 for p in tracked.values() if p.dst != BROADCAST)
    n_bc = (len(tracked) - n_uni) * n_rx
    w = np.array(walls) * 1e3

    def pct(x, q):
        return float(np.percentile(np.array(x) * 1e-6, q)) if x else float("nan")

    return {"step_ms": float(w.mean()), "step_p95_ms": float(np.percentile(w, 95)),
            "cpu_ms": float(np.mean(cpus)) * 1e3,
            "uni_pdr": len(lat["uni"]) / n_uni, "uni_p50": pct(lat["uni"], 50), "uni_p95": pct(lat["uni"], 95),
            "bc_pdr": len(lat["bc"]) / n_bc, "bc_p50": pct(lat["bc"], 50), "bc_p95": pct(lat["bc"], 95),
            "drops": dict(sorted(reasons.items()))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=10.0, help="simulated seconds of traffic")
    ap.add_argument("--warmup-s", type=float, default=1.0, help="packets sent before this are not counted")
    ap.add_argument("--spacing-m", type=float, default=100.0, help="grid spacing of the UAVs [m]")
    ap.add_argument("--nodes", type=int, nargs="+", default=[9, 27], help="numbers of UAVs")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    backends: dict[str, type] = {"dcf": DcfLinkModel}
    try:
        w0 = time.perf_counter()
        from services.netem.ns3_backend import Ns3LinkModel, _load
        _load()
        w1 = time.perf_counter()
        # the first model's first step JIT-compiles the glue (seconds): keep it out of the table
        Ns3LinkModel(seed=0).step(0, STEP_NS, {"a": (0.0, 0.0, 0.0), "b": (1.0, 0.0, 0.0)},
                                  [Packet("a", "b", 0, "warmup", 0, bytes(8))])
        backends["ns3"] = Ns3LinkModel
        print(f"ns-3 imported in {w1 - w0:.1f} s, glue compiled in {time.perf_counter() - w1:.1f} s (wall)")
    except ImportError as exc:
        print(f"(ns-3 backend not available: {exc}; DcfLinkModel only)")
    print(f"\n{args.duration_s:g} s, 10 ms steps, UAV grid {args.spacing_m:g} m + ground node; "
          "1 Hz 120 B beacons + 10 pkt/s 512 B unicast to ground per UAV")
    print(f"{'UAVs':>4} {'backend':>7} | {'step ms':>7} {'p95':>6} {'cpu ms':>6} | {'uni PDR':>7} {'p50 ms':>7} {'p95 ms':>7} | "
          f"{'bc PDR':>7} {'p50 ms':>7} {'p95 ms':>7} | drops")
    for n in args.nodes:
        positions = grid(n, args.spacing_m)
        sends = traffic([k for k in positions if k != GROUND], args.duration_s, args.seed)
        for name, cls in backends.items():
            r = run(cls(seed=args.seed), positions, sends, args.duration_s, args.warmup_s)
            print(f"{n:>4} {name:>7} | {r['step_ms']:>7.3f} {r['step_p95_ms']:>6.3f} {r['cpu_ms']:>6.3f} | {r['uni_pdr']:>7.4f} "
                  f"{r['uni_p50']:>7.3f} {r['uni_p95']:>7.2f} | {r['bc_pdr']:>7.4f} {r['bc_p50']:>7.3f} "
                  f"{r['bc_p95']:>7.2f} | {r['drops']}")


if __name__ == "__main__":
    main()

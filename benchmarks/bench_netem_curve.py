"""The network emulator's contention curve beside ns-3.44's, and its per-step cost.

    python benchmarks/bench_netem_curve.py [--duration-s 5] [--reference PATH]

Part 1: 10 nodes within 1 m, Poisson 512-byte UDP at 1..1000 packets/s per
node, 802.11b 11 Mb/s, unicast to the next node (ns-3 contention.csv
``80211b_DSSS11_uni_ring_R0.4``) and broadcast (``80211b_DSSS11_bcast11_R0.4``).
Part 2: wall time of one 10 ms ``LinkModel.step`` for 9, 27 and 81 UAVs spread
over a 1 km square at 30 m, each sending 20 unicast packets/s of 200 bytes to
a random other UAV plus a 2 Hz broadcast.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.netem import DcfLinkModel  # noqa: E402
from services.netem.link import BROADCAST  # noqa: E402
from services.netem.traffic import Packet, poisson_times_ns, run_contention  # noqa: E402

# The ns-3.44 reference rows this benchmark compares with (measured for this project; see the file's header).
REFERENCE = Path(__file__).resolve().parent / "data" / "ns3_contention.csv"
VARIANTS = {"uni": "80211b_DSSS11_uni_ring_R0.4", "bcast": "80211b_DSSS11_bcast11_R0.4"}


def load_reference(path: Path) -> dict[tuple[str, float], dict[str, float]]:
    rows = {}
    if not path.exists():
        return rows
    with path.open() as fh:
        for r in csv.DictReader(line for line in fh if not line.startswith("#")):
            for cast, variant in VARIANTS.items():
                if r["variant"] == variant:
                    rows[(cast, float(r["pps_per_node"]))] = {
                        "goodput": float(r["goodput_mbps"]), "pdr": float(r["pdr"]),
                        "bpdr": float(r["bcast_per_receiver_pdr"] or "nan"),
                        "mean": float(r["mean_latency_ms"]), "p95": float(r["p95_latency_ms"])}
    return rows


def curve(duration_s: float, ref: dict) -> None:
    for cast in ("uni", "bcast"):
        print(f"\n10 nodes, 802.11b 11 Mb/s, {cast}, Poisson 512 B  (ours | ns-3 {VARIANTS[cast]})")
        print(f"{'pps/node':>8} {'offered':>7} | {'goodput Mb/s':>14} | {'PDR':>13} | "
              f"{'mean lat ms':>17} | {'p95 lat ms':>17}")
        for pps in (1, 2, 5, 10, 20, 30, 50, 75, 100, 150, 200, 300, 500, 1000):
            r = run_contention(DcfLinkModel(seed=1), pps, duration_s=duration_s, warmup_s=min(1.0, duration_s / 5),
                               broadcast=cast == "bcast")
            ns = ref.get((cast, float(pps)), {})
            nspdr = ns.get("bpdr" if cast == "bcast" else "pdr", float("nan"))
            print(f"{pps:>8} {r.offered_mbps:>7.3f} | {r.goodput_mbps:>6.3f} {ns.get('goodput', float('nan')):>7.3f} | "
                  f"{r.pdr:>6.4f} {nspdr:>6.4f} | {r.mean_latency_ms:>8.3f} {ns.get('mean', float('nan')):>8.3f} | "
                  f"{r.p95_latency_ms:>8.3f} {ns.get('p95', float('nan')):>8.3f}")


def step_cost(n_uav: int, n_steps: int = 300) -> tuple[float, float, int]:
    rng = np.random.Generator(np.random.PCG64(n_uav))
    names = [f"uav{k + 1}" for k in range(n_uav)]
    base = rng.uniform(0, 1000, size=(n_uav, 2))
    vel = rng.uniform(-8, 8, size=(n_uav, 2))
    model = DcfLinkModel(seed=1)
    seq = dict.fromkeys(names, 0)
    step_ns = 10_000_000
    walls = []
    delivered = 0
    for k in range(n_steps):
        t = k * step_ns
        xy = base + vel * (t * 1e-9)
        positions = {n: (float(xy[i, 0]), float(xy[i, 1]), 30.0) for i, n in enumerate(names)}
        pkts = []
        for i, n in enumerate(names):
            for ts in poisson_times_ns(rng, 20.0, t, t + step_ns):
                dst = names[(i + 1 + int(rng.integers(n_uav - 1))) % n_uav]
                pkts.append(Packet(n, dst, seq[n], "coop", int(ts), bytes(200)))
                seq[n] += 1
            for ts in poisson_times_ns(rng, 2.0, t, t + step_ns):
                pkts.append(Packet(n, BROADCAST, seq[n], "coop", int(ts), bytes(200)))
                seq[n] += 1
        w0 = time.perf_counter()
        res = model.step(t, t + step_ns, positions, pkts)
        walls.append(time.perf_counter() - w0)
        delivered += len(res.deliveries)
    w = np.array(walls) * 1e3
    return float(w.mean()), float(np.percentile(w, 95)), delivered


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=5.0, help="simulated seconds per contention point")
    ap.add_argument("--reference", type=Path, default=REFERENCE, help="ns-3 contention.csv")
    args = ap.parse_args()
    ref = load_reference(args.reference)
    if not ref:
        print(f"(no reference at {args.reference}: ns-3 columns are nan)")
    curve(args.duration_s, ref)
    print("\nper-step cost, 10 ms steps, 20 pkt/s unicast + 2 Hz broadcast per UAV, 1 km square")
    print(f"{'UAVs':>5} {'mean ms':>8} {'p95 ms':>8} {'deliveries':>10}")
    for n in (9, 27, 81):
        mean, p95, d = step_cost(n)
        print(f"{n:>5} {mean:>8.3f} {p95:>8.3f} {d:>10}")


if __name__ == "__main__":
    main()

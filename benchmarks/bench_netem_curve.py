"""The network emulator's contention curve beside ns-3.44's, and its per-step cost.

    python benchmarks/bench_netem_curve.py [--duration-s 5] [--reference PATH] [--sizes 9,27,81,100,200]
                                           [--baseline REV] [--skip-curve] [--json PATH]

Part 1: 10 nodes within 1 m, Poisson 512-byte UDP at 1..1000 packets/s per
node, 802.11b 11 Mb/s, unicast to the next node (ns-3 contention.csv
``80211b_DSSS11_uni_ring_R0.4``) and broadcast (``80211b_DSSS11_bcast11_R0.4``).
Part 2: the cost of one 10 ms ``LinkModel.step`` (CPU time of this process, and
wall time) for 9 .. 200 UAVs spread over a 1 km square at 30 m, each sending 20
unicast packets/s of 200 bytes to a random other UAV plus a 2 Hz broadcast
(``services.netem.traffic.swarm_steps``, 300 steps). ``--baseline REV`` measures
the link model of git revision REV on the same workload in the same run (the
two alternate, three rounds, the quickest round of each is reported) and checks
that both give the same deliveries and drops.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import types
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.netem import DcfLinkModel  # noqa: E402
from services.netem.traffic import run_contention, swarm_steps  # noqa: E402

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


def baseline_model(rev: str):
    """``DcfLinkModel`` as services/netem/link.py was at git revision ``rev`` (imported beside today's)."""
    root = Path(__file__).resolve().parents[1]
    src = subprocess.check_output(["git", "show", f"{rev}:services/netem/link.py"], cwd=root)
    name = "services.netem._baseline_link"
    mod = types.ModuleType(name)
    mod.__package__ = "services.netem"
    sys.modules[name] = mod
    exec(compile(src, f"link.py@{rev}", "exec"), mod.__dict__)
    return mod.DcfLinkModel


def step_cost(cls, n_uav: int, n_steps: int = 300) -> tuple[float, float, float, int, list]:
    """(mean CPU ms, mean wall ms, p95 wall ms, deliveries, fates) of ``cls(seed=1).step`` on the swarm workload."""
    model = cls(seed=1)
    step = model.step
    cpu, walls = [], []

    def timed(*a):
        c0, w0 = time.process_time(), time.perf_counter()
        res = step(*a)
        walls.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
        return res

    model.step = timed
    delivered = 0
    fates = []
    for _, res in swarm_steps(model, n_uav, n_steps):
        delivered += len(res.deliveries)
        fates.append(([(d.src, d.dst, d.seq, d.delivered_ns) for d in res.deliveries],
                      [(d.src, d.dst, d.seq, d.drop_ns, d.reason.value) for d in res.drops]))
    w = np.array(walls) * 1e3
    return float(np.mean(cpu) * 1e3), float(w.mean()), float(np.percentile(w, 95)), delivered, fates


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=5.0, help="simulated seconds per contention point")
    ap.add_argument("--reference", type=Path, default=REFERENCE, help="ns-3 contention.csv")
    ap.add_argument("--sizes", default="9,27,81,100,200", help="UAV counts of the per-step cost")
    ap.add_argument("--baseline", metavar="REV", help="also time the link model of this git revision")
    ap.add_argument("--skip-curve", action="store_true", help="only the per-step cost")
    ap.add_argument("--json", type=Path, help="write the per-step rows here")
    args = ap.parse_args()
    if not args.skip_curve:
        ref = load_reference(args.reference)
        if not ref:
            print(f"(no reference at {args.reference}: ns-3 columns are nan)")
        curve(args.duration_s, ref)
    base = baseline_model(args.baseline) if args.baseline else None
    print("\nper-step cost, 10 ms steps, 20 pkt/s unicast + 2 Hz broadcast per UAV, 1 km square (ms per step)")
    print(f"{'UAVs':>5} {'CPU':>7} {'wall':>7} {'p95':>7} {'deliveries':>10}"
          + (f" | {'base CPU':>8} {'wall':>7} {'p95':>7} {'same':>5}" if base else ""))
    rows = []
    for n in (int(x) for x in args.sizes.split(",")):
        best = best_base = None
        for _ in range(3 if base else 1):
            r = step_cost(DcfLinkModel, n)
            best = r if best is None or r[0] < best[0] else best
            if base:
                rb = step_cost(base, n)
                best_base = rb if best_base is None or rb[0] < best_base[0] else best_base
        row = {"uavs": n, "cpu_ms": round(best[0], 3), "wall_ms": round(best[1], 3), "wall_p95_ms": round(best[2], 3),
               "deliveries": best[3]}
        line = f"{n:>5} {best[0]:>7.3f} {best[1]:>7.3f} {best[2]:>7.3f} {best[3]:>10}"
        if base:
            same = best[4] == best_base[4]
            row.update(base_cpu_ms=round(best_base[0], 3), base_wall_ms=round(best_base[1], 3),
                       base_wall_p95_ms=round(best_base[2], 3), same_fates=same)
            line += f" | {best_base[0]:>8.3f} {best_base[1]:>7.3f} {best_base[2]:>7.3f} {str(same):>5}"
        print(line, flush=True)
        rows.append(row)
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "baseline": args.baseline}, indent=2) + "\n")


if __name__ == "__main__":
    main()

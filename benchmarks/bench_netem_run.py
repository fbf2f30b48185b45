"""Network emulator cost inside whole runs: 9, 27 and 81 UAVs on the hover scenario.

Each fleet runs twice through ``mtst run``: with ``network.backend: netem``
and, as the baseline in the same process, with the world's pass-through. The
paper's traffic is every UAV's 1 Hz beacon (about 120 B, broadcast). Printed:
netem's wall time per network phase (model step + publishing the bundles,
p50/p99) and of the model step alone, the world's network-phase wait, the
tick time and RTF of both runs, and their ratio. Agents fly several UAVs per
process (``--agents-per-process``) so that 81 UAVs fit on two cores.

    python benchmarks/bench_netem_run.py [--sizes 9,27,81] [--duration 20]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def scenario(tmp: Path, n: int, duration: float, backend: str, base_port: int) -> Path:
    data = yaml.safe_load((ROOT / "scenarios" / "hover.yaml").read_text())
    data["name"] = f"netem{n}{backend}"
    data["uavs"]["count"] = n
    data["uavs"]["mavlink_base_port"] = base_port
    data["timing"]["duration_s"] = duration
    data["network"] = {"backend": backend}
    p = tmp / f"{data['name']}.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def run(sc: Path, out: Path, per_process: int) -> dict:
    subprocess.run([sys.executable, "-m", "services.cli", "run", str(sc), "--out", str(out), "--quiet",
                    "--agents-per-process", str(per_process)], cwd=ROOT, check=False,
                   env={**os.environ, "MUJOCO_GL": "egl"})
    return json.loads((out / "metrics.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="9,27,81")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        for n in (int(x) for x in a.sizes.split(",")):
            k = max(1, -(-n // 2))
            base = 30000 + 200 * (n % 100)
            net = run(scenario(tmp, n, a.duration, "netem", base), tmp / f"netem{n}", k)
            ref = run(scenario(tmp, n, a.duration, "passthrough", base), tmp / f"pass{n}", k)
            rows.append((n, k, net, ref))
    print(f"{'UAVs':>4} {'per proc':>8} | {'netem phase p50':>15} {'p99':>7} {'model p50':>9} {'pdr':>6} "
          f"{'world net wait':>14} | {'tick p50 netem':>14} {'pass':>7} {'ratio':>6} | {'RTF netem':>9} "
          f"{'pass':>6}")
    for n, k, net, ref in rows:
        nw = net.get("network", {})
        wait = net["barrier"].get("split_ms_p50", {}).get("network_phase", float("nan"))
        t_net = net["barrier"]["tick_wall_ms_p50"]
        t_ref = ref["barrier"]["tick_wall_ms_p50"]
        pdr = nw.get("pdr")
        print(f"{n:>4} {k:>8} | {nw.get('phase_ms_p50', float('nan')):>13.3f}ms "
              f"{nw.get('phase_ms_p99', float('nan')):>5.2f}ms {nw.get('model_step_ms_p50', float('nan')):>7.3f}ms "
              f"{pdr if pdr is None else round(pdr, 4)!s:>6} {wait:>12.3f}ms | {t_net:>12.2f}ms {t_ref:>5.2f}ms "
              f"{t_net / t_ref:>6.2f} | {net['rtf']:>9.2f} {ref['rtf']:>6.2f}")
    print("\nnetem phase: netem's wall time per tick from the model step to its report; world net wait: the"
          " world's wait for that report after its physics step (the physics overlaps netem's work)")


if __name__ == "__main__":
    main()

"""The paper scenario's first minutes, as ``mtst run`` runs them: RTF, and where the CPU goes.

Runs ``scenarios/paper.yaml`` (or ``--scenario``) cut to ``--duration`` s of
simulated time, with the launcher's default layout (one agent and one tracker
process per core) unless ``--layout A,T`` is given, and ``--detector`` to try
another onboard detector (``tracking.detector``: ``cascade`` or ``learned``).
While it runs, every process of the run is sampled once a second
(``/proc/<pid>/stat``: user + system CPU); the tracker processes also log
their own split (render, detection, second stage, the rest of each tick, and
the setup before the first tick: imports, models, renderer) at the end.

Printed: the run's RTF and wall time, and CPU per simulated second [s/s] for
render, detection, second stage, the rest of the tracker, its setup, agents, world,
netem, GCS and router, with their total against the cores' time per simulated
second (near 1: the run is CPU-bound). ``--json FILE`` writes the same as a
record for docs/data.

    python benchmarks/bench_paper.py [--duration 300] [--detector learned] [--layout 5,3] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TRACKER_LINE = re.compile(r"tracker CPU \[s\]: render ([0-9.]+) detection ([0-9.]+) second_stage ([0-9.]+) "
                          r"other ([0-9.]+); (\d+) frames; setup ([0-9.]+)")
TICKS = os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            stat = (p / "stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append(int(p.name))
    return out


def _service(pid: int) -> str | None:
    """The service a process of the run is (``world``, ``agent``, ``tracker``, ``netem``, ``gcs``, ``router``)."""
    try:
        args = (Path("/proc") / str(pid) / "cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    args = [a.decode(errors="replace") for a in args]
    if "services.cli" in args:
        i = args.index("services.cli")
        return args[i + 1] if i + 1 < len(args) else None
    return None


def _cpu_s(pid: int) -> float | None:
    try:
        f = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(f[11]) + int(f[12])) / TICKS


class Sampler(threading.Thread):
    """The last CPU reading of every process below ``root``, by pid, once a second."""

    def __init__(self, root: int):
        super().__init__(daemon=True)
        self.root = root
        self.cpu: dict[int, tuple[str, float]] = {}
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(1.0):
            for pid in _children(self.root):
                name = _service(pid)
                c = _cpu_s(pid)
                if name and c is not None:
                    self.cpu[pid] = (name, c)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper.yaml")
    ap.add_argument("--duration", type=float, default=300.0, help="simulated seconds")
    ap.add_argument("--detector", choices=("cascade", "learned"), default=None,
                    help="tracking.detector (default: the scenario's)")
    ap.add_argument("--layout", default=None, help="A,T: agents and trackers per process (default: the launcher's)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    a = ap.parse_args(argv)
    data = yaml.safe_load(a.scenario.read_text())
    data.setdefault("timing", {})["duration_s"] = a.duration
    if a.detector:
        data.setdefault("tracking", {})["detector"] = a.detector
    tmp = Path(tempfile.mkdtemp(prefix="bench_paper-"))
    sc_path = tmp / a.scenario.name
    sc_path.write_text(yaml.safe_dump(data))
    out = tmp / "out"
    cmd = [sys.executable, "-m", "services.cli", "run", str(sc_path), "--out", str(out), "--quiet"]
    if a.layout:
        ag, tr = (int(x) for x in a.layout.split(","))
        cmd += ["--agents-per-process", str(ag), "--trackers-per-process", str(tr)]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "MUJOCO_GL": "egl"})
    sampler = Sampler(proc.pid)
    sampler.start()
    code = proc.wait()
    wall = time.monotonic() - t0
    sampler.done.set()
    sampler.join()
    met_path = out / "metrics.json"
    if not met_path.is_file():
        raise SystemExit(f"mtst run wrote no metrics.json (exit code {code}); see {out / 'logs'}")
    met = json.loads(met_path.read_text())
    sim = float(met["sim_time_s"])
    by_service: dict[str, float] = {}
    for name, c in sampler.cpu.values():
        by_service[name] = by_service.get(name, 0.0) + c
    split = {"render": 0.0, "detection": 0.0, "second_stage": 0.0, "tracker_rest": 0.0, "tracker_setup": 0.0}
    frames = 0
    for log in sorted((out / "logs").glob("tracker*.log")):
        for r, d, s2, o, n, su in TRACKER_LINE.findall(log.read_text(errors="replace")):
            split["tracker_setup"] += float(su)
            split["render"] += float(r)
            split["detection"] += float(d)
            split["second_stage"] += float(s2)
            split["tracker_rest"] += float(o)
            frames += int(n)
    rows = {**split}
    for name in ("agent", "world", "netem", "gcs", "router"):
        rows[name] = by_service.get(name, 0.0)
    sampled_tracker = by_service.get("tracker", 0.0)
    cores = len(os.sched_getaffinity(0))
    total = sum(rows.values())
    print(f"{a.scenario.name}, {sim:.1f} s simulated in {wall:.1f} s wall: RTF {met['rtf']:.3f} "
          f"({met['end_reason']}; detector {data.get('tracking', {}).get('detector', 'cascade')}, "
          f"{frames} camera frames, {os.cpu_count()} cores here, {cores} usable; load {os.getloadavg()[0]:.1f})")
    print(f"{'part':14s} {'CPU s':>9s} {'s per sim s':>12s} {'share':>7s}")
    for k, v in rows.items():
        print(f"{k:14s} {v:9.1f} {v / sim:12.3f} {v / total if total else 0:7.1%}")
    print(f"{'total':14s} {total:9.1f} {total / sim:12.3f}   (cores' time per simulated second at this RTF: "
          f"{cores / met['rtf']:.2f} s; tracker processes sampled {sampled_tracker:.1f} s against their own "
          f"{sum(split.values()):.1f} s)")
    if frames:
        print(f"detection {1e3 * (split['detection'] + split['second_stage']) / frames:.1f} ms per frame, "
              f"render {1e3 * split['render'] / frames:.1f} ms per frame")
    if a.json:
        a.json.write_text(json.dumps({
            "command": "python benchmarks/bench_paper.py " + " ".join(argv if argv is not None else sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d"), "scenario": a.scenario.name, "sim_time_s": sim, "wall_s": round(wall, 1),
            "rtf": met["rtf"], "end_reason": met["end_reason"], "frames": frames,
            "detector": data.get("tracking", {}).get("detector", "cascade"), "load_1min": os.getloadavg()[0],
            "cpu_s": {k: round(v, 2) for k, v in rows.items()}}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Lockstep benchmark: real-time factor and barrier tick time for 1, 9 and 27 UAVs.

For each fleet size it runs the hover scenario with the real agents through
``mtst run`` (RTF, tick p50/p99, and the world's split of a tick), one process
per UAV and two agent processes (``--agents-per-process``), then the same world
with null agents (benchmarks/null_agent.py: the barrier alone), one process
each and all in one process, and measures the raw Zenoh round trip through a
router of the same kind in the same process, so the barrier's overhead is
printed as a ratio of it. The run with every null agent in one process also
times each step of a tick's UAV phase on both sides (``mtst world
--barrier-trace``, ``null_agent.py --trace``) and prints where the time goes.
Each process's CPU per tick, with the real agents and with the null ones, is
printed against the CPU that RTF 10 leaves a tick (a tenth of the period on
each core), and so is a floor: the null agents' total plus the agents' own
work timed in one process without the bus (``agent_work``).
Last, the real agents at other sync periods (``--periods``, default 40 ms),
beside the autopilot's stability margins at each period.

    python benchmarks/bench_lockstep.py [--sizes 1,9,27] [--duration 30] [--periods 40] [--repeat 1]

``--scale`` runs only the fleet-size curve: hover.yaml at each size with the launcher's default
layout (one agent process per core), sampled from /proc every half second: RTF, tick p50/p99,
CPU per tick and peak RSS of each kind of process (world, agents, netem, gcs, router, launcher),
the total RSS at its peak, and what one more UAV adds to each between sizes (``--network netem``
puts the network emulator in the loop; ``--json PATH`` writes the rows):

    python benchmarks/bench_lockstep.py --scale --sizes 1,9,27,100,200 --duration 10
    python benchmarks/bench_lockstep.py --scale --scenario scenarios/swarm100.yaml --duration 20

``--ardupilot N`` runs only a comparison of the fleet with its first N UAVs on ArduCopter SITL
against the same fleet all builtin (RTF, CPU, digest of two runs):

    python benchmarks/bench_lockstep.py --sizes 1,9 --duration 90 --ardupilot 1
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.zenoh_rtt import measure  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scenario(tmp: Path, n: int, duration: float, base_port: int, period_ms: int | None = None) -> Path:
    data = yaml.safe_load((ROOT / "scenarios" / "hover.yaml").read_text())
    data["uavs"]["count"] = n
    data["uavs"]["mavlink_base_port"] = base_port
    data["timing"]["duration_s"] = duration
    if period_ms is not None:
        data["timing"]["sync_period_ms"] = period_ms
    data["name"] = f"bench{n}"
    p = tmp / (f"bench{n}.yaml" if period_ms is None else f"bench{n}_{period_ms}ms.yaml")
    p.write_text(yaml.safe_dump(data))
    return p


CPU_LINE = re.compile(r"process CPU ([0-9.]+) us per tick")
SITL_CPU_LINE = re.compile(r"SITL CPU [0-9.]+ us per frame \(([0-9.]+) us per 20 ms tick\)")


def cpu_per_tick_ms(out: Path) -> dict[str, float]:
    """Process CPU [ms] per tick of each service, from the line each one logs at the end of the run
    (world.log, uav<i>.log)."""
    res = {}
    for log in sorted((out / "logs").glob("*.log")):
        m = CPU_LINE.findall(log.read_text(errors="replace"))
        if m:
            res[log.stem] = float(m[-1]) / 1e3
    return res


def cpu_split(run: dict) -> tuple[float, list[float]]:
    """A run's world CPU per tick [ms] and each agent process's (real ``uav*`` or null ``null*`` logs)."""
    c = run.get("_cpu_ms", {})
    return c.get("world", float("nan")), [v for name, v in c.items() if name.startswith(("uav", "null"))]


def rtf10_budget_ms(run: dict, cores: int) -> float:
    """The CPU per tick [ms] that RTF 10 leaves a run: a tenth of its sync period on each core."""
    return run["barrier"]["sync_period_ms"] / 10.0 * cores


def real_run(sc: Path, out: Path, per_process: int = 1) -> dict:
    r = subprocess.run([sys.executable, "-m", "services.cli", "run", str(sc), "--out", str(out), "--quiet",
                        "--agents-per-process", str(per_process)],
                       cwd=ROOT, check=False, env={**os.environ, "MUJOCO_GL": "egl"})
    if not (out / "metrics.json").is_file():
        raise SystemExit(f"mtst run {sc.name} wrote no metrics.json (exit code {r.returncode})")
    met = json.loads((out / "metrics.json").read_text())
    met["_cpu_ms"] = cpu_per_tick_ms(out)
    return met


def null_run(sc: Path, out: Path, n: int, one_process: bool = False) -> dict:
    """The world with null agents: one process each, or all in ``one_process`` (then with the
    barrier's timestamps on both sides: ``_critical_path`` in the result)."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    run_id = f"null{n}{'g' if one_process else ''}"
    procs = [subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen", ep], cwd=ROOT)]
    groups = [f"1-{n}"] if one_process else [str(i) for i in range(1, n + 1)]
    logs = out / "logs"  # each process's log, with its CPU per tick (cpu_per_tick_ms)
    logs.mkdir(parents=True, exist_ok=True)
    files = []
    try:
        time.sleep(1.0)
        trace = ["--trace", str(out / "null_trace.npy")] if one_process else []
        for g in groups:
            files.append(open(logs / f"null{g}.log", "w"))
            procs.append(subprocess.Popen([sys.executable, str(ROOT / "benchmarks" / "null_agent.py"), "--uav-id", g,
                                           "--run-id", run_id, "--connect", ep, *trace], cwd=ROOT, stdout=files[-1]))
        wtrace = ["--barrier-trace", str(out / "world_trace.npz")] if one_process else []
        files.append(open(logs / "world.log", "w"))
        r = subprocess.run([sys.executable, "-m", "services.cli", "world", str(sc), "--run-id", run_id,
                            "--connect", ep, "--out", str(out), *wtrace], cwd=ROOT, check=False, stderr=files[-1])
    finally:
        for p in procs[1:]:
            p.wait(timeout=20)
        procs[0].terminate()
        procs[0].wait()
        for f in files:
            f.close()
    if not (out / "metrics.json").is_file():
        tail = (logs / "world.log").read_text(errors="replace").splitlines()[-5:]
        raise SystemExit(f"the null-agent world for {sc.name} wrote no metrics.json (exit code {r.returncode}); "
                         "the end of its log:\n" + "\n".join(tail))
    met = json.loads((out / "metrics.json").read_text())
    met["_cpu_ms"] = cpu_per_tick_ms(out)
    if one_process:
        met["_critical_path"] = critical_path(out / "world_trace.npz", out / "null_trace.npy")
    return met


class _Sink:
    """Stands in for a Zenoh publisher in :func:`agent_work`: the payload is built and encoded, not sent."""

    def put(self, payload: bytes) -> None:
        pass


def agent_work(sc_path: Path) -> dict:
    """The agents' own work per tick without the bus: every agent of the scenario (autopilot, MAVLink
    endpoint and pymavlink mission layer, as in ``mtst agent``) in this one process with the world's
    physics, for the scenario's whole duration. Only the agents' steps are timed (thread CPU): what a
    null agent does too (decoding its state, encoding its report) is left out, so that the null
    agents' CPU plus this is what a real agent costs at the least, with no cold cache and no other
    process on the cores."""
    from services.uav_agent.agent import Agent
    from services.world.physics import Physics
    from shared import codec, messages as m
    from shared.scenario import load_scenario

    sc = load_scenario(sc_path)
    physics = Physics(sc)
    agents = [Agent(sc, i) for i in range(1, sc.uavs.count + 1)]
    opened = []
    try:
        for a in agents:
            a.open()
            opened.append(a)
            a.pub_status, a.pub_tx, a.pub_coop = _Sink(), _Sink(), None
            a.done_out = []  # the report's fields, encoded below (outside the timed part, as its state's decoding)
        cpu = 0.0
        top = 0.0
        ticks = int(round(sc.timing.duration_s * 1e9)) // sc.period_ns
        for tick in range(ticks):
            now = tick * sc.period_ns
            states = codec.encode_fields(m.UavStates, physics.uav_states_fields(tick, now, ()))
            _k, _t, entries = codec.unpack(m.UavStates, states)
            for a in agents:
                a.states[tick] = codec.from_fields(m.UavState, entries[a.uav_id - 1])
            t0 = time.thread_time()
            for a in agents:
                a._try_steps()
            cpu += time.thread_time() - t0
            commands = {}
            for a in agents:
                fields = a.done_out.pop()
                codec.encode_fields(m.PhaseDone, fields)
                commands[a.uav_id] = (fields[7][3], fields[7][4])
            physics.apply_all(commands)
            physics.step_tick()
            top = max(top, float(physics.data.qpos[physics.qadr + 2].max()))
    finally:
        for a in opened:
            a.close()
    return {"ms_per_agent_tick": cpu * 1e3 / max(1, ticks * len(agents)), "ticks": ticks, "max_alt_m": top}


CRITICAL_PATH = (
    ("world builds the states", "and encodes them"),
    ("to the null agent's callback", "put, Zenoh delivery, into a Python thread"),
    ("to its main thread", "queue hand-off"),
    ("null agent's work", "decode, validate its states, build the reports"),
    ("to the world's callback", "encode the reply, put, Zenoh delivery"),
    ("world decodes the reports", "validation"),
    ("to the world's main thread", "barrier bookkeeping, wake-up"),
)


def critical_path(world_trace: Path, null_trace: Path, skip: int = 50) -> list[float] | None:
    """Median [us] of each step of a tick's UAV phase (CRITICAL_PATH), from the world's and
    the one null agent process's timestamps of the same ticks (one monotonic clock per machine)."""
    try:
        with np.load(world_trace) as z:
            ticks, reports = z["ticks"], z["reports"]
        null = np.load(null_trace)
    except (OSError, KeyError) as exc:
        print(f"no barrier trace ({exc})")
        return None
    first = {}
    for tick, t_in, t_dec in reports:  # the first report message of each tick (there is one: a batch)
        first.setdefault(int(tick), (t_in, t_dec))
    by_tick = {int(r[0]): r for r in null}
    rows = []
    for tick, t0, t_put, t_done in ticks:
        if tick < skip or int(tick) not in by_tick or int(tick) not in first:
            continue
        # (Not the null agent's "put returned": a put may return after its message has arrived.)
        _, n_in, n_main, n_put, _n_sent = by_tick[int(tick)]
        w_in, w_dec = first[int(tick)]
        rows.append((t_put - t0, n_in - t_put, n_main - n_in, n_put - n_main, w_in - n_put, w_dec - w_in,
                     t_done - w_dec))
    if not rows:
        return None
    return [float(v) for v in np.median(np.array(rows, dtype=np.float64), axis=0) / 1e3]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1,9,27")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--periods", default="40", metavar="MS[,MS...]",
                    help="other sync periods [ms] to run the real agents at, one process per UAV, beside "
                         "hover.yaml's own (the real-time factor against the autopilot's stability margins); "
                         "'' for none")
    ap.add_argument("--repeat", type=int, default=1, metavar="K",
                    help="run each period K times, interleaved, and print the median RTF and its range")
    ap.add_argument("--ardupilot", type=int, default=0, metavar="N",
                    help="instead of the sections above: the fleet with its first N UAVs on ArduCopter SITL "
                         "(uavs.autopilot) against the same fleet all builtin, and two runs with ArduPilot "
                         "compared by digest (needs the SITL binary; use a --duration past its ~45 s to arm)")
    ap.add_argument("--keep", type=Path, metavar="DIR",
                    help="--ardupilot: keep the run folders (metrics, trajectory.npz, SITL's files) in DIR")
    ap.add_argument("--port-base", type=int, default=20000, metavar="PORT",
                    help="--ardupilot: the fleet of n UAVs has its MAVLink UDP ports from PORT + 100 n")
    ap.add_argument("--scale", action="store_true",
                    help="instead of the sections above: the fleet-size curve with the default layout "
                         "(RTF, tick, CPU and RSS per kind of process, growth per added UAV)")
    ap.add_argument("--network", default="passthrough", choices=("passthrough", "netem"),
                    help="--scale: the network phase")
    ap.add_argument("--json", type=Path, help="--scale: write the rows here")
    ap.add_argument("--scenario", type=Path, help="--scale: this scenario once (its own fleet and network) "
                                                  "instead of hover.yaml at --sizes")
    a = ap.parse_args()
    sizes = [int(x) for x in a.sizes.split(",")]
    if a.scale:
        scale_section([0] if a.scenario else sizes, a.duration, a.network, a.json, a.scenario)
        return
    periods = [int(x) for x in a.periods.split(",") if x.strip()]
    if a.ardupilot:
        ardupilot_section(sizes, a.duration, a.ardupilot, a.keep, a.port_base)
        return
    port = free_port()
    router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen",
                               f"tcp/127.0.0.1:{port}"], cwd=ROOT)
    time.sleep(1.0)
    try:
        rtt = measure(f"tcp/127.0.0.1:{port}", "peer", 2000)
        rtt_client = measure(f"tcp/127.0.0.1:{port}", "client", 1000)
    finally:
        router.terminate()
        router.wait()
    rtt50 = float(np.percentile(rtt, 50))
    print(f"raw zenoh round trip, peer-to-peer via router gossip: p50 {rtt50:.3f} ms, "
          f"p99 {np.percentile(rtt, 99):.3f} ms; through the router (client mode): "
          f"p50 {np.percentile(rtt_client, 50):.3f} ms")
    rows = []
    work: dict[int, dict] = {}  # UAVs -> agent_work()
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        for n in sizes:
            sc = scenario(tmp, n, a.duration, 20000 + 100 * n)
            real = real_run(sc, tmp / f"real{n}")
            null = null_run(sc, tmp / f"null{n}", n, one_process=n == 1)
            null1 = null_run(sc, tmp / f"null1p{n}", n, one_process=True) if n > 1 else null
            k = max(1, -(-n // 2))  # two agent processes: one per core
            grouped = real_run(sc, tmp / f"grouped{n}", k) if n > 1 else real
            # The periods' runs, interleaved with repeats of hover.yaml's own (the load of a shared
            # machine drifts; interleaving spreads it over all of them).
            own = real["barrier"]["sync_period_ms"]
            other: dict[int, list[dict]] = {p: [] for p in [own, *periods]}
            other[own].append(real)
            for rep in range(a.repeat):
                for p in periods:
                    other[p].append(real_run(scenario(tmp, n, a.duration, 20000 + 100 * n, p),
                                             tmp / f"real{n}_{p}ms_{rep}"))
                if rep + 1 < a.repeat:
                    other[own].append(real_run(sc, tmp / f"real{n}_again{rep}"))
            rows.append((n, real, null, k, grouped, null1, other))
            work[n] = agent_work(sc)
    print(f"\n{'UAVs':>4} {'RTF':>7} {'tick p50':>9} {'tick p99':>9} {'uav phase':>9} {'physics':>8} "
          f"| {'null RTF':>8} {'null p50':>8} {'null p99':>8} {'barrier/RTT':>11}  end")
    for n, real, null, _k, _g, _n1, _o in rows:
        b, nb = real["barrier"], null["barrier"]
        sp, nsp = b.get("split_ms_p50", {}), nb.get("split_ms_p50", {})
        overhead = nsp.get("uav_phase", float("nan")) + nsp.get("publish", 0.0)
        print(f"{n:>4} {real['rtf']:>7.2f} {b['tick_wall_ms_p50']:>8.2f}ms {b['tick_wall_ms_p99']:>8.2f}ms "
              f"{sp.get('uav_phase', float('nan')):>8.2f}ms {sp.get('physics', float('nan')):>7.2f}ms "
              f"| {null['rtf']:>8.2f} {nb['tick_wall_ms_p50']:>7.2f}ms {nb['tick_wall_ms_p99']:>7.2f}ms "
              f"{overhead / rtt50:>10.2f}x  {real['end_reason']}")
    print("\nbarrier/RTT: (state publish + UAV-phase wait) per tick with null agents, over the raw round trip p50")
    print("\nThe barrier alone with every null agent in one process (one PhaseDoneBatch per tick):")
    print(f"{'UAVs':>4} {'null RTF':>8} {'null p50':>8} {'null p99':>8} {'barrier/RTT':>11}")
    for n, _real, _null, _k, _g, n1, _o in rows:
        nb = n1["barrier"]
        nsp = nb.get("split_ms_p50", {})
        overhead = nsp.get("uav_phase", float("nan")) + nsp.get("publish", 0.0)
        print(f"{n:>4} {n1['rtf']:>8.2f} {nb['tick_wall_ms_p50']:>7.2f}ms {nb['tick_wall_ms_p99']:>7.2f}ms "
              f"{overhead / rtt50:>10.2f}x")
    for n, _real, _null, _k, _g, n1, _o in rows:
        cp = n1.get("_critical_path")
        if not cp:
            continue
        print(f"\nWhere the UAV phase of a tick goes, {n} null agents in one process (medians over the ticks; "
              f"raw round trip {rtt50 * 1e3:.0f} us):")
        for (what, how), us in zip(CRITICAL_PATH, cp):
            print(f"  {what:<30} {us:>7.1f} us  ({how})")
        print(f"  {'sum':<30} {sum(cp):>7.1f} us  = {sum(cp) / (rtt50 * 1e3):.2f}x the round trip; "
              f"the two puts and deliveries (the reply's encoding in) {(cp[1] + cp[4]) / (rtt50 * 1e3):.2f}x")
    cores = os.cpu_count() or 1
    print(f"\nCPU per tick (each process's own figure, the router's left out), one agent process per UAV: "
          f"the real agents, and the null agents (the barrier's messaging and the world alone); {cores} cores:")
    print(f"{'UAVs':>4} {'agents':>6} {'world':>8} {'agent mean':>10} {'agents':>8} {'total':>8} "
          f"{'x tick wall / cores':>20} {'x RTF-10 budget':>16}")
    for n, real, null, _k, _g, _n1, _o in rows:
        for kind, run in (("real", real), ("null", null)):
            world, agents = cpu_split(run)
            total = world + sum(agents)
            wall = run["barrier"]["tick_wall_ms_p50"]
            budget = rtf10_budget_ms(run, cores)
            mean = sum(agents) / len(agents) if agents else float("nan")
            print(f"{n:>4} {kind:>6} {world:>6.2f}ms {mean:>8.2f}ms {sum(agents):>6.2f}ms {total:>6.2f}ms "
                  f"{total / (wall * cores):>19.2f}x {total / budget:>15.2f}x")
    print("(total CPU per tick over the cores' time per tick: near 1 means the run is CPU-bound. RTF 10 "
          "leaves a tick a tenth of its period on each core: the total must stay under 1x that budget, "
          "and the null agents' total is what the barrier costs before any autopilot runs)")
    print("\nThe agents' own work beyond a null agent's (autopilot, MAVLink endpoint, pymavlink mission layer), "
          "timed in one process without the bus over the same scenario (agent_work); a floor for one "
          "process per UAV: the null agents' total plus it:")
    print(f"{'UAVs':>4} {'per agent':>10} {'floor':>8} {'x RTF-10 budget':>16}")
    for n, _real, null, _k, _g, _n1, _o in rows:
        world, agents = cpu_split(null)
        barrier = world + sum(agents)
        w = work[n]["ms_per_agent_tick"]
        budget = rtf10_budget_ms(null, cores)
        print(f"{n:>4} {w:>8.3f}ms {barrier + n * w:>6.2f}ms {(barrier + n * w) / budget:>15.2f}x")
    print(f"\n{'UAVs':>4} {'per process':>11} {'RTF':>7} {'tick p50':>9} {'tick p99':>9} {'CPU world':>9} "
          f"{'agents':>8}  same digest as one per process")
    for n, real, _null, k, g, _n1, _o in rows:
        b = g["barrier"]
        world, agents = cpu_split(g)
        print(f"{n:>4} {k:>11} {g['rtf']:>7.2f} {b['tick_wall_ms_p50']:>8.2f}ms {b['tick_wall_ms_p99']:>8.2f}ms "
              f"{world:>7.2f}ms {sum(agents):>6.2f}ms  {g['state_digest'] == real['state_digest']}")
    if periods:
        print_periods(rows, a.repeat)


PAGE_KB = os.sysconf("SC_PAGE_SIZE") // 1024
CLK_TCK = os.sysconf("SC_CLK_TCK")
KINDS = ("world", "agents", "netem", "gcs", "trackers", "router", "launcher")


def _kind(cmdline: list[str]) -> str | None:
    """Which of KINDS a process of ``mtst run`` is, from its command line."""
    if "services.cli" not in cmdline:
        return None
    sub = cmdline[cmdline.index("services.cli") + 1] if cmdline.index("services.cli") + 1 < len(cmdline) else ""
    return {"world": "world", "agent": "agents", "netem": "netem", "gcs": "gcs", "tracker": "trackers",
            "router": "router", "run": "launcher"}.get(sub)


def _tree(root: int) -> dict[int, list[str]]:
    """``root`` and its descendants: pid -> command line (from /proc)."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parent[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    keep, todo = {root}, [root]
    while todo:
        q = todo.pop()
        for pid, pp in parent.items():
            if pp == q and pid not in keep:
                keep.add(pid)
                todo.append(pid)
    out = {}
    for pid in keep:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                out[pid] = [x.decode(errors="replace") for x in f.read().split(b"\0") if x]
        except OSError:
            pass
    return out


def _sample(pid: int) -> tuple[float, float] | None:
    """(CPU seconds so far, RSS [MiB]) of a process, or None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/statm") as f:
            rss_pages = int(f.read().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK, rss_pages * PAGE_KB / 1024.0


def sampled_run(sc: Path, out: Path, every_s: float = 0.5, tries: int = 3, router: tuple[int, str] | None = None
                ) -> dict:
    """``mtst run`` with the default layout, its process tree sampled every ``every_s``: metrics.json
    plus ``_procs`` (per process: kind, CPU seconds at its last sample, peak RSS [MiB]) and
    ``_rss_total_peak_mib`` (the largest sum over the processes at one sample). A run that writes no
    metrics.json (on a loaded machine the router may miss the launcher's start-up wait) is tried
    again, ``tries`` times in all. ``router``: (pid, endpoint) of a router already running (the
    run connects to it, and its CPU over the run and peak RSS count as the router's)."""
    for attempt in range(tries):
        try:
            return _sampled_run(sc, out, every_s, router)
        except SystemExit as exc:
            if attempt + 1 == tries:
                raise
            print(f"{exc}; trying again", flush=True)
    raise AssertionError("unreachable")


def _sampled_run(sc: Path, out: Path, every_s: float, router: tuple[int, str] | None) -> dict:
    connect = ["--connect", router[1]] if router else []
    r0 = _sample(router[0]) if router else None
    p = subprocess.Popen([sys.executable, "-m", "services.cli", "run", str(sc), "--out", str(out), "--quiet",
                          *connect], cwd=ROOT, env={**os.environ, "MUJOCO_GL": "egl"})
    procs: dict[int, dict] = {}
    peak_total = 0.0
    while p.poll() is None:
        total = 0.0
        tree = _tree(p.pid)
        if router:
            tree[router[0]] = ["services.cli", "router"]
        for pid, cmd in tree.items():
            kind = _kind(cmd)
            smp = _sample(pid) if kind else None
            if smp is None:
                continue
            rec = procs.setdefault(pid, {"kind": kind, "cpu_s": 0.0, "rss_peak_mib": 0.0})
            rec["cpu_s"] = smp[0]
            rec["rss_peak_mib"] = max(rec["rss_peak_mib"], smp[1])
            total += smp[1]
        peak_total = max(peak_total, total)
        time.sleep(every_s)
    if not (out / "metrics.json").is_file():
        raise SystemExit(f"mtst run {sc.name} wrote no metrics.json (exit code {p.returncode})")
    met = json.loads((out / "metrics.json").read_text())
    met["_cpu_ms"] = cpu_per_tick_ms(out)
    if router and router[0] in procs and r0:
        procs[router[0]]["cpu_s"] -= r0[0]  # the shared router's CPU during this run only
    met["_procs"] = list(procs.values())
    met["_rss_total_peak_mib"] = peak_total
    return met


def scale_row(n: int, run: dict) -> dict:
    """One size's figures: RTF, tick p50/p99, and per kind of process: count, CPU per tick [ms]
    (the figure a world or agent process logs at its end where there is one, else the sampled CPU
    over the ticks), peak RSS [MiB] summed over its processes and the largest single one."""
    b = run["barrier"]
    ticks = max(1, b["ticks"])
    logged_agents = [v for k, v in run["_cpu_ms"].items() if k.startswith("uav")]
    kinds = {}
    for kind in KINDS:
        ps = [q for q in run["_procs"] if q["kind"] == kind]
        if not ps:
            continue
        cpu = sum(q["cpu_s"] for q in ps) * 1e3 / ticks
        if kind == "world" and "world" in run["_cpu_ms"]:
            cpu = run["_cpu_ms"]["world"]
        elif kind == "agents" and len(logged_agents) == len(ps):
            cpu = sum(logged_agents)
        kinds[kind] = {"processes": len(ps), "cpu_ms_per_tick": round(cpu, 3),
                       "rss_mib": round(sum(q["rss_peak_mib"] for q in ps), 1),
                       "rss_max_process_mib": round(max(q["rss_peak_mib"] for q in ps), 1)}
    return {"uavs": n, "rtf": round(run["rtf"], 4), "tick_ms_p50": round(b["tick_wall_ms_p50"], 3),
            "tick_ms_p99": round(b["tick_wall_ms_p99"], 3), "ticks": b["ticks"], "end": run["end_reason"],
            "rss_total_peak_mib": round(run["_rss_total_peak_mib"], 1), "kinds": kinds,
            "state_digest": run.get("state_digest")}


def scale_section(sizes: list[int], duration: float, network: str, json_path: Path | None,
                  scenario_path: Path | None = None) -> None:
    """``--scale``: hover.yaml at each fleet size with the default layout (see :func:`scale_row`); with
    ``scenario_path`` that scenario alone instead (its own fleet, ``duration`` simulated seconds)."""
    rows = []
    # One router for all sizes, started here and waited for as long as it takes (a loaded machine
    # can keep a niced router from listening within the launcher's start-up wait).
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen", ep], cwd=ROOT)
    try:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        with tempfile.TemporaryDirectory() as td:
            tmp = Path(td)
            for n in sizes:
                if scenario_path is not None:
                    data = yaml.safe_load(scenario_path.read_text())
                    data["timing"]["duration_s"] = duration
                    n = data["uavs"]["count"]
                    sc = tmp / scenario_path.name
                    sc.write_text(yaml.safe_dump(data))
                else:
                    sc = scenario(tmp, n, duration, 20000 + 100 * n)
                if network != "passthrough" and scenario_path is None:
                    data = yaml.safe_load(sc.read_text())
                    data["network"] = {"backend": network}
                    sc.write_text(yaml.safe_dump(data))
                rows.append(scale_row(n, sampled_run(sc, tmp / f"scale{n}", router=(router.pid, ep))))
                if scenario_path is not None:
                    rows[-1]["scenario"] = scenario_path.name
                r = rows[-1]
                print(f"{n} UAVs: RTF {r['rtf']:.3f}, tick p50 {r['tick_ms_p50']:.2f} ms, "
                      f"RSS {r['rss_total_peak_mib']:.0f} MiB, {r['end']}", flush=True)
    finally:
        router.terminate()
        router.wait()
    cores = os.cpu_count() or 1
    what = scenario_path.name if scenario_path is not None else f"hover.yaml, network {network}"
    print(f"\nFleet size with the default layout ({cores} cores, {duration:g} s of {what}); "
          "CPU per tick [ms] and peak RSS [MiB] of each kind of process (processes in brackets):")
    head = f"{'UAVs':>4} {'RTF':>6} {'p50 ms':>7} {'p99 ms':>8} {'RSS all':>8} | " + " | ".join(
        f"{k:>17}" for k in KINDS if any(k in r["kinds"] for r in rows))
    print(head)
    shown = [k for k in KINDS if any(k in r["kinds"] for r in rows)]
    for r in rows:
        cells = []
        for k in shown:
            c = r["kinds"].get(k)
            cells.append(f"{c['cpu_ms_per_tick']:>6.2f} {c['rss_mib']:>6.0f} ({c['processes']:>2})" if c else f"{'':>17}")
        print(f"{r['uavs']:>4} {r['rtf']:>6.3f} {r['tick_ms_p50']:>7.2f} {r['tick_ms_p99']:>8.2f} "
              f"{r['rss_total_peak_mib']:>8.0f} | " + " | ".join(cells))
    print("\nWhat one more UAV adds between consecutive sizes (CPU per tick [ms], RSS [MiB]):")
    growth = []
    for r0, r1 in zip(rows, rows[1:]):
        dn = r1["uavs"] - r0["uavs"]
        g = {"from": r0["uavs"], "to": r1["uavs"],
             "rss_total_mib": round((r1["rss_total_peak_mib"] - r0["rss_total_peak_mib"]) / dn, 2)}
        for k in shown:
            c0, c1 = r0["kinds"].get(k), r1["kinds"].get(k)
            if c0 and c1:
                g[k] = {"cpu_ms_per_tick": round((c1["cpu_ms_per_tick"] - c0["cpu_ms_per_tick"]) / dn, 4),
                        "rss_mib": round((c1["rss_mib"] - c0["rss_mib"]) / dn, 2)}
        growth.append(g)
        print(f"{r0['uavs']:>4} -> {r1['uavs']:<4} RSS {g['rss_total_mib']:>6.2f} | " + " | ".join(
            f"{k} {g[k]['cpu_ms_per_tick']:.3f} ms {g[k]['rss_mib']:.1f} MiB" for k in shown if k in g))
    if json_path:
        json_path.write_text(json.dumps({"network": network, "duration_s": duration, "cores": cores,
                                         "rows": rows, "growth": growth}, indent=2) + "\n")


def first_divergence(a: Path, b: Path) -> str:
    """Where two runs' trajectories (trajectory.npz) first differ: the simulated time, the UAVs that
    differ there and by how much (position [m]), or 'none' when every sample is equal."""
    ta, tb = np.load(a / "trajectory.npz"), np.load(b / "trajectory.npz")
    n = min(len(ta["t_ns"]), len(tb["t_ns"]))
    pa, pb = ta["uav_pos"][:n], tb["uav_pos"][:n]
    diff = np.any(pa != pb, axis=2)
    rows = np.flatnonzero(diff.any(axis=1))
    if not len(rows):
        return "none" if len(ta["t_ns"]) == len(tb["t_ns"]) else f"none in the first {n} samples"
    i = int(rows[0])
    uavs = [int(u) + 1 for u in np.flatnonzero(diff[i])]
    gap = float(np.max(np.linalg.norm(pa[i] - pb[i], axis=1)))
    end = float(np.max(np.linalg.norm(pa[-1] - pb[-1], axis=1)))
    return (f"at {ta['t_ns'][i] / 1e9:.2f} s, UAV {','.join(map(str, uavs))} ({gap:.2e} m); "
            f"{end:.3f} m apart at the end")


def ardupilot_section(sizes: list[int], duration: float, n_ap: int, keep: Path | None = None,
                      port_base: int = 20000) -> None:
    """``--ardupilot N``: for each fleet size, hover.yaml all builtin and with its first N UAVs on
    ArduCopter SITL (one agent process per UAV), the latter twice: RTF, tick p50, the CPU per tick of
    an ArduPilot UAV's agent process (SITL's own process not counted) against a builtin one's, and
    whether the two ArduPilot runs give the same state digest (if not, where their trajectories part).
    ``keep``: the run folders go there (else a temporary folder); ``port_base``: the fleet of n UAVs has
    its MAVLink ports from ``port_base + 100 n`` (uavs.mavlink_base_port)."""
    os.environ.setdefault("ARDUPILOT_INSTANCE_BASE", "100")
    rows = []
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td) if keep is None else keep
        tmp.mkdir(parents=True, exist_ok=True)
        for n in sizes:
            k = min(n_ap, n)
            sc = scenario(tmp, n, duration, port_base + 100 * n)
            data = yaml.safe_load(sc.read_text())
            data["uavs"]["autopilot"] = ["ardupilot"] * k
            data["name"] = f"bench{n}ap{k}"
            sc_ap = tmp / f"bench{n}_ap{k}.yaml"
            sc_ap.write_text(yaml.safe_dump(data))
            builtin = real_run(sc, tmp / f"builtin{n}")
            ap1 = real_run(sc_ap, tmp / f"ap{n}")
            ap2 = real_run(sc_ap, tmp / f"ap{n}_again")
            ap1["_sitl_us_per_tick"] = [float(v) for log in sorted((tmp / f"ap{n}" / "logs").glob("uav*.log"))
                                        for v in SITL_CPU_LINE.findall(log.read_text(errors="replace"))]
            ap1["_divergence"] = first_divergence(tmp / f"ap{n}", tmp / f"ap{n}_again")
            rows.append((n, k, builtin, ap1, ap2))
    print(f"\n{'UAVs':>4} {'on AP':>5} {'RTF':>7} {'tick p50':>9} {'CPU AP agent':>12} {'CPU builtin agent':>17} "
          f"{'RTF again':>9}  same digest  end")
    for n, k, builtin, ap1, ap2 in rows:
        for run, kk in ((builtin, 0), (ap1, k)):
            c = run.get("_cpu_ms", {})
            ap_cpu = [v for name, v in c.items() if name.startswith("uav") and int(name[3:].split("-")[0]) <= kk]
            b_cpu = [v for name, v in c.items() if name.startswith("uav") and int(name[3:].split("-")[0]) > kk]
            again = f"{ap2['rtf']:>9.2f}" if kk else f"{'':>9}"
            same = str(ap2["state_digest"] == ap1["state_digest"]) if kk else ""
            print(f"{n:>4} {kk:>5} {run['rtf']:>7.2f} {run['barrier']['tick_wall_ms_p50']:>8.2f}ms "
                  f"{(sum(ap_cpu) / len(ap_cpu) if ap_cpu else float('nan')):>10.2f}ms "
                  f"{(sum(b_cpu) / len(b_cpu) if b_cpu else float('nan')):>15.2f}ms {again}  {same:>11}  "
                  f"{run['end_reason']}")
    for n, k, _b, ap1, _a2 in rows:
        if ap1.get("_sitl_us_per_tick"):
            print(f"{n} UAVs: SITL's own CPU per tick (its process, beside the agent's): "
                  + ", ".join(f"{v / 1e3:.2f}ms" for v in ap1["_sitl_us_per_tick"]))
    for n, k, builtin, ap1, ap2 in rows:
        print(f"{n} UAVs: state digests builtin {builtin['state_digest'][:16]}, ArduPilot {ap1['state_digest'][:16]} "
              f"and {ap2['state_digest'][:16]}; the two ArduPilot runs' trajectories part: {ap1['_divergence']}")
    print("(CPU per tick of each agent process from its log; an ArduPilot UAV's SITL process runs beside it)")


def print_periods(rows, repeat: int = 1) -> None:
    """The real agents, one process per UAV, at each sync period: speed against the rate loop's margins
    (with ``repeat`` > 1 the median of the runs at a period, and the range of their RTF)."""
    from services.uav_agent.control import rate_loop_margins, rate_loop_worst_margins

    print("\nSync period: one agent process per UAV at each period (hover.yaml otherwise), and the "
          "attitude/rate loop's margins at that period (services/uav_agent/control.py, rate_loop_margins; "
          "motor lag 25 ms, and in brackets the worst of 35 ms and rotor effectiveness +-30 %)"
          + (f"; median of {repeat} interleaved runs, RTF range in brackets" if repeat > 1 else "") + ":")
    print(f"{'UAVs':>4} {'period':>7} {'RTF':>7} {'tick p50':>9} {'tick p99':>9} {'hover RMS':>9} "
          f"{'phase margin':>12} {'gain margin':>11} {'damping':>13}")
    for n, _real, _null, _k, _g, _n1, other in rows:
        for period, runs in sorted(other.items()):
            t = period / 1000.0
            nominal = rate_loop_margins(t)
            worst = rate_loop_worst_margins(t)
            rtf = [r["rtf"] for r in runs]

            def med(key: str) -> float:
                return float(np.median([r["barrier"][key] for r in runs]))

            rms = float(np.median([r.get("flight", {}).get("hover_rms_m", float("nan")) for r in runs]))
            spread = f" ({min(rtf):.2f}-{max(rtf):.2f})" if len(runs) > 1 else ""
            print(f"{n:>4} {period:>5}ms {float(np.median(rtf)):>7.2f} {med('tick_wall_ms_p50'):>8.2f}ms "
                  f"{med('tick_wall_ms_p99'):>8.2f}ms {rms:>8.3f}m "
                  f"{nominal['phase_margin_deg']:>5.0f} ({worst['phase_margin_deg']:>3.0f}) deg "
                  f"{nominal['gain_margin_db']:>4.1f} ({worst['gain_margin_db']:>4.1f})dB "
                  f"{nominal['min_damping']:>5.2f} ({worst['min_damping']:.2f}){spread}")


if __name__ == "__main__":
    main()

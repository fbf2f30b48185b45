"""``mtst run``: start the router, the world and the agents of a scenario, and stop them all.

Everything that can be checked before a process starts is checked first (the
scenario, the output folder, every port the run will bind), so a broken setup
fails with a message naming the cause and nothing to clean up. Children run
in their own sessions and die with the launcher (PR_SET_PDEATHSIG); on the
world's end, on Ctrl-C or on SIGTERM every child is stopped and waited for.
"""

from __future__ import annotations

import ctypes
import importlib.util
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from shared import codec, messages as m
from shared.bus import ENV_RUN_ID, bus_settings, open_session
from shared.checkpoint import recover as recover_partial
from shared.keys import Keys
from shared.scenario import MISSION_LINK_PORT_OFFSET, MissionKind, NetworkBackend, Scenario, ScenarioError, load_scenario
from services.launcher.progress import FleetView, ProgressDisplay

log = logging.getLogger("mtst.launcher.launcher")

ROUTER_READY_TIMEOUT_S = 20.0  # a router on another host (--connect): how long to retry
# The run's own router: waited for while its process lives (a loaded machine took over 20 s to
# import and start it), up to this bound for one that hangs.
LOCAL_ROUTER_READY_TIMEOUT_S = 300.0
# After a stop request the world ends the run within a tick or two; it then writes its results
# (flight, search and tracking evaluations, plots, trajectory), which can take minutes after a
# long run on a loaded machine (docs/results.md has the times measured). The short grace runs
# until its run/end arrives, the long one from then on: a world busy writing is not killed (its
# results would be lost).
WORLD_STOP_GRACE_S = 30.0
WORLD_RESULTS_GRACE_S = 900.0
CHILD_STOP_GRACE_S = 10.0
_PR_SET_PDEATHSIG = 1


EXIT_INTERRUPTED = 130  # as a shell reports a command ended by Ctrl-C


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask, which taskset and containers narrow)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_layout(n_uavs: int, n_tracked: int, cores: int) -> tuple[int, int]:
    """(agents per process, trackers per process) for ``cores`` cores: one agent process and one
    tracker process per core, so each kind keeps every core busy and the world takes one barrier
    delivery per process instead of one per UAV. The run is the same whatever the layout."""
    cores = max(1, cores)
    return max(1, -(-n_uavs // cores)), max(1, -(-n_tracked // cores)) if n_tracked else 1


def default_out_dir(sc: Scenario, root: Path = Path("runs")) -> Path:
    """A new folder ``root/<scenario>-<YYYYmmdd-HHMMSS>`` (``-2``, ``-3`` ... if taken): one per run."""
    stem = f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    out, n = root / stem, 1
    while out.exists():
        n += 1
        out = root / f"{stem}-{n}"
    return out


def _child_setup() -> None:  # runs in the child between fork and exec
    os.setsid()
    # A new session is a new scheduler autogroup on Linux, whose weight ignores the process's
    # nice value: carry `nice mtst run`'s niceness over to the child's group, so a run started
    # with nice yields to other work as its user asked.
    niceness = os.nice(0)
    if niceness > 0:
        try:
            with open("/proc/self/autogroup", "w") as f:
                f.write(str(niceness))
        except OSError:
            pass  # no autogroups here (or not Linux): the process's own nice value rules
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass  # not Linux: children still stop through the world's run/end


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _check_udp(port: int, what: str) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError as exc:
            raise ScenarioError(f"port {port} ({what}) is in use: {exc.strerror}") from None


def _check_tcp(port: int, what: str) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("0.0.0.0", port))
        except OSError as exc:
            raise ScenarioError(f"port {port} ({what}) is in use: {exc.strerror}") from None


def preflight(sc: Scenario, uav_ids: list[int], router_port: int | None) -> None:
    """Every port the run binds, before any process starts."""
    for i in uav_ids:
        _check_udp(sc.mavlink_port(i), f"UAV {i} MAVLink, uavs.mavlink_base_port + {i}")
        _check_udp(sc.mission_link_port(i), f"UAV {i} mission link, uavs.mavlink_base_port + {MISSION_LINK_PORT_OFFSET} + {i}")
    if router_port:
        _check_tcp(router_port, "Zenoh router, --router-port")


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path


class Launcher:
    def __init__(self, sc: Scenario, scenario_path: str, out: Path, run_id: str, services: set[str],
                 uav_ids: list[int], connect: list[str], router_port: int, rerun: str, quiet: bool,
                 seed_override: int | None, agents_per_process: int = 1, trackers_per_process: int = 0,
                 deadline_s: float | None = None):
        self.sc = sc
        self.scenario_path = scenario_path
        self.out = out
        self.run_id = run_id
        self.services = services
        self.uav_ids = uav_ids
        self.connect = list(connect)
        self.router_port = router_port
        self.rerun = rerun
        self.quiet = quiet
        self.seed_override = seed_override
        self.agents_per_process = agents_per_process
        self.trackers_per_process = trackers_per_process
        self.deadline_s = deadline_s
        self.interrupted = False
        self.view = FleetView(name=sc.name, bound_s=sc.timing.duration_s, n_uavs=len(uav_ids))
        self.display = ProgressDisplay()
        self.mavlink_out: list[tuple[str, int]] = []
        self.mavlink_signing_key_file: str | None = None
        self.children: list[Child] = []
        self.stop = threading.Event()
        self.progress: m.Progress | None = None
        self.counts: dict[str, dict[str, int]] = {}  # host -> its rejected input (run/counts)
        self.end: m.RunEnd | None = None

    def _spawn(self, name: str, args: list[str]) -> Child:
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        path = logs / f"{name}.log"
        fh = open(path, "wb")
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        proc = subprocess.Popen([sys.executable, "-m", "services.cli", *args], stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, preexec_fn=_child_setup, env=env,
                                cwd=str(Path(__file__).resolve().parents[2]))
        fh.close()
        child = Child(name, proc, path)
        self.children.append(child)
        return child

    def _bus_args(self) -> list[str]:
        out = ["--run-id", self.run_id]
        for ep in self.connect:
            out += ["--connect", ep]
        return out

    def _mavlink_args(self) -> list[str]:
        out: list[str] = []
        for host, port in self.mavlink_out:
            out += ["--mavlink-out", f"udp:{host}:{port}"]
        if self.mavlink_signing_key_file:
            out += ["--mavlink-signing-key-file", str(self.mavlink_signing_key_file)]
        return out

    def _seed_args(self) -> list[str]:
        return ["--seed", str(self.seed_override)] if self.seed_override is not None else []

    def _wait_router(self, port: int, child: Child) -> None:
        t0 = time.monotonic()
        deadline, next_note = t0 + LOCAL_ROUTER_READY_TIMEOUT_S, t0 + ROUTER_READY_TIMEOUT_S
        while time.monotonic() < deadline:
            if child.proc.poll() is not None:
                raise RuntimeError(f"router exited with code {child.proc.returncode}; see {child.log_path}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    return
            if time.monotonic() > next_note:  # slow is not dead: say so and go on waiting
                log.info("router (pid %d) not listening on port %d after %.0f s; waiting while it runs",
                         child.proc.pid, port, time.monotonic() - t0)
                next_note += ROUTER_READY_TIMEOUT_S
            time.sleep(0.05)
        raise RuntimeError(f"router (pid {child.proc.pid}) runs but did not listen on port {port} within "
                           f"{LOCAL_ROUTER_READY_TIMEOUT_S:g} s; see {child.log_path}")

    def start(self) -> None:
        if "router" in self.services:
            port = self.router_port or _free_tcp_port()
            r = self._spawn("router", ["router", "--listen", f"tcp/0.0.0.0:{port}"])
            self._wait_router(port, r)
            self.connect = [f"tcp/127.0.0.1:{port}"] + self.connect
        if not self.connect:
            raise ScenarioError("no router: start one (default) or give --connect ENDPOINT")
        if "world" in self.services:
            deadline = ["--deadline", repr(self.deadline_s)] if self.deadline_s is not None else []
            self._spawn("world", ["world", self.scenario_path, "--out", str(self.out), "--rerun", self.rerun,
                                  *deadline, *self._seed_args(), *self._bus_args()])
        if "netem" in self.services and self.sc.network.emulated:
            # The world spawns the viewer; netem streams its links into the same recording.
            rr = "none" if self.rerun == "none" else "connect" + self.rerun.partition("=")[1] + \
                self.rerun.partition("=")[2]
            self._spawn("netem", ["netem", self.scenario_path, "--out", str(self.out), "--rerun", rr,
                                  *self._seed_args(), *self._bus_args()])
        if "gcs" in self.services and self.sc.mission.kind == MissionKind.SEARCH:
            rr = "none" if self.rerun == "none" else "connect" + self.rerun.partition("=")[1] + \
                self.rerun.partition("=")[2]
            self._spawn("gcs", ["gcs", self.scenario_path, "--out", str(self.out), "--rerun", rr, *self._seed_args(),
                                *self._bus_args()])
        tracked = [u for u in self.sc.tracking.tracked(self.sc.uavs.count) if u in self.uav_ids]
        if "trackers" in self.services and tracked:
            # Rendering is the heavy part: one tracker process per core by default (launch()).
            k = self.trackers_per_process or default_layout(0, len(tracked), usable_cores())[1]
            rr = "none" if self.rerun == "none" else "connect" + self.rerun.partition("=")[1] + \
                self.rerun.partition("=")[2]
            for group in (tracked[j:j + k] for j in range(0, len(tracked), k)):
                ids = ",".join(str(i) for i in group)
                name = f"tracker{group[0]}" if len(group) == 1 else f"tracker{group[0]}-{group[-1]}"
                self._spawn(name, ["tracker", self.scenario_path, "--uav-id", ids, "--out", str(self.out),
                                   "--rerun", rr, *self._seed_args(), *self._bus_args()])
        if "agents" in self.services:
            k = self.agents_per_process
            for group in (self.uav_ids[j:j + k] for j in range(0, len(self.uav_ids), k)):
                ids = ",".join(str(i) for i in group)
                name = f"uav{group[0]}" if len(group) == 1 else f"uav{group[0]}-{group[-1]}"
                self._spawn(name, ["agent", self.scenario_path, "--uav-id", ids, "--out", str(self.out),
                                   *self._seed_args(), *self._mavlink_args(), *self._bus_args()])
                if not self.quiet:
                    for i in group:
                        print(f"UAV {i}: MAVLink udp:127.0.0.1:{self.sc.mavlink_port(i)}", flush=True)

    def _watch(self, session) -> None:
        keys = Keys(self.run_id)

        def on_progress(sample):
            try:
                self.progress = codec.decode(m.Progress, sample.payload.to_bytes())
            except codec.DecodeError as exc:
                log.error("bad progress message: %s", exc)

        def on_end(sample):
            try:
                self.end = codec.decode(m.RunEnd, sample.payload.to_bytes())
            except codec.DecodeError as exc:
                log.error("bad run/end message: %s", exc)

        def on_status(sample):
            try:
                st = codec.decode(m.AgentStatus, sample.payload.to_bytes())
            except codec.DecodeError:
                return  # the world counts malformed statuses; the display only shows good ones
            self.view.uavs[st.uav_id] = (st.mode, st.mission_phase)

        def on_counts(sample):
            try:
                c = codec.decode(m.Counts, sample.payload.to_bytes())
            except codec.DecodeError as exc:
                log.error("bad run/counts message: %s", exc)
                return
            self.counts[c.host] = dict(c.counts)

        self._subs = [session.declare_subscriber(keys.run_progress(), on_progress),
                      session.declare_subscriber(keys.run_end(), on_end),
                      session.declare_subscriber(keys.uav_status(), on_status),
                      session.declare_subscriber(keys.run_counts(), on_counts)]

    def _show(self) -> None:
        p, v = self.progress, self.view
        if p is not None:
            v.sim_s, v.rtf, v.phase = p.sim_time_ns / 1e9, p.rtf, p.phase
            v.participants, v.waiting_on, v.waiting_s, v.lost = len(p.participants), p.waiting_on, p.waiting_s, p.lost
        self.display.show(v)

    def _open_with_retry(self, bus):
        """A router on another host may come up after us: retry for ROUTER_READY_TIMEOUT_S."""
        deadline = time.monotonic() + ROUTER_READY_TIMEOUT_S
        while True:
            try:
                return open_session(bus)
            except Exception as exc:  # zenoh raises ZError for an unreachable router
                if time.monotonic() > deadline or self.stop.is_set():
                    raise RuntimeError(f"cannot reach the Zenoh router at {', '.join(bus.connect)}: {exc}") from None
                time.sleep(0.5)

    def supervise(self) -> int:
        # The launcher's own session takes the same security settings (TLS, user) as the services.
        bus = bus_settings(mode="client", connect=self.connect)
        world = next((c for c in self.children if c.name == "world"), None)
        with self._open_with_retry(bus) as session:
            self._watch(session)
            stop_sent_at: float | None = None
            stop_msg: m.StopRequest | None = None
            end_seen_at: float | None = None  # when the world's run/end arrived after a stop request
            last_stop = 0.0
            while True:
                if self.stop.is_set() and stop_sent_at is None:
                    self.interrupted = True
                    stop_sent_at = last_stop = time.monotonic()
                    stop_msg = m.StopRequest(reason=m.EndReason.INTERRUPTED,
                                             detail="launcher interrupted (Ctrl-C or SIGTERM)")
                    session.put(Keys(self.run_id).run_stop(), codec.encode(stop_msg))
                    if world is None:
                        break
                    if not self.quiet:
                        self.display.message("stopping: asked the world to end the run and write its results")
                if world is not None and world.proc.poll() is not None:
                    break
                self._check_router()
                starting = self.progress is None or self.progress.phase == "starting"
                dead = [c for c in self.children if c.name not in ("world", "router") and c.proc.poll() is not None
                        and c.proc.returncode != 0]
                if starting and dead and stop_sent_at is None:
                    # A participant that died before the first tick would only be noticed at the
                    # world's startup timeout: end the run now, naming it.
                    c = dead[0]
                    detail = (f"{c.name} exited with code {c.proc.returncode} during startup; see {c.log_path}")
                    log.error("%s", detail)
                    stop_msg = m.StopRequest(reason=m.EndReason.ERROR, detail=detail)
                    session.put(Keys(self.run_id).run_stop(), codec.encode(stop_msg))
                    stop_sent_at = last_stop = time.monotonic()
                if stop_msg is not None and time.monotonic() - last_stop > 1.0:
                    # A put reaches only subscribers that exist: a world still starting up
                    # (importing, opening its session) would miss a single request.
                    session.put(Keys(self.run_id).run_stop(), codec.encode(stop_msg))
                    last_stop = time.monotonic()
                if world is None and self.end is not None:
                    break
                if world is None and all(c.proc.poll() is not None for c in self.children if c.name != "router"):
                    break
                if stop_sent_at is not None and world is not None:
                    if self.end is None and time.monotonic() - stop_sent_at > WORLD_STOP_GRACE_S:
                        log.error("world did not end the run within %g s of the stop request", WORLD_STOP_GRACE_S)
                        break
                    if self.end is not None:
                        if end_seen_at is None:
                            end_seen_at = time.monotonic()
                            if not self.quiet:
                                self.display.message("the world ended the run; waiting while it writes its results")
                        elif time.monotonic() - end_seen_at > WORLD_RESULTS_GRACE_S:
                            log.error("world did not finish writing its results within %g s of the run's end",
                                      WORLD_RESULTS_GRACE_S)
                            break
                if not self.quiet:
                    self._show()
                time.sleep(0.1)
            if not self.quiet:
                self._show()
                self.display.close()
            self.shutdown()  # with the session open: the participants' last counts arrive meanwhile
        return self.finish(world)

    router_lost: str | None = None

    def _check_router(self) -> None:
        """Name the run's router once if it goes (the bus between the processes goes with it)."""
        if self.router_lost is not None or self.stop.is_set():
            return
        r = next((c for c in self.children if c.name == "router"), None)
        if r is None or r.proc.poll() is None:
            return
        self.router_lost = (f"the run's Zenoh router exited with code {r.proc.returncode} (see {r.log_path}); "
                            "processes that reached each other through it lose the bus")
        log.error("%s", self.router_lost)
        if not self.quiet:
            self.display.message(f"mtst: {self.router_lost}")

    def shutdown(self) -> None:
        """Agents end on the world's run/end; whatever is still running is terminated, then killed."""
        deadline = time.monotonic() + CHILD_STOP_GRACE_S
        order = [c for c in self.children if c.name != "router"] + [c for c in self.children if c.name == "router"]
        for c in order:
            if c.name == "router":
                if c.proc.poll() is None:
                    c.proc.terminate()
                continue
            while c.proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            if c.proc.poll() is None:
                c.proc.terminate()
        for c in order:
            try:
                c.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                log.error("%s did not stop on SIGTERM; killing it", c.name)
                c.proc.kill()
                c.proc.wait()

    def _merge_recordings(self) -> None:
        """One recording file per run: the processes' parts merged into ``run.rrd``."""
        t0 = time.monotonic()
        try:
            merged = _merge_recordings_of(self.out)
        except Exception:  # noqa: BLE001 - the parts stay; never at the cost of the results
            log.exception("merging the Rerun recordings failed")
            return
        if merged:
            log.info("merged %s into run.rrd in %.1f s", ", ".join(merged), time.monotonic() - t0)

    def finish(self, world: Child | None) -> int:
        metrics_path = self.out / "metrics.json"
        if world is None:
            return 0
        codes = {c.name: c.proc.returncode for c in self.children}
        if not metrics_path.exists():
            reason = self.end.reason.value if self.end else m.EndReason.ERROR.value
            detail = f"world exited with code {world.proc.returncode} without writing results; see {world.log_path}"
            try:
                recovered = recover_partial(self.out)  # what the world checkpointed as it ran
            except Exception as exc:  # noqa: BLE001 - the stub metrics below must still be written
                log.exception("recovering the world's checkpoints failed")
                recovered = [f"(recovery failed: {type(exc).__name__}: {exc})"]
            metrics_path.write_text(json.dumps({
                "scenario": self.sc.name, "seed": self.sc.seed, "uavs": self.sc.uavs.count,
                "end_reason": reason, "end_detail": detail, "exit_codes": codes,
                "recovered_from_checkpoints": recovered, **({"router_lost": self.router_lost} if self.router_lost else {}),
                "rejected": {host: self.counts[host] for host in sorted(self.counts)}}, indent=2))
            print(f"mtst: {detail}" + (f"; recovered {', '.join(recovered)} from its checkpoints" if recovered
                                       else ""), file=sys.stderr)
            return EXIT_INTERRUPTED if self.interrupted else 1
        met = json.loads(metrics_path.read_text())
        met["exit_codes"] = codes
        try:  # a service killed mid-run left its checkpoints (e.g. netem's network.json)
            recovered = recover_partial(self.out)
        except Exception as exc:  # noqa: BLE001 - never at the cost of the results
            log.exception("recovering checkpoints failed")
            recovered = [f"(recovery failed: {type(exc).__name__}: {exc})"]
        if recovered:
            met["recovered_from_checkpoints"] = recovered
        if self.router_lost:
            met["router_lost"] = self.router_lost
        met["rejected"] = {host: self.counts[host] for host in sorted(self.counts)}
        net = self.out / "network.json"
        if net.exists():
            met["network"] = json.loads(net.read_text())
        gcs = self.out / "gcs.json"
        if gcs.exists():
            met["gcs"] = json.loads(gcs.read_text())
        per_uav: dict = {}
        for f in sorted(self.out.glob("tracking*.json")):
            per_uav.update(json.loads(f.read_text()))
        if per_uav:
            met["detection"], met["tracking"] = split_tracking(per_uav)
        if self.sc.cooperation.enabled:
            try:
                from services.launcher.coop_eval import evaluate as coop_evaluate
                met["coop"] = coop_evaluate(self.sc, self.out, float(met.get("sim_time_s") or 0.0))
            except Exception as exc:  # the evaluation must not lose the run's results
                log.exception("cooperation evaluation failed")
                met["coop"] = {"error": f"{type(exc).__name__}: {exc}"}
        metrics_path.write_text(json.dumps(met, indent=2))
        self._merge_recordings()
        try:
            from services.launcher.report import write_report
            write_report(self.out)  # report.html: a view of the files above, written last
        except Exception:  # noqa: BLE001 - the report must never cost the results
            log.exception("report.html not written")
        if not self.quiet:
            print(f"run {met.get('end_reason')}: {met.get('end_detail', '')}\n"
                  f"  sim {met.get('sim_time_s', 0):.2f} s in {met.get('wall_time_s', 0):.2f} s "
                  f"(RTF {met.get('rtf', 0):.2f}); results in {self.out}", flush=True)
            report, rrd = self.out / "report.html", self.out / "run.rrd"
            if report.exists():
                print(f"  open {report} in a browser" + (f"; the recording: rerun {rrd}" if rrd.exists() else ""),
                      flush=True)
        if self.interrupted:
            print(f"mtst: interrupted; the results so far are in {self.out}", file=sys.stderr, flush=True)
            return EXIT_INTERRUPTED
        return 0 if met.get("end_reason") in ("completed", "time_limit") else 1


def _merge_recordings_of(out: Path) -> list[str]:
    """The parts of a run's Rerun recording that its processes wrote here (the world's
    ``run.rrd``, netem's ``network.rrd``, each tracker process's ``tracker_<ids>.rrd``, the GCS's
    ``gcs.rrd`` of re-plans; one recording id), merged into ``run.rrd``; the names of the merged
    parts (none: left as they are)."""
    from shared.viz import merge_recordings

    run = out / "run.rrd"
    parts = [run, out / "network.rrd", out / "gcs.rrd", *sorted(out.glob("tracker_*.rrd"))]
    names = [p.name for p in parts if p.exists() and p.stat().st_size > 0]
    return names if run.exists() and merge_recordings(run, parts) else []


def split_tracking(per_uav: dict) -> tuple[dict, dict]:
    """The trackers' per-UAV results as metrics.json ``detection`` and ``tracking`` sections."""
    det_keys = ("detector_recall", "false_positives_per_frame", "detection_match_rule", "n_frames", "n_frames_gt",
                "time_to_first_detection_s")
    detection, tracking = {}, {}
    for uid, r in sorted(per_uav.items(), key=lambda kv: int(kv[0])):
        detection[uid] = {k: r.get(k) for k in det_keys}
        curves = r.get("curves", {})
        tracking[uid] = {
            "world_rmse_m": r.get("world_rmse_m"), "continuity": r.get("continuity"),
            "time_to_first_confirmation_s": r.get("time_to_first_confirmation_s"),
            **{f"{name}_precision_at_20px": c.get("precision_at_20px") for name, c in curves.items()},
            **{f"{name}_success_auc": c.get("success_auc") for name, c in curves.items()},
        }
    return detection, tracking


def launch(args, checks=None) -> int:
    """`mtst run`. ``checks(sc)``: the checks with the services' own code that must pass before
    any process starts (services.cli.preflight: the search plans, the detector loads); it raises
    ScenarioError naming the cause."""
    sc = load_scenario(args.scenario)
    if args.seed is not None:
        sc = sc.model_copy(update={"seed": args.seed})
    if checks is not None:
        checks(sc)
    if sc.network.backend == NetworkBackend.NS3 and importlib.util.find_spec("ns") is None:
        raise ScenarioError("network.backend: ns3 needs ns-3's Python bindings: pip install 'cf-uavs-mtst[ns3]' "
                            "(or pip install 'ns3>=3.44,<3.45')")
    known = {"router", "world", "netem", "gcs", "trackers", "agents"}
    services = set(known) if not args.only else set(args.only.split(","))
    unknown = services - known
    if unknown:
        raise ScenarioError(f"--only: unknown services {', '.join(sorted(unknown))} (router, world, netem, gcs, "
                            "trackers, agents)")
    if services == {"router"}:
        raise ScenarioError("--only router: use `mtst router --listen tcp/0.0.0.0:7447` for a router alone")
    if args.connect and "router" in services and not args.only:
        services.discard("router")
    if args.agents_per_process < 0 or args.trackers_per_process < 0:
        raise ScenarioError("--agents-per-process and --trackers-per-process: must be at least 1 (0: automatic)")
    uav_ids = args.uav_ids or list(range(1, sc.uavs.count + 1))
    bad = [i for i in uav_ids if not 1 <= i <= sc.uavs.count]
    if bad:
        raise ScenarioError(f"--uav-ids {bad} outside 1..{sc.uavs.count} (uavs.count)")
    cores = usable_cores()
    tracked = [u for u in sc.tracking.tracked(sc.uavs.count) if u in uav_ids]
    auto_agents, auto_trackers = default_layout(len(uav_ids), len(tracked), cores)
    agents_per_process = args.agents_per_process or auto_agents
    trackers_per_process = args.trackers_per_process or auto_trackers
    out = Path(args.out) if args.out else default_out_dir(sc)
    try:
        earlier = (out / "metrics.json").exists()
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").unlink(missing_ok=True)
    except OSError as exc:
        raise ScenarioError(f"--out {out}: {exc.strerror}") from None
    if earlier and not args.quiet:
        print(f"mtst: {out} holds an earlier run; its results are replaced by this run's", flush=True)
    preflight(sc, uav_ids if "agents" in services else [], args.router_port if "router" in services else None)
    run_id = args.run_id or os.environ.get(ENV_RUN_ID) or f"{sc.name}-{sc.seed}-{uuid.uuid4().hex[:8]}"
    launcher = Launcher(sc, os.path.abspath(args.scenario), out.resolve(), run_id, services, uav_ids,
                        args.connect or [], args.router_port, args.rerun, args.quiet, args.seed,
                        agents_per_process, trackers_per_process, args.deadline)
    if not args.quiet:
        n_agents = -(-len(uav_ids) // agents_per_process) if "agents" in services else 0
        n_trackers = -(-len(tracked) // trackers_per_process) if "trackers" in services else 0
        print(f"mtst: {sc.name}, {len(uav_ids)} UAVs in {n_agents} agent process(es)"
              + (f", {len(tracked)} cameras in {n_trackers} tracker process(es)" if n_trackers else "")
              + f" ({cores} cores); results in {out}", flush=True)
    launcher.mavlink_out = list(args.mavlink_out)
    if args.mavlink_signing_key_file:
        from shared.signing import load_signing_key

        try:
            load_signing_key(args.mavlink_signing_key_file)  # a bad key file fails here, before any process
        except (OSError, ValueError) as exc:
            raise ScenarioError(f"--mavlink-signing-key-file: {exc}") from None
        launcher.mavlink_signing_key_file = os.path.abspath(args.mavlink_signing_key_file)

    def on_signal(signum, _frame):
        launcher.stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        launcher.start()
        return launcher.supervise()
    except BaseException:
        launcher.shutdown()
        raise

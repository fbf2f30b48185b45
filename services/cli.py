"""``mtst``: one command for every service and the launcher.

    mtst run [SCENARIO.yaml] --out DIR       start a whole run (router, world, agents)
    mtst router --listen tcp/0.0.0.0:7447    a Zenoh router (no zenohd needed)
    mtst world SCENARIO --run-id R ...       the world server
    mtst agent SCENARIO --uav-id 3 ...       one UAV agent
    mtst health --world --run-id R ...       exit 0 while a liveliness token is alive (container healthchecks)
    mtst schema                              JSON schema of the scenario file
    mtst check SCENARIO                      validate a scenario and exit
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from shared.bus import add_bus_arguments, add_security_arguments, run_id_from_args, settings_from_args
from shared.scenario import MissionKind, ScenarioError, load_scenario, scenario_json_schema

DEFAULT_SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "paper.yaml"


def _logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper()),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)


def _parse_host_port(text: str) -> tuple[str, int]:
    proto, _, rest = text.partition(":")
    if proto != "udp" or ":" not in rest:
        raise argparse.ArgumentTypeError(f"{text!r}: expected udp:HOST:PORT")
    host, _, port = rest.rpartition(":")
    return host, int(port)


def _deadline(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected seconds, e.g. 30") from None
    if not (v > 0 and v < 1e9):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a positive, finite number of seconds")
    return v


def _parse_ids(text: str) -> list[int]:
    ids: list[int] = []
    for part in text.split(","):
        a, sep, b = part.partition("-")
        try:
            ids.extend(range(int(a), int(b) + 1) if sep else [int(a)])
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected ids like 1,3,5-9") from None
    return ids


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mtst", description="cf-uavs-mtst co-simulation")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="start a whole run")
    r.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO))
    r.add_argument("--out", default=None,
                   help="results folder (default: a new folder runs/<scenario>-<date>-<time> for each run)")
    r.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    r.add_argument("--rerun", default="none", metavar="spawn|connect[=URL]|none",
                   help="live view: spawn a viewer, connect to one, or none (run.rrd is always written)")
    r.add_argument("--router-port", type=int, default=0, help="TCP port of the run's Zenoh router (0 = any free)")
    r.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="use an existing router instead of starting one")
    r.add_argument("--only", default=None,
                   help="start only these services (comma-separated): router, world, netem, gcs, trackers, agents")
    r.add_argument("--uav-ids", type=_parse_ids, default=None, help="agents to start, e.g. 5-9")
    r.add_argument("--deadline", type=_deadline, default=None, metavar="S",
                   help="lose a participant the barrier waits on after S s of wall time without a heartbeat "
                        "(a stopped or hung process; overrides barrier.deadline_s; a slow one is never lost)")
    r.add_argument("--agents-per-process", type=int, default=0, metavar="K",
                   help="fly K UAVs per agent process (default 0: the fastest layout for this machine's cores; "
                        "1 is one process per UAV); the run is the same whatever the layout")
    r.add_argument("--mavlink-out", action="append", type=_parse_host_port, default=[], metavar="udp:HOST:PORT",
                   help="every UAV also streams its telemetry here (e.g. QGroundControl on udp:127.0.0.1:14550)")
    r.add_argument("--mavlink-signing-key-file", default=None, metavar="PATH",
                   help="MAVLink 2 signing on every UAV's public port (see `mtst agent --help`)")
    r.add_argument("--trackers-per-process", type=int, default=0, metavar="K",
                   help="onboard trackers per tracker process (default 0: the fastest layout for this machine's "
                        "cores)")
    r.add_argument("--run-id", default=None)
    r.add_argument("--quiet", action="store_true", help="no progress display")

    ro = sub.add_parser("router", help="a Zenoh router")
    ro.add_argument("--listen", action="append", metavar="ENDPOINT", default=None)
    ro.add_argument("--connect", action="append", metavar="ENDPOINT", default=None)
    add_security_arguments(ro, router=True)

    w = sub.add_parser("world", help="the world server")
    w.add_argument("scenario")
    w.add_argument("--out", default=None)
    w.add_argument("--seed", type=int, default=None)
    w.add_argument("--rerun", default="none")
    w.add_argument("--deadline", type=_deadline, default=None, metavar="S",
                   help="override barrier.deadline_s (wall time without a heartbeat before a participant is lost)")
    w.add_argument("--barrier-trace", default=None, metavar="FILE.npz",
                   help="write each tick's barrier timestamps there (benchmarks/bench_lockstep.py reads them)")
    add_bus_arguments(w)

    a = sub.add_parser("agent", help="one UAV agent")
    a.add_argument("scenario")
    a.add_argument("--uav-id", type=_parse_ids, required=True, metavar="ID[S]",
                   help="the UAV this process flies; several (e.g. 1-5) share one process, for sweeps")
    a.add_argument("--seed", type=int, default=None)
    a.add_argument("--out", default=None, help="run folder: ArduCopter SITL's files go to OUT/ardupilot/uavN "
                                               "(uavs.autopilot: ardupilot; default a temporary folder)")
    a.add_argument("--mavlink-port", type=int, default=None, help="public MAVLink UDP port (default from scenario)")
    a.add_argument("--mavlink-out", action="append", type=_parse_host_port, default=[],
                   metavar="udp:HOST:PORT", help="also stream telemetry to this address (e.g. QGC on 14550)")
    a.add_argument("--mavlink-signing-key-file", default=None, metavar="PATH",
                   help="MAVLink 2 signing on the public port: sign every frame and accept only frames signed "
                        "with this key (a file of 64 hex characters or 32 raw bytes; MAVProxy's and QGC's "
                        "passphrase P is the key sha256(P))")
    add_bus_arguments(a)

    t = sub.add_parser("tracker", help="onboard camera, detection and tracking of one or more UAVs")
    t.add_argument("scenario")
    t.add_argument("--uav-id", type=_parse_ids, required=True, metavar="ID[S]", help="UAV(s) whose tracker runs here")
    t.add_argument("--out", default=None)
    t.add_argument("--seed", type=int, default=None)
    t.add_argument("--rerun", default="none", help="none | connect[=URL]: also stream the camera views live")
    add_bus_arguments(t)

    n = sub.add_parser("netem", help="the network emulator (the barrier's network phase)")
    n.add_argument("scenario")
    n.add_argument("--out", default=None)
    n.add_argument("--rerun", default="none", help="none | connect[=URL]: also stream the links live "
                                                   "(DIR/network.rrd is written with --out)")
    n.add_argument("--seed", type=int, default=None)
    add_bus_arguments(n)

    g = sub.add_parser("gcs", help="the ground control station (plans and flies a search mission)")
    g.add_argument("scenario")
    g.add_argument("--out", default=None)
    g.add_argument("--seed", type=int, default=None)
    g.add_argument("--rerun", default="none", help="none | connect[=URL]: also stream its re-plans live "
                                                   "(DIR/gcs.rrd is written with --out at the first one)")
    add_bus_arguments(g)

    sub.add_parser("health", help="liveliness probe (see python -m services.launcher.health --help)",
                   add_help=False)
    sub.add_parser("schema", help="print the scenario JSON schema")
    c = sub.add_parser("check", help="validate a scenario")
    c.add_argument("scenario")
    return p


def load(path: str, seed: int | None):
    sc = load_scenario(path)
    if seed is not None:
        sc = sc.model_copy(update={"seed": seed})
    return sc


def _rerun_args(text: str) -> tuple[str, str | None]:
    mode, _, url = text.partition("=")
    if mode not in ("spawn", "connect", "none"):
        raise ScenarioError(f"--rerun {text!r}: expected spawn, connect[=URL] or none")
    return mode, url or None


def preflight(sc) -> None:
    """What `mtst run` checks before any process starts, with the services' own code (the launcher
    imports no other service; it is handed this): an unplannable search fails here, naming the
    cause, and so does a missing or unreadable cascade, verifier or model, or a bad search_stages."""
    if sc.mission.kind == MissionKind.SEARCH:
        from services.gcs.search import plan_search

        plan_search(sc)
    if sc.tracking.enabled:
        from services.tracker.service import make_detector

        try:
            make_detector(sc)
        except (OSError, ValueError) as exc:
            raise ScenarioError(str(exc)) from exc


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["health"]:
        from services.launcher.health import main as health_main

        return health_main(argv[1:])
    args = build_parser().parse_args(argv)
    _logging(args.log_level)
    try:
        if args.cmd == "schema":
            print(json.dumps(scenario_json_schema(), indent=2))
            return 0
        if args.cmd == "check":
            sc = load_scenario(args.scenario)
            extra = ""
            if sc.mission.kind == MissionKind.SEARCH:
                from services.gcs.search import plan_search

                plan = plan_search(sc)
                extra = (f"; search planned with the {plan.planner} planner, longest planned sweep "
                         f"{max(t.plan.time_s for t in plan.tasks):.0f} s")
            print(f"{args.scenario}: ok ({sc.uavs.count} UAVs, seed {sc.seed}{extra})")
            return 0
        if args.cmd == "router":
            from services.launcher.router import serve_router

            return serve_router(args.listen or ["tcp/0.0.0.0:7447"], args.connect or [], settings_from_args(args))
        if args.cmd == "world":
            from services.world.server import serve

            sc = load(args.scenario, args.seed)
            if args.deadline is not None:
                sc = sc.model_copy(update={"barrier": sc.barrier.model_copy(update={"deadline_s": args.deadline})})
            mode, url = _rerun_args(args.rerun)
            plan = None
            if sc.mission.kind == MissionKind.SEARCH:
                from services.gcs.search import plan_search

                plan = plan_search(sc)  # the GCS's pure plan: the world scores each UAV on its sub-area
            return serve(sc, run_id_from_args(args), settings_from_args(args),
                         Path(args.out) if args.out else None, mode, url, args.scenario,
                         Path(args.barrier_trace) if args.barrier_trace else None, plan)
        if args.cmd == "netem":
            from services.netem.service import serve as serve_netem

            sc = load(args.scenario, args.seed)
            if not sc.network.emulated:
                print(f"mtst netem: {args.scenario} uses network.backend {sc.network.backend.value}; "
                      "nothing to emulate, exiting", flush=True)
                return 0
            mode, url = _rerun_args(args.rerun)
            if mode == "spawn":
                raise ScenarioError("mtst netem --rerun: spawn is the world's; use connect[=URL]")
            return serve_netem(sc, run_id_from_args(args), settings_from_args(args),
                               Path(args.out) if args.out else None, mode, url)
        if args.cmd == "tracker":
            from services.tracker.service import serve as serve_tracker

            sc = load(args.scenario, args.seed)
            mode, url = _rerun_args(args.rerun)
            if mode == "spawn":
                raise ScenarioError("mtst tracker --rerun: spawn is the world's; use connect[=URL]")
            unknown = [u for u in args.uav_id if not 1 <= u <= sc.uavs.count]
            if unknown:
                print(f"mtst tracker: --uav-id {unknown}: {args.scenario} has UAVs 1-{sc.uavs.count}", file=sys.stderr)
                return 2
            tracked = set(sc.tracking.tracked(sc.uavs.count))  # empty with tracking off
            ids = [u for u in args.uav_id if u in tracked]
            if not ids:
                print(f"mtst tracker: {args.scenario} tracks none of UAVs {args.uav_id} (tracking.enabled "
                      f"{sc.tracking.enabled}); nothing to track, exiting", flush=True)
                return 0
            try:
                return serve_tracker(sc, ids, run_id_from_args(args), settings_from_args(args),
                                     Path(args.out) if args.out else None, mode, url)
            except (ValueError, FileNotFoundError) as exc:
                print(f"mtst tracker: {exc}", file=sys.stderr)
                return 2
        if args.cmd == "gcs":
            from services.gcs.service import serve as serve_gcs

            sc = load(args.scenario, args.seed)
            if sc.mission.kind != MissionKind.SEARCH:
                print(f"mtst gcs: {args.scenario} has mission.kind {sc.mission.kind.value}, not search; "
                      "no GCS needed, exiting", flush=True)
                return 0
            mode, url = _rerun_args(args.rerun)
            if mode == "spawn":
                raise ScenarioError("mtst gcs --rerun: spawn is the world's; use connect[=URL]")
            return serve_gcs(sc, run_id_from_args(args), settings_from_args(args),
                             Path(args.out) if args.out else None, mode, url)
        if args.cmd == "agent":
            from services.uav_agent.agent import serve

            sc = load(args.scenario, args.seed)
            try:
                return serve(sc, args.uav_id, run_id_from_args(args), settings_from_args(args),
                             tuple(args.mavlink_out), args.mavlink_port, args.mavlink_signing_key_file,
                             args.out)
            except ValueError as exc:
                print(f"mtst agent: {exc}", file=sys.stderr)
                return 2
        if args.cmd == "run":
            from services.launcher.launcher import launch

            _rerun_args(args.rerun)
            return launch(args, preflight)
    except ScenarioError as exc:
        print(f"mtst: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"mtst: {exc}", file=sys.stderr)
        return 1
    return 2


if __name__ == "__main__":
    sys.exit(main())

"""Health probe from Zenoh liveliness, for container healthchecks and scripts.

    python -m services.launcher.health --connect tcp/router:7447            # the router answers
    python -m services.launcher.health --world --connect tcp/router:7447    # the world is up
    python -m services.launcher.health --uav 3 --connect tcp/router:7447    # UAV 3 has registered
    python -m services.launcher.health --participant gcs ...                # the GCS has registered
    python -m services.launcher.health --key 'mtst/*/world/alive' ...       # any liveliness key expr

Opens a Zenoh *client* session (it listens on nothing and leaves no trace),
asks the router for the liveliness tokens matching the key and exits 0 if at
least one answers, 1 if none does, 2 if the router cannot be reached. Without
a key it only checks that a session to the router opens. The run id
(``--run-id`` or ``MTST_RUN_ID``) picks the run for ``--world``/``--uav``.
The bus options (``--connect``, TLS, user/password) and their ``MTST_ZENOH_*``
variables are those of every service.
"""

from __future__ import annotations

import argparse
import sys
import time

from shared import messages as m
from shared.bus import add_bus_arguments, run_id_from_args, settings_from_args
from shared.keys import Keys, uav_node


def world_alive_key(run_id: str) -> str:
    # The world server declares this token (services/world/server.py); it has
    # no builder in shared/keys.py yet.
    return Keys(run_id).world_alive()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.launcher.health",
                                description="exit 0 if a Zenoh liveliness token matching the key is alive")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--key", default=None, metavar="KEYEXPR", help="liveliness key expression to look for")
    what.add_argument("--world", action="store_true", help="the world server of the run is alive")
    what.add_argument("--uav", type=int, default=None, metavar="ID", help="this UAV's agent has registered")
    what.add_argument("--participant", default=None, metavar="NAME",
                      help="this barrier participant (netem, gcs...) has registered, for either phase")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for answers (default 3)")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    add_bus_arguments(p)
    return p


def key_from_args(args) -> str | None:
    if args.key:
        return args.key
    run_id = run_id_from_args(args)
    if args.world:
        return world_alive_key(run_id)
    if args.uav is not None:
        return Keys(run_id).participant_token(m.Phase.UAV, uav_node(args.uav))
    if args.participant:
        k = Keys(run_id)
        return k.participant_token(m.Phase.UAV, args.participant).replace(
            f"/{m.Phase.UAV.value}/", "/*/")
    return None


def probe(settings, key: str | None, timeout_s: float) -> tuple[int, str]:
    """(exit code, message)."""
    from shared.bus import open_session

    try:
        session = open_session(settings)
    except Exception as exc:  # zenoh raises ZError when no endpoint answers or auth fails
        return 2, f"no Zenoh session to {', '.join(settings.connect) or '(no endpoint)'}: {exc}"
    with session:
        if key is None:
            routers = list(session.info.routers_zid())
            if settings.mode == "client" or routers:
                return 0, f"router reachable ({len(routers)} router(s))"
            return 1, "session opened but no router connected"
        deadline = time.monotonic() + timeout_s
        alive: list[str] = []
        for reply in session.liveliness().get(key, timeout=timeout_s):
            if reply.ok is not None:
                alive.append(str(reply.ok.key_expr))
            if time.monotonic() > deadline:
                break
        if alive:
            return 0, f"alive: {', '.join(sorted(set(alive)))}"
        return 1, f"no liveliness token matches {key}"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.mode is None:
        args.mode = "client"  # a probe must not become a listening peer
    try:
        settings = settings_from_args(args)
        key = key_from_args(args)
    except ValueError as exc:  # ScenarioError, a bad key chunk
        print(f"health: {exc}", file=sys.stderr)
        return 2
    code, msg = probe(settings, key, args.timeout)
    if not args.quiet:
        print(f"health: {msg}", file=sys.stderr if code else sys.stdout)
    return code


if __name__ == "__main__":
    sys.exit(main())

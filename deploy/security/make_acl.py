#!/usr/bin/env python3
"""Write the router's access-control file for a fleet: one Zenoh identity (user) per process.

    python deploy/security/make_acl.py               # the default fleet: 9 UAVs, trackers 1-5 and 6-9
    python deploy/security/make_acl.py 4 -o acl4.json5
    python deploy/security/make_acl.py 9 --tracker-group 1-9 --agent-group 1-3 --agent-group 4-9
    python deploy/security/make_acl.py --check      # exit 1 if deploy/security/acl.json5 is not what this writes
    python deploy/security/make_acl.py 4 --users    # the identities, one a line (make_pki.sh --users)

Every process logs in to the router with its own user name (Zenoh user/password
authentication) and may *publish* (put, delete, liveliness token) only on its
own keys; everyone admitted may subscribe to and receive anything under mtst/.
Default deny. The identities (``identities``), for N UAVs:

  world              clock/**, world/** (token world/alive), run/end, run/progress, run/stop,
                     net/rx/** (with network.backend passthrough the world delivers the packets)
  launcher           run/stop
  gcs                net/tx/gcs, barrier/done/gcs, barrier/heartbeat/gcs, run/counts/gcs,
                     gcs/mission/**, run/stop (it ends a search that cannot complete);
                     token barrier/participant/uav/gcs
  netem              net/rx/**, barrier/done/netem, barrier/heartbeat/netem, run/counts/netem;
                     token barrier/participant/network/netem
  uav<i>             uav/<i>/status, uav/<i>/coop, net/tx/uav<i>, barrier/done/uav<i>,
                     barrier/heartbeat/uav<i>, run/counts/agents-<i>;
                     token barrier/participant/uav/uav<i>
  agents-<i>_<j>...  (--agent-group: one agent process for several UAVs) each UAV's uav/<i>/status,
                     uav/<i>/coop, net/tx/uav<i>, barrier/done/uav<i>, token; and
                     barrier/done_batch/agents-<ids>, barrier/heartbeat/agents-<ids>, run/counts/agents-<ids>
  trackers-<i>_<j>.. (one per tracker process) uav/<i>/tracker, barrier/done/tracker<i>,
                     token barrier/participant/uav/tracker<i> for each of its UAVs;
                     barrier/done_batch/trackers-<ids>, barrier/heartbeat/trackers-<ids>,
                     run/counts/trackers-<ids>
  observer           nothing (tools, health probes)

(keys under mtst/*/). The user names are the processes' own host names
(shared/heartbeat.py, services/tracker/service.py host_name), so a tracker
group's user is ``trackers-1_2_3_4_5``. The world refuses a PhaseDone or
NetPacket whose participant differs from its key's last chunk, and a
PhaseDoneBatch carrying participants its key does not name, so key-level
permissions are enough: no identity can report for another.

``access_control`` is a pure function returning Zenoh's ``access_control``
object (zenoh 1.x: rules, subjects with usernames, policies); ``render`` the
JSON5 text with its comments. N must be the ``uavs.count`` of the scenario.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = ROOT / "deploy" / "security" / "acl.json5"
DEFAULT_N = 9  # uavs.count of scenarios/hover.yaml (tests/test_deploy.py checks)
ANY_RUN = "mtst/*"
PUBLISH = ["put", "delete"]
TOKEN = ["liveliness_token"]


def tracker_groups(n: int) -> list[list[int]]:
    """UAVs 1..n in two consecutive groups (one for n = 1), as the launcher splits its trackers."""
    k = max(1, -(-n // 2))
    return [list(range(j, min(n, j + k - 1) + 1)) for j in range(1, n + 1, k)]


def group_name(kind: str, ids: list[int]) -> str:
    """A process's host name: ``agents-1_2``, ``trackers-6_7_8_9``."""
    return f"{kind}-" + "_".join(str(int(i)) for i in ids)


def uav_user(i: int) -> str:
    return f"uav{int(i)}"


def tracker_user(ids: list[int]) -> str:
    return group_name("trackers", ids)


def _agent(ids: list[int]) -> dict[str, list[str]]:
    """Keys of an agent process carrying UAVs ``ids`` (one UAV: the plain per-UAV keys)."""
    put: list[str] = []
    for i in ids:
        put += [f"uav/{i}/status", f"uav/{i}/coop", f"net/tx/uav{i}", f"barrier/done/uav{i}"]
    host = group_name("agents", ids)
    if len(ids) == 1:  # one agent: plain PhaseDone, its node name on the heartbeat
        put += [f"barrier/heartbeat/uav{ids[0]}", f"run/counts/{host}"]
    else:
        put += [f"barrier/done_batch/{host}", f"barrier/heartbeat/{host}", f"run/counts/{host}"]
    return {"put": put, "token": [f"barrier/participant/uav/uav{i}" for i in ids]}


def _tracker(ids: list[int]) -> dict[str, list[str]]:
    host = tracker_user(ids)
    put = [f"uav/{i}/tracker" for i in ids] + [f"barrier/done/tracker{i}" for i in ids]
    put += [f"barrier/done_batch/{host}", f"barrier/heartbeat/{host}", f"run/counts/{host}"]
    return {"put": put, "token": [f"barrier/participant/uav/tracker{i}" for i in ids]}


def _check_groups(n: int, groups: list[list[int]], what: str) -> None:
    seen: set[int] = set()
    for g in groups:
        if not g:
            raise ValueError(f"{what}: an empty group")
        bad = [i for i in g if not 1 <= i <= n]
        if bad:
            raise ValueError(f"{what} {g}: UAVs {bad} are not among 1-{n}")
        if seen & set(g):
            raise ValueError(f"{what}: UAVs {sorted(seen & set(g))} are in two groups")
        seen |= set(g)


def identities(n: int, trackers: list[list[int]] | None = None,
               agent_groups: list[list[int]] | None = None) -> dict[str, dict[str, list[str]]]:
    """User name -> {"put": keys it may put or delete, "token": keys it may hold a liveliness token on},
    keys relative to ``mtst/<run id>/``. UAVs in ``agent_groups`` get one group identity instead of
    ``uav<i>``; ``trackers`` default to ``tracker_groups(n)``."""
    if n < 1:
        raise ValueError(f"N={n}: a fleet has at least one UAV")
    trackers = tracker_groups(n) if trackers is None else [sorted(set(g)) for g in trackers]
    agent_groups = [sorted(set(g)) for g in agent_groups or []]
    _check_groups(n, trackers, "tracker group")
    _check_groups(n, agent_groups, "agent group")
    out: dict[str, dict[str, list[str]]] = {
        "world": {"put": ["clock/**", "world/**", "run/end", "run/progress", "run/stop", "net/rx/**"],
                  "token": ["world/alive"]},
        "launcher": {"put": ["run/stop"], "token": []},
        "gcs": {"put": ["net/tx/gcs", "barrier/done/gcs", "barrier/heartbeat/gcs", "run/counts/gcs",
                        "gcs/mission/**", "run/stop"],
                "token": ["barrier/participant/uav/gcs"]},
        "netem": {"put": ["net/rx/**", "barrier/done/netem", "barrier/heartbeat/netem", "run/counts/netem"],
                  "token": ["barrier/participant/network/netem"]},
    }
    grouped = {i for g in agent_groups for i in g}
    for i in range(1, n + 1):
        if i not in grouped:
            out[uav_user(i)] = _agent([i])
    for g in agent_groups:
        out[uav_user(g[0]) if len(g) == 1 else group_name("agents", g)] = _agent(g)
    for g in trackers:
        out[tracker_user(g)] = _tracker(g)
    return out


def users(n: int, trackers: list[list[int]] | None = None, agent_groups: list[list[int]] | None = None) -> list[str]:
    """Every user the router's dictionary needs: the identities and ``observer``."""
    return [*identities(n, trackers, agent_groups), "observer"]


def access_control(n: int, trackers: list[list[int]] | None = None,
                   agent_groups: list[list[int]] | None = None) -> dict:
    """Zenoh's ``access_control`` object for the fleet (see the module's docstring)."""
    ids = identities(n, trackers, agent_groups)
    rules: list[dict] = [
        {"id": "subscribe-anything", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"],
         "key_exprs": ["mtst/**"]},
        {"id": "receive-anything", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "liveliness_token", "declare_subscriber", "declare_liveliness_subscriber",
                      "liveliness_query", "query", "reply", "declare_queryable"],
         "key_exprs": ["mtst/**"]},
    ]
    subjects: list[dict] = [{"id": "authenticated"}]  # no criteria: every session the router admitted
    policies: list[dict] = [{"id": "everyone", "rules": ["subscribe-anything", "receive-anything"],
                             "subjects": ["authenticated"]}]
    for user, keys in ids.items():
        own: list[str] = []
        for kind, messages in (("put", PUBLISH), ("token", TOKEN)):
            if keys[kind]:
                rid = f"{user}-{kind}"
                rules.append({"id": rid, "permission": "allow", "flows": ["ingress"], "messages": messages,
                              "key_exprs": [f"{ANY_RUN}/{k}" for k in keys[kind]]})
                own.append(rid)
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"id": user, "rules": own, "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


HEADER = """\
// GENERATED by `python deploy/security/make_acl.py{args}`: do not edit by hand;
// change deploy/security/make_acl.py and regenerate (tests/test_deploy.py checks).
//
// Access control of a multi-host run, for the router (`mtst router --acl THIS_FILE`):
// Zenoh's `access_control` object (zenoh 1.x; https://zenoh.io/docs/manual/access-control/).
// Subjects are the user names of user/password authentication (`--auth-dictionary`
// on the router, `--zenoh-user`/`--zenoh-password-file` on every service; lab
// passwords: deploy/security/make_pki.sh), so this file only means something with it.
//
// Fleet: {n} UAVs; tracker processes {trackers}{agents}.
// One identity (user) per process. Default deny. Everyone admitted may subscribe to
// anything under mtst/ and receive what the router forwards; each identity may publish
// (put, delete; liveliness tokens) only its own keys (under mtst/*/):
//   world      clock/**, world/** (token world/alive), run/end, run/progress, run/stop, net/rx/**
//              (with network.backend passthrough the world delivers the packets itself)
//   launcher   run/stop
//   gcs        net/tx/gcs, barrier/{{done,heartbeat}}/gcs, run/counts/gcs, gcs/mission/**, and
//              run/stop: it ends a search whose every sortie failed (services/gcs/service.py)
//   netem      net/rx/**, barrier/{{done,heartbeat}}/netem, run/counts/netem; token barrier/participant/network/netem
//   uav<i>     uav/<i>/status, uav/<i>/coop, net/tx/uav<i>, barrier/done/uav<i>, barrier/heartbeat/uav<i>,
//              run/counts/agents-<i>; token barrier/participant/uav/uav<i>
//   agents-<ids>    (one agent process for several UAVs) its UAVs' keys, barrier/done_batch/agents-<ids>,
//              barrier/heartbeat/agents-<ids>, run/counts/agents-<ids>
//   trackers-<ids>  uav/<i>/tracker, barrier/done/tracker<i>, token barrier/participant/uav/tracker<i>
//              for its UAVs; barrier/done_batch/trackers-<ids>, barrier/heartbeat/trackers-<ids>,
//              run/counts/trackers-<ids>
//   observer   nothing (tools, health probes): subscribes only
// So only the world, the launcher and the GCS may end a run (run/stop, run/end). The world
// refuses reports and packets whose participant is not the one its key names, so these
// key-level permissions keep every identity to its own participants.
//
// Only traffic that passes through the router is checked: run every service as a Zenoh
// *client* of this router (MTST_ZENOH_MODE=client or --mode client), or peers could
// connect to each other directly and bypass it.
"""


def _value(v, col: int, width: int = 100) -> str:
    """A scalar, or a list of scalars whose "[" is at column ``col``, wrapped at ``width`` columns."""
    if not isinstance(v, list):
        return json.dumps(v)
    if not v:
        return "[]"
    lines, cur, start = [], "[", col
    for j, x in enumerate(v):
        item = json.dumps(x) + (", " if j < len(v) - 1 else "]")
        if start + len(cur) + len(item.rstrip()) > width and cur != "[":
            lines.append(cur.rstrip())
            cur, start = " " * (col + 1) + item, 0  # continuation lines, one past the bracket
        else:
            cur += item
    lines.append(cur)
    return "\n".join(lines)


def _object(d: dict, indent: int) -> str:
    """One JSON5 object of a list: its fields on as few lines as fit, a list's items wrapped."""
    pad = " " * indent
    out, cur = [], pad + "{ "
    for k, x in d.items():
        field = f"{k}: "
        text = _value(x, len(cur) + len(field))
        if ("\n" in text or len(cur) + len(field) + len(text) > 100) and cur.strip() != "{":
            out.append(cur.rstrip())
            cur = pad + "  "
            text = _value(x, len(cur) + len(field))
        cur += field + text + ", "
    out.append(cur.rstrip().rstrip(",") + " }")
    return "\n".join(out)


def _dump(obj: dict) -> str:
    """The access_control object as JSON5: unquoted keys, one object of a list per line or few."""
    out = ["{"]
    for k, x in obj.items():
        if isinstance(x, list) and x and isinstance(x[0], dict):
            out.append(f"  {k}: [")
            out += [_object(d, 4) + "," for d in x]
            out.append("  ],")
        else:
            out.append(f"  {k}: {json.dumps(x)},")
    out.append("}")
    return "\n".join(out)


def render(n: int, trackers: list[list[int]] | None = None, agent_groups: list[list[int]] | None = None,
           args_text: str = "") -> str:
    obj = access_control(n, trackers, agent_groups)
    tg = tracker_groups(n) if trackers is None else trackers
    ag = agent_groups or []
    return HEADER.format(
        args=args_text, n=n, trackers=", ".join(tracker_user(g) for g in tg),
        agents=("; agent processes " + ", ".join(group_name("agents", g) for g in ag)) if ag else "",
    ) + _dump(obj) + "\n"


def _parse_ids(text: str) -> list[int]:
    ids: list[int] = []
    for part in text.split(","):
        a, sep, b = part.partition("-")
        try:
            ids.extend(range(int(a), int(b) + 1) if sep else [int(a)])
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected UAV ids like 1,3,5-9") from None
    return ids


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("n", nargs="?", type=int, default=None, help=f"number of UAVs (default {DEFAULT_N})")
    p.add_argument("--tracker-group", type=_parse_ids, action="append", metavar="IDS",
                   help="the UAVs of one tracker process, e.g. 1-5 (repeat per process; default: two "
                        "consecutive halves, as the launcher and make_compose.py split them)")
    p.add_argument("--agent-group", type=_parse_ids, action="append", metavar="IDS",
                   help="the UAVs of one agent process carrying several (identity agents-<ids>; "
                        "default: one agent process, identity uav<i>, per UAV)")
    p.add_argument("-o", "--out", default=str(DEFAULT_OUT),
                   help=f"file to write ('-': standard output; default {DEFAULT_OUT.relative_to(ROOT)})")
    p.add_argument("--check", action="store_true", help="do not write; exit 1 if --out differs")
    p.add_argument("--users", action="store_true", help="print the user names (identities and observer), one a line")
    a = p.parse_args(argv)
    n = DEFAULT_N if a.n is None else a.n
    args_text = "".join(f" {x}" for x in ([str(n)] if a.n is not None else [])
                        + [f"--tracker-group {_ids_text(g)}" for g in a.tracker_group or []]
                        + [f"--agent-group {_ids_text(g)}" for g in a.agent_group or []])
    try:
        if a.users:
            print("\n".join(users(n, a.tracker_group, a.agent_group)))
            return 0
        text = render(n, a.tracker_group, a.agent_group, args_text)
    except ValueError as exc:
        print(f"make_acl: {exc}", file=sys.stderr)
        return 2
    return write_or_check(text, a.out, a.check, "make_acl", f"python deploy/security/make_acl.py{args_text}")


def write_or_check(text: str, out: str, check: bool, tool: str, regenerate: str) -> int:
    """A generated file: written to ``out`` ('-': standard output), or with ``check`` compared with
    it (exit status 1 and the command that regenerates it when it differs)."""
    if check:
        current = Path(out).read_text() if Path(out).exists() else ""
        if current != text:
            print(f"{tool}: {out} is out of date; run {regenerate}", file=sys.stderr)
            return 1
        return 0
    if out == "-":
        sys.stdout.write(text)
    else:
        Path(out).write_text(text)
    return 0


def _ids_text(ids: list[int]) -> str:
    ids = sorted(set(ids))
    if ids == list(range(ids[0], ids[-1] + 1)) and len(ids) > 1:
        return f"{ids[0]}-{ids[-1]}"
    return ",".join(str(i) for i in ids)


if __name__ == "__main__":
    sys.exit(main())

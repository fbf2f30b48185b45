"""The container deployment: deploy/Dockerfile, deploy/compose.yaml and its generator, the health probe.

No Docker engine is needed: Compose itself validates the file (``docker-compose
config``), and every service's command is parsed by the real ``mtst`` parser.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml


ROOT = Path(__file__).resolve().parents[1]
COMPOSE = ROOT / "deploy" / "compose.yaml"
SECURE = ROOT / "deploy" / "compose.secure.yaml"
BOTH = pytest.mark.parametrize("compose", [COMPOSE, SECURE], ids=["plain", "secure"])
DOCKERFILE = ROOT / "deploy" / "Dockerfile"
MAKE_COMPOSE = ROOT / "deploy" / "make_compose.py"
MAKE_ACL = ROOT / "deploy" / "security" / "make_acl.py"
APT_HINT = "apt-get update && apt-get install -y docker-compose"


def compose_cli() -> list[str]:
    """Docker Compose v2 (`docker compose`) or Debian's v1 (`docker-compose`)."""
    if shutil.which("docker"):
        r = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
        if r.returncode == 0:
            return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    pytest.fail(f"neither `docker compose` nor `docker-compose` is installed; on Debian: {APT_HINT}")


_VAR = re.compile(r"\$\{(\w+)(?::-([^}]*))?\}")


def interpolate(value, env: dict[str, str]):
    """Compose's ${VAR:-default} interpolation, enough for our file."""
    if isinstance(value, str):
        return _VAR.sub(lambda mt: env.get(mt.group(1)) or (mt.group(2) or ""), value)
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    return value


def services(env: dict[str, str] | None = None, compose: Path = COMPOSE) -> dict[str, dict]:
    doc = yaml.safe_load(compose.read_text())  # PyYAML resolves the anchors and << merge keys
    return interpolate(doc["services"], env or {})


def agent_services(svcs: dict[str, dict]) -> dict[str, dict]:
    return {n: s for n, s in svcs.items() if "agent" in s.get("command", [])}


def make_acl():
    """deploy/security/make_acl.py as a module."""
    if "make_acl" not in sys.modules:
        spec = importlib.util.spec_from_file_location("make_acl", MAKE_ACL)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["make_acl"] = mod
        spec.loader.exec_module(mod)
    return sys.modules["make_acl"]


# --------------------------------------------------------------------------- compose accepts the file


@BOTH
def test_compose_config_accepts_the_file(compose):
    cli = compose_cli()
    r = subprocess.run([*cli, "-f", str(compose), "config"], capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, "MTST_RUN_ID": "ci-check"})
    assert r.returncode == 0, f"{' '.join(cli)} config rejected {compose.relative_to(ROOT)}:\n{r.stderr}"
    resolved = yaml.safe_load(r.stdout)
    assert {"router", "world", "rerun"} <= set(resolved["services"])
    assert "results" in resolved["volumes"]
    # Compose's own interpolation reached every service.
    world = resolved["services"]["world"]
    assert "/results/ci-check" in world["command"]
    assert world["environment"]["MTST_RUN_ID"] == "ci-check"


@pytest.mark.parametrize("flags", [[], ["--secure"]], ids=["plain", "secure"])
def test_compose_file_is_the_generated_default(flags):
    r = subprocess.run([sys.executable, str(MAKE_COMPOSE), "--check", *flags], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


# --------------------------------------------------------------------------- every command is a real one


@BOTH
def test_every_mtst_service_command_parses(compose):
    from services.cli import build_parser

    parser = build_parser()
    subcommands = set(parser._subparsers._group_actions[0].choices)
    seen = set()
    for name, svc in services(compose=compose).items():
        entry = svc.get("entrypoint")
        if entry not in (None, ["mtst"]):
            continue
        cmd = [str(c) for c in svc["command"]]
        sub = next(c for c in cmd if not c.startswith("-") and c not in ("debug", "info", "warning", "error"))
        assert sub in subcommands, f"service {name}: {sub!r} is not an mtst subcommand ({sorted(subcommands)})"
        try:
            args = parser.parse_args(cmd)
        except SystemExit:
            pytest.fail(f"service {name}: `mtst {' '.join(cmd)}` does not parse")
        if getattr(args, "scenario", None):
            assert (ROOT / args.scenario).is_file(), f"service {name}: no scenario {args.scenario}"
        if getattr(args, "acl", None):
            assert (ROOT / args.acl).is_file(), f"service {name}: no ACL file {args.acl}"
        seen.add(args.cmd)
    assert {"router", "world", "agent"} <= seen


@BOTH
def test_agents_match_the_scenario_and_are_distinct(compose):
    from services.cli import build_parser

    from shared.scenario import load_scenario

    svcs = services(compose=compose)
    agents = agent_services(svcs)
    parser = build_parser()
    parsed = {n: parser.parse_args([str(c) for c in s["command"]]) for n, s in agents.items()}
    assert all(len(a.uav_id) == 1 for a in parsed.values())  # one UAV per container
    ids = sorted(a.uav_id[0] for a in parsed.values())
    scenario = {a.scenario for a in parsed.values()}
    assert len(scenario) == 1
    sc = load_scenario(ROOT / scenario.pop())
    assert ids == list(range(1, sc.uavs.count + 1))
    for n, s in agents.items():
        uav = parsed[n].uav_id[0]
        port = sc.mavlink_port(uav)
        assert s["ports"] == [f"{port}:{port}/udp"], n
        env = s["environment"]
        if compose == SECURE:
            assert env["MTST_ZENOH_CONNECT"] == "tls/router:7447" and env["MTST_ZENOH_MODE"] == "client"
            assert env["MTST_ZENOH_USER"] == f"uav{uav}"  # its own identity in the ACL
            assert env["MTST_ZENOH_PASSWORD_FILE"] == f"/run/secrets/uav{uav}.password"
            assert s["secrets"] == ["ca.pem", f"uav{uav}.password"]
        else:
            assert env["MTST_ZENOH_CONNECT"] == "tcp/router:7447"


@BOTH
def test_healthchecks_are_health_probes(compose):
    from services.launcher import health

    hp = health.build_parser()
    for name, svc in services(compose=compose).items():
        test = svc.get("healthcheck", {}).get("test")
        assert test, f"service {name} has no healthcheck"
        assert test[0] == "CMD"
        if test[1:4] == ["python", "-m", "services.launcher.health"]:
            try:
                args = hp.parse_args([str(x) for x in test[4:]])
            except SystemExit:
                pytest.fail(f"service {name}: healthcheck {test} does not parse")
            if name.startswith("uav"):
                assert args.uav == int(name[3:])
            if name == "world":
                assert args.world
        else:
            assert name == "rerun", f"service {name}: healthcheck is not the Zenoh health probe"


def test_rerun_viewer_service_uses_real_rerun_options():
    svc = services()["rerun"]
    assert svc["entrypoint"] == ["rerun"]
    exe = Path(sys.executable).with_name("rerun")
    assert exe.exists(), "rerun-sdk's `rerun` executable is missing"
    text = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60).stdout
    for opt in (c for c in svc["command"] if str(c).startswith("--")):
        assert opt in text, f"`rerun {opt}` is not an option of this rerun ({exe})"
    published = {p.split(":")[-1] for p in svc["ports"]}
    assert {"9090", "9876"} <= published
    world = services()["world"]["command"]
    assert "connect=rerun+http://rerun:9876/relay" in world


def test_compose_is_configured_by_environment():
    svcs = services({"MTST_SCENARIO": "scenarios/paper.yaml", "MTST_RUN_ID": "r42", "MTST_ZENOH_MODE": "client"})
    assert "scenarios/paper.yaml" in svcs["world"]["command"]
    assert "/results/r42" in svcs["world"]["command"]
    assert svcs["uav1"]["environment"] == {"MTST_RUN_ID": "r42", "MTST_ZENOH_CONNECT": "tcp/router:7447",
                                           "MTST_ZENOH_MODE": "client", "MUJOCO_GL": "egl"}


def test_make_compose_for_another_fleet(tmp_path):
    sc = yaml.safe_load((ROOT / "scenarios" / "hover.yaml").read_text())
    sc["uavs"]["count"] = 3
    sc["uavs"]["mavlink_base_port"] = 24000
    path = tmp_path / "three.yaml"
    path.write_text(yaml.safe_dump(sc))
    out = tmp_path / "compose.yaml"
    r = subprocess.run([sys.executable, str(MAKE_COMPOSE), "3", "--scenario", str(path), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    doc = yaml.safe_load(out.read_text())
    agents = sorted(n for n in doc["services"] if n.startswith("uav"))
    assert agents == ["uav1", "uav2", "uav3"]
    assert doc["services"]["uav3"]["ports"] == ["24003:24003/udp"]
    bad = subprocess.run([sys.executable, str(MAKE_COMPOSE), "5", "--scenario", str(path), "-o", str(out)],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "uavs.count 3" in bad.stderr


@BOTH
def test_trackers_cover_every_uav_once(compose):
    # Two tracker processes, as the launcher splits them; each UAV's tracker runs in exactly one.
    from services.cli import build_parser

    parser = build_parser()
    trackers = {n: parser.parse_args([str(c) for c in s["command"]]) for n, s in services(compose=compose).items()
                if n.startswith("tracker")}
    assert len(trackers) == 2, sorted(trackers)
    ids = sorted(u for a in trackers.values() for u in a.uav_id)
    assert ids == list(range(1, 10)), ids
    for name, args in trackers.items():
        assert args.cmd == "tracker" and args.out.startswith("/results/")


def test_tracker_steps_aside_when_the_scenario_tracks_nothing():
    # The compose file runs the trackers with every scenario; hover has tracking off.
    r = subprocess.run([sys.executable, "-m", "services.cli", "tracker", "scenarios/hover.yaml", "--uav-id", "1-5"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "nothing to track" in r.stdout
    bad = subprocess.run([sys.executable, "-m", "services.cli", "tracker", "scenarios/hover.yaml", "--uav-id", "12"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "UAVs 1-9" in bad.stderr, (bad.returncode, bad.stderr)


def test_secure_compose_uses_the_acl_and_secrets():
    from services.cli import build_parser

    svcs = services(compose=SECURE)
    router = [str(c) for c in svcs["router"]["command"]]
    args = build_parser().parse_args(router)
    assert args.listen == ["tls/0.0.0.0:7447"]
    assert args.acl == "deploy/security/acl.json5"
    assert args.auth_dictionary == "/run/secrets/users.txt"
    assert svcs["world"]["environment"]["MTST_ZENOH_USER"] == "world"
    assert "world.password" in svcs["world"]["secrets"]
    assert all(p.startswith("127.0.0.1:") for p in svcs["rerun"]["ports"])
    doc = yaml.safe_load(SECURE.read_text())
    used = {x for s in svcs.values() for x in s.get("secrets", [])}
    assert used <= set(doc["secrets"])


def test_secure_compose_runs_each_service_as_its_own_identity():
    """Every mtst service logs in as the ACL identity of what it runs, and only it holds that password."""
    from services.cli import build_parser

    acl = make_acl()
    idents = acl.identities(9)
    parser = build_parser()
    seen: dict[str, str] = {}
    for name, svc in services(compose=SECURE).items():
        if svc.get("entrypoint") not in (None, ["mtst"]) or name == "router":
            continue
        args = parser.parse_args([str(c) for c in svc["command"]])
        expected = {"world": "world", "netem": "netem", "gcs": "gcs"}.get(args.cmd)
        if args.cmd == "agent":
            expected = acl.uav_user(args.uav_id[0])
        elif args.cmd == "tracker":
            expected = acl.tracker_user(args.uav_id)
        env = svc["environment"]
        assert env["MTST_ZENOH_USER"] == expected, name
        assert expected in idents, f"service {name}: user {expected} is not in the ACL"
        assert env["MTST_ZENOH_PASSWORD_FILE"] == f"/run/secrets/{expected}.password", name
        assert svc["secrets"] == ["ca.pem", f"{expected}.password"], name
        assert env["MTST_ZENOH_MODE"] == "client", name
        assert expected not in seen, f"services {seen.get(expected)} and {name} share the user {expected}"
        seen[expected] = name
    # Every identity but the launcher's (no launcher in Compose) runs in exactly one service.
    assert set(seen) == set(idents) - {"launcher"}
    # The router's healthcheck is the observer, which may publish nothing.
    router = services(compose=SECURE)["router"]
    assert "observer" in router["healthcheck"]["test"] and "observer" not in idents


# --------------------------------------------------------------------------- the access-control file


def test_acl_file_is_the_generated_default():
    from shared.scenario import load_scenario

    r = subprocess.run([sys.executable, str(MAKE_ACL), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    # The default fleet is the hover scenario's, the tracker processes those of the compose files.
    acl = make_acl()
    assert acl.DEFAULT_N == load_scenario(ROOT / "scenarios" / "hover.yaml").uavs.count
    groups = sorted(sorted(int(u) for u in str(s["command"][s["command"].index("--uav-id") + 1]).replace(
        "-", " ").split()) for n, s in services(compose=SECURE).items() if n.startswith("tracker"))
    assert [[g[0], g[-1]] for g in acl.tracker_groups(9)] == groups


def test_acl_gives_each_identity_only_its_own_keys():
    acl = make_acl()
    ac = acl.access_control(3, trackers=[[1], [2, 3]])
    assert ac["enabled"] is True and ac["default_permission"] == "deny"
    assert [s["id"] for s in ac["subjects"]] == ["authenticated", "world", "launcher", "gcs", "netem", "uav1",
                                                  "uav2", "uav3", "trackers-1", "trackers-2_3"]
    rules = {r["id"]: r for r in ac["rules"]}
    policies = {p["id"]: p for p in ac["policies"]}
    # Everyone: subscribe and receive only; nothing published through the common policy.
    common = [rules[r] for r in policies["everyone"]["rules"]]
    assert all(r["flows"] == ["egress"] or not {"put", "delete", "liveliness_token"} & set(r["messages"])
               for r in common)

    def published(user: str, messages: str) -> set[str]:
        return {k for r in policies[user]["rules"] for k in rules[r]["key_exprs"]
                if messages in rules[r]["messages"] and rules[r]["flows"] == ["ingress"]}

    assert published("uav2", "put") == {"mtst/*/uav/2/status", "mtst/*/uav/2/coop", "mtst/*/net/tx/uav2",
                                        "mtst/*/barrier/done/uav2", "mtst/*/barrier/heartbeat/uav2",
                                        "mtst/*/run/counts/agents-2"}
    assert published("uav2", "liveliness_token") == {"mtst/*/barrier/participant/uav/uav2"}
    assert published("trackers-2_3", "put") == {
        "mtst/*/uav/2/tracker", "mtst/*/uav/3/tracker", "mtst/*/barrier/done/tracker2",
        "mtst/*/barrier/done/tracker3", "mtst/*/barrier/done_batch/trackers-2_3",
        "mtst/*/barrier/heartbeat/trackers-2_3", "mtst/*/run/counts/trackers-2_3"}
    # Only the world, the launcher and the GCS may stop a run; only the world end it.
    assert {u for u in policies if "mtst/*/run/stop" in published(u, "put")} == {"world", "launcher", "gcs"}
    assert {u for u in policies if "mtst/*/run/end" in published(u, "put")} == {"world"}
    assert {u for u in policies if "mtst/*/net/rx/**" in published(u, "put")} == {"world", "netem"}
    # One agent process for UAVs 1-2: one identity with both UAVs' keys and the batch key.
    grouped = acl.identities(3, agent_groups=[[1, 2]])
    assert "uav1" not in grouped and "uav2" not in grouped and "uav3" in grouped
    assert {"barrier/done_batch/agents-1_2", "barrier/heartbeat/agents-1_2", "run/counts/agents-1_2",
            "uav/1/status", "uav/2/status"} <= set(grouped["agents-1_2"]["put"])
    for bad in ({"trackers": [[1, 2], [2, 3]]}, {"trackers": [[4]]}, {"agent_groups": [[0, 1]]}):
        with pytest.raises(ValueError):
            acl.identities(3, **bad)


def test_make_acl_cli(tmp_path):
    out = tmp_path / "acl.json5"
    r = subprocess.run([sys.executable, str(MAKE_ACL), "4", "--tracker-group", "1-4", "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    assert text.startswith("// GENERATED by `python deploy/security/make_acl.py 4 --tracker-group 1-4`")
    assert '"trackers-1_2_3_4"' in text and '"uav4"' in text and '"uav5"' not in text
    r = subprocess.run([sys.executable, str(MAKE_ACL), "4", "--users"], capture_output=True, text=True)
    assert r.stdout.split() == ["world", "launcher", "gcs", "netem", "uav1", "uav2", "uav3", "uav4",
                                "trackers-1_2", "trackers-3_4", "observer"]
    bad = subprocess.run([sys.executable, str(MAKE_ACL), "4", "--tracker-group", "1-5", "-o", str(out)],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "not among 1-4" in bad.stderr


def test_dockerfile():
    text = DOCKERFILE.read_text()
    assert re.search(r"^FROM python:3\.11-slim\b", text, re.M)
    assert re.search(r"MUJOCO_GL=egl", text)
    for lib in ("libegl1", "libgl1"):
        assert lib in text
    assert 'ENTRYPOINT ["mtst"]' in text
    assert re.search(r"pip install .*\.", text)
    # Everything the image COPYs exists in the build context (the repository root).
    for src in re.findall(r"^COPY\s+(.+)\s+\S+$", text, re.M):
        for item in src.split():
            if "*" not in item:
                assert (ROOT / item).exists(), f"Dockerfile copies {item}, which does not exist"
    ignore = (ROOT / ".dockerignore").read_text().split()
    assert ".venv" in ignore and ".git" in ignore


# --------------------------------------------------------------------------- health probe


def test_health_probe_keys():
    from services.launcher import health

    p = health.build_parser()
    assert health.key_from_args(p.parse_args(["--world", "--run-id", "r1"])) == "mtst/r1/world/alive"
    assert health.key_from_args(p.parse_args(["--uav", "3", "--run-id", "r1"])) == \
        "mtst/r1/barrier/participant/uav/uav3"
    assert health.key_from_args(p.parse_args(["--key", "mtst/*/world/alive"])) == "mtst/*/world/alive"
    assert health.key_from_args(p.parse_args([])) is None


def test_health_probe_against_a_router():
    """0 with the token alive, 1 without it, 2 with no router."""
    from services.launcher import health

    from shared.bus import BusSettings, open_session
    from tests.helpers import free_tcp_port

    port = free_tcp_port()
    with open_session(BusSettings(mode="router", listen=(f"tcp/127.0.0.1:{port}",))) as router:
        token = router.liveliness().declare_token("mtst/hp/world/alive")
        ep = ["--connect", f"tcp/127.0.0.1:{port}", "--run-id", "hp", "--quiet", "--timeout", "2"]
        assert health.main([*ep]) == 0
        assert health.main(["--world", *ep]) == 0
        assert health.main(["--uav", "1", *ep]) == 1
        token.undeclare()
    assert health.main(["--connect", f"tcp/127.0.0.1:{port}", "--quiet"]) == 2

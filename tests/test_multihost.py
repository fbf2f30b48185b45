"""Runs spread over several hosts, and the bus security that guards them.

* Security settings (shared/bus.py): flags, environment, the Zenoh config they make.
* A real router (``mtst router``) with TLS, user/password authentication and
  the access-control file deploy/security/acl.json5 (one identity per process,
  deploy/security/make_acl.py): a client that does not trust the router's CA or
  has the wrong password is refused; the ACL rogue test: each identity's own keys
  reach a subscriber, and nothing it puts, deletes, declares as a liveliness token
  or answers as a queryable on any other key of shared/keys.py does.
* Hosts as Linux network namespaces joined by veth links to a bridge
  (10.77.0.0/24; root only): router and world in namespace A, agents in B
  and C, over TCP between the namespaces' own addresses; the shortened hover
  scenario ends with the same ``state_digest`` as a single-host run. The same
  over TLS + authentication + ACL with every service a Zenoh client.

Certificates and passwords are made at test time by deploy/security/make_pki.sh (``openssl``).
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
import yaml

from tests.helpers import free_tcp_port

if TYPE_CHECKING:  # annotations only; imported where used, not at collection
    import zenoh

ROOT = Path(__file__).resolve().parents[1]
ACL = ROOT / "deploy" / "security" / "acl.json5"
SUBNET = "10.77.0"  # namespace hosts: A=.1, B=.2, C=.3


def clean_env(**extra: str) -> dict[str, str]:
    """This process's environment without any MTST_* setting, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MTST_")}
    env["MUJOCO_GL"] = "egl"
    env.update(extra)
    return env


# --------------------------------------------------------------------------- certificates and users


MAKE_PKI = ROOT / "deploy" / "security" / "make_pki.sh"


def _make_pki(d: Path, *names: str) -> None:
    r = subprocess.run(["bash", str(MAKE_PKI), str(d), *names], capture_output=True, text=True)
    assert r.returncode == 0, f"make_pki.sh failed:\n{r.stdout}{r.stderr}"


@pytest.fixture(scope="module")
def creds(tmp_path_factory) -> Path:
    """deploy/security/make_pki.sh's CA, router certificate (localhost, 127.0.0.1, host A) and users."""
    if shutil.which("openssl") is None:
        pytest.fail("openssl is not installed (apt-get install -y openssl; `make install-test` does it)")
    d = tmp_path_factory.mktemp("pki")
    _make_pki(d, "localhost", "127.0.0.1", f"{SUBNET}.1")
    (d / "wrong.password").write_text("not-the-password\n")
    return d


@pytest.fixture(scope="module")
def pki(creds, tmp_path_factory) -> dict[str, str]:
    other = tmp_path_factory.mktemp("other-pki")
    _make_pki(other)  # an unrelated CA
    return {"ca": str(creds / "ca.pem"), "other_ca": str(other / "ca.pem"), "cert": str(creds / "router.pem"),
            "key": str(creds / "router.key")}


# The identities of the default fleet (hover: 9 UAVs, tracker processes 1-5 and 6-9), one per process.
IDENTITIES = ("world", "launcher", "gcs", "netem", "observer", *(f"uav{i}" for i in range(1, 10)),
              "trackers-1_2_3_4_5", "trackers-6_7_8_9")


@pytest.fixture(scope="module")
def users(creds) -> dict[str, str]:
    """Password files of every identity (make_pki.sh's default users) and a wrong one; 'dictionary' is the
    router's list."""
    out = {u: str(creds / f"{u}.password") for u in (*IDENTITIES, "wrong")}
    out["dictionary"] = str(creds / "users.txt")
    return out


def make_acl():
    """deploy/security/make_acl.py as a module."""
    import importlib.util

    if "make_acl" not in sys.modules:
        spec = importlib.util.spec_from_file_location("make_acl", ROOT / "deploy" / "security" / "make_acl.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules["make_acl"] = mod
        spec.loader.exec_module(mod)
    return sys.modules["make_acl"]


def test_make_pki_writes_a_password_per_identity(creds):
    """make_pki.sh's default users are the default ACL's identities and the observer, each with a password."""
    names = [line.split(":", 1)[0] for line in (creds / "users.txt").read_text().splitlines()]
    assert sorted(names) == sorted(IDENTITIES) == sorted(make_acl().users(9))
    passwords = {u: (creds / f"{u}.password").read_text().strip() for u in names}
    assert len(set(passwords.values())) == len(names)  # every identity its own password
    assert all(len(p) == 32 for p in passwords.values())


def test_make_pki_takes_the_users_from_an_option_or_the_environment(tmp_path):
    r = subprocess.run(["bash", str(MAKE_PKI), "--users", "world, uav1\nobserver", str(tmp_path / "a"),
                        "localhost"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "a").glob("*.password")) == \
        ["observer.password", "uav1.password", "world.password"]
    r = subprocess.run(["bash", str(MAKE_PKI), str(tmp_path / "b")], capture_output=True, text=True,
                       env={**os.environ, "MTST_PKI_USERS": "netem gcs"})
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "b").glob("*.password")) == ["gcs.password", "netem.password"]
    bad = subprocess.run(["bash", str(MAKE_PKI), "--users", "uav:1", str(tmp_path / "c")], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and "letters, digits" in bad.stderr


# --------------------------------------------------------------------------- settings


def test_security_settings_come_from_flags_then_environment(pki, users):
    from services.cli import build_parser
    from shared.bus import bus_settings, SECURITY_ENV, settings_from_args

    env = {"MTST_ZENOH_TLS_ROOT_CA": pki["ca"], "MTST_ZENOH_USER": "uav1", "MTST_ZENOH_PASSWORD_FILE": users["uav1"],
           "MTST_ZENOH_TLS_MTLS": "0"}
    s = bus_settings(mode="client", connect=["tls/localhost:7447"], env=env)
    assert (s.tls_root_ca, s.user, s.password_file, s.tls_mtls) == (pki["ca"], "uav1", users["uav1"], False)
    s = bus_settings(mode="client", connect=["tls/localhost:7447"], env=env, user="world",
                     password_file=users["world"])
    assert (s.user, s.password_file) == ("world", users["world"])
    assert all(v.startswith("MTST_ZENOH_") for v in SECURITY_ENV.values())

    args = build_parser().parse_args(["agent", "scenarios/hover.yaml", "--uav-id", "1", "--tls-root-ca", pki["ca"],
                                      "--tls-cert", pki["cert"], "--tls-key", pki["key"], "--tls-mtls",
                                      "--zenoh-user", "uav1", "--zenoh-password-file", users["uav1"]])
    s = settings_from_args(args)
    assert (s.tls_cert, s.tls_key, s.tls_mtls, s.user) == (pki["cert"], pki["key"], True, "uav1")
    r = build_parser().parse_args(["router", "--acl", str(ACL), "--auth-dictionary", users["dictionary"]])
    s = settings_from_args(r)
    assert (s.acl_file, s.auth_dictionary) == (str(ACL), users["dictionary"])


def test_zenoh_config_carries_the_security_settings(pki, users):
    from shared.bus import BusSettings, zenoh_config

    s = BusSettings(mode="router", listen=("tls/0.0.0.0:7447",), tls_root_ca=pki["ca"], tls_cert=pki["cert"],
                    tls_key=pki["key"], tls_mtls=True, user="world", password_file=users["world"],
                    auth_dictionary=users["dictionary"], acl_file=str(ACL))
    conf = json.loads(str(zenoh_config(s)))
    tls = conf["transport"]["link"]["tls"]
    assert tls["root_ca_certificate"] == pki["ca"]
    assert tls["listen_certificate"] == tls["connect_certificate"] == pki["cert"]
    assert tls["listen_private_key"] == tls["connect_private_key"] == pki["key"]
    assert tls["enable_mtls"] is True
    auth = conf["transport"]["auth"]["usrpwd"]
    assert (auth["user"], auth["dictionary_file"]) == ("world", users["dictionary"])
    acl = conf["access_control"]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {p["subjects"][0] for p in acl["policies"]} == {"authenticated", *IDENTITIES} - {"observer"}
    assert {(s.get("usernames") or ["everyone"])[0] for s in acl["subjects"]} == \
        {"everyone", *IDENTITIES} - {"observer"}
    # Without security settings nothing changes.
    plain = json.loads(str(zenoh_config(BusSettings(mode="client", connect=("tcp/127.0.0.1:7447",)))))
    assert plain["transport"]["auth"]["usrpwd"]["user"] is None
    assert plain["access_control"]["enabled"] is False


@pytest.mark.parametrize("argv, message", [
    (["--tls-cert", "CERT"], "both a certificate and its private key"),
    (["--zenoh-user", "uav"], "both a user and a password file"),
    (["--tls-root-ca", "/nonexistent/ca.pem"], "is not a readable file"),
])
def test_incomplete_security_settings_are_refused(pki, argv, message):
    from services.cli import build_parser
    from shared.bus import settings_from_args
    from shared.scenario import ScenarioError

    argv = [pki["cert"] if a == "CERT" else a for a in argv]
    args = build_parser().parse_args(["world", "scenarios/hover.yaml", *argv])
    with pytest.raises(ScenarioError, match=message):
        settings_from_args(args)


# --------------------------------------------------------------------------- a real router


class Router:
    """``mtst router`` in a subprocess (optionally inside a network namespace)."""

    def __init__(self, listen: str, *extra: str, netns: str | None = None, env: dict | None = None):
        cmd = [sys.executable, "-m", "services.cli", "router", "--listen", listen, *extra]
        if netns:
            cmd = ["ip", "netns", "exec", netns, *cmd]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env=env or clean_env(), start_new_session=True)
        self.lines: "queue.Queue[str]" = queue.Queue()
        self.log: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        deadline = time.monotonic() + 30
        while True:
            try:
                line = self.lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                self.stop()
                pytest.fail("router did not start:\n" + "".join(self.log))
            if line.startswith("router ready"):
                return
            if self.proc.poll() is not None and self.lines.empty():
                pytest.fail("router exited:\n" + "".join(self.log))

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.log.append(line)
            self.lines.put(line)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def client(endpoint: str, **security) -> zenoh.Session:
    from shared.bus import BusSettings, open_session

    return open_session(BusSettings(mode="client", connect=(endpoint,), **security))


def refused(endpoint: str, **security) -> bool:
    import zenoh

    try:
        client(endpoint, **security).close()
    except zenoh.ZError:
        return True
    return False


def test_tls_client_must_trust_the_router_ca(pki):
    port = free_tcp_port()
    with Router(f"tls/127.0.0.1:{port}", "--tls-cert", pki["cert"], "--tls-key", pki["key"]):
        ep = f"tls/localhost:{port}"
        got: "queue.Queue[str]" = queue.Queue()
        with client(ep, tls_root_ca=pki["ca"]) as sub, client(ep, tls_root_ca=pki["ca"]) as pub:
            sub.declare_subscriber("mtst/tls/**", lambda s: got.put(s.payload.to_string()))
            deadline = time.monotonic() + 10
            while got.empty() and time.monotonic() < deadline:  # until the subscription has propagated
                pub.put("mtst/tls/x", "over tls")
                time.sleep(0.1)
            assert got.get(timeout=1) == "over tls"
        assert refused(ep, tls_root_ca=pki["other_ca"]), "a client trusting another CA was let in"
        assert refused(f"tcp/127.0.0.1:{port}"), "plain TCP reached the TLS listener"


def test_wrong_credentials_are_refused(users):
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    with Router(ep, "--auth-dictionary", users["dictionary"]):
        assert refused(ep, user="uav1", password_file=users["wrong"]), "a wrong password was accepted"
        assert refused(ep, user="uav1", password_file=users["uav2"]), "another identity's password was accepted"
        assert refused(ep, user="nobody", password_file=users["uav1"]), "an unknown user was accepted"
        assert refused(ep, user="uav", password_file=users["uav1"]), "the old shared user was accepted"
        assert refused(ep), "a client without credentials was accepted"
        client(ep, user="uav1", password_file=users["uav1"]).close()


# --------------------------------------------------------------------------- the ACL rogue test
#
# A router with the shipped ACL (deploy/security/acl.json5, the default fleet) and make_pki.sh's users.
# Every key shared/keys.py builds, for 10 UAVs (uav10 is not in the fleet) and every process name
# and host key, is tried by every identity: its own keys must reach an observer subscribed to
# mtst/**, nothing else it puts, deletes, declares as a liveliness token or answers as a queryable
# may. A marker on its own key, sent after the forbidden ones over the same session and router,
# shows that anything let through would have arrived first.

RUN = "rogue"
FLEET = range(1, 10)


def key_universe(k) -> tuple[set[str], set[str]]:
    """(keys to put, liveliness keys): every concrete key of shared/keys.py for UAVs 1-10 and every name."""
    from shared import messages as m
    from shared.keys import uav_node

    uavs = range(1, 11)
    nodes = [uav_node(i) for i in uavs] + ["gcs", "netem", "world", "launcher", "observer"]
    participants = nodes + [f"tracker{i}" for i in uavs]
    hosts = participants + [f"{kind}-{i}" for kind in ("agents", "trackers") for i in uavs]
    hosts += ["agents-1_2", "agents-2_3", "agents-1_2_3_4_5_6_7_8_9", "trackers-1_2_3_4_5", "trackers-6_7_8_9",
              "trackers-1_2_3_4_5_6_7_8_9", "trackers-1_2_3_4", "trackers-5_6_7_8_9"]
    puts = {k.clock(m.Phase.UAV), k.clock(m.Phase.NETWORK), k.uav_states(), k.target_truth(1), k.target_truth(2),
            k.world_alive(), k.run_end(), k.run_progress(), k.run_stop(), f"{k.prefix}/gcs/mission/1"}
    puts |= {k.run_counts(h) for h in hosts} | {k.phase_done(p) for p in participants}
    puts |= {k.phase_done_batch(h) for h in hosts} | {k.heartbeat(h) for h in hosts}
    for i in uavs:
        puts |= {k.uav_status(i), k.coop_event(i), k.tracker_report(i)}
    for n in nodes:
        puts |= {k.net_tx(n), k.net_rx(n)}
    tokens = {k.world_alive()} | {k.participant_token(ph, p) for ph in m.Phase for p in participants}
    return puts | tokens, tokens


def own_keys(k, user: str, puts: set[str]) -> tuple[set[str], set[str]]:
    """(keys ``user`` may put, keys it may hold a token on), as the services build them (issue 27's table)."""
    from shared import messages as m
    from shared.keys import uav_node

    def under(*heads: str) -> set[str]:
        return {key for key in puts if key.startswith(tuple(f"{k.prefix}/{h}" for h in heads))}

    uav = m.Phase.UAV
    if user == "world":
        return (under("clock/", "world/", "net/rx/") | {k.run_end(), k.run_progress(), k.run_stop()},
                {k.world_alive()})
    if user == "launcher":
        return {k.run_stop()}, set()
    if user == "gcs":
        return ({k.net_tx("gcs"), k.phase_done("gcs"), k.heartbeat("gcs"), k.run_counts("gcs"), k.run_stop()}
                | under("gcs/mission/"), {k.participant_token(uav, "gcs")})
    if user == "netem":
        return (under("net/rx/") | {k.phase_done("netem"), k.heartbeat("netem"), k.run_counts("netem")},
                {k.participant_token(m.Phase.NETWORK, "netem")})
    if user.startswith("uav"):
        i = int(user[3:])
        node = uav_node(i)
        return ({k.uav_status(i), k.coop_event(i), k.net_tx(node), k.phase_done(node), k.heartbeat(node),
                 k.run_counts(f"agents-{i}")}, {k.participant_token(uav, node)})
    if user.startswith("trackers-"):
        ids = [int(x) for x in user.split("-", 1)[1].split("_")]
        return ({k.tracker_report(i) for i in ids} | {k.phase_done(f"tracker{i}") for i in ids}
                | {k.phase_done_batch(user), k.heartbeat(user), k.run_counts(user)},
                {k.participant_token(uav, f"tracker{i}") for i in ids})
    assert user == "observer", user
    return set(), set()


@pytest.fixture(scope="module")
def acl_router(users):
    """`mtst router` with the shipped ACL and the identities' dictionary, on 127.0.0.1."""
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    with Router(ep, "--auth-dictionary", users["dictionary"], "--acl", str(ACL)):
        yield ep


class Watch:
    """An observer session subscribed to mtst/** (samples) and its liveliness tokens; what it received."""

    def __init__(self, ep: str, users: dict[str, str]):
        import zenoh

        self.got: "queue.Queue[tuple[str, str, str]]" = queue.Queue()
        self.session = client(ep, user="observer", password_file=users["observer"])
        def kind(s: zenoh.Sample) -> str:
            return "put" if s.kind == zenoh.SampleKind.PUT else "delete"

        self.session.declare_subscriber(
            "mtst/**", lambda s: self.got.put((kind(s), str(s.key_expr),
                                               s.payload.to_bytes().decode("utf-8", "replace"))))
        self.session.liveliness().declare_subscriber(
            "mtst/**", lambda s: self.got.put(("token" if s.kind == zenoh.SampleKind.PUT else "token-gone",
                                               str(s.key_expr), "")))
        self.seen: list[tuple[str, str, str]] = []

    def wait_for(self, want: set[tuple[str, str, str]], resend, timeout: float = 10.0) -> None:
        """Until every (kind, key, payload) of ``want`` arrived; ``resend(missing)`` every 0.2 s."""
        deadline = time.monotonic() + timeout
        next_send = 0.0
        while not want <= set(self.seen):
            now = time.monotonic()
            if now > deadline:
                pytest.fail(f"never arrived: {sorted(want - set(self.seen))[:10]}")
            if now >= next_send:
                resend(want - set(self.seen))
                next_send = now + 0.2
            try:
                self.seen.append(self.got.get(timeout=0.05))
            except queue.Empty:
                pass

    def drain(self, settle_s: float = 0.3) -> list[tuple[str, str, str]]:
        time.sleep(settle_s)
        while not self.got.empty():
            self.seen.append(self.got.get())
        return self.seen

    def close(self) -> None:
        self.session.close()


def _put_all(session, want) -> None:
    for kind, key, payload in want:
        if kind == "put":
            session.put(key, payload)


@pytest.mark.parametrize("user", IDENTITIES)
def test_acl_each_identity_publishes_only_its_own_keys(acl_router, users, user):
    """Positive: all of ``user``'s keys and tokens get through. Rogue: nothing on any other key does."""
    from shared.keys import Keys

    k = Keys(RUN)
    everything, token_keys = key_universe(k)
    own_put, own_token = own_keys(k, user, everything)
    assert own_put <= everything and own_token <= token_keys
    watch = Watch(acl_router, users)
    try:
        with client(acl_router, user=user, password_file=users[user]) as me:
            # Its own keys, each with its own payload, and its own tokens, all arrive.
            want = {("put", key, f"own {user}") for key in own_put}
            held = [me.liveliness().declare_token(key) for key in sorted(own_token)]
            want |= {("token", key, "") for key in own_token}
            if want:
                watch.wait_for(want, lambda missing: _put_all(me, missing))
            # Everything else: put and delete on every other key, a token on every other key
            # (liveliness or not), a queryable answering for the whole run.
            forbidden = sorted(everything - own_put)
            for key in forbidden:
                me.put(key, f"forged by {user}")
                me.delete(key)
            held += [me.liveliness().declare_token(key) for key in sorted(everything - own_token)]
            answers = me.declare_queryable(f"{k.prefix}/**", lambda q: q.reply(k.run_stop(), f"forged by {user}"))
            # A marker after them on the same session: once it arrived, anything let through would have.
            if own_put:
                marker = min(own_put)
                watch.wait_for({("put", marker, "marker")}, lambda _m: me.put(marker, "marker"))
            else:  # the observer has no key of its own: a round trip through the router instead (on a key
                # none of its own tokens match: zenoh-python blocks on more than 256 local replies)
                list(me.liveliness().get(f"{k.prefix}/no-such-key/**", timeout=2))
                time.sleep(0.2)
            replies = [r.ok.payload.to_string() for r in watch.session.get(k.run_stop(), timeout=1) if r.ok]
            seen = watch.drain()
            answers.undeclare()
            for t in held:
                t.undeclare()
    finally:
        watch.close()
    leaked = [s for s in seen if s[0] in ("put", "delete") and s[1] not in own_put]
    assert not leaked, f"{user}: {len(leaked)} forbidden publications reached the subscriber: {leaked[:10]}"
    assert not [s for s in seen if "forged" in s[2]], seen
    tokens = {key for kind, key, _ in seen if kind == "token"}
    assert tokens == own_token, f"{user}: tokens {sorted(tokens - own_token)[:10]} got through"
    assert not replies, f"{user}'s queryable answered: {replies}"
    # What got through is exactly its own keys (their puts and deletes), nothing more.
    assert {key for kind, key, _ in seen if kind in ("put", "delete")} == own_put


def test_acl_rogue_uav1_wildcards_and_stop(acl_router, users):
    """A client logged in as uav1 forges what the external check got through (uav2's PhaseDone,
    a run/stop 'completed', net/**) and tries wildcard keys; the observer sees only its marker.
    The launcher's run/stop and the world's clock do get through."""
    from shared import codec
    from shared import messages as m
    from shared.keys import Keys

    k = Keys(RUN)
    watch = Watch(acl_router, users)
    try:
        with client(acl_router, user="uav1", password_file=users["uav1"]) as rogue, \
                client(acl_router, user="launcher", password_file=users["launcher"]) as launcher, \
                client(acl_router, user="world", password_file=users["world"]) as world:
            warm = ("put", k.uav_status(1), "warm-up")
            watch.wait_for({warm}, lambda _m: rogue.put(k.uav_status(1), "warm-up"))
            done2 = codec.encode(m.PhaseDone(participant="uav2", phase=m.Phase.UAV, tick=1, sim_time_ns=0))
            stop = codec.encode(m.StopRequest(reason=m.EndReason.COMPLETED, detail="forged"))
            for _ in range(50):
                rogue.put(k.phase_done("uav2"), done2)
                rogue.put(k.phase_done_batch("agents-1_2"), done2)
                rogue.put(k.run_stop(), stop)
            for key in (k.uav_status("*"), k.phase_done("*"), k.net_rx("*"), k.net_tx("*"), k.run_counts("*"),
                        k.heartbeat("*"), "mtst/*/run/stop", "mtst/*/barrier/done/uav2", f"{k.prefix}/**",
                        "mtst/**", f"{k.prefix}/uav/*/status", f"{k.prefix}/net/**"):
                rogue.put(key, "forged wildcard")
            tokens = [rogue.liveliness().declare_token(key) for key in (
                k.participant_token(m.Phase.UAV, "uav2"), k.participant_token(m.Phase.UAV, "uav10"),
                f"{k.prefix}/barrier/participant/**", k.world_alive())]
            watch.wait_for({("put", k.uav_status(1), "marker")}, lambda _m: rogue.put(k.uav_status(1), "marker"))
            seen = watch.drain()
            assert [s for s in seen if s[0] != "put" or s[1] != k.uav_status(1)] == [], seen
            # The launcher may stop the run, the world publish its clock.
            stop_ok = codec.encode(m.StopRequest(reason=m.EndReason.INTERRUPTED, detail="launcher"))
            got_stop: "queue.Queue[bytes]" = queue.Queue()
            sub = watch.session.declare_subscriber(k.run_stop(), lambda s: got_stop.put(s.payload.to_bytes()))
            deadline = time.monotonic() + 10
            while got_stop.empty() and time.monotonic() < deadline:
                launcher.put(k.run_stop(), stop_ok)
                time.sleep(0.1)
            assert codec.decode(m.StopRequest, got_stop.get(timeout=1)).detail == "launcher"
            sub.undeclare()
            watch.wait_for({("put", k.clock(m.Phase.UAV), "world clock")},
                           lambda _m: world.put(k.clock(m.Phase.UAV), "world clock"))
            for t in tokens:
                t.undeclare()
    finally:
        watch.close()


# --------------------------------------------------------------------------- hosts as network namespaces


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


class Hosts:
    """Namespaces <p>-a, <p>-b, <p>-c on one bridge (in namespace <p>-sw), addresses SUBNET.1-3."""

    def __init__(self):
        self.prefix = f"mtst{os.getpid() % 100000}"
        self.names = {h: f"{self.prefix}-{h}" for h in "abc"}
        self.addr = {h: f"{SUBNET}.{i}" for i, h in enumerate("abc", 1)}
        self.procs: list[subprocess.Popen] = []
        self.created: list[str] = []

    def setup(self) -> None:
        sw = f"{self.prefix}-sw"
        self._add(sw)
        _ip("netns", "exec", sw, "ip", "link", "add", "br0", "type", "bridge")
        _ip("netns", "exec", sw, "ip", "link", "set", "br0", "up")
        for h, ns in self.names.items():
            self._add(ns)
            port = f"{self.prefix}{h}"  # the bridge port, inside the switch namespace
            _ip("link", "add", port, "netns", sw, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("netns", "exec", sw, "ip", "link", "set", port, "master", "br0", "up")
            _ip("netns", "exec", ns, "ip", "addr", "add", f"{self.addr[h]}/24", "dev", "eth0")
            _ip("netns", "exec", ns, "ip", "link", "set", "eth0", "up")

    def _add(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self.created.append(ns)
        _ip("netns", "exec", ns, "ip", "link", "set", "lo", "up")

    def spawn(self, host: str, args: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
        fh = open(log, "wb")
        p = subprocess.Popen(["ip", "netns", "exec", self.names[host], sys.executable, "-m", "services.cli", *args],
                             cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, env=env or clean_env(),
                             start_new_session=True)
        fh.close()
        self.procs.append(p)
        return p

    def stop_processes(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs.clear()

    def teardown(self) -> None:
        self.stop_processes()
        for ns in reversed(self.created):
            # Whatever this test started and is still inside (a launcher's children), by pid.
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except (OSError, ValueError):
                    pass
            _ip("netns", "del", ns, check=False)


@pytest.fixture(scope="module")
def hosts():
    if not sys.platform.startswith("linux") or os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.fail("the multi-host tests need Linux, root and iproute2 (network namespaces); run them as root")
    h = Hosts()
    try:
        h.setup()
    except subprocess.CalledProcessError as exc:
        h.teardown()
        pytest.fail(f"cannot create network namespaces here: {exc.stderr.strip()}")
    yield h
    h.teardown()


@pytest.fixture
def net(hosts):
    """The hosts, with whatever a test started there stopped when it ends."""
    yield hosts
    hosts.stop_processes()


def short_hover(tmp: Path) -> Path:
    """hover.yaml with 4 UAVs and a small square: about 26 s of simulated time."""
    data = yaml.safe_load((ROOT / "scenarios" / "hover.yaml").read_text())
    data["name"] = "hover-multihost"
    data["uavs"]["count"] = 4
    data["timing"]["duration_s"] = 60
    data["mission"].update(altitude_m=3, square_side_m=4, hover_s=0.5)
    path = tmp / "hover-multihost.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _wait(p: subprocess.Popen, timeout: float, log: Path) -> int:
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail(f"{' '.join(p.args[4:8])} did not finish in {timeout:g} s; log:\n{log.read_text()[-3000:]}")


def _metrics(out: Path, log: Path) -> dict:
    path = out / "metrics.json"
    assert path.exists(), f"no metrics.json; log:\n{log.read_text()[-3000:]}"
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    return short_hover(tmp_path_factory.mktemp("scenario"))


@pytest.fixture(scope="module")
def single_host(hosts, scenario, tmp_path_factory) -> dict:
    """The reference: the whole run on one host (namespace A, its own loopback)."""
    d = tmp_path_factory.mktemp("single")
    log = d / "run.log"
    p = hosts.spawn("a", ["run", str(scenario), "--out", str(d / "out"), "--quiet", "--run-id", "single"], log)
    assert _wait(p, 120, log) == 0, log.read_text()[-3000:]
    met = _metrics(d / "out", log)
    assert met["end_reason"] == "completed", met
    return met


@pytest.mark.slow
@pytest.mark.long  # make test spreads a run over hosts in test_two_hosts_launcher_router
def test_three_hosts_match_one_host(net, scenario, single_host, tmp_path):
    """Host A: `mtst router` and `mtst run --only world`; B: agents 1-2; C: agents 3-4."""
    a = net.addr["a"]
    ep = f"tcp/{a}:7447"
    router = net.spawn("a", ["router", "--listen", f"tcp/{a}:7447"], tmp_path / "router.log")
    _wait_tcp(net, "a", a, 7447, router, tmp_path / "router.log")
    common = ["--connect", ep, "--run-id", "three", "--quiet"]
    b = net.spawn("b", ["run", str(scenario), "--only", "agents", "--uav-ids", "1-2", "--out",
                          str(tmp_path / "b"), *common], tmp_path / "b.log")
    c = net.spawn("c", ["run", str(scenario), "--only", "agents", "--uav-ids", "3-4", "--out",
                          str(tmp_path / "c"), *common], tmp_path / "c.log")
    w = net.spawn("a", ["run", str(scenario), "--only", "world", "--out", str(tmp_path / "a"), *common],
                    tmp_path / "a.log")
    assert _wait(w, 120, tmp_path / "a.log") == 0, (tmp_path / "a.log").read_text()[-3000:]
    for p, name in ((b, "b"), (c, "c")):
        assert _wait(p, 30, tmp_path / f"{name}.log") == 0, (tmp_path / f"{name}.log").read_text()[-3000:]
    met = _metrics(tmp_path / "a", tmp_path / "a.log")
    assert met["end_reason"] == "completed", met
    assert met["state_digest"] == single_host["state_digest"]
    assert sorted(met["barrier"]["participants"]) == ["uav1", "uav2", "uav3", "uav4"]
    # The agents really ran on B and C.
    assert sorted(p.name for p in (tmp_path / "b" / "logs").iterdir()) == ["uav1.log", "uav2.log"]
    assert sorted(p.name for p in (tmp_path / "c" / "logs").iterdir()) == ["uav3.log", "uav4.log"]


@pytest.mark.slow
def test_two_hosts_launcher_router(net, scenario, single_host, tmp_path):
    """Host A: `mtst run --only router,world --router-port 7448`; B: every agent."""
    a = net.addr["a"]
    common = ["--run-id", "two", "--quiet"]
    w = net.spawn("a", ["run", str(scenario), "--only", "router,world", "--router-port", "7448",
                          "--out", str(tmp_path / "a"), *common], tmp_path / "a.log")
    # `mtst run --only agents` opens a Zenoh client session at once: the router must be up.
    _wait_tcp(net, "a", a, 7448, w, tmp_path / "a.log")
    b = net.spawn("b", ["run", str(scenario), "--only", "agents", "--connect", f"tcp/{a}:7448",
                          "--out", str(tmp_path / "b"), *common], tmp_path / "b.log")
    assert _wait(w, 120, tmp_path / "a.log") == 0, (tmp_path / "a.log").read_text()[-3000:]
    assert _wait(b, 30, tmp_path / "b.log") == 0, (tmp_path / "b.log").read_text()[-3000:]
    met = _metrics(tmp_path / "a", tmp_path / "a.log")
    assert met["end_reason"] == "completed", met
    assert met["state_digest"] == single_host["state_digest"]


@pytest.mark.slow
@pytest.mark.long  # make test checks TLS, the passwords and the ACL against a real router above
def test_secure_hosts_match_one_host(net, scenario, single_host, pki, users, tmp_path):
    """TLS, user/password and the per-identity ACL; every service a Zenoh client of the router on A.

    The services are started directly (`mtst world`, `mtst agent`), each as its own
    identity: `mtst run` would pass its one user on to every service it starts.
    """
    a = net.addr["a"]
    ep = f"tls/{a}:7447"
    router = net.spawn("a", ["router", "--listen", ep, "--tls-cert", pki["cert"], "--tls-key", pki["key"],
                               "--auth-dictionary", users["dictionary"], "--acl", str(ACL)],
                         tmp_path / "router.log")
    _wait_tcp(net, "a", a, 7447, router, tmp_path / "router.log")
    bus = dict(MTST_ZENOH_CONNECT=ep, MTST_ZENOH_MODE="client", MTST_ZENOH_TLS_ROOT_CA=pki["ca"],
               MTST_RUN_ID="secure")
    # Each agent logs in as its own identity uav<i>, which may publish only that UAV's keys.
    agents = [net.spawn("b" if i <= 2 else "c", ["agent", str(scenario), "--uav-id", str(i)],
                          tmp_path / f"uav{i}.log",
                          env=clean_env(**bus, MTST_ZENOH_USER=f"uav{i}", MTST_ZENOH_PASSWORD_FILE=users[f"uav{i}"]))
              for i in range(1, 5)]
    w = net.spawn("a", ["world", str(scenario), "--out", str(tmp_path / "a")], tmp_path / "world.log",
                    env=clean_env(**bus, MTST_ZENOH_USER="world", MTST_ZENOH_PASSWORD_FILE=users["world"]))
    assert _wait(w, 120, tmp_path / "world.log") == 0, (tmp_path / "world.log").read_text()[-3000:]
    for i, p in enumerate(agents, 1):
        assert _wait(p, 30, tmp_path / f"uav{i}.log") == 0, (tmp_path / f"uav{i}.log").read_text()[-3000:]
    met = _metrics(tmp_path / "a", tmp_path / "world.log")
    assert met["end_reason"] == "completed", met
    assert met["state_digest"] == single_host["state_digest"]


def _wait_tcp(hosts: Hosts, host: str, addr: str, port: int, proc: subprocess.Popen, log: Path) -> None:
    """Until something listens on addr:port inside the host's namespace."""
    probe = (f"import socket,sys; s=socket.socket(); s.settimeout(0.5); "
             f"sys.exit(s.connect_ex(({addr!r}, {port})))")
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"{' '.join(proc.args[4:8])} exited: {log.read_text()}")
        if subprocess.run(["ip", "netns", "exec", hosts.names[host], sys.executable, "-c", probe]).returncode == 0:
            return
        time.sleep(0.2)
    pytest.fail(f"nothing listens on {addr}:{port}: {log.read_text()}")

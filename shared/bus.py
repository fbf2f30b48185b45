"""Zenoh session factory and the bus settings every service shares.

Settings come from the command line, then the environment
(``MTST_ZENOH_MODE``, ``MTST_ZENOH_CONNECT``, ``MTST_ZENOH_LISTEN``, comma
separated endpoints), then defaults. Multicast scouting is off unless asked
for: a run's processes find each other through the endpoints they are given.

Security for runs over several hosts (all optional, see docs/deployment.md):
TLS (``tls/HOST:PORT`` endpoints with a root CA, a certificate and its key),
user/password authentication (a user and a password file; a router checks
them against a dictionary file) and, on the router, an access-control file.
Each has a flag and an ``MTST_ZENOH_*`` variable (``SECURITY_ENV``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from typing import Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

ENV_MODE = "MTST_ZENOH_MODE"
ENV_CONNECT = "MTST_ZENOH_CONNECT"
ENV_LISTEN = "MTST_ZENOH_LISTEN"
ENV_RUN_ID = "MTST_RUN_ID"
ENV_TLS_ROOT_CA = "MTST_ZENOH_TLS_ROOT_CA"
ENV_TLS_CERT = "MTST_ZENOH_TLS_CERT"
ENV_TLS_KEY = "MTST_ZENOH_TLS_KEY"
ENV_TLS_MTLS = "MTST_ZENOH_TLS_MTLS"
ENV_USER = "MTST_ZENOH_USER"
ENV_PASSWORD_FILE = "MTST_ZENOH_PASSWORD_FILE"
ENV_AUTH_DICTIONARY = "MTST_ZENOH_AUTH_DICTIONARY"
ENV_ACL = "MTST_ZENOH_ACL"
ENV_CONFIG = "MTST_ZENOH_CONFIG"

# BusSettings field -> environment variable, for the security settings.
SECURITY_ENV = {
    "tls_root_ca": ENV_TLS_ROOT_CA,
    "tls_cert": ENV_TLS_CERT,
    "tls_key": ENV_TLS_KEY,
    "tls_mtls": ENV_TLS_MTLS,
    "user": ENV_USER,
    "password_file": ENV_PASSWORD_FILE,
    "auth_dictionary": ENV_AUTH_DICTIONARY,
    "acl_file": ENV_ACL,
    "config_file": ENV_CONFIG,
}


class BusSettings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: Literal["peer", "client", "router"] = Field("peer", description="Zenoh session mode")
    connect: tuple[str, ...] = Field((), description="Endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    listen: tuple[str, ...] = Field((), description="Endpoints to listen on")
    multicast_scouting: bool = Field(False, description="Discover peers by UDP multicast")
    # --- security (optional; see docs/deployment.md) ---
    tls_root_ca: str | None = Field(None, description="PEM file of the CA that signed the peers' TLS certificates")
    tls_cert: str | None = Field(None, description="PEM certificate of this process (a tls/ listener's, or "
                                                   "its client certificate with tls_mtls)")
    tls_key: str | None = Field(None, description="PEM private key of tls_cert")
    tls_mtls: bool = Field(False, description="Mutual TLS: both ends present certificates")
    user: str | None = Field(None, description="User name for Zenoh user/password authentication")
    password_file: str | None = Field(None, description="File whose first line is the password of user")
    auth_dictionary: str | None = Field(None, description="Router: file of user:password lines it accepts")
    acl_file: str | None = Field(None, description="Router: JSON5 file holding Zenoh's access_control object")
    config_file: str | None = Field(None, description="A Zenoh JSON5 config file the settings above are applied on")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for ep in v:
            proto, sep, rest = ep.partition("/")
            if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws") or not rest:
                raise ValueError(f"{ep!r} is not a Zenoh endpoint like tcp/HOST:PORT")
        return v

    @model_validator(mode="after")
    def _security(self) -> "BusSettings":
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("TLS: give both a certificate and its private key, or neither")
        if self.tls_mtls and self.tls_cert is None:
            raise ValueError("mutual TLS needs this process's certificate and key")
        if (self.user is None) != (self.password_file is None):
            raise ValueError("authentication: give both a user and a password file, or neither")
        for name in ("tls_root_ca", "tls_cert", "tls_key", "password_file", "auth_dictionary", "acl_file",
                     "config_file"):
            path = getattr(self, name)
            if path is not None and not os.path.isfile(path):
                raise ValueError(f"{name} {path!r} is not a readable file")
        return self


def _flag(v: str | None) -> bool:
    return (v or "").strip().lower() in ("1", "true", "yes", "on")


def _split(v: str | None) -> tuple[str, ...]:
    return tuple(x.strip() for x in (v or "").split(",") if x.strip())


def bus_settings(
    mode: str | None = None,
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    env: Mapping[str, str] | None = None,
    **security,
) -> BusSettings:
    """CLI values win over the environment, which wins over defaults.

    ``security`` takes the fields of ``SECURITY_ENV`` (None: from the environment).
    """
    env = os.environ if env is None else env
    unknown = set(security) - set(SECURITY_ENV)
    if unknown:
        raise TypeError(f"bus_settings: unknown settings {', '.join(sorted(unknown))}")
    sec: dict = {}
    for name, var in SECURITY_ENV.items():
        value = security.get(name)
        if name == "tls_mtls":
            sec[name] = bool(value) or _flag(env.get(var))
        else:
            sec[name] = value or env.get(var) or None
    return BusSettings(
        mode=mode or env.get(ENV_MODE) or "peer",
        connect=tuple(connect) if connect else _split(env.get(ENV_CONNECT)),
        listen=tuple(listen) if listen else _split(env.get(ENV_LISTEN)),
        **sec,
    )


def read_password(path: str) -> str:
    with open(path, encoding="utf-8") as fh:
        line = fh.readline().rstrip("\r\n")
    if not line:
        raise ValueError(f"password file {path!r} is empty")
    return line


def zenoh_config(s: BusSettings) -> zenoh.Config:
    conf = zenoh.Config.from_file(s.config_file) if s.config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(s.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(s.multicast_scouting))
    if s.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(s.connect)))
    if s.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(s.listen)))
    elif s.mode == "peer":
        # Peers listen on an ephemeral loopback-or-any port so that gossip can
        # connect them directly to each other (one hop instead of two).
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/0.0.0.0:0"]))
    _security_config(conf, s)
    return conf


def _security_config(conf: zenoh.Config, s: BusSettings) -> None:
    tls = "transport/link/tls"
    if s.tls_root_ca:
        conf.insert_json5(f"{tls}/root_ca_certificate", json.dumps(s.tls_root_ca))
    if s.tls_cert:
        # The same certificate serves this process's tls/ listeners and, with
        # mutual TLS, authenticates it where it connects.
        conf.insert_json5(f"{tls}/listen_certificate", json.dumps(s.tls_cert))
        conf.insert_json5(f"{tls}/listen_private_key", json.dumps(s.tls_key))
        conf.insert_json5(f"{tls}/connect_certificate", json.dumps(s.tls_cert))
        conf.insert_json5(f"{tls}/connect_private_key", json.dumps(s.tls_key))
    if s.tls_mtls:
        conf.insert_json5(f"{tls}/enable_mtls", "true")
    auth = "transport/auth/usrpwd"
    if s.user:
        conf.insert_json5(f"{auth}/user", json.dumps(s.user))
        conf.insert_json5(f"{auth}/password", json.dumps(read_password(s.password_file)))
    if s.auth_dictionary:
        conf.insert_json5(f"{auth}/dictionary_file", json.dumps(s.auth_dictionary))
    if s.acl_file:
        with open(s.acl_file, encoding="utf-8") as fh:
            text = fh.read()
        try:
            conf.insert_json5("access_control", text)
        except Exception as exc:  # zenoh raises ZError; name the file
            raise ValueError(f"access-control file {s.acl_file!r}: {exc}") from None


def open_session(s: BusSettings) -> zenoh.Session:
    zenoh.try_init_log_from_env()
    return zenoh.open(zenoh_config(s))


def add_bus_arguments(parser) -> None:
    """The bus options every service command accepts."""
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help=f"Zenoh endpoint to connect to, e.g. tcp/HOST:7447 (repeatable; env {ENV_CONNECT})")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help=f"Zenoh endpoint to listen on (repeatable; env {ENV_LISTEN})")
    parser.add_argument("--mode", choices=["peer", "client"], default=None,
                        help=f"Zenoh session mode (default peer; env {ENV_MODE})")
    parser.add_argument("--run-id", default=None, help=f"Run id, the key prefix mtst/<run-id>/ (env {ENV_RUN_ID})")
    add_security_arguments(parser)


def add_security_arguments(parser, router: bool = False) -> None:
    """TLS and authentication options (every service); ``router``: also the router-only ones."""
    g = parser.add_argument_group("security (multi-host runs; see docs/deployment.md)")
    g.add_argument("--tls-root-ca", metavar="PEM", default=None,
                   help=f"CA certificate that signed the router's/peers' TLS certificates (env {ENV_TLS_ROOT_CA})")
    g.add_argument("--tls-cert", metavar="PEM", default=None,
                   help=f"this process's TLS certificate (tls/ listener; client certificate with --tls-mtls) "
                        f"(env {ENV_TLS_CERT})")
    g.add_argument("--tls-key", metavar="PEM", default=None, help=f"private key of --tls-cert (env {ENV_TLS_KEY})")
    g.add_argument("--tls-mtls", action="store_true", default=None,
                   help=f"mutual TLS: both ends present certificates (env {ENV_TLS_MTLS}=1)")
    g.add_argument("--zenoh-user", metavar="USER", default=None,
                   help=f"user for Zenoh user/password authentication (env {ENV_USER})")
    g.add_argument("--zenoh-password-file", metavar="FILE", default=None,
                   help=f"file holding the user's password on its first line (env {ENV_PASSWORD_FILE})")
    g.add_argument("--zenoh-config", metavar="JSON5", default=None,
                   help=f"a Zenoh config file the options above are applied on (env {ENV_CONFIG})")
    if router:
        g.add_argument("--auth-dictionary", metavar="FILE", default=None,
                       help=f"accept only the users of this file of user:password lines (env {ENV_AUTH_DICTIONARY})")
        g.add_argument("--acl", metavar="JSON5", default=None,
                       help=f"access-control rules: a file holding Zenoh's access_control object "
                            f"(e.g. deploy/security/acl.json5; env {ENV_ACL})")


def security_from_args(args) -> dict:
    """The security settings given on the command line (None where not given)."""
    return {
        "tls_root_ca": getattr(args, "tls_root_ca", None),
        "tls_cert": getattr(args, "tls_cert", None),
        "tls_key": getattr(args, "tls_key", None),
        "tls_mtls": getattr(args, "tls_mtls", None),
        "user": getattr(args, "zenoh_user", None),
        "password_file": getattr(args, "zenoh_password_file", None),
        "config_file": getattr(args, "zenoh_config", None),
        "auth_dictionary": getattr(args, "auth_dictionary", None),
        "acl_file": getattr(args, "acl", None),
    }


def settings_from_args(args) -> BusSettings:
    """Bus settings of a service command; a bad value is a ScenarioError (the CLI prints it, no traceback)."""
    from shared.scenario import ScenarioError

    try:
        return bus_settings(mode=getattr(args, "mode", None), connect=args.connect, listen=args.listen,
                            **security_from_args(args))
    except ValidationError as exc:
        msgs = "; ".join(e["msg"].removeprefix("Value error, ") for e in exc.errors())
        raise ScenarioError(f"bus settings: {msgs}") from None


def run_id_from_args(args, default: str = "default") -> str:
    return args.run_id or os.environ.get(ENV_RUN_ID) or default

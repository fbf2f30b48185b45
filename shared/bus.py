"""Zenoh session factory and the bus settings every service shares.

Settings come from the command line, then the environment
(``MTST_ZENOH_MODE``, ``MTST_ZENOH_CONNECT``, ``MTST_ZENOH_LISTEN``, comma
separated endpoints), then defaults. Multicast scouting is off unless asked
for: a run's processes find each other through the endpoints they are given.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from typing import Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

ENV_MODE = "MTST_ZENOH_MODE"
ENV_CONNECT = "MTST_ZENOH_CONNECT"
ENV_LISTEN = "MTST_ZENOH_LISTEN"
ENV_RUN_ID = "MTST_RUN_ID"


class BusSettings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: Literal["peer", "client", "router"] = Field("peer", description="Zenoh session mode")
    connect: tuple[str, ...] = Field((), description="Endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    listen: tuple[str, ...] = Field((), description="Endpoints to listen on")
    multicast_scouting: bool = Field(False, description="Discover peers by UDP multicast")

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for ep in v:
            proto, sep, rest = ep.partition("/")
            if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws") or not rest:
                raise ValueError(f"{ep!r} is not a Zenoh endpoint like tcp/HOST:PORT")
        return v


def _split(v: str | None) -> tuple[str, ...]:
    return tuple(x.strip() for x in (v or "").split(",") if x.strip())


def bus_settings(
    mode: str | None = None,
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    env: Mapping[str, str] | None = None,
) -> BusSettings:
    """CLI values win over the environment, which wins over defaults."""
    env = os.environ if env is None else env
    return BusSettings(
        mode=mode or env.get(ENV_MODE) or "peer",
        connect=tuple(connect) if connect else _split(env.get(ENV_CONNECT)),
        listen=tuple(listen) if listen else _split(env.get(ENV_LISTEN)),
    )


def zenoh_config(s: BusSettings) -> zenoh.Config:
    conf = zenoh.Config()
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
    return conf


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


def settings_from_args(args) -> BusSettings:
    return bus_settings(mode=args.mode, connect=args.connect, listen=args.listen)


def run_id_from_args(args, default: str = "default") -> str:
    return args.run_id or os.environ.get(ENV_RUN_ID) or default

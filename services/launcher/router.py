"""``mtst router``: a Python Zenoh session in router mode stands in for zenohd.

With security settings (TLS certificate, a user/password dictionary, an
access-control file; see docs/deployment.md) it is the checkpoint of a
multi-host run: clients that cannot authenticate are refused, and only the
users the ACL names may publish the keys it reserves.
"""

from __future__ import annotations

import logging
import signal
import threading

from shared.bus import BusSettings, open_session

log = logging.getLogger("mtst.launcher.router")


def serve_router(listen: list[str], connect: list[str], settings: BusSettings | None = None) -> int:
    """``settings``: security options (its mode, listen and connect are replaced by the arguments)."""
    base = settings.model_dump() if settings is not None else {}
    base.update(mode="router", listen=tuple(listen), connect=tuple(connect))
    settings = BusSettings(**base)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with open_session(settings) as session:
        extras = [what for what, on in (("TLS", settings.tls_cert), ("mTLS", settings.tls_mtls),
                                        ("user/password auth", settings.auth_dictionary),
                                        ("access control", settings.acl_file)) if on]
        log.info("zenoh router %s listening on %s%s", session.info.zid(), ", ".join(listen),
                 f" ({', '.join(extras)})" if extras else "")
        print(f"router ready on {', '.join(listen)}", flush=True)
        stop.wait()
    return 0

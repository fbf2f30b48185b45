"""``mtst router``: a Python Zenoh session in router mode stands in for zenohd."""

from __future__ import annotations

import logging
import signal
import threading

from shared.bus import BusSettings, open_session

log = logging.getLogger("mtst.router")


def serve_router(listen: list[str], connect: list[str]) -> int:
    settings = BusSettings(mode="router", listen=tuple(listen), connect=tuple(connect))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with open_session(settings) as session:
        log.info("zenoh router %s listening on %s", session.info.zid(), ", ".join(listen))
        print(f"router ready on {', '.join(listen)}", flush=True)
        stop.wait()
    return 0

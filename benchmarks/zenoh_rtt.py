"""Raw Zenoh round trip between two processes, through the same kind of router a run uses.

``python benchmarks/zenoh_rtt.py --connect tcp/127.0.0.1:PORT`` starts an echo
process and measures N ping-pongs of a UavState-sized payload.
"""

import argparse
import subprocess
import sys
import threading
import time

import numpy as np

from shared.bus import bus_settings, open_session

PAYLOAD = bytes(192)


def echo(connect: str, mode: str) -> None:
    with open_session(bus_settings(mode=mode, connect=[connect])) as s:
        pub = s.declare_publisher("bench/pong")
        done = threading.Event()
        s.declare_subscriber("bench/ping", lambda smp: pub.put(smp.payload.to_bytes()))
        s.declare_subscriber("bench/stop", lambda smp: done.set())
        token = s.liveliness().declare_token("bench/echo")  # noqa: F841 (held)
        done.wait()


def measure(connect: str, mode: str, n: int = 2000) -> np.ndarray:
    proc = subprocess.Popen([sys.executable, __file__, "--echo", "--connect", connect, "--mode", mode])
    try:
        with open_session(bus_settings(mode=mode, connect=[connect])) as s:
            ready = threading.Event()
            s.liveliness().declare_subscriber("bench/echo", lambda smp: ready.set(), history=True)
            if not ready.wait(30):
                raise RuntimeError("echo process did not come up")
            got = threading.Event()
            s.declare_subscriber("bench/pong", lambda smp: got.set())
            pub = s.declare_publisher("bench/ping")
            time.sleep(0.5)  # let gossip connect the peers directly before timing
            rtt = []
            for i in range(n + 100):
                got.clear()
                t = time.perf_counter()
                pub.put(PAYLOAD)
                if not got.wait(5):
                    raise RuntimeError("no pong within 5 s")
                if i >= 100:
                    rtt.append(time.perf_counter() - t)
            s.put("bench/stop", b"")
    finally:
        proc.wait(timeout=10)
    return np.array(rtt) * 1e3


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--mode", default="peer")
    ap.add_argument("--echo", action="store_true")
    ap.add_argument("-n", type=int, default=2000)
    a = ap.parse_args()
    if a.echo:
        echo(a.connect, a.mode)
    else:
        r = measure(a.connect, a.mode, a.n)
        print(f"zenoh rtt ({a.mode}): p50 {np.percentile(r, 50):.3f} ms, p99 {np.percentile(r, 99):.3f} ms")

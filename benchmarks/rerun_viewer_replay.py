"""What a live stream costs the web viewer, without a run: a captured live stream (the
``live.rrd`` that ``benchmarks/rerun_live_latency.py`` leaves, what the relay forwarded) is sent
again into a Rerun relay (``rerun --serve-web``) at its own pace (the row ids' wall times, times
``--speed``), with the web viewer open on it in headless Chromium, and the viewer's state is read
every 2 s (tests/webviewer.py): the newest ``sim_time`` it has ingested, its play state, the
page's animation frames per second (about 60 while the viewer has time to spare) and the CPU
Chromium used.

Latency: the wall time at which the viewer holds data of simulated time t minus the wall time at
which the replay sent it. Ingest: over the last two thirds of the replay, the chunks (Rerun
messages) and simulated seconds the viewer took in per wall second; and the wall time from the
replay's start until the viewer held all of it (a replay faster than the viewer can take in
measures what it can). ``--drop`` / ``--drop-exact``
leave entities out (by path prefix / whole path), to see what the viewer pays for. Prints one
JSON object.

    .venv/bin/python benchmarks/rerun_viewer_replay.py LIVE.rrd [--speed 2 | --rtf 0.5] [--drop world/camera/]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import quote

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", help="a captured live stream (rerun_live_latency.py's live.rrd)")
    ap.add_argument("--speed", type=float, default=1.0, help="replay this many times faster than captured")
    ap.add_argument("--rtf", type=float, default=None, help="pace by simulated time instead: this many simulated "
                    "seconds per wall second")
    ap.add_argument("--seconds", type=float, default=600.0, help="replay at most this much wall time [s]")
    ap.add_argument("--until", type=float, default=None, help="replay the chunks up to this simulated time [s]")
    ap.add_argument("--drop", nargs="*", default=[], help="leave out entities under these path prefixes")
    ap.add_argument("--drop-exact", nargs="*", default=[], help="leave out these entities (whole paths)")
    ap.add_argument("--thin", nargs="*", default=[], metavar="PREFIX=N",
                    help="keep every N-th timed chunk of each entity under PREFIX (a lower live rate)")
    ap.add_argument("--size", default="1600x1000", help="the browser window [px]")
    ap.add_argument("--out", default=None, help="folder for logs and the screenshot (default: a temporary one)")
    args = ap.parse_args()

    import pyarrow as pa
    import pyarrow.compute as pc
    import rerun as rr
    from rerun.chunk import RrdReader

    from shared.viz import ViewSpec, blueprint
    from tests.webviewer import RERUN, Chromium, free_port, stop_group

    out = Path(args.out or tempfile.mkdtemp(prefix="rerun-replay-"))
    out.mkdir(parents=True, exist_ok=True)
    r = RrdReader(args.rrd)
    static, timed = [], []
    thin = {k: int(v) for k, v in (x.split("=") for x in args.thin)}
    seen: dict[str, int] = {}
    for c in r.stream(store=r.recordings()[0]).to_chunks():
        e = c.entity_path.lstrip("/")
        if e in args.drop_exact or any(e.startswith(d) for d in args.drop):
            continue
        every = next((n for k, n in thin.items() if e.startswith(k)), 1)
        if every > 1 and not c.is_static:
            seen[e] = seen.get(e, 0) + 1
            if (seen[e] - 1) % every:
                continue
        rb = c.to_record_batch()
        if c.is_static or "sim_time" not in c.timeline_names:
            static.append(c)
            continue
        wall = min(int.from_bytes(x[:8], "big") for x in rb.column("rerun.controls.RowId").to_pylist()) / 1e9
        t = pc.max(rb.column("sim_time").cast(pa.int64())).as_py() / 1e9
        if args.until is not None and t > args.until:
            continue
        timed.append((t / args.rtf if args.rtf else wall / args.speed, t, c))
    timed.sort(key=lambda x: x[0])
    w0 = timed[0][0]
    web, grpc = free_port(), free_port()
    relay = f"rerun+http://127.0.0.1:{grpc}/relay"
    srv = subprocess.Popen([str(RERUN), "--serve-web", "--web-viewer-port", str(web), "--port", str(grpc)],
                           stdout=open(out / "relay.log", "wb"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                           start_new_session=True)
    width, height = map(int, args.size.split("x"))
    browser = None
    try:
        time.sleep(3.0)
        browser = Chromium(width, height, log=out / "chromium.log")
        browser.open(f"http://127.0.0.1:{web}/?url={quote(relay, safe='')}")
        t_open = time.monotonic()
        while not browser.viewer_ready() and time.monotonic() - t_open < 600:
            time.sleep(1.0)
        up_s = time.monotonic() - t_open
        browser.frames()
        rec_id = f"replay-{os.getpid()}"
        s = rr.RecordingStream("cf-uavs-mtst", recording_id=rec_id)
        s.set_sinks(rr.GrpcSink(relay))
        s.send_blueprint(blueprint(ViewSpec(bounds=(0, 0, 60, 50), n_uavs=1, search_map=True, cameras=[1],
                                            replans=True)), make_active=True, make_default=True)
        s.send_chunks(static)
        sent: list[tuple[float, float]] = []  # (wall, newest sim_time sent)

        def feed():
            start, newest = time.monotonic(), -1.0
            for wall, t, c in timed:
                due = start + (wall - w0)
                if due - start > args.seconds:
                    break
                time.sleep(max(0.0, due - time.monotonic()))
                s.send_chunks(c)
                newest = max(newest, t)
                sent.append((time.monotonic(), newest))
            s.flush()

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        store = f"Recording:cf-uavs-mtst:{rec_id}"
        polls = []  # (wall, newest sim_time held, play state, frames, CPU) while sending and 4 s after
        t_start, end_at, caught_up_s, newest = time.monotonic(), None, None, max(t for _, t, _ in timed)
        while caught_up_s is None and time.monotonic() - t_start < args.seconds + 300:
            time.sleep(2.0)
            if end_at is None and not feeder.is_alive():
                end_at = time.monotonic() + 4.0
            try:
                st = browser.viewer_state().get(store) or {}
                frames, cpu = browser.frames(), browser.cpu_s()
            except (RuntimeError, TimeoutError):
                continue
            rng = st.get("timelines", {}).get("sim_time")
            held_s = rng[1] / 1e9 if rng else -1.0
            if end_at is None or time.monotonic() <= end_at:
                polls.append((time.monotonic(), held_s, st.get("play_state"), frames, cpu))
            if end_at is not None and held_s >= newest:
                caught_up_s = time.monotonic() - t_start  # (to within the 2 s of a poll)
        browser.screenshot(out / "viewer.png")
    finally:
        if browser is not None:
            browser.close()
        stop_group(srv)
    sw, ss = np.array([x[0] for x in sent]), np.array([x[1] for x in sent])
    lat = np.array([w - sw[min(np.searchsorted(ss, t), len(ss) - 1)] for w, t, *_ in polls if t > 0])
    sims = np.sort([t for _, t, _ in timed])
    held = [(w, t) for w, t, *_ in polls if t > 0]
    ingest = None
    if len(held) > 4:
        (wa, ta), (wb, tb) = held[len(held) // 3], held[-1]
        ingest = {"chunks_per_s": round(float(np.searchsorted(sims, tb, "right") - np.searchsorted(sims, ta, "right"))
                                        / (wb - wa), 2),
                  "sim_s_per_s": round((tb - ta) / (wb - wa), 3)}
    dur = polls[-1][0] - polls[0][0] if len(polls) > 1 else 0.0
    print(json.dumps({
        "rrd": args.rrd, "speed": args.speed, "rtf": args.rtf, "until": args.until, "drop": args.drop, "drop_exact": args.drop_exact, "thin": args.thin, "window": args.size,
        "chunks": len(timed), "viewer_up_s": round(up_s, 1),
        "latency_s": {"median": round(float(np.median(lat)), 2), "p95": round(float(np.percentile(lat, 95)), 2),
                      "last": round(float(lat[-1]), 2)} if len(lat) else None,
        "sent_sim_s": float(ss[-1]) if len(ss) else None, "held_sim_s": polls[-1][1] if polls else None,
        "ingest": ingest, "all_held_after_s": round(caught_up_s, 1) if caught_up_s else None,
        "play_states": sorted({p[2] for p in polls if p[2]}),
        "animation_frames_per_s": round((polls[-1][3] - polls[0][3]) / dur, 2) if dur else None,
        "chromium_cpu_s_per_s": round((polls[-1][4] - polls[0][4]) / dur, 2) if dur else None,
        "load_average": round(os.getloadavg()[0], 1), "out": str(out)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""How far behind the run a live Rerun viewer's data is: ``mtst run SCENARIO --rerun connect=...``
into a Rerun relay (``rerun --serve-web``, what a user opens in a browser), with a subscriber on the
relay (``rerun URL --save live.rrd``) standing in for the viewer's ingest; ``--browser`` also opens
the web viewer on the relay in headless Chromium, as a user would, and reads what it holds.

Latency of an entity group: the wall time at which the subscriber holds data of simulated time t,
minus the wall time at which the run reached t (from the world's ``run/progress``, twice a second,
interpolated). Sampled every ``--poll`` s of wall time (the figures include up to that much); the
final lag is the run's last simulated time minus the newest the subscriber holds, as the run ends.
With ``--browser`` the same for the web viewer itself: the newest ``sim_time`` it has ingested
(its viewer state, tests/webviewer.py), with its play state (``following``: the time cursor at
the live end), the page's animation frames per second (about 60 while the viewer keeps up with
time to spare, fewer while it is busy) and the CPU Chromium used. The run starts once the
viewer is up. Prints numbers only (median, p95 and max latency [s] per group, bytes streamed live
and written).

    .venv/bin/python benchmarks/rerun_live_latency.py scenarios/track_small.yaml [--duration 240] [--browser]
        [--tree DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GROUPS = {"camera": "world/camera/", "uav": "world/uav/", "time series": "fleet/"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def newest_times(path: Path) -> dict[str, float]:
    """The newest ``sim_time`` [s] the file holds per entity group (a file still being written)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    from rerun.chunk import RrdReader

    out = {g: -1.0 for g in GROUPS}
    try:
        with warnings.catch_warnings():  # a file still being written has no footer: said once per read
            warnings.simplefilter("ignore")
            chunks = RrdReader(path).stream().to_chunks()
    except Exception:  # noqa: BLE001 - a file cut mid-message: try again next poll
        return out
    for c in chunks:
        if c.is_static or "sim_time" not in c.timeline_names:
            continue
        g = next((g for g, pre in GROUPS.items() if c.entity_path.lstrip("/").startswith(pre)), None)
        if g is None:
            continue
        col = c.to_record_batch().column("sim_time")
        v = pc.max(col.cast(pa.int64())).as_py()
        if v is not None:
            out[g] = max(out[g], v / 1e9)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "scenarios" / "track_small.yaml"))
    ap.add_argument("--duration", type=float, default=None, help="timing.duration_s of the run [s]")
    ap.add_argument("--poll", type=float, default=1.0, help="how often the subscriber's file is read [s]")
    ap.add_argument("--browser", action="store_true", help="also open the web viewer in headless Chromium")
    ap.add_argument("--out", default=None, help="folder for the run and the live file (default: a temporary one)")
    ap.add_argument("--tree", default=str(ROOT), help="the source tree whose services run the scenario (e.g. an "
                    "older revision's `git archive`, for a before/after comparison; default: this one)")
    args = ap.parse_args()

    import yaml

    from shared import codec, messages as m
    from shared.bus import BusSettings, open_session
    from shared.keys import Keys
    from shared.viz import rerun_exe

    work = Path(args.out or tempfile.mkdtemp(prefix="rerun-latency-"))
    work.mkdir(parents=True, exist_ok=True)
    scenario = Path(args.scenario)
    if args.duration is not None:
        doc = yaml.safe_load(scenario.read_text())
        doc.setdefault("timing", {})["duration_s"] = args.duration
        scenario = work / scenario.name
        scenario.write_text(yaml.safe_dump(doc))
    exe = rerun_exe()
    grpc, web, router = free_port(), free_port(), free_port()
    relay = f"rerun+http://127.0.0.1:{grpc}/relay"
    live = work / "live.rrd"
    procs = []
    logs = work / "logs"
    logs.mkdir(exist_ok=True)

    def spawn(name, cmd, **kw):
        fh = open(logs / f"{name}.log", "wb")
        p = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=name != "mtst", **kw)
        procs.append(p)
        return p

    spawn("relay", [exe, "--serve-web", "--port", str(grpc), "--web-viewer-port", str(web)])
    time.sleep(2.0)
    spawn("subscriber", [exe, relay, "--save", str(live), "--port", str(free_port())])
    browser = None
    if args.browser:
        from tests.webviewer import Chromium
        from urllib.parse import quote

        browser = Chromium(1600, 1000, log=logs / "chromium.log")
        browser.open(f"http://127.0.0.1:{web}/?url={quote(relay, safe='')}")
        t_open = time.monotonic()
        while not browser.viewer_ready() and time.monotonic() - t_open < 600:
            time.sleep(1.0)
        print(f"web viewer up after {time.monotonic() - t_open:.1f} s", flush=True)
        browser.frames()
    time.sleep(2.0)
    run_id = f"latency-{os.getpid()}"
    progress: list[tuple[float, float]] = []  # (wall, sim [s])
    lock = threading.Lock()

    def on_progress(sample):
        try:
            p = codec.decode(m.Progress, sample.payload.to_bytes())
        except codec.DecodeError:
            return
        with lock:
            progress.append((time.monotonic(), p.sim_time_ns / 1e9))

    t_start = time.monotonic()
    launcher = spawn("mtst", [sys.executable, "-m", "services.cli", "run", str(scenario), "--out", str(work / "run"),
                              "--rerun", f"connect={relay}", "--router-port", str(router), "--run-id", run_id,
                              "--quiet"], cwd=args.tree, env={**os.environ, "MUJOCO_GL": "egl"})
    polls: list[tuple[float, dict[str, float]]] = []
    vpolls: list[tuple[float, float, str | None, int, float]] = []  # wall, newest sim_time, play state, frames, CPU
    store = f"Recording:cf-uavs-mtst:{run_id}"

    def poll_viewer():
        try:
            st = browser.viewer_state().get(store)
            frames, cpu = browser.frames(), browser.cpu_s()
        except (RuntimeError, TimeoutError):
            return
        rng = (st or {}).get("timelines", {}).get("sim_time")
        vpolls.append((time.monotonic(), rng[1] / 1e9 if rng else -1.0, (st or {}).get("play_state"), frames, cpu))

    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the launcher's router (a busy machine: many seconds)
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", router)) == 0:
                    break
            time.sleep(0.2)
        session = open_session(BusSettings(mode="client", connect=(f"tcp/127.0.0.1:{router}",)))
        sub = session.declare_subscriber(Keys(run_id).run_progress(), on_progress)
        try:
            while launcher.poll() is None:
                time.sleep(args.poll)
                if live.exists():
                    polls.append((time.monotonic(), newest_times(live)))
                if browser is not None:
                    poll_viewer()
        finally:
            sub.undeclare()
            session.close()
    except BaseException:
        from tests.webviewer import stop_group

        launcher.send_signal(2)  # SIGINT ends its run; then the viewers
        try:
            launcher.wait(timeout=60)
        except subprocess.TimeoutExpired:
            launcher.kill()
        for p in procs:
            if p is not launcher:
                stop_group(p)
        if browser is not None:
            browser.close()
        raise
    end_wall = time.monotonic()
    with lock:
        prog = sorted(progress)
    met = json.loads((work / "run" / "metrics.json").read_text())
    sim_end = float(met.get("sim_time_s") or 0.0)
    if browser is not None:
        time.sleep(2.0)
        poll_viewer()  # the viewer's state as the run ends (and a moment after)
        browser.screenshot(work / "viewer.png")
        browser.close()
    time.sleep(2.0)
    final = newest_times(live)
    from tests.webviewer import stop_group

    for p in procs:
        if p is not launcher:
            stop_group(p)  # the rerun shim and the binary it runs
    # Wall time at which the run reached simulated time s (progress is monotonic in both).
    pw = np.array([w for w, _ in prog])
    ps = np.array([s for _, s in prog])
    keep = np.concatenate([[True], np.diff(ps) > 0]) if len(ps) else np.array([], bool)
    pw, ps = pw[keep], ps[keep]
    print(f"scenario {met.get('scenario')}: {sim_end:.1f} s simulated in {end_wall - t_start:.1f} s "
          f"(RTF {met.get('rtf', 0):.2f}), digest {met.get('state_digest', '')[:16]}; "
          f"{len(prog)} progress samples, {len(polls)} polls every {args.poll:g} s")
    for g in GROUPS:
        lat = []
        for w, newest in polls:
            s = newest[g]
            if s <= 0 or len(ps) < 2 or s > ps[-1]:
                continue
            lat.append(w - float(np.interp(s, ps, pw)))
        if lat:
            a = np.array(lat)
            print(f"{g:12s} latency [s]: median {np.median(a):.2f}  p95 {np.percentile(a, 95):.2f}  "
                  f"max {a.max():.2f}  ({len(a)} samples); final lag {sim_end - final[g]:.2f} s simulated")
        else:
            print(f"{g:12s} no data received")
    if vpolls:
        lat = [w - float(np.interp(t, ps, pw)) for w, t, *_ in vpolls if 0 < t <= ps[-1] and w <= end_wall]
        states = sorted({v[2] for v in vpolls if v[2]})
        dur = vpolls[-1][0] - vpolls[0][0]
        if lat:
            a = np.array(lat)
            print(f"{'web viewer':12s} latency [s]: median {np.median(a):.2f}  p95 {np.percentile(a, 95):.2f}  "
                  f"max {a.max():.2f}  ({len(a)} samples); final lag {sim_end - vpolls[-1][1]:.2f} s simulated")
        else:
            print(f"{'web viewer':12s} no data received")
        if dur > 0:
            print(f"web viewer: {(vpolls[-1][3] - vpolls[0][3]) / dur:.2f} animation frames/s (60: its main thread "
                  f"idle), Chromium CPU "
                  f"{(vpolls[-1][4] - vpolls[0][4]) / dur:.2f} s/s; play states seen: {', '.join(states) or 'none'}")
    run_rrd = work / "run" / "run.rrd"
    print(f"live stream {live.stat().st_size / 1e6:.2f} MB; run.rrd {run_rrd.stat().st_size / 1e6:.2f} MB "
          f"(merged: {', '.join(sorted(p.name for p in (work / 'run').glob('*.rrd')))})")
    print(f"files in {work}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

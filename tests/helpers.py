"""Helpers shared by the tests: whole runs (`mtst run` in a subprocess), real MAVProxy driven on stdin,
free ports, process trees, render states.

Test modules import these; no test module imports another. The fixtures built on them
(``make_scenario``, ``start_run``, ``run_to_end``) are in tests/conftest.py. Heavy modules (zenoh,
the services) are imported where they are used, so that collecting the tests stays fast.
"""

from __future__ import annotations

import csv
import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
RERUN = Path(sys.executable).with_name("rerun")


# Ports handed out by free_udp_port/free_tcp_port come from below the kernel's ephemeral range
# (/proc/sys/net/ipv4/ip_local_port_range, 32768-60999 here). A port found free by binding to 0
# is an ephemeral one: any socket the test opens before its owner binds it (an udpout, a Zenoh
# link) may be given the same number, and two calls may return the same port. CI hit this once
# (a mission layer's port taken between the probe and its bind). A per-process counter never
# repeats a port, the start depends on the pid so concurrent pytest runs rarely meet, and each
# port is probed on UDP and TCP, on every address.
_PORT_LOW, _PORT_HIGH = 12000, 19999
_next_port = _PORT_LOW + (os.getpid() % 97) * 80


def _bindable(port: int) -> bool:
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                return False
    return True


def free_port() -> int:
    """A UDP and TCP port free on every address, never handed out before in this process."""
    global _next_port
    for _ in range(_PORT_HIGH - _PORT_LOW + 1):
        port = _next_port
        _next_port = _PORT_LOW if _next_port >= _PORT_HIGH else _next_port + 1
        if _bindable(port):
            return port
    raise RuntimeError(f"no free port in {_PORT_LOW}-{_PORT_HIGH}")


def free_udp_port() -> int:
    return free_port()


def free_tcp_port() -> int:
    return free_port()


def free_port_block(n: int) -> int:
    """A base port b such that b+1..b+n and b+1001..b+1000+n are free UDP ports."""
    for base in range(20000 + (os.getpid() % 200) * 50, 60000, 137):
        ok = True
        for p in [*range(base + 1, base + n + 1), *range(base + 1001, base + 1001 + n)]:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("0.0.0.0", p))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise RuntimeError("no free UDP port block")


def children_of(pid: int) -> list[int]:
    """Direct children of a process, from /proc."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def descendants_of(pid: int) -> list[int]:
    """Every live descendant of a process (children first), from /proc."""
    out, todo = [], [pid]
    while todo:
        kids = children_of(todo.pop())
        out += kids
        todo += kids
    return out


class MavProxy:
    """MAVProxy as a user runs it, fed commands on stdin; its output is collected by a thread."""

    def __init__(self, port: int, home: Path):
        env = dict(os.environ, HOME=str(home), TERM="dumb", PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, str(MAVPROXY), f"--master=udpout:127.0.0.1:{port}", "--no-state",
             "--default-modules=log,signing,wp,rally,fence,ftp,param,arm,mode,misc,cmdlong,battery,output"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=home, env=env)
        self.lines: "queue.SimpleQueue[str]" = queue.SimpleQueue()
        self.output: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip())

    def collect(self) -> list[str]:
        while True:
            try:
                self.output.append(self.lines.get_nowait())
            except queue.Empty:
                return self.output

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def saw(self, text: str) -> bool:
        return any(text in line for line in self.collect())

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()  # EOF on stdin ends MAVProxy
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._reader.join(5)


# ----------------------------------------------------------------------------- render states
def truth(target_id=1, pos=(0.0, 0.0, 0.0), heading=0.0, speed=0.0, phase=0.0):
    """A target's true state (TargetTruth) at tick 0: position [m, ENU], heading [rad], speed [m/s],
    gait phase [0..1)."""
    from shared.messages import TargetTruth

    return TargetTruth(target_id=target_id, tick=0, sim_time_ns=0, position_m=pos,
                       velocity_m_s=(speed * math.cos(heading), speed * math.sin(heading), 0.0),
                       heading_rad=heading, gait_phase=phase)


def quat_yaw(yaw: float) -> list[float]:
    """(w, x, y, z) of a rotation by ``yaw`` [rad] about the vertical."""
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


# ----------------------------------------------------------------------------- whole runs
def write_scenario(tmp: Path, name: str, base: str = "hover", **overrides) -> Path:
    """scenarios/<base>.yaml with ``overrides`` (``section__key=value``, e.g. ``timing__duration_s=30``)
    and a free block of MAVLink ports, written to ``tmp/<name>.yaml``."""
    import yaml

    data = yaml.safe_load((ROOT / "scenarios" / f"{base}.yaml").read_text())
    for dotted, value in overrides.items():
        node = data
        parts = dotted.split("__")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    data.setdefault("uavs", {})["mavlink_base_port"] = free_port_block(data["uavs"].get("count", 9))
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class Run:
    """`mtst run` in a subprocess, as a user starts it (its own router on a free port, its own run id)."""

    def __init__(self, scenario: Path, out: Path, *extra: str, router_port: int | None = None,
                 run_id: str | None = None):
        self.out = out
        self.router_port = router_port or free_tcp_port()
        self.run_id = run_id or f"t{os.getpid()}-{time.monotonic_ns() % 10**9}"
        self.cmd = [sys.executable, "-m", "services.cli", "run", str(scenario), "--out", str(out), "--quiet",
                    "--router-port", str(self.router_port), "--run-id", self.run_id, *extra]
        self.proc = subprocess.Popen(self.cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env={**os.environ, "MUJOCO_GL": "egl"})
        self.output = ""

    def wait(self, timeout: float = 600) -> int:
        """The launcher's exit status; past ``timeout`` the run is stopped and the test fails."""
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"`mtst run` did not end within {timeout:g} s:\n{self.output[-3000:]}") from None
        self.output += out
        return self.proc.returncode

    def stop(self) -> None:
        """Ctrl-C, as a user stops a run; then SIGKILL for the launcher and whatever it left."""
        if self.proc.poll() is None:
            tree = descendants_of(self.proc.pid)
            self.proc.send_signal(signal.SIGINT)
            try:
                out, _ = self.proc.communicate(timeout=60)
                self.output += out
            except subprocess.TimeoutExpired:
                self.proc.kill()
                out, _ = self.proc.communicate()
                self.output += out
            for pid in tree:
                if alive(pid):
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except OSError:
                        pass

    def metrics(self) -> dict:
        return json.loads((self.out / "metrics.json").read_text())

    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.router_port}"


def agent_pid(r: Run, uav_id: int, timeout: float, poll_s: float) -> int:
    """PID of the launcher's child that flies ``uav_id`` alone (``mtst agent ... --uav-id N``: a run started
    with ``--agents-per-process 1``; by default the launcher groups agents, one process per core)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for pid in children_of(r.proc.pid):
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"agent" in cmdline and b"--uav-id" in cmdline and \
                    cmdline[cmdline.index(b"--uav-id") + 1] == str(uav_id).encode():
                return pid
        time.sleep(poll_s)
    raise AssertionError(f"agent {uav_id} never started")


def wait_for(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def world_log_says(out: Path, text: str) -> bool:
    """Whether the run's world.log exists and holds ``text``."""
    log = out / "logs" / "world.log"
    return log.exists() and text in log.read_text()


class StateWatch:
    """Subscribes to the world's published UAV states, as any other bus client could."""

    def __init__(self, endpoint: str, run_id: str, uav_ids: list[int]):
        from shared.bus import BusSettings, open_session
        from shared.keys import Keys

        self.latest: dict = {}
        self.max_z: dict[int, float] = {i: -1.0 for i in uav_ids}
        self.session = open_session(BusSettings(mode="client", connect=(endpoint,)))
        self.ids = uav_ids
        self.subs = [self.session.declare_subscriber(Keys(run_id).uav_states(), self._on)]

    def _on(self, sample) -> None:
        from shared import codec, messages as m

        msg = codec.decode(m.UavStates, sample.payload.to_bytes())
        for st in msg.states:
            if st.uav_id in self.ids:
                self.latest[st.uav_id] = st
                self.max_z[st.uav_id] = max(self.max_z[st.uav_id], st.position_m[2])

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def rerun_print(rrd: Path) -> str:
    """``rerun rrd verify`` then ``rerun rrd print`` of a recording: what it holds, one line per entity."""
    subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], check=True, capture_output=True, timeout=120)
    return subprocess.run([str(RERUN), "rrd", "print", str(rrd)], check=True, capture_output=True, text=True,
                          timeout=120).stdout


# ----------------------------------------------------------------------------- tracking results
FALSE_TRACK_M = 5.0  # a confirmed estimate this far from the target is a false track [m]


def frames(path: Path) -> list[dict]:
    """The rows of a camera_frames_uav<i>.csv."""
    with open(path) as fh:
        return list(csv.DictReader(fh))


def false_tracks(out: Path, uavs) -> dict:
    """The confirmed tracks (a UAV's track id in ``camera_frames_uav<i>.csv``) that are not on the
    target: its estimate at confirmation or its median estimate farther than FALSE_TRACK_M from the
    target. (A track of the target may coast a few metres off it while it is out of view.)
    {(uav, track id): (confirmed at [s], estimate E, N [m], distance then [m], median [m])}."""
    import numpy as np

    false = {}
    for uid in uavs:
        tracks: dict[str, list] = {}
        for r in frames(out / f"camera_frames_uav{uid}.csv"):
            if r["confirmed"] == "1" and r["est_e"] and r["true_e"]:
                d = np.hypot(float(r["est_e"]) - float(r["true_e"]), float(r["est_n"]) - float(r["true_n"]))
                tracks.setdefault(r["track_id"], []).append((r["sim_time_s"], r["est_e"], r["est_n"], float(d)))
        for tid, est in tracks.items():
            med = float(np.median([e[3] for e in est]))
            if est[0][3] > FALSE_TRACK_M or med > FALSE_TRACK_M:
                false[(uid, tid)] = (*est[0][:3], round(est[0][3], 1), round(med, 1))
    return false

"""Helpers shared by the tests: real MAVProxy driven on stdin, free ports, process trees, render states."""

from __future__ import annotations

import math
import os
import queue
import socket
import subprocess
import sys
import threading
from pathlib import Path

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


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

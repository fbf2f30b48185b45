"""The barrier's liveness: a slow participant is waited for, a stopped one is named after the deadline."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.helpers import free_port_block, free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _scenario(tmp: Path, **over) -> Path:
    data = yaml.safe_load((ROOT / "scenarios" / "hover.yaml").read_text())
    data["uavs"]["count"] = over.pop("count", 1)
    data["uavs"]["mavlink_base_port"] = free_port_block(data["uavs"]["count"])
    data["timing"]["duration_s"] = over.pop("duration_s", 20.0)
    data["barrier"]["deadline_s"] = 60.0  # the runs below override it with --deadline
    path = tmp / "live.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _launch(sc: Path, out: Path, port: int, run_id: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "services.cli", "run", str(sc), "--out", str(out), "--quiet",
                             "--router-port", str(port), "--run-id", run_id, *extra],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "MUJOCO_GL": "egl"})


def _wait_log(path: Path, text: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and text in path.read_text():
            return
        time.sleep(0.2)
    raise AssertionError(f"{text!r} never appeared in {path}")


def _release(victim: int | None, launcher: subprocess.Popen) -> None:
    """A stopped agent continued and a launcher still running killed, whatever the test reached."""
    if victim is not None:
        try:
            os.kill(victim, signal.SIGCONT)
        except ProcessLookupError:
            pass
    if launcher.poll() is None:
        launcher.kill()


def _agent_pid(run_id: str, uav_id: int) -> int:
    for proc in Path("/proc").iterdir():
        try:
            args = (proc / "cmdline").read_bytes().decode().split("\0")
        except (OSError, ValueError):
            continue
        if "agent" in args and run_id in args and "--uav-id" in args and \
                args[args.index("--uav-id") + 1] == str(uav_id):
            return int(proc.name)
    raise AssertionError(f"no agent process for UAV {uav_id} of run {run_id}")


def test_a_participant_busy_for_30_s_on_one_tick_does_not_end_the_run(tmp_path):
    # A null agent spends 30 s of CPU on tick 50, ten times the 3 s deadline, sending its
    # heartbeats meanwhile (as every service does): the barrier waits, and the run reaches its
    # time limit with nobody lost.
    sc, port, run_id = _scenario(tmp_path, duration_s=4.0), free_tcp_port(), f"live{os.getpid()}a"
    launcher = _launch(sc, tmp_path / "out", port, run_id, "--only", "router,world", "--deadline", "3")
    agent = None
    try:
        _wait_log(tmp_path / "out" / "logs" / "world.log", "", 30)
        time.sleep(1.0)
        agent = subprocess.Popen([sys.executable, str(ROOT / "benchmarks" / "null_agent.py"), "--uav-id", "1",
                                  "--run-id", run_id, "--connect", f"tcp/127.0.0.1:{port}",
                                  "--stall-tick", "50", "--stall-s", "30"], cwd=ROOT,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        t0 = time.monotonic()
        out, _ = launcher.communicate(timeout=240)
        wall = time.monotonic() - t0
    finally:
        for p in (launcher, agent):
            if p is not None and p.poll() is None:
                p.kill()
    met = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert met["end_reason"] == "time_limit", (met.get("end_detail"), out)
    assert not met.get("lost"), met.get("lost")
    assert met["barrier"]["ticks"] >= 199
    assert wall > 30.0  # it really waited out the stall
    assert agent.wait(30) == 0


def test_a_stopped_agent_is_named_after_the_deadline(tmp_path):
    # SIGSTOP: the process is there (its liveliness token stays) but sends nothing. The barrier
    # loses it once it has been silent for --deadline, and names it.
    sc, port, run_id = _scenario(tmp_path, count=2, duration_s=120.0), free_tcp_port(), f"live{os.getpid()}b"
    out = tmp_path / "out"
    launcher = _launch(sc, out, port, run_id, "--deadline", "3", "--agents-per-process", "1")
    victim = None
    try:
        world_log = out / "logs" / "world.log"
        _wait_log(world_log, "registered", 120)
        time.sleep(2.0)
        victim = _agent_pid(run_id, 2)
        os.kill(victim, signal.SIGSTOP)
        t_stop = time.monotonic()
        _wait_log(world_log, "run ended", 60)
        t_end = time.monotonic()
        os.kill(victim, signal.SIGCONT)
        text, _ = launcher.communicate(timeout=120)
    finally:
        _release(victim, launcher)
    met = json.loads((out / "metrics.json").read_text())
    assert met["end_reason"] == "participant_timeout", (met, text)
    assert "uav2" in met["end_detail"] and "no heartbeat" in met["end_detail"], met["end_detail"]
    assert t_end - t_stop >= 3.0
    assert launcher.returncode == 1


def test_a_stopped_agent_dropped_and_resumed_says_it_was_cut_off(tmp_path):
    # Under barrier.on_participant_loss: drop the run goes on without a stopped agent. Resumed after
    # its Zenoh lease has run out (10 s), the agent sees the world's token go from its session,
    # but the world is still there: it says it was cut off, not that the world went away.
    sc, port, run_id = _scenario(tmp_path, count=2, duration_s=120.0), free_tcp_port(), f"live{os.getpid()}c"
    data = yaml.safe_load(sc.read_text())
    data["barrier"]["on_participant_loss"] = "drop"
    sc.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    launcher = _launch(sc, out, port, run_id, "--deadline", "3", "--agents-per-process", "1")
    victim = None
    try:
        _wait_log(out / "logs" / "world.log", "registered", 120)
        time.sleep(2.0)
        victim = _agent_pid(run_id, 2)
        os.kill(victim, signal.SIGSTOP)
        _wait_log(out / "logs" / "world.log", "uav2 sent no heartbeat", 60)
        time.sleep(12.0)  # past the Zenoh lease
        os.kill(victim, signal.SIGCONT)
        _wait_log(out / "logs" / "uav2.log", "exiting", 60)
        text, _ = launcher.communicate(timeout=300)
    finally:
        _release(victim, launcher)
    log = (out / "logs" / "uav2.log").read_text()
    assert "cut off from the run" in log and "the world server went away" not in log, log[-2000:]
    met = json.loads((out / "metrics.json").read_text())
    assert "uav2" in met["lost"] and met["end_reason"] in ("completed", "time_limit"), met

"""The launcher's and the heartbeat's pure parts: layout, results folders, progress lines, signs of life."""

from __future__ import annotations

import io
import queue
import threading
import time

import pytest


# --------------------------------------------------------------------------- heartbeat
def _in_thread(body):
    """Run ``body(hb)`` on a thread of its own; the heartbeat vouches for that thread."""
    from shared.heartbeat import ProgressHeartbeat

    box: dict = {}
    ready, done = threading.Event(), threading.Event()

    def run():
        box["hb"] = ProgressHeartbeat(lambda busy: box.setdefault("sent", []).append(busy), period_s=0.2)
        ready.set()
        body(box["hb"], done)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    ready.wait(5)
    return box, t, done


def test_heartbeat_sees_cpu_progress_and_idle_waits_but_not_a_blocked_thread():
    q: queue.SimpleQueue = queue.SimpleQueue()

    release = threading.Event()

    def spin(hb, done):
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            pass
        done.set()
        release.wait(10)

    box, t, done = _in_thread(spin)
    hb = box["hb"]
    count, cpu = hb._count, 0.0
    done.wait(5)
    busy, count, cpu = hb.beat_due(count, cpu)
    release.set()
    assert busy is True  # 0.3 s of CPU on the main thread

    def waits(hb, done):
        done.set()
        hb.get(q)  # blocks: waiting for input

    box, t, done = _in_thread(waits)
    hb = box["hb"]
    done.wait(5)
    time.sleep(0.05)
    _, count, cpu = hb.beat_due(-1, 0.0)
    busy, count, cpu = hb.beat_due(count, cpu)
    assert busy is False  # alive, idle in get()
    q.put("x")
    t.join(5)
    assert hb._count == 1  # the event taken counts as progress

    stuck = threading.Event()

    def blocked(hb, done):
        done.set()
        stuck.wait(10)  # blocked outside get(): no sign of life

    box, t, done = _in_thread(blocked)
    hb = box["hb"]
    done.wait(5)
    time.sleep(0.05)
    _, count, cpu = hb.beat_due(-1, 0.0)
    time.sleep(0.1)
    busy, _, _ = hb.beat_due(count, cpu)
    stuck.set()
    assert busy is None


def test_heartbeat_thread_sends_only_while_there_is_a_sign_of_life():
    from shared.heartbeat import ProgressHeartbeat

    sent: list[bool] = []
    hb = ProgressHeartbeat(sent.append, period_s=0.05)  # this thread: blocked in sleep, then advancing
    with hb:
        time.sleep(0.3)
        assert sent == []  # sleeping outside get(): nothing
        for _ in range(6):
            hb.advance()
            time.sleep(0.05)
    assert sent and all(sent)
    with pytest.raises(ValueError):
        ProgressHeartbeat(sent.append, period_s=0)


# --------------------------------------------------------------------------- layout and folders
@pytest.mark.parametrize("n, tracked, cores, want", [
    (9, 9, 2, (5, 5)), (9, 0, 2, (5, 1)), (1, 1, 2, (1, 1)), (9, 9, 16, (1, 1)), (27, 3, 4, (7, 1)),
    (3, 2, 1, (3, 2)),
])
def test_default_layout_is_one_process_of_each_kind_per_core(n, tracked, cores, want):
    from services.launcher.launcher import default_layout

    assert default_layout(n, tracked, cores) == want


def test_each_run_gets_a_new_folder(tmp_path):
    from shared.scenario import load_scenario
    from services.launcher.launcher import default_out_dir

    sc = load_scenario("scenarios/hover.yaml")
    a = default_out_dir(sc, tmp_path)
    assert a.parent == tmp_path and a.name.startswith("hover-")
    a.mkdir()
    b = default_out_dir(sc, tmp_path)
    assert b != a and not b.exists()


# --------------------------------------------------------------------------- progress lines
def test_progress_lines_say_where_the_run_is():
    from services.launcher.progress import FleetView, bar_line, fleet_line, human_s

    v = FleetView(name="paper", bound_s=3000.0, sim_s=750.0, rtf=0.5, phase="running", n_uavs=3,
                  uavs={1: ("AUTO", "sweep"), 2: ("AUTO", "sweep"), 3: ("GUIDED", "track")},
                  waiting_on=("tracker1",), waiting_s=12.0)
    line = bar_line(v)
    assert "750.0 / 3000 s" in line and " 25 %" in line and "RTF 0.50" in line and "ETA <= 1h15m" in line
    assert line.count("#") == 7
    fleet = fleet_line(v)
    assert fleet.startswith("3 UAVs: 2 AUTO sweep, 1 GUIDED track") and "waiting on tracker1 for 12s" in fleet
    assert human_s(59) == "59s" and human_s(61) == "1m01s" and human_s(7200) == "2h00m"


def test_progress_display_plain_lines_off_a_terminal_and_in_place_on_one():
    from services.launcher.progress import FleetView, ProgressDisplay

    v = FleetView(name="hover", bound_s=100.0, n_uavs=1)
    plain = io.StringIO()
    d = ProgressDisplay(plain, tty=False, plain_every_s=3600)
    d.show(v)
    d.show(v)  # nothing new: no second line
    v.phase = "running"
    d.show(v)  # a new phase: a line
    assert plain.getvalue().count("\n") == 2 and "\x1b" not in plain.getvalue()
    term = io.StringIO()
    d = ProgressDisplay(term, tty=True, every_s=0)
    d.show(v)
    d.show(v)
    d.close()
    assert "\x1b[1A" in term.getvalue() and "\x1b[2K" in term.getvalue()


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/autogroup"), reason="no scheduler autogroups "
                    "(/proc/self/autogroup): a child's nice value alone sets its share")
def test_a_niced_run_starts_its_children_in_niced_autogroups():
    """Each child gets its own session, hence its own autogroup: `nice mtst run` must carry over."""
    import subprocess
    import sys

    code = ("import subprocess; from services.launcher.launcher import _child_setup; "
            "print(subprocess.run(['cat', '/proc/self/autogroup'], preexec_fn=_child_setup, "
            "capture_output=True, text=True).stdout)")
    out = subprocess.run(["nice", "-n", "7", sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    want = min(19, __import__("os").nice(0) + 7)  # nice adds to the test's own niceness
    assert out.strip().endswith(f"nice {want}"), out

"""The fault matrix: each kind of process killed mid-run; the run names it, keeps its results, leaves no orphans."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from tests import helpers

pytestmark = pytest.mark.slow  # the whole matrix is in make test

# (launcher child's name, the subcommand in its command line, its --uav-id if any)
KINDS = {"world": ("world", None), "router": ("router", None), "gcs": ("gcs", None), "netem": ("netem", None),
         "tracker": ("tracker", "1"), "agent": ("agent", "1")}


def _child(launcher_pid: int, sub: str, uav: str | None) -> int:
    for pid in helpers.children_of(launcher_pid):
        try:
            args = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
        except OSError:
            continue
        if sub in args[:4] and (uav is None or ("--uav-id" in args and args[args.index("--uav-id") + 1] == uav)):
            return pid
    raise AssertionError(f"no {sub} process among the launcher's children")


# The smallest run that has the process: coop_handover has every kind (netem and trackers too),
# search_small only the world, the GCS and the agents, and starts in seconds.
BASE = {"world": "coop_handover", "netem": "coop_handover", "tracker": "coop_handover", "gcs": "search_small",
        "agent": "search_small", "router": "search_small"}


def _kill_mid_run(tmp_path, make_scenario, start_run, kind: str, policy: str = "end", duration_s: float = 60.0):
    # Paced at real time, so that it is still going when the process is killed.
    sc = make_scenario(f"fault-{kind}", base=BASE[kind], timing__duration_s=duration_s,
                       timing__realtime_factor_max=1.0, barrier__on_participant_loss=policy)
    out = tmp_path / "out"
    r = start_run(sc, out, "--deadline", "5", "--agents-per-process", "1", "--trackers-per-process", "1")
    # Under way: the world has checkpointed its results twice (every 5 s of wall time).
    helpers.wait_for(lambda: (out / "partial" / "trajectory-000001.npz").exists(), 240, "the run to get going")
    tree = helpers.descendants_of(r.proc.pid)
    os.kill(_child(r.proc.pid, *KINDS[kind]), signal.SIGKILL)
    code = r.wait(900)
    left = [p for p in tree if helpers.alive(p)]
    assert not left, f"processes left behind: {left}"
    return r, code, r.metrics()


def test_a_killed_world_is_named_and_its_checkpointed_results_are_kept(tmp_path, make_scenario, start_run):
    r, code, met = _kill_mid_run(tmp_path, make_scenario, start_run, "world")
    assert code == 1
    assert "world exited with code -9" in met["end_detail"], met
    assert {"trajectory.npz", "status_log.json"} <= set(met["recovered_from_checkpoints"]), met
    import numpy as np

    traj = np.load(tmp_path / "out" / "trajectory.npz")
    assert len(traj["t_ns"]) > 20 and traj["uav_pos"].shape[1:] == (2, 3)
    assert (np.diff(traj["t_ns"]) > 0).all()  # the chunks in order, none twice


def test_a_killed_router_is_named_and_the_peers_go_on(tmp_path, make_scenario, start_run):
    # The services are Zenoh peers: once connected through the router they reach each other
    # directly, so the run goes on to its end without it; the launcher names the loss.
    r, code, met = _kill_mid_run(tmp_path, make_scenario, start_run, "router", duration_s=30.0)
    assert "router exited with code -9" in met.get("router_lost", ""), met
    assert met["exit_codes"]["router"] == -9
    assert met["end_reason"] in ("completed", "time_limit"), met["end_detail"]


@pytest.mark.parametrize("kind, name", [("gcs", "gcs"), ("netem", "netem"), ("tracker", "tracker1"),
                                        ("agent", "uav1")])
def test_a_killed_participant_ends_the_run_named_with_its_results(tmp_path, make_scenario, start_run, kind, name):
    r, code, met = _kill_mid_run(tmp_path, make_scenario, start_run, kind)
    assert code == 1
    assert met["end_reason"] == "participant_lost" and name in met["end_detail"], met["end_detail"]
    assert (tmp_path / "out" / "trajectory.npz").exists() and (tmp_path / "out" / "status_log.json").exists()
    if kind == "netem":  # its last checkpoint stands in for the network.json it never wrote
        assert met["recovered_from_checkpoints"] == ["network.json"] and "links" in met["network"], met
    assert not (tmp_path / "out" / "partial").exists()  # the final files replaced the checkpoints


def test_a_killed_agent_under_drop_leaves_the_run_going(tmp_path, make_scenario, start_run):
    r, code, met = _kill_mid_run(tmp_path, make_scenario, start_run, "agent", policy="drop")
    assert met["end_reason"] in ("completed", "time_limit"), met["end_detail"]
    assert "uav1" in met["lost"]

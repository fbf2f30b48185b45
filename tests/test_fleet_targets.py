"""Fleet-wide targets (services/gcs/fleet.py): fusion of several UAVs' reports, one tracking UAV per
target, dispatch of a target nobody holds, and the targets_found count."""

from __future__ import annotations

import pytest

NS = 1_000_000_000
COV = ((0.25, 0.0), (0.0, 0.25))


def rep(uav, track, t_s, xy, v=(0.0, 0.0), kind="pedestrian", status="tracking"):
    from services.gcs.fleet import TrackReport

    return TrackReport(uav, track, int(t_s * NS), xy, v, COV, kind, status)


def test_the_same_walker_seen_by_two_uavs_is_one_target_two_walkers_are_two():
    from services.gcs.fleet import FleetTargets

    f = FleetTargets()
    a = f.update(rep(1, 3, 10.0, (100.0, 50.0), (1.0, 0.0)))
    b = f.update(rep(2, 1, 12.0, (102.3, 50.4), (1.0, 0.0)))  # UAV 2's own track of the walker, 2 s later
    c = f.update(rep(2, 2, 12.0, (130.0, 50.0)))  # another walker 30 m away
    assert a == b != c and f.found == 2
    assert f.update(rep(1, 3, 13.0, (103.0, 50.0), (1.0, 0.0))) == a  # a bound (UAV, track) stays
    x, p = f.estimate(a, 13 * NS)
    assert abs(x[0] - 103.0) < 0.5 and abs(x[1] - 50.2) < 0.3
    assert f.holders(a, 13 * NS) == [1, 2]


def test_two_tracks_of_one_uav_and_different_kinds_are_never_fused():
    from services.gcs.fleet import FleetTargets

    f = FleetTargets()
    a = f.update(rep(1, 1, 0.0, (0.0, 0.0)))
    b = f.update(rep(1, 2, 0.0, (0.8, 0.0)))  # side by side: its tracker keeps them apart, so does the fleet
    c = f.update(rep(2, 1, 0.0, (0.4, 0.0), kind="vehicle"))
    assert len({a, b, c}) == 3


def test_one_tracking_uav_per_target_the_first_keeps_it_the_other_is_released():
    from services.gcs.fleet import FleetTargets

    f = FleetTargets()
    t = f.update(rep(1, 1, 10.0, (0.0, 0.0)))
    f.update(rep(2, 5, 11.0, (0.3, 0.0)))
    a = f.assign(11 * NS)
    assert a.tracker == {t: 1} and a.release == ((2, t),) and a.dispatch == {}
    # UAV 1 gives the target up: UAV 2, still on it, takes it; nothing to release
    f.update(rep(1, 1, 12.0, (0.5, 0.0), status="lost"))
    f.update(rep(2, 5, 12.0, (0.5, 0.0)))
    a = f.assign(12 * NS)
    assert a.tracker == {t: 2} and a.release == ()


def test_a_target_found_by_a_busy_uav_goes_to_the_nearest_searching_uav():
    """UAV 1 tracks walker A and sees walker B: it holds both, keeps A (found first); B goes to the
    nearest free UAV (3, not 4), which is dispatched; UAV 1 is to release B."""
    from services.gcs.fleet import FleetTargets

    f = FleetTargets()
    ta = f.update(rep(1, 1, 10.0, (0.0, 0.0)))
    assert f.update(rep(1, 1, 20.0, (0.0, 0.0))) == ta  # UAV 1 reports A every second (two shown)
    tb = f.update(rep(1, 2, 20.0, (40.0, 0.0)))
    a = f.assign(20 * NS, free_uavs={3: (60.0, 10.0), 4: (200.0, 0.0)})
    assert a.tracker == {ta: 1, tb: 3} and a.dispatch == {3: tb} and a.release == ((1, tb),)
    # the next round: UAV 3 is on its way, not dispatched again
    f.update(rep(1, 1, 21.0, (0.0, 0.0)))
    a = f.assign(21 * NS, free_uavs={3: (55.0, 8.0), 4: (200.0, 0.0)})
    assert a.tracker == {ta: 1, tb: 3} and a.dispatch == {}
    # UAV 3 reports it: it holds it now (UAV 1 still reports A)
    f.update(rep(1, 1, 25.0, (0.0, 0.0)))
    f.update(rep(3, 1, 25.0, (41.0, 0.5)))
    assert f.assign(25 * NS, free_uavs={4: (200.0, 0.0)}).tracker == {ta: 1, tb: 3}


def test_targets_found_count_and_summary():
    from services.gcs.fleet import FleetTargets

    f = FleetTargets()
    assert not f.all_found(1) and not f.all_found(None)
    for i in range(3):
        f.update(rep(1, i + 1, float(i), (50.0 * i, 0.0)))
    assert f.all_found(3) and not f.all_found(4) and not f.all_found(None)
    s = f.summary(3 * NS)
    assert [t["target_id"] for t in s] == [1, 2, 3] and s[2]["found_s"] == 2.0 and s[0]["reported_by"] == [[1, 1]]
    with pytest.raises(ValueError):
        FleetTargets(gate_d2=0)


def test_fleet_frames_pair_the_log_with_the_truth_and_count_held_targets_only():
    import numpy as np

    from services.gcs.fleet_eval import fleet_frames
    from shared.mot import evaluate_mot

    t_ns = np.arange(0, 10 * NS, NS // 2)  # ticks every 0.5 s
    pos = np.stack([np.column_stack([t_ns / NS, np.zeros(len(t_ns)), np.zeros(len(t_ns))]),
                    np.column_stack([np.zeros(len(t_ns)), 50 + t_ns / NS, np.zeros(len(t_ns))])], axis=1)
    log = [{"t_s": float(t), "targets": {"1": [t + 0.2, 0.0, [3], 3]} | ({"2": [0.0, 50.0 + t, [], 4]} if t > 4 else {})}
           for t in range(2, 9)]
    frames = fleet_frames(log, t_ns, pos)
    assert len(frames) == 7 and frames[0].truth[2] == (0.0, 52.0) and list(frames[-1].tracks) == [1]
    r = evaluate_mot(frames, 1.0)
    assert r["targets"]["1"]["continuity"] == 1.0 and r["targets"]["2"]["first_confirmation_s"] is None

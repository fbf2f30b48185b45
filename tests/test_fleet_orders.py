"""The fleet's orders acted on (issue 32): the GCS's per-UAV FleetOrder from an assignment
(services/gcs/fleet.py ``orders``), and a UAV's cooperative layer obeying it (services/uav_agent/coop.py,
``fleet`` mode): it leaves a track of another UAV's target, flies to its own track of the target it was
given, goes back to its sweep, or flies to a target it was dispatched to until its tracker has it."""

from __future__ import annotations

import math

NS = 1_000_000_000
TICK_NS = 20_000_000
COV = ((0.25, 0.0), (0.0, 0.25))


def rep(uav, track, t_s, xy, v=(0.0, 0.0)):
    from services.gcs.fleet import TrackReport

    return TrackReport(uav, track, int(t_s * NS), xy, v, COV, "pedestrian")


def test_orders_name_each_uavs_target_its_own_track_and_the_tracks_to_release():
    from services.gcs.fleet import FleetTargets
    from shared import codec, messages as m

    f = FleetTargets()
    a_id = f.update(rep(1, 1, 10.0, (0.0, 0.0), (1.0, 0.0)))  # UAV 1: walker A (track 1), then B (track 2)
    b_id = f.update(rep(1, 2, 10.0, (40.0, 0.0), (0.0, 0.8)))
    a = f.assign(10 * NS, {2: (50.0, -30.0), 3: (200.0, 0.0)})
    assert a.tracker == {a_id: 1, b_id: 2} and a.dispatch == {2: b_id}
    o = f.orders(a, 10 * NS, [1, 2, 3])
    assert o[1]["target_id"] == a_id and o[1]["track_id"] == 1 and o[1]["release_track_ids"] == (2,)
    assert o[2]["target_id"] == b_id and o[2]["track_id"] is None and o[2]["release_track_ids"] == ()
    assert math.dist(o[2]["target_position_m"][:2], (40.0, 0.0)) < 1e-6 and o[2]["target_velocity_m_s"][1] == 0.8
    assert o[3] == {"target_id": None, "track_id": None, "target_position_m": None, "target_velocity_m_s": None,
                    "release_track_ids": ()}
    msg = m.FleetOrder(uav_id=2, sim_time_ns=10 * NS, **o[2])
    assert codec.decode(m.FleetOrder, codec.encode(msg)) == msg
    # UAV 2's tracker has B (its track 7): the order names that track, and UAV 1 is still to let go of B.
    f.update(rep(2, 7, 11.0, (40.2, 0.8)))
    f.update(rep(1, 1, 11.0, (1.0, 0.0), (1.0, 0.0)))
    f.update(rep(1, 2, 11.0, (40.0, 0.8)))
    a = f.assign(11 * NS, {3: (200.0, 0.0)})
    o = f.orders(a, 11 * NS, [1, 2])
    assert o[2]["target_id"] == b_id and o[2]["track_id"] == 7 and a.dispatch == {}
    assert o[1]["release_track_ids"] == (2,)


def test_a_dispatched_uav_whose_tracker_took_up_another_uavs_target_keeps_its_dispatch():
    from services.gcs.fleet import FleetTargets

    f = FleetTargets()
    a_id = f.update(rep(2, 1, 20.0, (95.0, 8.0), (1.0, 0.0)))
    b_id = f.update(rep(2, 3, 24.0, (96.0, 4.0), (0.0, -1.0)))
    a = f.assign(25 * NS, {1: (30.0, 10.0)})
    assert a.tracker == {a_id: 2, b_id: 1} and a.dispatch == {1: b_id}
    # UAV 1 arrives, and its tracker confirms walker A (UAV 2's) first: it is not searching any more
    # (no free UAVs), yet it stays on its way to B, and is to let A go.
    f.update(rep(2, 1, 33.0, (103.0, 8.0), (1.0, 0.0)))
    f.update(rep(1, 1, 33.0, (103.2, 8.1), (1.0, 0.0)))
    a = f.assign(33 * NS, {})
    assert a.tracker == {a_id: 2, b_id: 1} and a.dispatch == {} and (1, a_id) in a.release
    o = f.orders(a, 33 * NS, [1])[1]
    assert o["target_id"] == b_id and o["track_id"] is None and o["release_track_ids"] == (1,)


def brief(track_id, xy, t_ns, v=(0.0, 0.0)):
    from shared.messages import TrackBrief

    return TrackBrief(track_id=track_id, kind="pedestrian", position_m=(xy[0], xy[1], 0.0),
                      velocity_m_s=(v[0], v[1], 0.0), position_cov_m2=(0.25, 0.0, 0.25), last_update_ns=t_ns,
                      confirmed_ns=0)


def tracker_report(t_ns, followed, tracks):
    """A multi-target tracker's report: every confirmed track, following ``followed`` (None: none)."""
    from shared.messages import TrackerReport

    f = next((b for b in tracks if b.track_id == followed), None)
    return TrackerReport(uav_id=1, tick=t_ns // TICK_NS, sim_time_ns=t_ns, status="tracking" if f else "searching",
                         guidance="track" if f else "idle", target_position_m=f.position_m if f else None,
                         target_velocity_m_s=f.velocity_m_s if f else None,
                         setpoint_position_m=(f.position_m[0] - 5, f.position_m[1], 10.0) if f else None,
                         tracks=tuple(tracks))


def order(t_ns, target_id=None, track_id=None, xy=None, v=(0.0, 0.0), release=()):
    from shared.messages import FleetOrder

    return FleetOrder(uav_id=1, sim_time_ns=t_ns, target_id=target_id, track_id=track_id,
                      target_position_m=None if xy is None else (xy[0], xy[1], 0.0),
                      target_velocity_m_s=None if xy is None else (v[0], v[1], 0.0), release_track_ids=release)


def coop(fleet=True):
    from services.uav_agent.coop import CoopConfig, Cooperation

    cfg = CoopConfig(assist=False, handover=False, outrun=False, home_reserve_s=None, fleet=fleet,
                     assist_search_s=20.0, speed_m_s=8.0, camera_pitch_rad=math.radians(30))
    return Cooperation(1, cfg, (0.0, 0.0, 0.0))


def run(c, t0_s, seconds, position, make_report, orders_every_s=1.0, make_order=None):
    """Step ``c`` for ``seconds`` from ``t0_s`` at ``position`` (fixed), an order each second."""
    t = int(t0_s * NS)
    for _ in range(int(seconds * NS / TICK_NS)):
        if make_order is not None and t % int(orders_every_s * NS) == 0:
            c.on_fleet_order(make_order(t), t)
        c.step(t, position, 900.0, make_report(t), 10.0)
        t += TICK_NS
    return t


def test_a_uav_leaves_a_released_track_for_its_own_track_of_its_target():
    # Its tracker follows track 2 (found first), but the fleet gave track 2's target to another UAV
    # and this UAV's target is its track 5, 30 m east: it flies there ('guided', override), facing it.
    c = coop()
    pos = (0.0, 0.0, 10.0)
    tracks = lambda t: [brief(2, (0.0, 8.0), t), brief(5, (30.0, 0.0), t)]  # noqa: E731
    run(c, 0.0, 2.0, pos, lambda t: tracker_report(t, 2, tracks(t)),
        make_order=lambda t: order(t, target_id=4, track_id=5, xy=(30.0, 0.0), release=(2,)))
    cmd = c.command
    assert cmd.kind == "guided" and cmd.override and c.role == "track" and c.holding
    assert c.yielding_to == 0 and abs(cmd.yaw_rad) < 1e-6 and cmd.velocity_m_s[0] > 7.9  # at the cruise speed
    assert [e["release"] for e in c.events if e["event"] == "fleet_order"] == [[2]]


def test_a_uav_released_from_its_only_target_goes_back_to_its_sweep_and_an_order_goes_stale():
    c = coop()
    pos = (0.0, 0.0, 10.0)
    tracks = lambda t: [brief(2, (0.0, 8.0), t)]  # noqa: E731
    t = run(c, 0.0, 2.0, pos, lambda t: tracker_report(t, 2, tracks(t)),
            make_order=lambda t: order(t, release=(2,)))
    assert c.command.kind == "search" and not c.holding and c.role == "search"
    # No order for longer than order_fresh_s: its tracker's track is its own again.
    run(c, t / NS, 4.0, pos, lambda t: tracker_report(t, 2, tracks(t)))
    assert c.command is None and c.holding and c.role == "track"


def test_without_fleet_mode_or_with_a_track_it_keeps_the_tracker_follows_it():
    for fleet, release in ((False, (2,)), (True, ())):
        c = coop(fleet)
        run(c, 0.0, 2.0, (0.0, 0.0, 10.0), lambda t: tracker_report(t, 2, [brief(2, (0.0, 8.0), t)]),
            make_order=lambda t, r=release: order(t, target_id=1, track_id=2, xy=(0.0, 8.0), release=r))
        assert c.command is None and c.holding and c.role == "track"


def test_a_dispatched_uav_flies_to_the_predicted_target_until_its_tracker_has_it_or_gives_up():
    c = coop()
    pos = (0.0, 0.0, 10.0)
    none = lambda t: tracker_report(t, None, [])  # noqa: E731
    # Target 3 at (100, 0) at t = 0, walking north at 1 m/s: the order is sent once, at t = 0.
    c.on_fleet_order(order(0, target_id=3, xy=(100.0, 0.0), v=(0.0, 1.0)), 0)
    t = run(c, 0.0, 2.0, pos, none)
    cmd = c.command
    assert cmd.kind == "guided" and cmd.override and c.role == "relieve" and not c.holding
    # It faces the prediction (100, 2) at t = 2 s.
    assert abs(cmd.yaw_rad - math.atan2(2.0, 100.0)) < 0.01, cmd.yaw_rad
    assert [e["target_id"] for e in c.events if e["event"] == "fleet_dispatch"] == [3]
    # Its tracker has a track there: it follows it (the GCS will bind it to target 3).
    c.on_fleet_order(order(t, target_id=3, xy=(100.0, 2.0), v=(0.0, 1.0)), t)
    t = run(c, t / NS, 1.0, pos, lambda t: tracker_report(t, 9, [brief(9, (100.0, 3.0), t)]))
    assert c.command is None and c.holding and c.role == "track"
    # Another one, out of reach: it gives up after the way there plus assist_search_s (20 s) and searches.
    c2 = coop()
    run(c2, 0.0, 40.0, pos, none, make_order=lambda t: order(t, target_id=5, xy=(80.0, 0.0)))
    assert c2.command is None and c2.role == "search"
    assert [e["target_id"] for e in c2.events if e["event"] == "fleet_dispatch_timeout"] == [5]


def test_in_fleet_mode_a_peer_on_a_walker_nearby_does_not_make_it_yield():
    # Deconfliction by estimates (20 m) would leave a second walker 6 m away to the peer that took its
    # own walker up first; in fleet mode the orders decide.
    from shared.messages import DetectionReport

    c = coop()
    c.on_detection_report(DetectionReport(uav_id=2, sim_time_ns=0, status="tracking", uav_position_m=(0, 0, 10),
                                          target_position_m=(6.0, 8.0, 0.0), target_velocity_m_s=(0.0, 0.0, 0.0),
                                          tracking_since_ns=0))
    run(c, 0.0, 1.0, (0.0, 0.0, 10.0), lambda t: tracker_report(t, 2, [brief(2, (0.0, 8.0), t)]))
    assert c.command is None and c.holding and c.yielding_to is None


def test_the_mission_layer_flies_an_override_while_its_tracker_tracks():
    """TrackingPlan against the real autopilot: the tracker reports 'track' with a setpoint 3 m east;
    the cooperative layer's 'guided' override (a velocity of 3 m/s west) is what it flies."""
    from services.uav_agent.autopilot import Mode
    from services.uav_agent.coop import Command
    from services.sitl import Sitl
    from shared.messages import TrackerReport
    from shared.scenario import parse_scenario
    from tests.helpers import free_udp_port

    sc = parse_scenario({"uavs": {"count": 1}, "seed": 3, "tracking": {"enabled": True},
                         "mission": {"kind": "square", "altitude_m": 8.0, "square_side_m": 60.0, "speed_m_s": 4.0,
                                     "hover_s": 1.0}})
    s = Sitl(sc, ports={1: (free_udp_port(), free_udp_port())}, bind_host="127.0.0.1")
    with s:
        ml, ap = s.missions[1], s.autopilots[1]
        assert s.run(lambda s: ml.phase == "mission", max_sim_s=60)
        vx = []

        def step(s):
            p = ap.sensors.position_m
            ml.tracker = TrackerReport(
                uav_id=1, tick=s.tick, sim_time_ns=s.sim_time_ns, status="tracking", guidance="track",
                target_position_m=(p[0] + 8, p[1], 0.0), target_velocity_m_s=(0.0, 0.0, 0.0),
                setpoint_position_m=(p[0] + 3, p[1], 8.0))
            ml.coop = Command("guided", (float(p[0]), float(p[1]), 8.0), math.pi, 0.0,
                              velocity_m_s=(-3.0, 0.0, 0.0), override=True)
            if ml.plan.mode == "track":
                vx.append(ap.sensors.velocity_m_s[0])
            return False

        s.run(step, max_sim_s=8.0)
        assert ap.mode == Mode.GUIDED and len(vx) > 100
        steady = vx[len(vx) // 2:]
        assert max(steady) < -2.6 and min(steady) > -3.4, (min(steady), max(steady))


def test_multi_target_scenarios_get_a_fleet_mode_layer_with_or_without_cooperation():
    from services.uav_agent.agent import coop_config
    from shared.scenario import load_scenario

    small = coop_config(load_scenario("scenarios/track_multi_small.yaml"))  # no cooperation section
    assert small.fleet and not (small.assist or small.handover or small.outrun) and small.home_reserve_s is None
    paper = coop_config(load_scenario("scenarios/paper_multi.yaml"))  # cooperation.enabled
    assert paper.fleet and paper.assist and paper.handover
    assert not coop_config(load_scenario("scenarios/coop_assist.yaml")).fleet


def test_its_own_track_is_flown_to_only_instead_of_a_released_one_and_only_while_fresh():
    # Its tracker follows nothing (its track 5 coasts): the tracker's guidance decides, not the order.
    c = coop()
    pos = (0.0, 0.0, 10.0)
    run(c, 0.0, 1.0, pos, lambda t: tracker_report(t, None, [brief(5, (30.0, 0.0), t)]),
        make_order=lambda t: order(t, target_id=4, track_id=5, xy=(30.0, 0.0)))
    assert c.command is None and not c.holding
    # Following released track 2 while its track 5 was last updated 4 s ago (> P = 3 s): to the fleet's
    # estimate of target 4 (20 m north), not holding it.
    run(c, 10.0, 1.0, pos, lambda t: tracker_report(t, 2, [brief(2, (0.0, 8.0), t), brief(5, (30.0, 0.0), t - 4 * NS)]),
        make_order=lambda t: order(t, target_id=4, track_id=5, xy=(0.0, 20.0), release=(2,)))
    cmd = c.command
    assert cmd.kind == "guided" and cmd.override and c.role == "relieve" and not c.holding
    assert abs(cmd.yaw_rad - math.pi / 2) < 1e-6

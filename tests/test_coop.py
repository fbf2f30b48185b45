"""The cooperative layer (services/uav_agent/coop.py) between several UAVs on an ideal radio.

The radio here is a list: every message sent in tick k reaches its destination (a
node, or '*' for all) at tick k + 1, except where a test cuts a link between two
UAVs; with ``gcs=True`` the GCS's relay (services.gcs.service.AssistRelay) hears
every UAV and every UAV hears it, otherwise 'gcs' reaches nobody; with ``recovery`` the GCS also
runs its recovery dispatch (services.gcs.recovery.Recovery), its candidates the grounded UAVs. Tracker reports are built by hand: these tests are about
the protocol, the whole runs in tests/test_coop_run.py use the real tracker.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:  # annotations only; imported where used, not at collection
    from shared.messages import CoopMessage, TrackerReport
    from services.gcs.recovery import Recovery


TICK_NS = 20_000_000


def report(uid: int, t_ns: int, tracking: bool, pos=(50.0, 50.0, 0.0), vel=(1.0, 0.0, 0.0)) -> TrackerReport:
    from shared.messages import TrackerReport

    return TrackerReport(uav_id=uid, tick=t_ns // TICK_NS, sim_time_ns=t_ns,
                         status="tracking" if tracking else "searching", guidance="track" if tracking else "idle",
                         target_position_m=pos if tracking else None, target_velocity_m_s=vel if tracking else None,
                         setpoint_position_m=(pos[0] - 5, pos[1], 10.0) if tracking else None)


class Fleet:
    """UAVs with a cooperative layer each, stepped in lockstep on a list radio."""

    def __init__(self, positions: dict[int, tuple], endurance: dict[int, float], cfg=None, cut=(),
                 gcs: bool = False, recovery: Recovery | None = None):
        from shared.messages import CoopMessage, TrackerReport
        from services.gcs.service import AssistRelay
        from services.uav_agent.coop import CoopConfig, Cooperation

        cfg = CoopConfig() if cfg is None else cfg
        self.coops = {u: Cooperation(u, cfg, (0.0, 0.0, 0.0)) for u in positions}
        self.relay = AssistRelay(set(positions)) if gcs or recovery else None  # in range of every UAV
        self.recovery = recovery
        self.delivered: list[tuple[str, int, CoopMessage]] = []  # (src, receiving UAV, message)
        self.pos = dict(positions)
        self.endurance = dict(endurance)
        self.reports: dict[int, TrackerReport | None] = {u: None for u in positions}
        self.in_flight: list[tuple[str, str, CoopMessage]] = []
        self.cut = {frozenset(c) for c in cut}  # pairs of UAVs out of range of each other
        self.sent: list[tuple[str, str, CoopMessage]] = []
        self.t_ns = 0

    def step(self) -> None:
        from shared.messages import DetectionReport

        now = self.t_ns
        deliver, self.in_flight = self.in_flight, []
        for src, dst, msg in deliver:
            if self.relay is not None and src != "gcs" and dst in ("*", "gcs"):
                if self.recovery is not None and self.recovery.observe(msg, now):
                    continue  # an answer to the GCS's own dispatch
                for out_dst, out in self.relay.handle(msg, now):
                    self.in_flight.append(("gcs", out_dst, out))
            for u, c in self.coops.items():
                if f"uav{u}" == src or (dst != "*" and dst != f"uav{u}"):
                    continue
                if src != "gcs" and frozenset((int(src[3:]), u)) in self.cut:
                    continue
                self.delivered.append((src, u, msg))
                c.on_message(msg, now, self.pos[u], self.endurance[u])
        for u, c in self.coops.items():
            c.step(now, self.pos[u], self.endurance[u], self.reports[u], 10.0)
            for dst, msg in c.take_outbox():
                self.in_flight.append((f"uav{u}", dst, msg))
                self.sent.append((f"uav{u}", dst, msg))
        # Detection reports of tracking UAVs (the agent sends them each second; here each tick).
        # As the agent: only the UAV holding the target reports it (a yielding one does not).
        for u, rep in self.reports.items():
            if rep is not None and rep.guidance == "track" and self.coops[u].holding:
                dr = DetectionReport(uav_id=u, sim_time_ns=now, status="tracking", uav_position_m=self.pos[u],
                                     target_position_m=rep.target_position_m,
                                     target_velocity_m_s=rep.target_velocity_m_s,
                                     tracking_since_ns=self.coops[u].tracking_since_ns)
                for v, c in self.coops.items():
                    if v != u and frozenset((u, v)) not in self.cut:
                        c.on_detection_report(dr)
                if self.recovery is not None:
                    self.recovery.on_report(dr)
        if self.recovery is not None:
            grounded = {u: self.pos[u][:2] for u, c in self.coops.items() if c.grounded}
            for dst, msg in self.recovery.step(now, grounded):
                self.in_flight.append(("gcs", dst, msg))
                self.sent.append(("gcs", dst, msg))
        self.t_ns += TICK_NS

    def run(self, seconds: float, each=None) -> None:
        for _ in range(int(seconds * 1e9 / TICK_NS)):
            if each is not None:
                each(self)
            self.step()

    def events(self, uid: int, what: str) -> list[dict]:
        return [e for e in self.coops[uid].events if e["event"] == what]

    def kinds(self, src: str, kind: str) -> list[CoopMessage]:
        return [msg for s, _, msg in self.sent if s == src and msg.kind == kind]


def test_prediction_caps_the_speed():
    from services.uav_agent.coop import predict

    p = predict((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), 0, 2_000_000_000, 3.0)
    assert p == (6.0, 0.0, 0.0)


def test_handover_on_low_energy():
    # UAV 1 tracks with 200 s of flight left (reserve 240 s): it asks for a handover. UAV 2
    # (near, 800 s left) is chosen over UAV 3 (far); once UAV 2's tracker has the target the
    # handover is done and UAV 1 returns home.
    from services.uav_agent.coop import CoopConfig

    f = Fleet({1: (45.0, 50.0, 10.0), 2: (100.0, 80.0, 10.0), 3: (400.0, 400.0, 10.0)},
              {1: 200.0, 2: 800.0, 3: 800.0}, CoopConfig(handover_reserve_s=240.0, min_helper_endurance_s=300.0,
                                                        camera_pitch_rad=math.radians(30.0)))
    f.reports[1] = report(1, 0, True)
    f.run(3.0, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))
    c1, c2, c3 = f.coops[1], f.coops[2], f.coops[3]
    assert [e["purpose"] for e in f.events(1, "request_opened")] == ["handover"]
    assert {e["responder"] for e in f.events(1, "offer_received")} == {2, 3}
    assert [e["helper"] for e in f.events(1, "assign_sent")] == [2]  # the nearest one
    assert f.events(1, "ack_received") and c2.role == "relieve" and c3.role == "search"
    # The relieving UAV flies to where its forward-looking camera (30 degrees) has the target
    # estimate (50, 50) at the image centre: 12 m up (2 m above the tracking altitude), 12 tan 30 m
    # short of it on its own side, facing it, gimbal at the search pitch; at its cruise speed
    # (8 m/s), never faster (a velocity from where it is).
    cmd = c2.command
    assert cmd is not None and cmd.kind == "guided"
    assert cmd.position_m == (100.0, 80.0, 12.0) and cmd.gimbal_pitch_rad == math.radians(30.0)
    ex, ey = 50.0 - 100.0, 50.0 - 80.0
    look = 12.0 * math.tan(math.radians(30.0))
    goal = (50.0 - look * ex / math.hypot(ex, ey), 50.0 - look * ey / math.hypot(ex, ey))
    vx, vy, _ = cmd.velocity_m_s
    assert math.hypot(vx, vy) == pytest.approx(8.0)
    # (towards the estimate predicted on at its 1 m/s: a little east of (50, 50))
    assert math.atan2(vy, vx) == pytest.approx(math.atan2(goal[1] - 80.0, goal[0] - 100.0), abs=0.01)
    assert abs((math.atan2(ey, ex) - cmd.yaw_rad + math.pi) % (2 * math.pi) - math.pi) < 0.05  # facing it
    # Near that point it slows down: 0.8/s of the distance to go.
    f.pos[2] = (goal[0] + 1.0, goal[1] + 0.5, 12.0)
    f.run(0.02, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))
    vx, vy, _ = c2.command.velocity_m_s
    assert math.hypot(vx, vy) == pytest.approx(0.8 * math.hypot(1.0, 0.5), rel=0.02)
    # UAV 2's tracker takes the target: handed over, UAV 1 goes home.
    f.run(1.0, each=lambda fl: (fl.reports.__setitem__(1, report(1, fl.t_ns, True)),
                                fl.reports.__setitem__(2, report(2, fl.t_ns, True))))
    assert f.events(2, "handover_taken")
    closed = f.events(1, "request_closed")
    assert [(e["outcome"], e["by"]) for e in closed] == [("handed_over", 2)]
    assert c1.role == "return" and c1.command.kind == "rtl"
    assert c2.role == "track"
    # One request message is enough when the offers come in; no duplicate assigns were acted on.
    assert len(f.events(2, "assigned")) == 1


def test_a_handover_nobody_takes_ends_with_the_tracker_flying_home_in_time():
    """UAV 1 tracks and asks for a handover, but its only neighbour is out of radio range: the
    requests expire again and again. When its flight time left before BATT_LOW, less the way home,
    falls under home_reserve_s it gives the target up and flies home (RTL), instead of tracking on
    into the battery failsafes; its open request closes left_for_home, and it offers no help after."""
    from services.uav_agent.coop import CoopConfig

    cfg = CoopConfig(handover_reserve_s=60.0, home_reserve_s=0.0)
    f = Fleet({1: (45.0, 50.0, 10.0), 2: (600.0, 600.0, 10.0)}, {1: 90.0, 2: 800.0}, cfg, cut=[(1, 2)])
    c1 = f.coops[1]

    def chase(fl):  # the tracker has the target; 1 s of flight time goes per simulated second
        fl.reports[1] = report(1, fl.t_ns, True)
        fl.endurance[1] -= TICK_NS / 1e9

    f.run(70.0, each=chase)  # 90 -> 20 s left, 10 s from home (the Fleet's home time)
    assert len(f.events(1, "request_opened")) >= 3 and not f.events(1, "left_for_home")
    assert c1.role == "track" and c1.command is None
    f.run(12.0, each=chase)  # 20 -> 8 s: under the 10 s home
    (left,) = f.events(1, "left_for_home")
    assert left["endurance_s"] <= left["home_time_s"] and left["t_s"] == pytest.approx(80.0, abs=0.1)
    assert c1.role == "return" and c1.command.kind == "rtl"
    outcomes = [e["outcome"] for e in f.events(1, "request_closed")]
    assert outcomes[-1] == "left_for_home" and set(outcomes[:-1]) == {"expired"}, outcomes
    n = len(f.events(1, "request_opened"))
    f.run(5.0, each=chase)
    assert len(f.events(1, "request_opened")) == n and c1.command.kind == "rtl"  # no new requests
    # Without the rule (home_reserve_s null) it tracks on.
    g = Fleet({1: (45.0, 50.0, 10.0)}, {1: 90.0}, CoopConfig(handover_reserve_s=60.0, home_reserve_s=None))
    g.run(87.0, each=chase)
    assert not g.events(1, "left_for_home") and g.coops[1].role == "track"


def test_a_uav_done_with_its_target_takes_part_again_on_its_next_sortie():
    """A UAV that handed its track over flies home ('rtl') and offers nothing on the way. Landed
    (grounded), its sortie is over: the command stops, and on its next sortie (the GCS's, after a
    battery swap) it answers requests and takes a track again, as in the whole paper run, where
    the finder flies the rest of its sweep after its handover."""
    from services.uav_agent.coop import CoopConfig

    cfg = CoopConfig(handover_reserve_s=240.0, min_helper_endurance_s=300.0)
    f = Fleet({1: (45.0, 50.0, 10.0), 2: (100.0, 80.0, 10.0)}, {1: 200.0, 2: 800.0}, cfg)
    f.run(3.0, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))
    f.run(1.0, each=lambda fl: (fl.reports.__setitem__(1, report(1, fl.t_ns, True)),
                                fl.reports.__setitem__(2, report(2, fl.t_ns, True))))
    c1 = f.coops[1]
    assert [e["outcome"] for e in f.events(1, "request_closed")] == ["handed_over"]
    assert c1.role == "return" and c1.command.kind == "rtl"
    # UAV 2 runs short in turn and asks; UAV 1, on its way home (with a fresh battery's endurance
    # for the test), offers nothing: it is done with the target for this sortie.
    f.reports[1] = None
    f.endurance.update({1: 800.0, 2: 200.0})
    f.run(3.0, each=lambda fl: fl.reports.__setitem__(2, report(2, fl.t_ns, True)))
    assert f.events(2, "request_opened") and not f.events(1, "offer_sent")
    assert c1.role == "return" and c1.command.kind == "rtl"
    # Landed: the sortie is over.
    c1.grounded = True
    f.run(0.1, each=lambda fl: fl.reports.__setitem__(2, report(2, fl.t_ns, True)))
    assert f.events(1, "landed_after_target") and c1.role == "search" and c1.command is None
    # The next sortie: airborne again, it answers UAV 2's request and takes the track over.
    c1.grounded = False
    f.run(cfg.retry_s + 3.0, each=lambda fl: fl.reports.__setitem__(2, report(2, fl.t_ns, True)))
    assert f.events(1, "offer_sent") and f.events(1, "assigned"), c1.events[-4:]
    assert c1.role == "relieve" and c1.command.kind == "guided"
    f.run(1.0, each=lambda fl: (fl.reports.__setitem__(1, report(1, fl.t_ns, True)),
                                fl.reports.__setitem__(2, report(2, fl.t_ns, True))))
    assert f.events(1, "handover_taken") and c1.role == "track" and c1.command is None
    assert f.coops[2].role == "return"


def test_home_reserve_must_be_below_the_handover_reserve():
    from shared.scenario import ScenarioError, parse_scenario

    with pytest.raises(ScenarioError, match="home_reserve_s=90 must be below handover_reserve_s=90"):
        parse_scenario({"tracking": {"enabled": True},
                        "cooperation": {"enabled": True, "handover_reserve_s": 90, "home_reserve_s": 90}})
    parse_scenario({"tracking": {"enabled": True},
                    "cooperation": {"enabled": True, "handover": False, "home_reserve_s": 90}})


def test_assist_after_loss_and_reacquisition_by_a_helper():
    from services.uav_agent.coop import CoopConfig

    f = Fleet({1: (45.0, 50.0, 10.0), 2: (80.0, 60.0, 10.0), 3: (60.0, 20.0, 10.0)},
              {1: 800.0, 2: 800.0, 3: 800.0}, CoopConfig(assist_helpers=2))
    f.run(1.0, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))
    f.reports[1] = report(1, f.t_ns, False)  # the tracker gave up (P s unseen)
    f.run(3.0)
    assert [e["purpose"] for e in f.events(1, "request_opened")] == ["assist"]
    assert f.coops[1].role == "assist"  # the requester searches too
    assert {e["helper"] for e in f.events(1, "assign_sent")} == {2, 3}
    assert f.coops[2].role == "assist" and f.coops[3].role == "assist"
    # The helpers fly towards the prediction (the target walked on at 1 m/s), then spiral.
    cmd = f.coops[2].command
    assert cmd is not None and cmd.kind == "guided" and cmd.position_m[2] == 10.0
    # Helper 3's tracker finds it.
    f.run(1.0, each=lambda fl: fl.reports.__setitem__(3, report(3, fl.t_ns, True, pos=(56.0, 50.0, 0.0))))
    closed = f.events(1, "request_closed")
    assert [(e["outcome"], e["by"]) for e in closed] == [("reacquired", 3)]
    assert f.coops[2].role == "search" and f.coops[1].role == "search" and f.coops[3].role == "track"


def test_out_of_range_request_expires_and_duplicates_change_nothing():
    from shared.messages import CoopMessage
    from services.uav_agent.coop import CoopConfig, Cooperation

    cfg = CoopConfig(request_retries=2, retry_s=0.5)
    f = Fleet({1: (45.0, 50.0, 10.0), 2: (600.0, 600.0, 10.0)}, {1: 800.0, 2: 800.0}, cfg, cut=[(1, 2)])
    f.run(1.0, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))
    f.reports[1] = report(1, f.t_ns, False)
    f.run(4.0)
    assert len(f.kinds("uav1", "request")) == cfg.request_retries + 1  # sent, repeated, then given up
    assert not f.events(2, "request_heard")
    assert [e["outcome"] for e in f.events(1, "request_closed")] == ["expired"]
    # A duplicated request (e.g. the GCS's relayed copy after the direct one) is answered, not re-acted on.
    c = Cooperation(5, CoopConfig(), (0.0, 0.0, 0.0))
    req = CoopMessage(kind="request", purpose="assist", request_id=1, requester=1, sender="uav1", sim_time_ns=0,
                      target_position_m=(10.0, 0.0, 0.0), target_velocity_m_s=(0.0, 0.0, 0.0), target_time_ns=0)
    c.on_message(req, 0, (0.0, 0.0, 10.0), 800.0)
    c.on_message(req.model_copy(update={"sender": "gcs", "relayed_by": "gcs"}), 0, (0.0, 0.0, 10.0), 800.0)
    offers = [msg for dst, msg in c.take_outbox() if msg.kind == "offer"]
    assert len(offers) == 2 and len([e for e in c.events if e["event"] == "offer_sent"]) == 1
    assign = CoopMessage(kind="assign", purpose="assist", request_id=1, requester=1, sender="uav1", sim_time_ns=0,
                         responder=5, target_position_m=(10.0, 0.0, 0.0), target_velocity_m_s=(0.0, 0.0, 0.0),
                         target_time_ns=0)
    c.on_message(assign, 0, (0.0, 0.0, 10.0), 800.0)
    c.on_message(assign, 0, (0.0, 0.0, 10.0), 800.0)
    acks = [(dst, msg) for dst, msg in c.take_outbox() if msg.kind == "ack"]
    assert len(acks) == 2 and all(msg.accepted for _, msg in acks)
    assert len([e for e in c.events if e["event"] == "assigned"]) == 1 and c.role == "assist"
    # A second requester's assign while busy is refused.
    other = assign.model_copy(update={"requester": 2, "sender": "uav2"})
    c.on_message(other, 0, (0.0, 0.0, 10.0), 800.0)
    (dst, ack), = [(d, msg) for d, msg in c.take_outbox() if msg.kind == "ack"]
    assert dst == "uav2" and not ack.accepted


def test_out_of_range_neighbours_meet_through_the_gcs_relay():
    """UAVs 1 and 2 cannot hear each other; both hear the GCS. The request reaches UAV 2 only as
    the GCS's copy, its offer and ack go back through the GCS, the assign comes the same way, and
    the request is answered and closed; the metrics see 'gcs', not 'direct'."""
    from shared.messages import CoopMessage
    from services.uav_agent.coop import CoopConfig

    f = Fleet({1: (45.0, 50.0, 10.0), 2: (330.0, 60.0, 10.0)}, {1: 800.0, 2: 800.0}, CoopConfig(), cut=[(1, 2)],
              gcs=True)
    f.run(1.0, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))
    f.reports[1] = report(1, f.t_ns, False)
    f.run(4.0)
    # Nothing of UAV 1's reached UAV 2 directly, and the reverse.
    assert not [(s, u) for s, u, _ in f.delivered if {s, f"uav{u}"} == {"uav1", "uav2"}]
    (heard,) = f.events(2, "request_heard")
    assert heard["via"] == "gcs"
    (offer,) = f.events(1, "offer_received")
    assert offer["responder"] == 2 and offer["via"] == "gcs"
    assert [e["helper"] for e in f.events(1, "assign_sent")] == [2]
    assert f.events(1, "ack_received") and f.coops[2].role == "assist"
    st = f.relay.stats
    assert st["rebroadcast"]["request"] == 1 and st["forwarded"]["offer"] >= 1
    assert st["forwarded"]["assign"] >= 1 and st["forwarded"]["ack"] >= 1
    # UAV 2 finds the target: the closing goes round the same way.
    f.run(1.0, each=lambda fl: fl.reports.__setitem__(2, report(2, fl.t_ns, True, pos=(60.0, 50.0, 0.0))))
    assert [(e["outcome"], e["by"]) for e in f.events(1, "request_closed")] == [("reacquired", 2)]
    # An answer for a UAV that is not in the fleet is refused with its number.
    bad = CoopMessage(kind="offer", purpose="assist", request_id=1, requester=9, sender="uav2", sim_time_ns=0,
                      responder=2, target_position_m=(0.0, 0.0, 0.0), target_velocity_m_s=(0.0, 0.0, 0.0),
                      target_time_ns=0)
    with pytest.raises(ValueError, match="no UAV 9"):
        f.relay.handle(bad, 0)


def test_a_handover_nobody_takes_gets_a_recovery_uav_from_the_gcs():
    """UAV 1 tracks with too little energy; UAV 2 stands landed at home with a full battery and
    UAV 3 flies far away: nobody offers (a grounded UAV does not offer by itself), the request
    expires, the GCS activates UAV 2 (its nearest grounded UAV) under its own request number;
    UAV 2 flies to the estimate, takes the track, and UAV 1 hands over and returns home."""
    from services.gcs.recovery import DISPATCH_ID_BASE, Recovery
    from services.uav_agent.coop import CoopConfig

    cfg = CoopConfig(handover_reserve_s=240.0, min_helper_endurance_s=300.0, max_helper_distance_m=300.0)
    rec = Recovery(speed_m_s=8.0, assist_search_s=cfg.assist_search_s)
    f = Fleet({1: (45.0, 50.0, 10.0), 2: (0.0, 5.0, 0.0), 4: (-4.0, 5.0, 0.0), 3: (900.0, 900.0, 10.0)},
              {1: 200.0, 2: 800.0, 3: 800.0, 4: 800.0}, cfg, recovery=rec)
    f.coops[2].grounded = True
    f.coops[4].grounded = True
    track1 = lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True))  # noqa: E731
    f.run(8.0, each=track1)
    assert f.events(2, "request_heard") and not f.events(2, "offer_sent") and not f.events(1, "offer_received")
    assert f.events(1, "request_closed")[0]["outcome"] == "expired"
    (d,) = rec.dispatches
    assert d.requester == 1 and d.uav == 2 and d.acked_ns is not None and d.request_id > DISPATCH_ID_BASE
    assert [e["requester"] for e in f.events(2, "assigned")] == [1] and f.coops[2].role == "relieve"
    assert f.coops[4].role == "search" and not f.events(4, "assigned")
    # UAV 1 goes on tracking and asking meanwhile; UAV 2 flies to the target (a velocity towards it).
    assert f.coops[1].role == "track"
    cmd = f.coops[2].command
    assert cmd.kind == "guided" and math.hypot(*cmd.velocity_m_s[:2]) == pytest.approx(8.0)
    assert math.atan2(cmd.velocity_m_s[1], cmd.velocity_m_s[0]) == pytest.approx(math.atan2(45.0, 50.0), abs=0.15)
    # It launched from the ground: its search there starts once it gets there, not at the assign.
    assert f.coops[2]._task.deadline_ns > d.acked_ns + int((cfg.assist_search_s + 5.0) * 1e9)
    # The GCS refreshes the estimate from UAV 1's reports; UAV 2 follows it.
    f.pos[2] = (40.0, 45.0, 12.0)
    f.coops[2].grounded = False
    f.run(3.0, each=track1)
    assigns = [msg for msg in f.kinds("gcs", "assign") if msg.responder == 2]
    assert len(assigns) >= 2 and assigns[-1].target_time_ns > assigns[0].target_time_ns
    # (at least as new: near UAV 1 it also hears its detection reports itself)
    assert f.coops[2]._task.target_time_ns >= assigns[-1].target_time_ns
    # UAV 2's tracker has the target: the track is handed over, UAV 1 returns, the dispatch closes.
    f.run(1.0, each=lambda fl: (track1(fl), fl.reports.__setitem__(2, report(2, fl.t_ns, True))))
    assert f.events(2, "handover_taken") and f.events(1, "recovered")
    assert f.events(1, "request_closed")[-1]["outcome"] == "handed_over"
    assert f.coops[1].role == "return" and f.coops[1].command.kind == "rtl" and f.coops[2].role == "track"
    assert (d.outcome, d.by) == ("handed_over", 2)
    assert rec.summary()[0]["outcome"] == "handed_over" and not rec.busy()


def test_a_handover_whose_target_is_lost_closes_target_lost_and_an_assist_follows():
    """UAV 1 asks for a handover and UAV 2 is on its way when UAV 1's tracker gives the target up:
    the handover closes 'target_lost' (not 'expired': nobody failed to answer), an assist request
    follows with the last estimate, and the GCS, which sends a recovery UAV for an expired
    handover, sends none (UAV 3 stands ready at home)."""
    from services.gcs.recovery import Recovery
    from services.uav_agent.coop import CoopConfig

    cfg = CoopConfig(handover_reserve_s=240.0, min_helper_endurance_s=300.0)
    rec = Recovery(speed_m_s=8.0, assist_search_s=cfg.assist_search_s)
    f = Fleet({1: (45.0, 50.0, 10.0), 2: (100.0, 80.0, 10.0), 3: (0.0, 5.0, 0.0)}, {1: 200.0, 2: 800.0, 3: 800.0},
              cfg, recovery=rec)
    f.coops[3].grounded = True
    f.run(3.0, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))
    assert f.events(1, "ack_received") and f.coops[2].role == "relieve"
    f.reports[1] = report(1, f.t_ns, False)  # the tracker gave up (P s unseen)
    f.run(2.0)
    closed = f.events(1, "request_closed")
    assert [(e["purpose"], e["outcome"]) for e in closed] == [("handover", "target_lost")], closed
    assert [e["purpose"] for e in f.events(1, "request_opened")] == ["handover", "assist"]
    dones = [msg.outcome for msg in f.kinds("uav1", "done")]
    assert dones == ["target_lost"], dones
    assert not rec.dispatches and not f.events(3, "assigned")


def test_a_recovery_uav_that_refuses_is_replaced_and_a_lost_track_closes_the_dispatch():
    from shared.messages import CoopMessage, DetectionReport
    from services.gcs.recovery import Recovery

    rec = Recovery(speed_m_s=8.0, assist_search_s=60.0)
    expired = CoopMessage(kind="done", purpose="handover", request_id=3, requester=1, sender="uav1",
                          sim_time_ns=0, outcome="expired")
    assert not rec.observe(expired, 0)
    assert not rec.observe(expired.model_copy(update={"sender": "gcs", "relayed_by": "gcs"}), 0)
    (d,) = rec.dispatches  # once, though heard twice
    # No estimate heard yet: nothing to send.
    assert rec.step(0, {2: (0.0, 0.0)}) == []
    rec.on_report(DetectionReport(uav_id=1, sim_time_ns=1, status="tracking", uav_position_m=(40.0, 0.0, 10.0),
                                  target_position_m=(50.0, 0.0, 0.0), target_velocity_m_s=(0.0, 0.0, 0.0)))
    (dst, a), = rec.step(2, {2: (0.0, 0.0), 3: (10.0, 0.0)})
    assert dst == "uav3" and a.kind == "assign" and a.responder == 3 and a.relayed_by == "gcs"
    refuse = CoopMessage(kind="ack", purpose="handover", request_id=a.request_id, requester=1, sender="uav3",
                         sim_time_ns=3, responder=3, accepted=False)
    assert rec.observe(refuse, 3)  # the GCS's own: not relayed
    (dst, a2), = rec.step(4, {2: (0.0, 0.0), 3: (10.0, 0.0)})
    assert dst == "uav2" and d.tried == [3]
    # UAV 1 reports the target lost while UAV 2 never answers: the dispatch stays with UAV 2 until
    # it gives up on it; then, with nobody left and the track lost, it closes.
    for k in range(1, 5):
        rec.step(4 + k * 1_000_000_000, {2: (0.0, 0.0), 3: (10.0, 0.0)})
    assert d.uav is None and d.tried == [3, 2]
    rec.on_report(DetectionReport(uav_id=1, sim_time_ns=6_000_000_000, status="lost", uav_position_m=(40.0, 0.0, 10.0)))
    assert d.outcome == "track_lost" and not rec.busy()


def test_a_helper_without_energy_does_not_offer():
    from services.uav_agent.coop import CoopConfig

    f = Fleet({1: (45.0, 50.0, 10.0), 2: (80.0, 60.0, 10.0)}, {1: 800.0, 2: 100.0}, CoopConfig())
    f.run(1.0, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))
    f.reports[1] = report(1, f.t_ns, False)
    f.run(2.0)
    assert f.events(2, "request_heard") and not f.events(2, "offer_sent")


def test_a_helper_on_its_way_home_does_not_offer():
    """A UAV flying home (RTL, or its sweep's last item) or on the ground does not offer; the same UAV
    searching does."""
    from services.uav_agent.coop import CoopConfig

    for homebound, grounded, offers in ((True, False, False), (False, True, False), (False, False, True)):
        f = Fleet({1: (45.0, 50.0, 10.0), 2: (80.0, 60.0, 10.0)}, {1: 800.0, 2: 800.0}, CoopConfig())
        f.coops[2].homebound, f.coops[2].grounded = homebound, grounded
        f.run(1.0, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))
        f.reports[1] = report(1, f.t_ns, False)
        f.run(2.0)
        assert f.events(2, "request_heard") and bool(f.events(2, "offer_sent")) == offers, (homebound, grounded)


def test_scenario_values_reach_the_cooperative_layer():
    from services.uav_agent.coop import predict

    from shared.scenario import load_scenario
    from services.uav_agent.agent import coop_config

    sc = load_scenario("scenarios/coop_assist.yaml")
    sc = sc.model_copy(update={"cooperation": sc.cooperation.model_copy(update={"target_max_speed_m_s": 12.0})})
    cfg = coop_config(sc)
    assert cfg.camera_pitch_rad == math.radians(30.0) and cfg.target_max_speed_m_s == 12.0
    assert cfg.lost_after_s == 4.0 and cfg.relieve_climb_m == 2.0
    # The prediction of a fast target is capped at the configured speed, not at 3 m/s.
    p = predict((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), 0, 2_000_000_000, cfg.target_max_speed_m_s)
    assert p[0] == 20.0


def _runner(t_ns: int, t0_ns: int = 0) -> tuple[tuple, tuple]:
    """A runner going east along y = 50 at 5 m/s from x = 50 at t0 (position, velocity)."""
    return (50.0 + 5.0 * (t_ns - t0_ns) / 1e9, 50.0, 0.0), (5.0, 0.0, 0.0)


@pytest.mark.parametrize("taken_from_2_before", [False, True])
def test_hand_along_when_the_target_outruns_its_tracker(taken_from_2_before):
    # UAV 1 (4 m/s) tracks a 5 m/s runner: after outrun_after_s it asks for a hand-along. UAV 2,
    # 100 m ahead on the runner's path, offers; UAV 3, behind it, does not (it could never catch
    # up). UAV 2 waits ahead on the path facing along it; when its tracker has the runner, UAV 1
    # leaves it to UAV 2 and goes back to its search. ``taken_from_2_before``: UAV 1 had taken the
    # runner over from UAV 2 earlier in the chase (it would not yield it back to UAV 2 on its own):
    # its own hand-along to UAV 2 still makes it yield.
    from services.uav_agent.coop import CoopConfig

    cfg = CoopConfig(track_speed_m_s=4.0, target_max_speed_m_s=8.0, speed_m_s=4.0,
                     camera_pitch_rad=math.radians(30.0))
    f = Fleet({1: (40.0, 50.0, 10.0), 2: (150.0, 53.0, 10.0), 3: (0.0, 50.0, 10.0)},
              {1: 800.0, 2: 800.0, 3: 800.0}, cfg)
    if taken_from_2_before:
        f.coops[1]._took_from.add(2)

    def chase(fl):
        pos, vel = _runner(fl.t_ns)
        fl.reports[1] = report(1, fl.t_ns, True, pos=pos, vel=vel)
    f.run(3.5, each=chase)
    assert [e["purpose"] for e in f.events(1, "request_opened")] == ["outrun"]
    assert f.events(1, "request_opened")[0]["t_s"] == pytest.approx(2.0, abs=0.05)
    assert {e["responder"] for e in f.events(1, "offer_received")} == {2}
    assert f.coops[2].role == "relieve" and f.coops[3].role == "search"
    # UAV 2, far ahead, comes back along the path towards the runner at its cruise speed (4 m/s),
    # facing east (along the path) and closing in on the path (y = 50) from y = 53.
    cmd = f.coops[2].command
    assert cmd.kind == "guided" and abs(cmd.yaw_rad) < 1e-6 and cmd.position_m == (150.0, 53.0, 12.0)
    vx, vy, _ = cmd.velocity_m_s
    assert math.hypot(vx, vy) == pytest.approx(4.0) and vx < -3.5 and vy < 0.0
    # Nearer, it waits; just before the runner reaches it, it runs east at 4 m/s (and is overtaken).
    go, stop = f.coops[2]._outrun_distances(5.0)
    for ahead, want in ((stop - 1.0, 0.0), (go - 1.0, 4.0), (-5.0, 4.0)):
        f.pos[2] = (_runner(f.t_ns)[0][0] + ahead, 50.0, 12.0)
        f.run(0.02, each=chase)
        vx, vy, _ = f.coops[2].command.velocity_m_s
        assert vx == pytest.approx(want, abs=0.15) and abs(vy) < 0.1, (ahead, vx, vy)
    # UAV 2's tracker has the runner: handed over; UAV 1 yields and searches again.
    def both(fl):
        chase(fl)
        pos, vel = _runner(fl.t_ns)
        fl.reports[2] = report(2, fl.t_ns, True, pos=pos, vel=vel)
    f.run(0.5, each=both)
    assert [(e["outcome"], e["by"]) for e in f.events(1, "request_closed")] == [("handed_over", 2)]
    assert f.events(1, "yield") and f.events(1, "yield")[0]["to"] == 2
    c1 = f.coops[1]
    assert c1.role == "search" and c1.command.kind == "search" and not c1.holding
    assert f.coops[2].role == "track" and f.coops[2].holding


def test_hand_along_helper_gives_up_when_the_target_gets_past():
    from services.uav_agent.coop import CoopConfig

    cfg = CoopConfig(track_speed_m_s=4.0, target_max_speed_m_s=8.0, speed_m_s=4.0, outrun_pass_m=10.0)
    f = Fleet({1: (40.0, 50.0, 10.0), 2: (120.0, 50.0, 10.0)}, {1: 800.0, 2: 800.0}, cfg)

    def chase(fl):
        pos, vel = _runner(fl.t_ns)
        fl.reports[1] = report(1, fl.t_ns, True, pos=pos, vel=vel)
    f.run(3.5, each=chase)
    assert f.coops[2].role == "relieve"
    f.pos[2] = (120.0, 50.0, 10.0)  # it never moves: the runner passes it (x = 120 at 14 s)
    f.run(14.0, each=chase)
    assert [e["reason"] for e in f.events(2, "task_timeout")] == ["target passed"]
    assert f.coops[2].role == "search"
    closed = f.events(1, "request_closed")
    assert closed and closed[0]["outcome"] == "expired"
    # UAV 2 is behind the runner now: the next hand-along request gets no offer from it.
    assert not [e for e in f.events(1, "offer_received") if e["request_id"] > 1]


def test_two_uavs_on_one_target_the_later_one_yields_and_helps():
    # UAV 1 took the target up first; UAV 2's tracker confirms it a second later: UAV 2 leaves it
    # to UAV 1 (back to search, no 'tracking' reports), so it stays free. When UAV 1 loses it,
    # UAV 2 (whose tracker still has it) takes it up.
    f = Fleet({1: (40.0, 50.0, 10.0), 2: (60.0, 40.0, 10.0)}, {1: 800.0, 2: 800.0})
    f.run(1.0, each=lambda fl: fl.reports.__setitem__(1, report(1, fl.t_ns, True)))

    def both(fl):
        fl.reports[1] = report(1, fl.t_ns, True)
        fl.reports[2] = report(2, fl.t_ns, True, pos=(51.0, 50.5, 0.0))
    f.run(2.0, each=both)
    c1, c2 = f.coops[1], f.coops[2]
    assert c1.role == "track" and c1.holding
    assert c2.role == "search" and not c2.holding and c2.command.kind == "search"
    assert [e["to"] for e in f.events(2, "yield")] == [1]
    # A target 30 m away is another target: both follow their own.
    f.run(1.0, each=lambda fl: (fl.reports.__setitem__(1, report(1, fl.t_ns, True)),
                                fl.reports.__setitem__(2, report(2, fl.t_ns, True, pos=(80.0, 50.0, 0.0)))))
    assert c2.holding and c2.role == "track"
    f.run(1.0, each=both)
    assert not c2.holding
    # UAV 1 loses it; UAV 2 still sees it and takes it up (its reports stop being stale in 2.5 s).
    f.reports[1] = report(1, f.t_ns, False)
    f.run(3.0, each=lambda fl: fl.reports.__setitem__(2, report(2, fl.t_ns, True, pos=(51.0, 50.5, 0.0))))
    assert c2.holding and c2.role == "track"


def test_equal_start_the_lower_id_keeps_the_target():
    f = Fleet({1: (40.0, 50.0, 10.0), 2: (60.0, 40.0, 10.0)}, {1: 800.0, 2: 800.0})
    f.run(2.0, each=lambda fl: (fl.reports.__setitem__(1, report(1, fl.t_ns, True)),
                                fl.reports.__setitem__(2, report(2, fl.t_ns, True))))
    assert f.coops[1].holding and not f.coops[2].holding

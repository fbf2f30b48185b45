"""Cooperative tracking on board one UAV: assist requests and low-battery handover (paper 5.3).

:class:`Cooperation` is the agent's cooperative layer: pure, deterministic
logic stepped once per tick, after the tracker's report and the delivered
radio packets are in. It decides what the UAV does beside its own search and
tracking, and which :class:`shared.messages.CoopMessage` it sends; the agent
puts those on the radio (channel 'assist', through the network emulator) and
hands :attr:`Cooperation.command` to the mission layer, which flies it over
MAVLink (GUIDED position targets, or RTL).

Roles (``role``, also published for the timeline):

- ``search``: flying its search mission (or idle).
- ``track``: its tracker holds the target (the tracker's guidance flies it).
- ``assist``: helping another UAV's request: flies towards the predicted
  target position, then circles it on widening rings facing inward, with the
  search camera's forward pitch (the goal at the image centre, ``look_m``
  short of it), until its own tracker takes the target (then ``track``), the
  request is closed, or ``assist_search_s`` runs out (then back to ``search``).
- ``relieve``: the chosen helper of a handover: flies to where its camera has
  the tracking UAV's latest target estimate (its detection reports, each
  second) at the image centre, ``relieve_climb_m`` above the tracking altitude,
  facing it, until its own tracker has the target (``track``).
- ``relieve`` also names the chosen helper of a hand-along ('outrun'): facing
  along the target's path, it comes back along the path towards the
  prediction, stops, and starts running with the target (slower) just before
  it passes, so that the target overtakes it into the camera's view slowly;
  it gives up (``done`` expired) once the target is ``outrun_pass_m`` beyond
  its view.
- ``return``: handed its track over (or nobody could take it and the battery
  is low): returns home and lands (RTL).

Hand-along (the paper's stated limitation, a target faster than the UAVs):
while tracking, when the estimated target speed stays at or above
``outrun_ratio`` x ``track_speed_m_s`` for ``outrun_after_s``, the tracking UAV
asks for an 'outrun' handover. Only UAVs ahead of the target on its path, able
to reach it before it passes, offer (nearest ahead first). When the helper
has the target, the requester goes back to its search.

Deconfliction: two UAVs whose trackers hold the same target (estimates within
``dedup_radius_m``) do not both follow it. The one that took it up later yields
(ties: the lower UAV id keeps it), unless it took it over from the other, or
was sent for it (a handover or hand-along helper; an assist helper keeps it
from its requester only); the one that handed a target over yields to its
taker. A yielding UAV goes back to its search (command 'search': the mission
layer ignores its tracker's setpoints), sends no 'tracking' reports and is
free to help, so a lost target always has helpers.

Protocol (one request = (requester, request_id)):

1. The requester broadcasts ``request`` (assist: after P s without the
   target, with the prediction; handover: when its flight time left before the
   low-battery failsafe, less the time home, falls under ``handover_reserve_s``), again every ``retry_s``
   until it has assigned a helper, at most ``request_retries`` + 1 times.
2. A UAV that hears it and can help (in the air, not tracking, not busy with
   another request, within ``max_helper_distance_m`` of the estimate, with at
   least ``min_helper_endurance_s`` of flight left) sends ``offer``. A UAV on the
   ground does not: for a handover nobody took, the GCS may send one
   (services/gcs/recovery.py), with an ``assign`` of its own.
3. ``offer_window_s`` after the first request, the requester assigns the
   best offers (nearest first; at most ``assist_helpers``, one for a
   handover) with ``assign``; the helper answers ``ack`` (accepted, or not
   when it became busy meanwhile) and starts. An assign without an ack is
   repeated every ``retry_s``, and after ``request_retries`` repeats the next
   offer is tried.
4. The request is closed with ``done``: ``reacquired`` (the requester or a
   helper has the target again), ``handed_over`` (the helper's tracker has
   the target; the requester then returns home, or after a hand-along goes
   back to its search) or ``expired`` (nobody answered, or the helpers did not
   find it within ``assist_search_s``, or a hand-along helper saw it pass), or
   ``left_for_home`` (the requester's flight time left, less the time home, fell
   under ``home_reserve_s`` before anyone took the track: it flies home).

Several targets (``fleet``, with ``tracking.multi_target``): the GCS fuses every
UAV's tracks into fleet targets and sends each tracked UAV its order once a
second (:class:`shared.messages.FleetOrder`, channel 'fleet', through the
network emulator; services/gcs/fleet.py). The tracker follows its oldest
confirmed track; when the order lists that track among those to release (its
target is another UAV's), the UAV leaves it (``yielding_to`` 0, the fleet): to
its own track of the target it was given (updated within ``lost_after_s``;
else to the fleet's estimate of that target), flown as a 'guided'
``override`` (the tracker's setpoints are not flown), or else back to its sweep
(``search``). A UAV dispatched to a target (the order names no track of its
own) that is not tracking flies to the fleet's estimate, predicted at
constant velocity, facing it, role ``relieve``, until its tracker has a track
(the GCS then binds it to the target), or for the way there plus
``assist_search_s`` (then it gives that target up). A UAV tracking one target
that finds another reports it with all its tracks, and the GCS assigns it. An
order older than ``order_fresh_s`` is void. The dedup by estimates
(Deconfliction) is off in this mode: the orders say who keeps a target.

Duplicates (the GCS's relayed copies, repeated requests and assigns) are
answered again but change nothing: each receiver keeps the set of
(requester, request_id, kind) it has acted on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from shared.messages import CoopMessage, DetectionReport, FleetOrder, TrackerReport, Vec3
from shared.nofly import NoFly, NoFlyError, polyline_length
from shared.prediction import LAUNCH_S, predict  # noqa: F401 (predict: re-exported)
from shared.prediction import clip_speed as _clip_speed

_NS = 1_000_000_000
OUTRUN_RETRY_S = 10.0  # after a hand-along nobody could take, before the next request [s]
FLY_TO_GAIN_PER_S = 0.8  # helpers' approach: velocity per metre to go [1/s] (capped at the cruise speed)
HELPER_ACCEL_M_S2 = 2.5  # a hand-along helper's planned acceleration (the autopilot's WPNAV_ACCEL) [m/s^2]


@dataclass(frozen=True)
class CoopConfig:
    """Tuning of :class:`Cooperation` (scenario section ``cooperation``; see the module notes)."""

    assist: bool = True
    handover: bool = True
    lost_after_s: float = 3.0
    assist_helpers: int = 2
    offer_window_s: float = 1.0
    retry_s: float = 1.0
    request_retries: int = 3
    assist_search_s: float = 60.0
    assist_ring_m: float = 8.0
    max_helper_distance_m: float = 600.0
    min_helper_endurance_s: float = 240.0
    handover_reserve_s: float = 90.0
    home_reserve_s: float | None = 0.0
    relieve_climb_m: float = 2.0
    camera_pitch_rad: float = 0.0
    altitude_m: float = 10.0
    speed_m_s: float = 8.0
    target_max_speed_m_s: float = 3.0
    outrun: bool = True
    track_speed_m_s: float = 8.0
    outrun_ratio: float = 0.9
    outrun_after_s: float = 2.0
    outrun_pass_m: float = 15.0
    dedup_radius_m: float = 20.0
    report_fresh_s: float = 2.5
    fleet: bool = False  # tracking.multi_target: the GCS's FleetOrders say who tracks what (no dedup by estimate)
    order_fresh_s: float = 3.5  # an order older than this is void [s] (the GCS sends one a second)


@dataclass(frozen=True)
class Command:
    """What the mission layer should fly: ``kind`` 'guided' (position target ``position_m`` [m,
    world ENU], heading ``yaw_rad`` [rad, CCW from east], camera pitched ``gimbal_pitch_rad`` from
    nadir [rad]; with ``velocity_m_s`` [m/s, world ENU] a velocity flown from ``position_m``, the
    UAV's own position), 'rtl', or 'search' (go on with the search; do not follow the tracker:
    another UAV has the target)."""

    kind: str
    position_m: Vec3 | None = None
    yaw_rad: float | None = None
    gimbal_pitch_rad: float = 0.0
    velocity_m_s: Vec3 | None = None  # 'guided' with a velocity: fly it from position_m (the UAV's own)
    override: bool = False  # 'guided' flown even while the tracker tracks (a track the fleet gave to another UAV)


@dataclass
class _Request:
    """A request this UAV made."""

    purpose: str
    request_id: int
    opened_ns: int
    target_position_m: Vec3
    target_velocity_m_s: Vec3
    target_time_ns: int
    sends: int = 0
    next_send_ns: int = 0
    offers: dict[int, float] = field(default_factory=dict)  # responder -> distance [m]
    via: dict[int, str] = field(default_factory=dict)  # responder -> node its offer came through
    assigned: dict[int, tuple[int, int]] = field(default_factory=dict)  # helper -> (sends, next send ns)
    acked: set[int] = field(default_factory=set)
    refused: set[int] = field(default_factory=set)
    assign_started_ns: int | None = None


@dataclass
class _Task:
    """A request this UAV helps with."""

    purpose: str
    requester: int
    request_id: int
    started_ns: int
    target_position_m: Vec3
    target_velocity_m_s: Vec3
    target_time_ns: int
    deadline_ns: int  # gives up searching then

    def retarget(self, position_m: Vec3, velocity_m_s: Vec3 | None, time_ns: int) -> None:
        """A newer target estimate (the requester's report, or the GCS's assign)."""
        self.target_position_m = position_m
        self.target_velocity_m_s = velocity_m_s or (0.0, 0.0, 0.0)
        self.target_time_ns = time_ns


def _dist2d(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def path_coordinates(target_m: Vec3, velocity_m_s: Vec3, position_m: Vec3) -> tuple[float, float] | None:
    """(along, across) [m] of ``position_m`` relative to a target moving with ``velocity_m_s``: how far
    ahead of it on its path (negative: behind) and how far to the side (left positive); None when it
    hardly moves."""
    s = math.hypot(velocity_m_s[0], velocity_m_s[1])
    if s < 0.5:
        return None
    ux, uy = velocity_m_s[0] / s, velocity_m_s[1] / s
    dx, dy = position_m[0] - target_m[0], position_m[1] - target_m[1]
    return dx * ux + dy * uy, dy * ux - dx * uy


class Cooperation:
    """One UAV's cooperative layer (see the module notes)."""

    def __init__(self, uav_id: int, config: CoopConfig, home_m: Vec3, nofly: NoFly | None = None):
        self.uav_id = uav_id
        self.node = f"uav{uav_id}"
        self.cfg = config
        self.home_m = home_m
        self.nofly = nofly if nofly is not None and not nofly.empty else None  # keep-outs: flights go round them
        self.homebound = False  # flying home or landing (RTL, LAND, a mission's RTL item): offers no help (agent sets it)
        # Disarmed on the ground (agent sets it): it offers no help of its own; the GCS may send it
        # as a recovery UAV (an 'assign' with relayed_by 'gcs', services/gcs/recovery.py).
        self.grounded = False
        self.role = "search"
        self.command: Command | None = None
        self.outbox: list[tuple[str, CoopMessage]] = []  # (destination node or '*', message)
        self.events: list[dict] = []  # what happened, for the run's coop log
        self._next_id = 1
        self._request: _Request | None = None
        self._task: _Task | None = None
        self._seen: set[tuple[int, int, str, int | None]] = set()
        self._closed: set[tuple[int, int]] = set()
        self._last_estimate: tuple[Vec3, Vec3, int] | None = None  # own tracker's: position, velocity, time
        self._tracking = False
        self._lost_since_ns: int | None = None
        self._handed_over = False
        self._left_for_home = False  # gave the target up for home: nobody took it over in time
        self._peer_reports: dict[int, DetectionReport] = {}
        self._ring_s: float | None = None  # task time [s] at which the assist spiral began
        self.tracking_since_ns: int | None = None  # start of the present hold on the target (None: none)
        self.yielding_to: int | None = None  # the peer this UAV leaves its target to
        self._yield_to: set[int] = set()  # took a target from us (hand-along): theirs while we see it
        self._took_from: set[int] = set()  # we took it from them: ours while we see it
        self._fast_since_ns: int | None = None
        self._next_outrun_ns = 0
        self._order: FleetOrder | None = None  # the GCS's latest fleet order (cfg.fleet)
        self._order_rx_ns = 0
        self._dispatch: tuple[int, int] | None = None  # (fleet target id, give-up time [ns]) while sent for it
        self._dispatch_over: set[int] = set()  # fleet targets it was sent for and did not find in time
        self._fleet_holding = False  # flies to its own track of its fleet target (the tracker follows another)

    # ------------------------------------------------------------------ helpers
    def _event(self, now_ns: int, what: str, **kw) -> None:
        self.events.append({"t_s": now_ns / _NS, "uav_id": self.uav_id, "event": what, **kw})

    def _send(self, dst: str, now_ns: int, kind: str, purpose: str, requester: int, request_id: int, **kw) -> None:
        self.outbox.append((dst, CoopMessage(kind=kind, purpose=purpose, request_id=request_id, requester=requester,
                                             sender=self.node, sim_time_ns=now_ns, **kw)))

    def _set_role(self, now_ns: int, role: str, **kw) -> None:
        if role != self.role:
            self._event(now_ns, "role", role=role, previous=self.role, **kw)
            self.role = role

    @property
    def holding(self) -> bool:
        """Whether this UAV tracks the target as its holder (its tracker has it and it does not yield; or,
        with ``fleet``, it flies to its own track of the fleet target it was given)."""
        return self._tracking or self._fleet_holding

    @property
    def _done_with_target(self) -> bool:
        """Handed the track over, or left it for home: this UAV flies home and takes no more part in
        this sortie (on the ground again it is reset for the next one)."""
        return self._handed_over or self._left_for_home

    def take_outbox(self) -> list[tuple[str, CoopMessage]]:
        out, self.outbox = self.outbox, []
        return out

    # ------------------------------------------------------------------ inputs
    def on_detection_report(self, r: DetectionReport) -> None:
        if r.uav_id != self.uav_id:
            self._peer_reports[r.uav_id] = r

    def on_fleet_order(self, order: FleetOrder, now_ns: int) -> None:
        """The GCS's fleet order for this UAV (channel 'fleet'; ``fleet`` mode): the latest one counts."""
        if order.uav_id != self.uav_id or (self._order is not None and order.sim_time_ns < self._order.sim_time_ns):
            return
        old = self._order
        if old is None or (old.target_id, old.track_id, old.release_track_ids) != \
                (order.target_id, order.track_id, order.release_track_ids):
            self._event(now_ns, "fleet_order", target_id=order.target_id, track_id=order.track_id,
                        release=list(order.release_track_ids))
        self._order, self._order_rx_ns = order, now_ns

    def on_message(self, msg: CoopMessage, now_ns: int, position_m: Vec3, endurance_s: float | None) -> None:
        """A CoopMessage delivered by the radio (from a UAV, or a copy the GCS relayed)."""
        key = (msg.requester, msg.request_id, msg.kind, msg.responder)
        first = key not in self._seen
        self._seen.add(key)
        if msg.kind == "request":
            self._on_request(msg, now_ns, position_m, endurance_s, first)
        elif msg.kind == "offer" and msg.requester == self.uav_id:
            req = self._request
            if req is not None and req.request_id == msg.request_id and msg.responder is not None:
                if msg.responder not in req.offers:
                    self._event(now_ns, "offer_received", request_id=msg.request_id, responder=msg.responder,
                                distance_m=msg.distance_m, via=msg.relayed_by or "direct")
                req.offers[msg.responder] = float(msg.distance_m if msg.distance_m is not None else 1e9)
                req.via.setdefault(msg.responder, "gcs" if msg.relayed_by else f"uav{msg.responder}")
        elif msg.kind == "assign" and msg.responder == self.uav_id:
            self._on_assign(msg, now_ns, first, position_m)
        elif msg.kind == "ack" and msg.requester == self.uav_id:
            req = self._request
            if req is not None and req.request_id == msg.request_id and msg.responder in req.assigned:
                if msg.accepted and msg.responder not in req.acked:
                    req.acked.add(msg.responder)
                    self._event(now_ns, "ack_received", request_id=msg.request_id, responder=msg.responder)
                elif not msg.accepted and msg.responder not in req.refused:
                    req.refused.add(msg.responder)
                    self._event(now_ns, "refused", request_id=msg.request_id, responder=msg.responder)
        elif msg.kind == "done":
            self._on_done(msg, now_ns, first)

    def _can_help(self, target_m: Vec3, position_m: Vec3, endurance_s: float | None) -> bool:
        return (not self._tracking and self._task is None and self._request is None and not self._done_with_target
                and self.role == "search" and not self.homebound and not self.grounded
                and _dist2d(position_m, target_m) <= self.cfg.max_helper_distance_m
                and endurance_s is not None and endurance_s >= self.cfg.min_helper_endurance_s)

    def _outrun_distance(self, target_m: Vec3, velocity_m_s: Vec3, position_m: Vec3) -> float | None:
        """How far ahead of the target on its path this UAV is [m], when it can get onto the path
        (across at cruise speed) before the target comes within the meeting lead; else None."""
        pc = path_coordinates(target_m, _clip_speed(velocity_m_s, self.cfg.target_max_speed_m_s), position_m)
        if pc is None:
            return None
        along, across = pc[0], abs(pc[1])
        v = math.hypot(*_clip_speed(velocity_m_s, self.cfg.target_max_speed_m_s)[:2])
        lead = self._outrun_distances(v)[1]
        if along <= lead or across / max(self.cfg.speed_m_s, 0.5) >= (along - lead) / v:
            return None
        return along

    def _on_request(self, msg: CoopMessage, now_ns: int, position_m: Vec3, endurance_s, first: bool) -> None:
        if msg.requester == self.uav_id or (msg.requester, msg.request_id) in self._closed:
            return
        if first:
            self._event(now_ns, "request_heard", requester=msg.requester, request_id=msg.request_id,
                        purpose=msg.purpose, via=msg.relayed_by or "direct")
        if msg.target_position_m is None:
            return
        target = predict(msg.target_position_m, msg.target_velocity_m_s or (0.0, 0.0, 0.0),
                         msg.target_time_ns or msg.sim_time_ns, now_ns, self.cfg.target_max_speed_m_s)
        task = self._task
        if task is not None and (task.requester, task.request_id) == (msg.requester, msg.request_id):
            return  # already helping with it
        if not self._can_help(target, position_m, endurance_s):
            return
        dist = _dist2d(position_m, target)
        if msg.purpose == "outrun":
            ahead = self._outrun_distance(target, msg.target_velocity_m_s or (0.0, 0.0, 0.0), position_m)
            if ahead is None:
                return  # behind the target, or too far to the side: a slower UAV cannot meet it
            dist = ahead
        if (msg.requester, msg.request_id, "offer_sent", None) not in self._seen:
            self._seen.add((msg.requester, msg.request_id, "offer_sent", None))
            self._event(now_ns, "offer_sent", requester=msg.requester, request_id=msg.request_id,
                        distance_m=round(dist, 1))
        # An answer to the GCS's relayed copy goes back through the GCS.
        self._send("gcs" if msg.relayed_by else f"uav{msg.requester}", now_ns, "offer", msg.purpose, msg.requester,
                   msg.request_id, responder=self.uav_id, distance_m=dist, endurance_s=endurance_s)

    def _on_assign(self, msg: CoopMessage, now_ns: int, first: bool, position_m: Vec3) -> None:
        task = self._task
        mine = task is not None and (task.requester, task.request_id) == (msg.requester, msg.request_id)
        back = "gcs" if msg.relayed_by else f"uav{msg.requester}"
        if mine:  # a repeat: the ack was lost, or (from the GCS) a newer target estimate
            if (msg.target_position_m is not None and msg.target_time_ns is not None
                    and msg.target_time_ns > task.target_time_ns):
                task.retarget(msg.target_position_m, msg.target_velocity_m_s, msg.target_time_ns)
            self._send(back, now_ns, "ack", msg.purpose, msg.requester, msg.request_id,
                       responder=self.uav_id, accepted=True)
            return
        busy = (self._tracking or task is not None or self._request is not None or self._done_with_target
                or (msg.requester, msg.request_id) in self._closed or msg.target_position_m is None)
        self._send(back, now_ns, "ack", msg.purpose, msg.requester, msg.request_id,
                   responder=self.uav_id, accepted=not busy)
        if busy:
            if first:
                self._event(now_ns, "assign_refused", requester=msg.requester, request_id=msg.request_id)
            return
        self._ring_s = None
        travel_s = 0.0
        if msg.purpose == "handover":
            # Its search time starts when it gets there (a recovery UAV may come from far away).
            travel_s = _dist2d(position_m, msg.target_position_m) / max(0.5, self.cfg.speed_m_s)
            travel_s += LAUNCH_S if self.grounded else 0.0
        deadline = now_ns + int((travel_s + self.cfg.assist_search_s) * _NS)
        self._task = _Task(msg.purpose, msg.requester, msg.request_id, now_ns, msg.target_position_m,
                           msg.target_velocity_m_s or (0.0, 0.0, 0.0), msg.target_time_ns or msg.sim_time_ns,
                           deadline)
        self._event(now_ns, "assigned", requester=msg.requester, request_id=msg.request_id, purpose=msg.purpose,
                    by=msg.sender)
        self._set_role(now_ns, "assist" if msg.purpose == "assist" else "relieve")

    def _on_done(self, msg: CoopMessage, now_ns: int, first: bool) -> None:
        rid = (msg.requester, msg.request_id)
        req = self._request
        if msg.requester == self.uav_id:
            # A helper closes our request: its tracker has the target (handed over / reacquired).
            if req is not None and req.request_id == msg.request_id:
                self._close(now_ns, msg.outcome, by=msg.responder)
            elif (msg.purpose == "handover" and msg.outcome == "handed_over" and first and not self._handed_over
                  and (req is None or req.purpose == "handover")):
                # A recovery UAV the GCS sent for an earlier request nobody took (its own request
                # number) has the target: the track is handed over all the same.
                self._event(now_ns, "recovered", request_id=msg.request_id, by=msg.responder)
                if req is not None:
                    self._close(now_ns, "handed_over", by=msg.responder)
                else:
                    self._handed_over = True
            return
        if rid in self._closed:
            return
        self._closed.add(rid)
        task = self._task
        if task is not None and (task.requester, task.request_id) == rid:
            self._event(now_ns, "task_closed", requester=msg.requester, request_id=msg.request_id,
                        outcome=msg.outcome)
            self._task = None
            if not self._tracking:
                self._set_role(now_ns, "search")

    # ------------------------------------------------------------------ the requester side
    def _open(self, now_ns: int, purpose: str, est: tuple[Vec3, Vec3, int]) -> None:
        req = _Request(purpose, self._next_id, now_ns, est[0], est[1], est[2], next_send_ns=now_ns)
        self._next_id += 1
        self._request = req
        self._event(now_ns, "request_opened", request_id=req.request_id, purpose=purpose)

    def _close(self, now_ns: int, outcome: str, by: int | None = None) -> None:
        req = self._request
        if req is None:
            return
        self._request = None
        self._closed.add((self.uav_id, req.request_id))
        self._event(now_ns, "request_closed", request_id=req.request_id, purpose=req.purpose, outcome=outcome,
                    offers=sorted(req.offers), helpers=sorted(req.acked), by=by,
                    duration_s=round((now_ns - req.opened_ns) / _NS, 3))
        self._send("*", now_ns, "done", req.purpose, self.uav_id, req.request_id, outcome=outcome, responder=by)
        if req.purpose == "handover" and outcome == "handed_over":
            self._handed_over = True
        if req.purpose == "outrun":
            # After a failed hand-along (nobody ahead), wait before asking again.
            wait_s = self.cfg.retry_s if outcome == "handed_over" else OUTRUN_RETRY_S
            self._next_outrun_ns = now_ns + int(wait_s * _NS)
            if outcome == "handed_over" and by is not None:
                self._yield_to.add(by)
                # Handed along to a UAV this one once took the target from: the new hand-along
                # stands, so yield to it (the old "ours while we see it" no longer holds).
                self._took_from.discard(by)

    def _leave_for_home(self, now_ns: int, endurance_s: float, home_time_s: float) -> None:
        """Nobody took the track over before the reserve for the way home ran out: give the target up
        and fly home now (an open request closes ``left_for_home``)."""
        self._close(now_ns, "left_for_home")
        self._left_for_home = True
        self._event(now_ns, "left_for_home", endurance_s=round(endurance_s, 1), home_time_s=round(home_time_s, 1))
        self._set_role(now_ns, "return")
        self.command = Command("rtl")

    def _service_request(self, now_ns: int) -> None:
        req, cfg = self._request, self.cfg
        if req is None:
            return
        est_now = predict(req.target_position_m, req.target_velocity_m_s, req.target_time_ns, now_ns,
                          cfg.target_max_speed_m_s)
        if req.purpose in ("handover", "outrun") and self._last_estimate is not None:
            req.target_position_m, req.target_velocity_m_s, req.target_time_ns = self._last_estimate
        window_over = now_ns >= req.opened_ns + int(cfg.offer_window_s * _NS)
        want = cfg.assist_helpers if req.purpose == "assist" else 1
        # Assign the best offers once the window is over.
        if window_over:
            live = [h for h in req.assigned if h not in req.refused]
            exhausted = [h for h, (n, _) in req.assigned.items()
                         if h not in req.acked and n > cfg.request_retries]
            for h in exhausted:
                req.refused.add(h)
            live = [h for h in req.assigned if h not in req.refused]
            if len(live) < want:
                for h in sorted(req.offers, key=lambda r: (req.offers[r], r)):
                    if len(live) >= want:
                        break
                    if h not in req.assigned:
                        req.assigned[h] = (0, now_ns)
                        live.append(h)
                        if req.assign_started_ns is None:
                            req.assign_started_ns = now_ns
                        self._event(now_ns, "assign_sent", request_id=req.request_id, helper=h)
            for h in live:
                n, nxt = req.assigned[h]
                if h in req.acked or now_ns < nxt:
                    continue
                self._send(req.via.get(h, f"uav{h}"), now_ns, "assign", req.purpose, self.uav_id, req.request_id,
                           responder=h,
                           target_position_m=est_now, target_velocity_m_s=req.target_velocity_m_s,
                           target_time_ns=now_ns)
                req.assigned[h] = (n + 1, now_ns + int(cfg.retry_s * _NS))
        # Repeat the request while nobody has been assigned.
        if not req.assigned and now_ns >= req.next_send_ns:
            if req.sends > cfg.request_retries:
                if window_over:
                    self._close(now_ns, "expired")
                return
            self._send("*", now_ns, "request", req.purpose, self.uav_id, req.request_id,
                       target_position_m=est_now, target_velocity_m_s=req.target_velocity_m_s, target_time_ns=now_ns)
            req.sends += 1
            req.next_send_ns = now_ns + int(cfg.retry_s * _NS)
            if req.sends == 1:
                self._event(now_ns, "request_sent", request_id=req.request_id, purpose=req.purpose)
        # Helpers that refused or never answered, and no offers left: give up.
        if req.assigned and all(h in req.refused for h in req.assigned) and \
                all(h in req.assigned for h in req.offers):
            self._close(now_ns, "expired")
            return
        # Assist: the helpers search for assist_search_s (a hand-along helper has as long).
        if req.purpose in ("assist", "outrun") and now_ns - req.opened_ns > int(cfg.assist_search_s * _NS):
            self._close(now_ns, "expired")

    # ------------------------------------------------------------------ the helper side
    def _service_task(self, now_ns: int, position_m: Vec3) -> None:
        task, cfg = self._task, self.cfg
        if task is None:
            return
        if self._tracking:
            if task.purpose in ("handover", "outrun"):
                # The helper's tracker has the target: the handover is complete.
                self._event(now_ns, "handover_taken", requester=task.requester, request_id=task.request_id,
                            purpose=task.purpose)
                self._send("*", now_ns, "done", task.purpose, task.requester, task.request_id,
                           outcome="handed_over", responder=self.uav_id)
                self._took_from.add(task.requester)
            else:
                self._event(now_ns, "reacquired", requester=task.requester, request_id=task.request_id)
                self._send("*", now_ns, "done", "assist", task.requester, task.request_id,
                           outcome="reacquired", responder=self.uav_id)
            self._closed.add((task.requester, task.request_id))
            self._task = None
            return
        if now_ns > task.deadline_ns:
            self._event(now_ns, "task_timeout", requester=task.requester, request_id=task.request_id)
            self._task = None
            self._set_role(now_ns, "search")
            return
        if task.purpose in ("handover", "outrun"):
            rep = self._peer_reports.get(task.requester)
            if rep is not None and rep.target_position_m is not None and rep.sim_time_ns >= task.target_time_ns:
                task.retarget(rep.target_position_m, rep.target_velocity_m_s, rep.sim_time_ns)
        goal = predict(task.target_position_m, task.target_velocity_m_s, task.target_time_ns, now_ns,
                       cfg.target_max_speed_m_s)
        # The camera looks ahead (the search gimbal pitch): fly to where the goal lies at the
        # image centre, look_m short of it, facing it; a camera pitched forward finds a standing
        # figure far better than one looking straight down at it (docs/detection.md).
        if task.purpose == "handover":
            alt = cfg.altitude_m + cfg.relieve_climb_m
            self.command = self._look_at(goal, position_m, alt)
            return
        if task.purpose == "outrun":
            self._meet(now_ns, task, goal, position_m)
            return
        # Assist: go to the prediction, then widening rings around it (a ring every assist_ring_m,
        # one lap per ring at the cruise speed), looking inward at the ring's own radius.
        look = self._look_m(cfg.altitude_m)
        d = _dist2d(position_m, goal)
        since = (now_ns - task.started_ns) / _NS
        if d > cfg.assist_ring_m * 1.5 + look and self._ring_s is None:
            self.command = self._look_at(goal, position_m, cfg.altitude_m)
            return
        if self._ring_s is None:
            self._ring_s = since
        t = since - self._ring_s
        r, theta = self._spiral(t)
        px, py = goal[0] + (r + look) * math.cos(theta), goal[1] + (r + look) * math.sin(theta)
        self.command = self._fly_to((px, py, cfg.altitude_m), position_m, theta + math.pi)

    def _outrun_distances(self, target_speed_m_s: float) -> tuple[float, float]:
        """(go, stop) [m]: a hand-along helper ahead of a target coming at ``target_speed_m_s`` starts
        running with it once the target is ``go`` behind, so that it is at its cruise speed as the
        target passes under it; it stops coming back towards it at ``stop``, so that it is at rest by
        ``go`` (braking and accelerating at HELPER_ACCEL_M_S2)."""
        vmax = max(0.5, self.cfg.speed_m_s)
        t_b = vmax / HELPER_ACCEL_M_S2
        go = max(3.0, target_speed_m_s * t_b - 0.5 * vmax * t_b) + 2.0
        return go, go + (target_speed_m_s + 0.5 * vmax) * t_b

    def _meet(self, now_ns: int, task: _Task, goal: Vec3, position_m: Vec3) -> None:
        """Hand-along helper, facing along the target's path: it comes back along the path towards
        the predicted target at its cruise speed, stops, and starts running with it (at its cruise
        speed, slower than the target) just before the target passes under it, so that the target
        then overtakes it into the forward-looking camera's view slowly. Flown as velocities (and
        0.5/s of the distance to the path, across it), never above the cruise speed: a position
        target far ahead would let the autopilot's position controller run faster."""
        cfg = self.cfg
        v = _clip_speed(task.target_velocity_m_s, cfg.target_max_speed_m_s)
        s = math.hypot(v[0], v[1])
        alt = cfg.altitude_m + cfg.relieve_climb_m
        if s < 0.5:  # the target stopped: an ordinary approach
            self.command = self._look_at(goal, position_m, alt)
            return
        ux, uy = v[0] / s, v[1] / s
        along, across = path_coordinates(goal, v, position_m)
        if along < -(self._look_m(alt) + cfg.outrun_pass_m):
            # It got past and away before this UAV's tracker had it.
            self._event(now_ns, "task_timeout", requester=task.requester, request_id=task.request_id,
                        reason="target passed")
            self._send("*", now_ns, "done", task.purpose, task.requester, task.request_id, outcome="expired",
                       responder=self.uav_id)
            self._closed.add((task.requester, task.request_id))
            self._task = None
            self._set_role(now_ns, "search")
            return
        vmax = max(0.5, cfg.speed_m_s)
        go, stop = self._outrun_distances(s)
        v_along = -vmax if along > stop else (0.0 if along > go else vmax)
        v_across = max(-vmax, min(vmax, -0.5 * across))
        vx, vy = ux * v_along - uy * v_across, uy * v_along + ux * v_across
        vx, vy, _ = _clip_speed((vx, vy, 0.0), vmax)
        self.command = Command("guided", (position_m[0], position_m[1], alt), math.atan2(uy, ux),
                               cfg.camera_pitch_rad, velocity_m_s=(vx, vy, 0.0))

    def _look_m(self, altitude_m: float) -> float:
        """How far ahead of the UAV the optical axis meets the ground [m]."""
        return altitude_m * math.tan(min(max(self.cfg.camera_pitch_rad, 0.0), math.radians(80.0)))

    def _look_at(self, goal: Vec3, position_m: Vec3, altitude_m: float) -> Command:
        """Fly to look_m short of ``goal`` on the side the UAV comes from, facing it."""
        look = self._look_m(altitude_m)
        dx, dy = goal[0] - position_m[0], goal[1] - position_m[1]
        d = math.hypot(dx, dy)
        yaw = math.atan2(dy, dx) if d > 1e-6 else 0.0
        ux, uy = (dx / d, dy / d) if d > 1e-6 else (1.0, 0.0)
        return self._fly_to((goal[0] - look * ux, goal[1] - look * uy, altitude_m), position_m, yaw)

    def _fly_to(self, point: Vec3, position_m: Vec3, yaw_rad: float) -> Command:
        """A 'guided' command towards ``point`` (its altitude as the height target) as a horizontal
        velocity, FLY_TO_GAIN_PER_S of the distance, capped at the cruise speed (a position target
        far away would let the autopilot's position controller fly faster than the cruise speed),
        heading ``yaw_rad``, the camera at the search pitch. With ``nofly`` (the scenario's
        keep-outs) it heads for the next corner of the shortest route round them instead."""
        vmax = max(0.5, self.cfg.speed_m_s)
        aim, togo = (point[0], point[1]), None
        nf = self.nofly
        if nf is not None:
            # Round the keep-outs: towards the route's next corner, at the speed the whole route's
            # length allows (a goal inside a keep-out becomes the nearest point clear of it).
            try:
                goal = nf.escape(aim) if nf.violates(aim) else aim
                path = nf.route((position_m[0], position_m[1]), goal)
            except NoFlyError:
                path = None
            if path is not None:
                aim, togo = (path[1] if len(path) > 1 else goal), polyline_length(path)
        dx, dy = aim[0] - position_m[0], aim[1] - position_m[1]
        if togo is not None and math.hypot(dx, dy) > 1e-9:
            scale = min(vmax, FLY_TO_GAIN_PER_S * togo) / math.hypot(dx, dy)
            v = (dx * scale, dy * scale, 0.0)
        else:
            v = _clip_speed((FLY_TO_GAIN_PER_S * dx, FLY_TO_GAIN_PER_S * dy, 0.0), vmax)
        return Command("guided", (position_m[0], position_m[1], point[2]), yaw_rad, self.cfg.camera_pitch_rad,
                       velocity_m_s=v)

    def _spiral(self, t_s: float) -> tuple[float, float]:
        """(radius [m], angle [rad]) of an Archimedean spiral from the centre outward: the radius grows
        by ``assist_ring_m`` per lap, flown at about the cruise speed."""
        ring = self.cfg.assist_ring_m
        v = max(1.0, self.cfg.speed_m_s * 0.6)
        # Arc length of r = a theta is about a theta^2 / 2 for theta >> 1: theta = sqrt(2 s / a).
        a = ring / (2.0 * math.pi)
        theta = math.sqrt(2.0 * v * t_s / a) + 2.0 * math.pi
        return a * theta, theta

    def _check_outrun(self, now_ns: int) -> None:
        """Ask for a hand-along when the tracked target has been faster than this UAV can follow
        (``outrun_ratio`` x ``track_speed_m_s``) for ``outrun_after_s``."""
        cfg = self.cfg
        v = self._last_estimate[1] if self._last_estimate is not None else (0.0, 0.0, 0.0)
        if not cfg.outrun or math.hypot(v[0], v[1]) < cfg.outrun_ratio * cfg.track_speed_m_s:
            self._fast_since_ns = None
            return
        if self._fast_since_ns is None:
            self._fast_since_ns = now_ns
        if (self._request is None and now_ns - self._fast_since_ns >= int(cfg.outrun_after_s * _NS)
                and now_ns >= self._next_outrun_ns):
            self._open(now_ns, "outrun", self._last_estimate)

    def _fleet_step(self, now_ns: int, position_m: Vec3, report: TrackerReport | None,
                    seen: bool) -> tuple[bool, Command | None, str | None]:
        """``fleet`` mode (module notes, Several targets): (whether to leave the track the tracker
        follows, the command to fly instead or None, the role it gives)."""
        o = self._order
        self._fleet_holding = False
        if o is None or now_ns - self._order_rx_ns > int(self.cfg.order_fresh_s * _NS):
            return False, None, None
        tracks = report.tracks if report is not None else ()
        followed = next((b.track_id for b in tracks if b.position_m == report.target_position_m), None) \
            if seen else None
        own = next((b for b in tracks if o.track_id is not None and b.track_id == o.track_id
                    and now_ns - b.last_update_ns <= int(self.cfg.lost_after_s * _NS)), None)
        leave = followed is not None and followed in o.release_track_ids and followed != o.track_id
        cmd, role = None, None
        if leave and own is not None:
            # Its target, under a track of its own the tracker does not follow (seen within P s): fly to it.
            goal = predict(own.position_m, own.velocity_m_s, own.last_update_ns, now_ns, self.cfg.target_max_speed_m_s)
            cmd, role = replace(self._look_at(goal, position_m, self.cfg.altitude_m), override=True), "track"
        elif leave and o.target_id is not None and o.track_id is not None and o.target_position_m is not None:
            # Its own track of its target went unseen for P s: to the fleet's estimate of it meanwhile.
            goal = predict(o.target_position_m, o.target_velocity_m_s or (0.0, 0.0, 0.0), o.sim_time_ns, now_ns,
                           self.cfg.target_max_speed_m_s)
            cmd, role = replace(self._look_at(goal, position_m, self.cfg.altitude_m), override=True), "relieve"
        elif o.target_id is not None and o.track_id is None and o.target_position_m is not None:
            cmd, role = self._dispatch_command(now_ns, o, position_m)
        if o.target_id is None or o.track_id is not None:
            self._dispatch = None
        if leave or not seen:
            self._fleet_holding = role == "track"
            return leave, cmd, role
        return False, None, None

    def _dispatch_command(self, now_ns: int, o: FleetOrder, position_m: Vec3) -> tuple[Command | None, str | None]:
        """Sent for fleet target ``o.target_id``: fly to its predicted estimate, the target at the image
        centre, until its tracker has it, for the way there plus ``assist_search_s``; then it gives up."""
        cfg = self.cfg
        if o.target_id in self._dispatch_over or self.homebound or self.grounded or self._done_with_target:
            return None, None
        goal = predict(o.target_position_m, o.target_velocity_m_s or (0.0, 0.0, 0.0), o.sim_time_ns, now_ns,
                       cfg.target_max_speed_m_s)
        if self._dispatch is None or self._dispatch[0] != o.target_id:
            travel_s = _dist2d(position_m, goal) / max(0.5, cfg.speed_m_s)
            self._dispatch = (o.target_id, now_ns + int((travel_s + cfg.assist_search_s) * _NS))
            self._event(now_ns, "fleet_dispatch", target_id=o.target_id, distance_m=round(_dist2d(position_m, goal), 1))
        if now_ns > self._dispatch[1]:
            self._event(now_ns, "fleet_dispatch_timeout", target_id=o.target_id)
            self._dispatch_over.add(o.target_id)
            self._dispatch = None
            return None, None
        return replace(self._look_at(goal, position_m, cfg.altitude_m), override=True), "relieve"

    def _yield_target(self, now_ns: int) -> int | None:
        """The peer this UAV should leave its target to (module notes, Deconfliction), or None."""
        cfg = self.cfg
        est = self._last_estimate
        if est is None or cfg.fleet:  # (fleet mode: the GCS's orders say who tracks which target)
            return None
        mine = self.tracking_since_ns if self._tracking else now_ns
        req = self._request
        helpers = set(req.assigned) if req is not None else set()
        for p in sorted(self._peer_reports):
            r = self._peer_reports[p]
            if r.status != "tracking" or r.target_position_m is None:
                continue
            if now_ns - r.sim_time_ns > int(cfg.report_fresh_s * _NS):
                continue
            theirs = predict(r.target_position_m, r.target_velocity_m_s or (0.0, 0.0, 0.0), r.sim_time_ns, now_ns,
                             cfg.target_max_speed_m_s)
            ours = predict(est[0], est[1], est[2], now_ns, cfg.target_max_speed_m_s)
            if _dist2d(theirs, ours) > cfg.dedup_radius_m:
                continue  # another target
            if p in self._took_from or p in helpers:
                continue
            if self._task is not None and (self._task.purpose != "assist" or self._task.requester == p):
                continue  # sent for this target (handover, hand-along, p's assist): taking it is the point
            if p in self._yield_to:
                return p
            since = r.tracking_since_ns
            if since is not None and (since, p) < (mine, self.uav_id):
                return p
        return None

    # ------------------------------------------------------------------ one tick
    def step(self, now_ns: int, position_m: Vec3, endurance_s: float | None, report: TrackerReport | None,
             home_time_s: float) -> None:
        """Advance by one tick. ``report``: the onboard tracker's latest report (None without a tracker);
        ``endurance_s``: flight time left at the present draw [s]; ``home_time_s``: time to fly home [s]."""
        cfg = self.cfg
        self.command = None
        seen = report is not None and report.guidance == "track" and report.target_position_m is not None
        if report is not None and report.target_position_m is not None:
            self._last_estimate = (report.target_position_m, report.target_velocity_m_s or (0.0, 0.0, 0.0),
                                   report.sim_time_ns)
        if not seen:
            self._yield_to.clear()
            self._took_from.clear()
        to = self._yield_target(now_ns) if seen and not self._done_with_target else None
        leave, fleet_cmd, fleet_role = self._fleet_step(now_ns, position_m, report, seen) if cfg.fleet \
            else (False, None, None)
        if leave and to is None and not self._done_with_target:
            to = 0  # the fleet gave the followed track's target to another UAV
        if to != self.yielding_to:
            if to is not None:
                self._event(now_ns, "yield", to=to)
            self.yielding_to = to
        tracking = seen and to is None
        was = self._tracking
        self._tracking = tracking
        if tracking and not was:
            self.tracking_since_ns = now_ns
        elif not tracking:
            self.tracking_since_ns = None
        if to is not None:
            # Another UAV holds this target: back to the search, free to help.
            self._lost_since_ns = None
            self._fast_since_ns = None
            if self._task is None:
                self._set_role(now_ns, fleet_role or "search")
                self.command = fleet_cmd or Command("search")
            else:
                self._service_task(now_ns, position_m)
            self._service_request(now_ns)
            return
        if self._done_with_target:
            if self.grounded:
                # Landed: this sortie's part is over. The next one (the GCS's, after a battery swap)
                # starts afresh: it may search, help and track again.
                self._handed_over = self._left_for_home = False
                self._event(now_ns, "landed_after_target")
                self._set_role(now_ns, "search")
            else:
                self._set_role(now_ns, "return")
                self.command = Command("rtl")
            self._service_request(now_ns)
            return
        if tracking:
            self._lost_since_ns = None
            if self._task is not None:
                self._service_task(now_ns, position_m)
            self._set_role(now_ns, "track")
            req = self._request
            if req is not None and req.purpose == "assist":
                self._close(now_ns, "reacquired", by=self.uav_id)
            if (cfg.handover and self._request is None and endurance_s is not None
                    and endurance_s - home_time_s < cfg.handover_reserve_s):
                self._open(now_ns, "handover", self._last_estimate)
            if (cfg.home_reserve_s is not None and endurance_s is not None
                    and endurance_s - home_time_s < cfg.home_reserve_s):
                self._leave_for_home(now_ns, endurance_s, home_time_s)
                return
            self._check_outrun(now_ns)
        elif was and not tracking:
            # The tracker gave the target up after P s unseen (an open hand-along goes on: its
            # helper is heading for the prediction).
            self._fast_since_ns = None
            if self._request is not None and self._request.purpose == "handover":
                # Nothing left to hand over (not 'expired': nobody failed to answer; the GCS
                # sends no recovery UAV for it). The assist request below looks for the target.
                self._close(now_ns, "target_lost")
            if cfg.assist and self._last_estimate is not None and self._request is None:
                self._open(now_ns, "assist", self._last_estimate)
                # The requester searches around the prediction too, as its own helper.
                rid = self._request.request_id
                p, v, t = self._last_estimate
                self._task = _Task("assist", self.uav_id, rid, now_ns, p, v, t,
                                   now_ns + int(cfg.assist_search_s * _NS))
                self._ring_s = None
                self._set_role(now_ns, "assist")
            else:
                self._set_role(now_ns, "search")
        # A helper's reports: an assist request is answered when a helper tracks the target.
        req = self._request
        if req is not None and req.purpose == "assist":
            for h in sorted(req.acked):
                r = self._peer_reports.get(h)
                if r is not None and r.status == "tracking" and r.sim_time_ns >= req.opened_ns:
                    self._close(now_ns, "reacquired", by=h)
                    if self._task is not None and self._task.requester == self.uav_id:
                        self._task = None
                        self._set_role(now_ns, "search")
                    break
        if self._task is not None and not tracking:
            if self._task.requester == self.uav_id and self._request is None:
                self._task = None
                self._set_role(now_ns, "search")
            else:
                prev = self._task
                self._service_task(now_ns, position_m)
                if self._task is None and prev.requester == self.uav_id:
                    self._set_role(now_ns, "search")
        self._service_request(now_ns)
        if (fleet_cmd is not None and self.command is None and not tracking and self._task is None
                and self._request is None and not self._done_with_target):
            self.command = fleet_cmd  # sent for a fleet target, or flying to its own track of it
            self._set_role(now_ns, fleet_role)
        elif self._task is None and not tracking and self.role in ("assist", "relieve"):
            self._set_role(now_ns, "search")

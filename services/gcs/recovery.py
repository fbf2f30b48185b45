"""Recovery UAVs: the GCS's answer to a handover request nobody took (paper 5.3).

"If the UAV's fuel is insufficient to complete the MTT task, the UAV can select another UAV from
the list of nearest UAVs to complete the MTT task, or the GCS will activate another recovery UAV."
The first half is the UAVs' own protocol (services/uav_agent/coop.py). This is the second half.

The UAVs in the air offer themselves, but a UAV standing on the ground does not
(``Cooperation.grounded``). When the GCS hears a handover request close ``expired``
(nobody offered, or every helper refused), it activates a recovery UAV:
  1. It picks one of the ``candidates`` the service gives it each tick. These are UAVs whose
     sortie is over, standing landed with enough charge (``gcs.recovery_min_battery``). It
     takes the nearest to the target's latest estimate (ties: the lower id). If there is none
     yet, the dispatch waits (a UAV may be landing, or the ground crew swapping its battery).
  2. It sends that UAV an ``assign`` for the handover under a request number of the GCS's own
     (``DISPATCH_ID_BASE`` + n, so that no closing of the requester's own requests cancels it).
     The message is marked ``relayed_by`` 'gcs' and repeated every ``retry_s`` until it is
     acknowledged. After ``retries`` repeats, or on a refusal, the next candidate is tried.
  3. Once the UAV accepts, it launches and flies to the estimate as a handover helper would,
     and takes the track once its tracker has the target. The GCS repeats the ``assign`` every
     ``refresh_s`` with a newer estimate when it has heard one (the requester's detection
     reports and requests).
  4. The helper's ``done`` (``handed_over``) closes the dispatch. The requester hands over on it
     (``Cooperation._on_done``) and returns home.
A dispatch also closes as ``timeout`` when the helper has not taken the track by the time it
would itself give up (the way there at the cruise speed, plus take-off, plus
``assist_search_s``), and as ``track_lost`` when the requester reports the target lost before
any UAV could be sent.

Nothing here reads the wall clock: all times are the simulated times of the messages.
``dispatches`` records each one (into gcs.json, ``recovery``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from shared import messages as m
from shared.keys import uav_node
from shared.prediction import LAUNCH_S, predict

log = logging.getLogger("mtst.gcs.recovery")

_NS = 1_000_000_000
DISPATCH_ID_BASE = 1_000_000  # the GCS's request numbers, far above any UAV's own


@dataclass
class Dispatch:
    requester: int
    request_id: int  # the GCS's number for it
    for_request: int  # the requester's request that expired
    opened_ns: int
    uav: int | None = None
    tried: list[int] = field(default_factory=list)
    sends: int = 0
    next_send_ns: int = 0
    acked_ns: int | None = None
    deadline_ns: int | None = None
    sent_estimate_ns: int | None = None
    outcome: str | None = None
    closed_ns: int | None = None
    by: int | None = None

    def record(self) -> dict:
        s = lambda ns: None if ns is None else ns / _NS  # noqa: E731
        return {"requester": self.requester, "request_id": self.request_id, "for_request": self.for_request,
                "opened_s": s(self.opened_ns), "uav": self.uav, "tried": list(self.tried),
                "acked_s": s(self.acked_ns), "outcome": self.outcome, "closed_s": s(self.closed_ns), "by": self.by}


class Recovery:
    """The GCS's recovery dispatches (see the module notes)."""

    def __init__(self, speed_m_s: float, assist_search_s: float, retry_s: float = 1.0, retries: int = 3,
                 refresh_s: float = 2.0, target_max_speed_m_s: float = 3.0):
        self.speed_m_s = max(0.5, speed_m_s)
        self.assist_search_s = assist_search_s
        self.retry_ns = int(retry_s * _NS)
        self.retries = retries
        self.refresh_ns = int(refresh_s * _NS)
        self.target_max_speed_m_s = target_max_speed_m_s
        self.dispatches: list[Dispatch] = []
        self._estimate: dict[int, tuple] = {}  # requester -> (position, velocity, time ns) latest heard
        self._handled: set[tuple[int, int]] = set()  # (requester, request id) expiries acted on

    # ----- what the GCS hears -----
    def _open(self, requester: int) -> Dispatch | None:
        return next((d for d in self.dispatches if d.requester == requester and d.outcome is None), None)

    def _note_estimate(self, uid: int, pos, vel, t_ns: int | None) -> None:
        if pos is None or t_ns is None:
            return
        old = self._estimate.get(uid)
        if old is None or t_ns > old[2]:
            self._estimate[uid] = (tuple(pos), tuple(vel or (0.0, 0.0, 0.0)), int(t_ns))

    def on_report(self, r: m.DetectionReport) -> None:
        """A detection report heard from a UAV: the latest target estimate; 'lost' before a
        recovery UAV was sent closes the dispatch."""
        if r.status == "tracking":
            self._note_estimate(r.uav_id, r.target_position_m, r.target_velocity_m_s, r.sim_time_ns)
            return
        d = self._open(r.uav_id)
        if r.status == "lost" and d is not None and d.uav is None:
            self._close(d, "track_lost", r.sim_time_ns)

    def observe(self, msg: m.CoopMessage, now_ns: int) -> bool:
        """A cooperative message the GCS heard. Returns True when it is an answer to one of the
        GCS's own dispatches (not to be relayed)."""
        if msg.kind == "request" and msg.purpose == "handover" and not msg.relayed_by:
            self._note_estimate(msg.requester, msg.target_position_m, msg.target_velocity_m_s, msg.target_time_ns)
        d = self._open(msg.requester)
        if msg.kind == "done" and msg.purpose == "handover":
            if msg.outcome == "handed_over" and d is not None:
                self._close(d, "handed_over", now_ns, by=msg.responder)
            elif (msg.outcome == "expired" and d is None and msg.request_id < DISPATCH_ID_BASE
                  and (msg.requester, msg.request_id) not in self._handled):
                self._handled.add((msg.requester, msg.request_id))
                n = DISPATCH_ID_BASE + len(self.dispatches) + 1
                self.dispatches.append(Dispatch(msg.requester, n, msg.request_id, now_ns))
                log.warning("UAV %d's handover request #%d expired with no taker: activating a recovery UAV",
                            msg.requester, msg.request_id)
            return False
        if msg.request_id < DISPATCH_ID_BASE:
            return False
        if msg.kind == "ack" and d is not None and d.request_id == msg.request_id and msg.responder == d.uav:
            if msg.accepted and d.acked_ns is None:
                d.acked_ns = now_ns
                log.info("recovery UAV %d accepted UAV %d's track", d.uav, d.requester)
            elif not msg.accepted and d.acked_ns is None:
                log.info("recovery UAV %d refused (busy)", d.uav)
                d.tried.append(d.uav)
                d.uav = None
        return True

    def _close(self, d: Dispatch, outcome: str, now_ns: int, by: int | None = None) -> None:
        d.outcome, d.closed_ns, d.by = outcome, now_ns, by
        log.info("recovery for UAV %d: %s%s", d.requester, outcome, f" by UAV {by}" if by else "")

    # ----- one tick -----
    def step(self, now_ns: int, candidates: dict[int, tuple[float, float]]) -> list[tuple[str, m.CoopMessage]]:
        """``candidates``: UAVs the GCS could send now, id -> their (x, y) position [m]. Returns
        the (destination node, message) pairs to send."""
        out: list[tuple[str, m.CoopMessage]] = []
        busy = self.busy()
        for d in self.dispatches:
            if d.outcome is not None:
                continue
            est = self._estimate.get(d.requester)
            if est is None:
                continue
            goal = self._predict(est, now_ns)
            if d.uav is None:
                free = [u for u in candidates if u != d.requester and u not in busy and u not in d.tried]
                if not free:
                    continue
                d.uav = min(free, key=lambda u: (math.hypot(candidates[u][0] - goal[0],
                                                            candidates[u][1] - goal[1]), u))
                busy.add(d.uav)
                d.sends, d.next_send_ns = 0, now_ns
                dist = math.hypot(candidates[d.uav][0] - goal[0], candidates[d.uav][1] - goal[1])
                d.deadline_ns = now_ns + int((dist / self.speed_m_s + LAUNCH_S + self.assist_search_s + 10.0) * _NS)
                log.info("recovery: sending UAV %d to UAV %d's target, %.0f m away", d.uav, d.requester, dist)
            if d.acked_ns is None:
                if now_ns < d.next_send_ns:
                    continue
                if d.sends > self.retries:  # never answered: the next one
                    d.tried.append(d.uav)
                    busy.discard(d.uav)
                    d.uav = None
                    continue
                d.sends += 1
                d.next_send_ns = now_ns + self.retry_ns
            else:
                if now_ns > d.deadline_ns:
                    self._close(d, "timeout", now_ns)
                    continue
                if now_ns < d.next_send_ns or d.sent_estimate_ns == est[2]:
                    continue
                d.next_send_ns = now_ns + self.refresh_ns
            d.sent_estimate_ns = est[2]
            out.append((uav_node(d.uav), m.CoopMessage(
                kind="assign", purpose="handover", request_id=d.request_id, requester=d.requester, sender="gcs",
                sim_time_ns=now_ns, responder=d.uav, target_position_m=goal, target_velocity_m_s=est[1],
                target_time_ns=now_ns, relayed_by="gcs")))
        return out

    def _predict(self, est: tuple, now_ns: int) -> tuple[float, float, float]:
        return predict(est[0], est[1], est[2], now_ns, self.target_max_speed_m_s)

    def busy(self) -> set[int]:
        """The UAVs sent (or being sent) on an open dispatch."""
        return {d.uav for d in self.dispatches if d.outcome is None and d.uav is not None}

    def open(self) -> bool:
        """Whether a dispatch is still open."""
        return any(d.outcome is None for d in self.dispatches)

    def took_over(self) -> set[int]:
        """The recovery UAVs that took a track over."""
        return {d.by for d in self.dispatches if d.outcome == "handed_over" and d.by is not None}

    def summary(self) -> list[dict]:
        return [d.record() for d in self.dispatches]

"""The ground control station: plans the search, uploads each UAV's mission over MAVLink, flies it.

The GCS is network node ``gcs`` and a UAV-phase participant of the barrier.
It talks to the UAVs only through MAVLink carried in network packets (channel
``mavlink``), so with ``network.backend: netem`` every byte goes through the
emulator's range, loss and latency, and a UAV out of radio range is out of
reach. Per tick k, once it holds ``Tick(k, uav)`` and, when the tick says one
is pending, the bundle the previous network phase delivered to it:
  1. every UAV link starts a batch; the delivered MAVLink bytes are parsed in
     delivery order into each link's vehicle view (HEARTBEAT mode and arming,
     position, mission progress, ACKs, mission requests);
  2. in UAV order each link advances its sortie by at most one protocol step
     (:class:`Sortie`: upload the mission, GUIDED, arm, MISSION_START, follow);
  3. the bytes each link packed go out as network packets, then
     ``PhaseDone(k, uav)`` with their count (finished: every sweep is done).
Nothing here reads the wall clock: retries count simulated time.

Results: ``DIR/missions/uav<i>.waypoints`` (QGC WPL 110, written before the
first tick; ``fence.waypoints``, the keep-outs as fence items, for MAVProxy's
``fence load``) and ``DIR/gcs.json`` (plan figures, each UAV's timeline in
simulated time, traffic and error counts).
"""

from __future__ import annotations

import json
import logging
import os
import queue
from pathlib import Path


from shared import codec, geometry, messages as m
from shared.bus import BusSettings, open_session
from shared.keys import Keys, uav_node
from shared.lifecycle import on_stop_signals
from shared.mission import MODE_AUTO, MODE_GUIDED, write_qgc_wpl
from shared.participant import Participant
from shared.scenario import Scenario
from shared.vehicle_link import Plan, VehicleLink
from services.gcs.fleet import FleetTargets, reports_from_briefs
from services.gcs.recovery import Recovery
from services.gcs.search import SearchPlan, UavMission, mission_items, plan_search, remainder_mission

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

log = logging.getLogger("mtst.gcs.service")

NODE = "gcs"
GCS_SYSID = 255
GCS_COMPONENT = mav.MAV_COMP_ID_MISSIONPLANNER  # 190
CHUNK_BYTES = 1024  # MAVLink bytes per network packet (whole frames)
HEARTBEAT_PERIOD_NS = 1_000_000_000
SEND_OFFSET_NS = 3_000_000  # the GCS keys its radio 3 ms into the tick (the UAVs use other moments)



class AssistRelay:
    """The GCS's part in the assist protocol (services/uav_agent/coop.py).

    Requests and closings ('done') are re-broadcast once, as a copy marked ``relayed_by='gcs'``:
    they reach the UAVs in the GCS's range that the requester's radio does not. Offers, assigns
    and acks sent to the GCS (answers to a relayed copy) are forwarded to their UAV. ``stats``:
    what was heard, re-broadcast and forwarded, and each relayed request (into gcs.json).
    """

    def __init__(self, uav_ids: set[int]):
        self.uav_ids = set(uav_ids)
        self.relayed: set[tuple] = set()
        self.stats: dict = {"heard": {}, "rebroadcast": {}, "forwarded": {}, "requests": []}

    def handle(self, msg: m.CoopMessage, now_ns: int) -> list[tuple[str, m.CoopMessage]]:
        """(destination node, message) pairs to send for one message the GCS received; raises
        ValueError for an answer addressed to a UAV that is not in the fleet."""
        st = self.stats
        key = (msg.requester, msg.request_id, msg.kind, msg.responder)
        copy = msg.model_copy(update={"sender": NODE, "relayed_by": NODE})
        if msg.kind in ("request", "done"):
            st["heard"][msg.kind] = st["heard"].get(msg.kind, 0) + 1
            if msg.relayed_by or key in self.relayed:
                return []
            self.relayed.add(key)
            st["rebroadcast"][msg.kind] = st["rebroadcast"].get(msg.kind, 0) + 1
            if msg.kind == "request":
                log.info("relaying UAV %d's %s request #%d", msg.requester, msg.purpose, msg.request_id)
                st["requests"].append({"requester": msg.requester, "request_id": msg.request_id,
                                       "purpose": msg.purpose, "heard_s": now_ns / 1e9})
            return [("*", copy)]
        to = msg.responder if msg.kind == "assign" else msg.requester
        if to not in self.uav_ids:
            raise ValueError(f"no UAV {to} in the fleet")
        st["forwarded"][msg.kind] = st["forwarded"].get(msg.kind, 0) + 1
        return [(uav_node(to), copy)]


class Sortie(Plan):
    """One UAV's search flight, driven from the GCS: upload, GUIDED, arm, MISSION_START, follow.

    Phases: wait_vehicle, fence (when the scenario has keep-outs: they go up as exclusion fences
    first, so the autopilot refuses a waypoint inside one and flies round them), upload, guided,
    arm, start, transit, sweep, return, done (or failed;
    or abandoned: it left AUTO on its own, e.g. to track or to hand a track over, and landed
    before its sweep was done; or reassigned: it went tracking and the GCS gave the rest of its
    sweep to another UAV, and the sortie ends when it lands; or lost: silent for longer than it
    could still fly).
    ``times_ns`` records when each phase began (simulated time, as seen at the GCS).
    """

    def __init__(self, mission: UavMission, end_after_sweep: bool, link_timeout_ns: int):
        self.mission = mission
        self.end_after_sweep = end_after_sweep
        self.link_timeout_ns = link_timeout_ns
        self.phase = "wait_vehicle"
        self.finished = False
        self.error = None
        self.times_ns: dict[str, int] = {}
        self.sweep_done = False
        self.abandoned_from_seq: int | None = None  # mission item at which it left for good
        # The furthest mission item heard while armed on this sortie: ArduCopter resets its mission
        # (MISSION_CURRENT 0) when it disarms, so after landing the current item no longer tells.
        self.furthest_seq = 0
        self.lost_detail: str | None = None
        self.dropped_ns: int | None = None  # when the world's clock first named this UAV dropped

    def _enter(self, phase: str, now_ns: int) -> None:
        self.times_ns.setdefault(phase, now_ns)
        self._goto(phase)

    def advance(self, link: VehicleLink, now_ns: int) -> None:
        v = link.vehicle
        mi = self.mission
        # Progress from MISSION_ITEM_REACHED, or (when that was lost, e.g. out of radio range)
        # from the current item that MISSION_CURRENT keeps repeating.
        # (Only once this sortie's mission runs: a re-planned sortie starts on a vehicle that has
        # flown another mission.)
        started = "transit" in self.times_ns
        if started and v.armed:
            self.furthest_seq = max(self.furthest_seq, v.mission_seq)
        if started and "sweep" not in self.times_ns and (mi.sweep_first_seq in v.reached
                                                         or v.mission_seq > mi.sweep_first_seq):
            self.times_ns["sweep"] = now_ns
        if started and not self.sweep_done and (mi.sweep_last_seq in v.reached or v.mission_seq > mi.sweep_last_seq):
            self.sweep_done = True
            self.times_ns["sweep_done"] = now_ns
            if self.end_after_sweep:
                self.finished = True
        ph = self.phase
        if ph in ("transit", "sweep", "return", "reassigned") and self.dropped_ns is not None:
            self.lost_detail = (f"dropped by the world's barrier (its process died or stopped) by t="
                                f"{self.dropped_ns / 1e9:.1f} s, during the {ph}")
            log.error("UAV %d lost: %s", link.uav_id, self.lost_detail)
            self.abandoned_from_seq = max(v.mission_seq, self.furthest_seq)
            self.finished = True
            self._enter("lost", now_ns)
            return
        if ph in ("transit", "sweep", "return", "reassigned") and self._presumed_down(v, now_ns):
            silent_s = (now_ns - v.last_heard_ns) / 1e9
            self.lost_detail = (f"silent since t={v.last_heard_ns / 1e9:.1f} s ({silent_s:.0f} s) during the {ph}, "
                                f"with {v.battery_time_remaining_s:.0f} s of flight left then")
            log.error("UAV %d presumed lost: %s (BATTERY_STATUS), plus gcs.link_timeout_s", link.uav_id,
                      self.lost_detail)
            self.abandoned_from_seq = max(v.mission_seq, self.furthest_seq)
            self.finished = True
            self._enter("lost", now_ns)
            return
        if ph == "wait_vehicle":
            self.times_ns.setdefault("wait_vehicle", now_ns)
            if now_ns - self.times_ns["wait_vehicle"] > self.link_timeout_ns:
                self.error = (f"no heartbeat and position within gcs.link_timeout_s="
                              f"{self.link_timeout_ns / 1e9:g} s (out of radio range?)")
                self._enter("failed", now_ns)
            elif v.heartbeat and v.has_position and mi.fence:
                link.start_upload(list(mi.fence), mav.MAV_MISSION_TYPE_FENCE)
                self._enter("fence", now_ns)
            elif v.heartbeat and v.has_position:
                link.start_upload(list(mi.items))
                link.uploads += 1
                self._enter("upload", now_ns)
        elif ph == "fence":
            up = link.upload
            if up.state == "accepted":
                link.start_upload(list(mi.items))
                link.uploads += 1
                self._enter("upload", now_ns)
            elif up.state == "failed":
                self.error = f"fence upload failed: {up.detail}"
                self._enter("failed", now_ns)
        elif ph == "upload":
            up = link.upload
            if up.state == "accepted":
                self._enter("guided", now_ns)
            elif up.state == "failed":
                self.error = f"mission upload failed: {up.detail}"
                self._enter("failed", now_ns)
        elif ph == "guided":
            if self._command_step(link, now_ns, mav.MAV_CMD_DO_SET_MODE,
                                  (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_GUIDED), lambda: v.mode == MODE_GUIDED):
                self._enter("arm", now_ns)
        elif ph == "arm":
            if v.mode != MODE_GUIDED:
                self._goto("guided")
            elif self._command_step(link, now_ns, mav.MAV_CMD_COMPONENT_ARM_DISARM, (1,), lambda: v.armed):
                self._enter("start", now_ns)
        elif ph == "start":
            if not v.armed:
                self._goto("arm")
            elif self._command_step(link, now_ns, mav.MAV_CMD_MISSION_START, (0, 0),
                                    lambda: v.mode == MODE_AUTO):
                self._enter("transit", now_ns)
        elif ph in ("transit", "sweep"):
            if self.sweep_done:
                self._enter("return", now_ns)
            elif ph == "transit" and "sweep" in self.times_ns:
                self._enter("sweep", now_ns)
            elif not v.armed and ("left_auto" in self.times_ns or v.mode != MODE_AUTO):
                # It left the mission on its own (a handover, the energy-aware return, a failsafe)
                # and landed (perhaps unheard until now, out of radio range): the rest of its sweep
                # is abandoned, not failed.
                self.times_ns.setdefault("left_auto", now_ns)
                self.abandoned_from_seq = max(v.mission_seq, self.furthest_seq)
                log.warning("UAV %d landed after leaving its %s at mission item %d: the rest of its sub-area "
                            "is not searched", link.uav_id, ph, v.mission_seq)
                self.finished = True
                self._enter("abandoned", now_ns)
            elif not v.armed:
                self.error = f"disarmed during the {ph} (mission item {v.mission_seq}), sweep not done"
                self._enter("failed", now_ns)
            elif v.mode != MODE_AUTO and "left_auto" not in self.times_ns:
                # The autopilot left AUTO on its own (geofence RTL, low battery...): report it once.
                self.times_ns["left_auto"] = now_ns
                log.warning("UAV %d left AUTO during the %s (mode %s)", link.uav_id, ph, v.mode)
        elif ph == "return":
            if not v.armed:
                self.finished = True
                self._enter("done", now_ns)
        elif ph == "reassigned":
            if not v.armed:
                self.finished = True
                self._enter("landed", now_ns)

    def after_finish(self, link: VehicleLink, now_ns: int) -> None:
        """Bookkeeping once the sortie counts as finished (with ``search.end: sweep``, at its last
        lane; the plan no longer advances): the landing home still shows as ``done``."""
        if self.phase == "return" and not link.vehicle.armed:
            self._enter("done", now_ns)

    def reassign(self, now_ns: int) -> None:
        """The GCS gave the rest of this sweep to another UAV while this one still flies (tracking):
        the sortie ends when it lands."""
        self._enter("reassigned", now_ns)

    def _presumed_down(self, v, now_ns: int) -> bool:
        """Silent for longer than the flight time it had left when last heard (at its draw then,
        from BATTERY_STATUS), plus the link timeout: wherever it is, it is no longer flying its
        sortie. (Silence alone is not enough: a UAV sweeping beyond the GCS's radio range is
        silent for minutes and comes back.)"""
        if v.last_heard_ns is None or v.battery_time_remaining_s is None:
            return False
        return now_ns - v.last_heard_ns > v.battery_time_remaining_s * 1e9 + self.link_timeout_ns


class _Frames:
    """pymavlink's output file: collects packed frames."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf) -> None:
        self.frames.append(bytes(buf))


class GcsLink(VehicleLink):
    """The GCS's MAVLink link to one UAV over the network (system 255, component 190)."""

    def __init__(self, uav_id: int, sortie: Sortie):
        super().__init__(uav_id, sortie, GCS_COMPONENT, own_sysid=GCS_SYSID)
        self.out = _Frames()
        self.mav = mav.MAVLink(self.out, srcSystem=GCS_SYSID, srcComponent=GCS_COMPONENT)
        self.parser = mav.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPONENT)
        self.parser.robust_parsing = True
        self.received = 0
        self.bytes_in = 0
        self.bytes_out = 0
        self.position_enu: tuple[float, float, float] | None = None

    def feed(self, data: bytes) -> None:
        self.bytes_in += len(data)
        for msg in self.parser.parse_buffer(bytes(data)) or []:
            self.received += 1
            self._on_message(msg)
        if self.parser.buf_len() > 0:  # a packet holds whole frames: a remainder is a truncated one
            self._count("truncated MAVLink frame")
            self.parser.buf = bytearray()
            self.parser.buf_index = 0
            self.parser.expected_length = mav.HEADER_LEN_V1 + 2

    def take_chunks(self) -> list[bytes]:
        out: list[bytes] = []
        cur = b""
        for f in self.out.frames:
            if cur and len(cur) + len(f) > CHUNK_BYTES:
                out.append(cur)
                cur = b""
            cur += f
        if cur:
            out.append(cur)
        self.out.frames = []
        self.bytes_out += sum(len(c) for c in out)
        return out


class GcsService:
    def __init__(self, sc: Scenario, run_id: str, bus: BusSettings, out_dir: Path | None,
                 rerun_mode: str = "none", rerun_url: str | None = None):
        self.sc = sc
        self.rerun = (rerun_mode, rerun_url)
        self.viz = None  # the GCS's part of the Rerun recording, opened at its first re-planning event
        self.keys = Keys(run_id)
        self.bus = bus
        self.out_dir = out_dir
        self.plan: SearchPlan = plan_search(sc)
        self.missions = {i: mission_items(sc, self.plan, i) for i in range(1, sc.uavs.count + 1)}
        self.links = {i: GcsLink(i, self._sortie(mi)) for i, mi in self.missions.items()}
        self.events: "queue.SimpleQueue[tuple]" = queue.SimpleQueue()
        self.ticks: dict[int, m.Tick] = {}
        self.bundles: dict[int, m.NetBundle] = {}
        self.bad: dict[str, int] = {}
        self.seq = 0
        self.last_tick = -1
        self.packets_out = 0
        self.stop_sent = False
        self.next_heartbeat_ns = 0
        self.detections: list[dict] = []  # DetectionReports heard, in arrival order
        self.fleet_targets = FleetTargets()  # tracking.multi_target: the UAVs' tracks fused (fleet.py)
        self.fleet_log: list[dict] = []  # once a second: fleet estimates, holders, assignment
        self.next_fleet_ns = 0
        self.orders_out: list[tuple[str, m.FleetOrder]] = []  # this tick's fleet orders (multi_target)
        self.targets_found_ns: int | None = None  # search.end targets_found: when the last was found
        self.last_report: dict[int, tuple[int, str]] = {}  # per UAV: (delivered ns, status) of its latest
        self.fleet: dict[int, dict] = {}  # latest beacon of each UAV heard
        self.abandoned: set[int] = set()  # UAVs whose sweeps were abandoned
        self.orphans: list[dict] = []  # unflown rests of abandoned sweeps, waiting for a UAV
        self.replans: list[dict] = []
        self.earlier_sorties: dict[int, list[dict]] = {}  # per UAV, the sorties a re-planned one replaced
        self.relay = AssistRelay(set(self.links))
        c = sc.cooperation
        self.recovery = Recovery(sc.mission.speed_m_s, c.assist_search_s, target_max_speed_m_s=c.target_max_speed_m_s) \
            if c.enabled and sc.gcs.recovery else None
        self.session = None
        self.write_missions()

    def _sortie(self, mission: UavMission) -> Sortie:
        return Sortie(mission, self.sc.search.end == "sweep", int(round(self.sc.gcs.link_timeout_s * 1e9)))

    # ----- bus messages (shared.participant decodes them; these run on the GCS's thread) -----
    def _on_tick(self, tick: m.Tick) -> None:
        self.ticks[tick.tick] = tick

    def _on_rx(self, bundle: m.NetBundle) -> None:
        self.bundles[bundle.tick] = bundle

    # ----- one tick -----
    def _ready(self, tick: m.Tick) -> bool:
        return NODE not in tick.rx_nodes or (tick.tick - 1) in self.bundles

    def step(self, tick: m.Tick, pub_tx, pub_done) -> None:
        now = tick.sim_time_ns
        for name in tick.lost:  # the world's notice: that UAV's agent is gone from the run
            uid = self._uav_of(name)
            if uid is not None and isinstance(self.links[uid].plan, Sortie) and self.links[uid].plan.dropped_ns is None:
                self.links[uid].plan.dropped_ns = now
        for link in self.links.values():
            link.begin_batch(now)
        bundle = self.bundles.pop(tick.tick - 1, None)
        relay: list[tuple[str, m.CoopMessage]] = []
        if bundle is not None:
            for d in bundle.packets:
                uid = self._uav_of(d.src)
                if uid is None:
                    continue
                if d.channel == "mavlink":
                    self.links[uid].feed(d.payload)
                elif d.channel == "detect":
                    self._on_detection(uid, d)
                elif d.channel == "tracks":
                    self._on_tracks(uid, d)
                elif d.channel == "assist":
                    relay.extend(self._on_assist(uid, d))
                elif d.channel == "coop":
                    self._on_beacon(uid, d)
        sent = 0
        for dst, msg in relay:
            pub_tx.put(codec.encode(m.NetPacket(src=NODE, dst=dst, seq=self.seq, channel="assist",
                                                sim_time_ns=now + SEND_OFFSET_NS, payload=codec.encode(msg))))
            self.seq += 1
            sent += 1
        heartbeat = now >= self.next_heartbeat_ns
        if heartbeat:
            self.next_heartbeat_ns = now + HEARTBEAT_PERIOD_NS
        for uid, link in self.links.items():
            link.end_batch()
            if link.plan.finished:
                link.plan.after_finish(link, now)
            if heartbeat:  # as QGroundControl does: 1 Hz, so the vehicle knows its GCS is there
                link.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
            for chunk in link.take_chunks():
                pub_tx.put(codec.encode(m.NetPacket(src=NODE, dst=uav_node(uid), seq=self.seq, channel="mavlink",
                                                    sim_time_ns=now + SEND_OFFSET_NS, payload=chunk)))
                self.seq += 1
                sent += 1
        if self.recovery is not None and self.recovery.open():  # (candidates only when one is wanted)
            for dst, msg in self.recovery.step(now, self._recovery_candidates()):
                pub_tx.put(codec.encode(m.NetPacket(src=NODE, dst=dst, seq=self.seq, channel="assist",
                                                    sim_time_ns=now + SEND_OFFSET_NS, payload=codec.encode(msg))))
                self.seq += 1
                sent += 1
        self.packets_out += sent
        self.last_tick = tick.tick
        if self.sc.gcs.replan:
            self._replan(now)
        # An abandoned sweep waiting for a UAV keeps the search open; so does a recovery dispatch,
        # and a recovery UAV that took a track over, until it lands.
        finished = all(link.finished for link in self.links.values()) and not self.orphans
        all_found = self._fleet_step(now)
        for dst, order in self.orders_out:  # the fleet assignment, to each tracked UAV (through the radio)
            pub_tx.put(codec.encode(m.NetPacket(src=NODE, dst=dst, seq=self.seq, channel="fleet",
                                                sim_time_ns=now + SEND_OFFSET_NS, payload=codec.encode(order))))
            self.seq += 1
            sent += 1
        self.packets_out += len(self.orders_out)
        self.orders_out = []
        if all_found and not self.targets_found_ns:
            self.targets_found_ns = now
            log.info("all %d expected targets found (t=%.1f s): the search is complete",
                     self.sc.search.expected_targets, now / 1e9)
        finished = finished or self.targets_found_ns is not None
        if self.recovery is not None and finished:
            finished = not self.recovery.open() and not any(self.links[u].vehicle.armed
                                                            for u in self.recovery.took_over() if u in self.links)
        failed = [f"UAV {uid}: {link.error}" for uid, link in self.links.items() if link.error is not None]
        if failed and not self.stop_sent and all(link.finished or link.error for link in self.links.values()):
            # Nothing more will happen: end the run now, saying why, instead of running into the time limit.
            self.stop_sent = True
            log.error("search cannot complete: %s", "; ".join(failed))
            self.session.put(self.keys.run_stop(), codec.encode(m.StopRequest(
                reason=m.EndReason.ERROR, detail="GCS: " + "; ".join(failed))))
        pub_done.put(codec.encode(m.PhaseDone(participant=NODE, phase=m.Phase.UAV, tick=tick.tick, sim_time_ns=now,
                                              net_tx=sent, finished=finished)))

    def _decode_report(self, uid: int, d: m.NetDelivery, model, what: str):
        """A UAV's report of type ``model`` from the radio, or None when it is malformed or names
        another UAV (counted in ``bad`` as ``"<what> from uav<uid>"``)."""
        key = f"{what} from uav{uid}"
        try:
            r = codec.decode(model, d.payload)
        except codec.DecodeError as exc:
            self.bad[key] = self.bad.get(key, 0) + 1
            log.error("malformed %s report from UAV %d: %s", "detection" if what == "detect" else what, uid, exc)
            return None
        if r.uav_id != uid:
            self.bad[key] = self.bad.get(key, 0) + 1
            return None
        return r

    def _on_tracks(self, uid: int, d: m.NetDelivery) -> None:
        """A multi-target tracker's TracksReport: its tracks into the fleet targets."""
        r = self._decode_report(uid, d, m.TracksReport, "tracks")
        if r is None:
            return
        before = self.fleet_targets.found
        for tr in reports_from_briefs(uid, r.sim_time_ns, r.tracks):
            self.fleet_targets.update(tr)
        if self.fleet_targets.found > before:
            log.info("UAV %d: fleet targets found: %d (t=%.1f s)", uid, self.fleet_targets.found, r.sim_time_ns / 1e9)

    def _fleet_step(self, now_ns: int) -> bool:
        """Once a second: the fleet assignment (recorded, and with ``tracking.multi_target`` each tracked
        UAV's order queued in ``orders_out``: services/gcs/fleet.py ``orders``) and its estimates for the
        record; True when ``search.end: targets_found`` and every expected target has been found."""
        if now_ns >= self.next_fleet_ns and self.fleet_targets.found:
            self.next_fleet_ns = now_ns + 1_000_000_000
            tracked = set(self.sc.tracking.tracked(self.sc.uavs.count))
            # May be sent to a target: a UAV with a tracker, flying, not homeward, not tracking.
            free = {u: tuple(v["position_m"][:2]) for u, v in self.fleet.items()
                    if "position_m" in v and u in tracked and u in self.links and self.links[u].vehicle.armed
                    and v.get("mode") not in ("RTL", "LAND") and not self._tracking(u, now_ns)}
            a = self.fleet_targets.assign(now_ns, free)
            if self.sc.tracking.multi_target:
                for u, o in self.fleet_targets.orders(a, now_ns, sorted(tracked)).items():
                    self.orders_out.append((uav_node(u), m.FleetOrder(uav_id=u, sim_time_ns=now_ns, **o)))
            est = {}
            for tid in sorted(self.fleet_targets.targets):
                x, _ = self.fleet_targets.estimate(tid, now_ns)
                est[str(tid)] = [round(float(x[0]), 3), round(float(x[1]), 3),
                                 self.fleet_targets.holders(tid, now_ns), a.tracker.get(tid)]
            self.fleet_log.append({"t_s": now_ns / 1e9, "targets": est,
                                   "release": [list(x) for x in a.release], "dispatch": a.dispatch})
        return self.sc.search.end == "targets_found" and self.fleet_targets.all_found(self.sc.search.expected_targets)

    def _on_detection(self, uid: int, d: m.NetDelivery) -> None:
        r = self._decode_report(uid, d, m.DetectionReport, "detect")
        if r is None:
            return
        first = not any(e["uav_id"] == uid and e["status"] == r.status for e in self.detections[-1:])
        if r.status == "lost" or first:
            log.info("UAV %d reports the target %s at %s (t=%.1f s)", uid, "tracked" if r.status == "tracking"
                     else "lost", r.target_position_m, r.sim_time_ns / 1e9)
        self.last_report[uid] = (d.delivered_ns, r.status)
        if self.recovery is not None:
            self.recovery.on_report(r)
        self.detections.append({"uav_id": uid, "sent_s": r.sim_time_ns / 1e9, "received_s": d.delivered_ns / 1e9,
                                "status": r.status, "target_position_m": r.target_position_m,
                                "waypoint_m": r.waypoint_m})

    REPLAN_MIN_BATTERY = 0.5  # a UAV takes over an abandoned sweep only with this charge [fraction]
    TRACK_REPORT_FRESH_NS = 5_000_000_000  # a tracking UAV reports once a second; this old, its track is over

    def _tracking(self, uid: int, now_ns: int) -> bool:
        """The latest detection report heard from ``uid`` says it tracks the target, and is recent."""
        last = self.last_report.get(uid)
        return last is not None and last[1] == "tracking" and now_ns - last[0] <= self.TRACK_REPORT_FRESH_NS

    def _battery(self, uid: int) -> float:
        """A UAV's charge as last heard: its SYS_STATUS over MAVLink, else its beacon [fraction]."""
        b = self.links[uid].vehicle.battery_remaining
        return b if b is not None else self.fleet.get(uid, {}).get("battery_remaining", 0.0)

    def _landed_with_charge(self, uid: int, least: float) -> bool:
        """Its sortie over (not failed or lost), standing disarmed on the ground, with at least
        ``least`` charge: free for another sweep, or as a recovery UAV."""
        lk = self.links[uid]
        return (lk.plan.finished and lk.plan.error is None and lk.plan.phase != "lost" and not lk.vehicle.armed
                and (lk.vehicle.rel_alt_m or 0.0) < 1.5 and self._battery(uid) >= least)

    def _recovery_candidates(self) -> dict[int, tuple[float, float]]:
        """UAVs the GCS could activate as recovery UAVs now, with their (x, y) [m, world ENU] from
        MAVLink (GLOBAL_POSITION_INT). (Before the re-planning of abandoned sweeps: a track already
        found comes first.)"""
        h = self.sc.home
        out = {}
        for uid, lk in self.links.items():
            v = lk.vehicle
            if v.lat_deg is None or not self._landed_with_charge(uid, self.sc.gcs.recovery_min_battery):
                continue
            x, y, _ = geometry.geodetic_to_enu(v.lat_deg, v.lon_deg, v.alt_amsl_m or h.alt_m, h.lat_deg, h.lon_deg,
                                                h.alt_m)
            out[uid] = (x, y)
        return out

    def _replan(self, now_ns: int) -> None:
        """Re-planning: the unflown rest of a sweep abandoned by a UAV that landed early (the
        energy-aware return, a handover, a failsafe), that went tracking (left AUTO and reports
        the target tracked) or that is presumed lost goes to a UAV whose sortie is over (its sweep
        flown, or abandoned too), that stands landed and has charge (after a battery swap, the
        same UAV); the GCS uploads it and starts it as a new sortie. The rest starts at the
        waypoint before the one the UAV was flying to, so the lane it left is flown whole. A
        tracking UAV that goes back to its sweep before anyone took the rest over keeps it."""
        for uid, link in self.links.items():
            s = link.plan
            v = link.vehicle
            tracking = (s.phase in ("transit", "sweep") and v.armed and v.mode != MODE_AUTO
                        and self._tracking(uid, now_ns))
            if (s.phase in ("abandoned", "lost") or tracking) and uid not in self.abandoned:
                self.abandoned.add(uid)
                seq = (s.abandoned_from_seq if s.phase in ("abandoned", "lost") else v.mission_seq) \
                    or s.mission.sweep_first_seq
                first = max(seq - 1, s.mission.sweep_first_seq)
                if seq <= s.mission.sweep_last_seq:
                    why = "tracking" if tracking else s.phase
                    self.orphans.append({"from_uav": uid, "from_item": first, "mission": s.mission,
                                         "abandoned_s": now_ns / 1e9, "why": why})
                    log.info("UAV %d's sweep is open from item %d (%s)", uid, first, why)
                    self._viz_open(now_ns, uid, self._sweep_xy(s.mission, first),
                                   f"GCS: UAV {uid}'s sweep is open from item {first} ({why})")
        for orphan in list(self.orphans):
            src = self.links[orphan["from_uav"]]
            if (orphan["why"] == "tracking" and src.plan.phase in ("transit", "sweep")
                    and src.vehicle.mode == MODE_AUTO):
                self.orphans.remove(orphan)  # back on its sweep before anyone took it over
                self.abandoned.discard(orphan["from_uav"])
                log.info("UAV %d is back on its sweep; it keeps the rest", orphan["from_uav"])
                self._viz_open(now_ns, orphan["from_uav"], None,
                               f"GCS: UAV {orphan['from_uav']} is back on its sweep; it keeps the rest")
        for orphan in list(self.orphans):
            src = self.links[orphan["from_uav"]]
            sent = self.recovery.busy() if self.recovery is not None else set()
            free = [u for u in self.links if u not in sent and self._landed_with_charge(u, self.REPLAN_MIN_BATTERY)]
            if not free:
                continue
            u = min(free, key=lambda k: (k != orphan["from_uav"], k))  # its own UAV first
            self.abandoned.discard(u)
            new = remainder_mission(self.sc, orphan["mission"], orphan["from_item"], u)
            lk = self.links[u]
            lk.vehicle.reached.clear()
            lk.vehicle.mission_seq = 0
            old = lk.plan
            self.earlier_sorties.setdefault(u, []).append({
                "phase": old.phase, "error": old.error, "abandoned_from_item": old.abandoned_from_seq,
                "lost": old.lost_detail,
                "times_s": {k: v / 1e9 for k, v in old.times_ns.items()}, "mission_items": len(old.mission.items)})
            lk.plan = self._sortie(new)
            self.orphans.remove(orphan)
            if src.plan.phase in ("transit", "sweep"):  # still flying (tracking)
                src.plan.reassign(now_ns)
            n_wp = new.sweep_last_seq - new.sweep_first_seq + 1
            self.replans.append({"from_uav": orphan["from_uav"], "to_uav": u, "from_item": orphan["from_item"],
                                 "why": orphan["why"],
                                 "waypoints": n_wp, "abandoned_s": orphan["abandoned_s"], "assigned_s": now_ns / 1e9})
            log.info("re-planning: UAV %d's unflown sweep (%d waypoints from item %d) goes to UAV %d",
                     orphan["from_uav"], n_wp, orphan["from_item"], u)
            self._viz_replan(now_ns, orphan, u, new)
            if self.out_dir:
                (self.out_dir / "missions").mkdir(parents=True, exist_ok=True)
                write_qgc_wpl(self.out_dir / "missions" / f"uav{u}_replan{len(self.replans)}.waypoints",
                              list(new.items))

    # ----- Rerun: re-plans on the map, live -----
    def _sweep_xy(self, mission: UavMission, first_seq: int) -> list[tuple[float, float]]:
        """World x/y [m, ENU] of ``mission``'s sweep waypoints from item ``first_seq``."""
        h = self.sc.home
        out = []
        for it in mission.items[first_seq:mission.sweep_last_seq + 1]:
            x, y, _ = geometry.geodetic_to_enu(it.x / 1e7, it.y / 1e7, h.alt_m, h.lat_deg, h.lon_deg, h.alt_m)
            out.append((x, y))
        return out

    def _rerun(self):
        """The GCS's part of the run's recording (``gcs.rrd``, streamed live with ``--rerun
        connect``), opened at the first re-planning event: runs without one write none."""
        if self.viz is None and (self.rerun[0] != "none" or self.out_dir is not None):
            from shared.viz import Viz

            self.viz = Viz(self.keys.run_id, self.rerun[0], self.rerun[1],
                           (self.out_dir / "gcs.rrd") if self.out_dir else None, process="gcs")
        return self.viz

    def _viz_open(self, now_ns: int, uid: int, xy, text: str) -> None:
        v = self._rerun()
        if v is not None and v.enabled:
            v.at(now_ns)
            v.open_sweep(uid, xy, self.plan.altitude_m, text)

    def _viz_replan(self, now_ns: int, orphan: dict, u: int, new: UavMission) -> None:
        v = self._rerun()
        if v is None or not v.enabled:
            return
        v.at(now_ns)
        v.open_sweep(orphan["from_uav"], None, self.plan.altitude_m, "")
        v.replan(len(self.replans), u, self._sweep_xy(new, new.sweep_first_seq), self.plan.altitude_m,
                 f"GCS: re-plan {len(self.replans)}: UAV {orphan['from_uav']}'s unflown sweep from item "
                 f"{orphan['from_item']} ({orphan['why']}) goes to UAV {u}")

    def _bad(self, what: str, exc) -> None:
        self.bad[what] = self.bad.get(what, 0) + 1
        if self.bad[what] == 1:
            log.error("malformed %s (further ones are only counted): %s", what, exc)

    def _on_beacon(self, uid: int, d: m.NetDelivery) -> None:
        """Fleet state: the latest beacon heard from each UAV."""
        try:
            b = codec.decode(m.Beacon, d.payload)
        except codec.DecodeError as exc:
            self._bad(f"beacon from uav{uid}", exc)
            return
        self.fleet[uid] = {"heard_s": d.delivered_ns / 1e9, "position_m": list(b.position_m), "mode": b.mode,
                           "battery_remaining": b.battery_remaining}

    def _on_assist(self, uid: int, d: m.NetDelivery) -> list[tuple[str, m.CoopMessage]]:
        """The assist protocol through the GCS (:class:`AssistRelay`)."""
        try:
            msg = codec.decode(m.CoopMessage, d.payload)
        except codec.DecodeError as exc:
            self._bad(f"assist message from uav{uid}", exc)
            return []
        if self.recovery is not None and self.recovery.observe(msg, d.delivered_ns):
            return []  # an answer to the GCS's own recovery dispatch
        try:
            return self.relay.handle(msg, d.delivered_ns)
        except ValueError as exc:
            self._bad(f"assist {msg.kind} from uav{uid}", exc)
            return []

    def _uav_of(self, node: str) -> int | None:
        if node.startswith("uav") and node[3:].isdigit():
            uid = int(node[3:])
            if uid in self.links:
                return uid
        return None

    def run(self) -> int:
        k = self.keys
        with open_session(self.bus) as session:
            self.session = session
            p = Participant(session, k, NODE, events=self.events, malformed=self.bad)
            p.subscribe(k.clock(m.Phase.UAV), m.Tick, self._on_tick)
            p.subscribe(k.net_rx(NODE), m.NetBundle, self._on_rx)
            pub_tx = session.declare_publisher(k.net_tx(NODE))
            pub_done = session.declare_publisher(k.phase_done(NODE))
            p.start(m.Phase.UAV, [NODE])

            def step_ready() -> None:
                for t in sorted(self.ticks):
                    if not self._ready(self.ticks[t]):
                        break
                    self.step(self.ticks.pop(t), pub_tx, pub_done)

            try:
                code = p.run(step_ready)
            finally:
                counts = {}
                for uid, link in self.links.items():
                    counts.update({f"mavlink:uav{uid}:{r}": n for r, n in link.errors.items()})
                p.close(counts)
        self.write_results()
        if self.viz is not None:
            self.viz.close()
        return code

    # ----- results -----
    def write_missions(self) -> None:
        if self.out_dir is None:
            return
        d = self.out_dir / "missions"
        d.mkdir(parents=True, exist_ok=True)
        for uid, mi in self.missions.items():
            write_qgc_wpl(d / f"uav{uid}.waypoints", list(mi.items))
        fence = next((mi.fence for mi in self.missions.values() if mi.fence), ())
        if fence:
            write_qgc_wpl(d / "fence.waypoints", list(fence))  # MAVProxy: fence load

    def summary(self) -> dict:
        period_s = self.sc.period_s
        uavs = {}
        for uid, link in self.links.items():
            s: Sortie = link.plan
            t = {k: v / 1e9 for k, v in s.times_ns.items()}
            task = self.plan.tasks[uid - 1]
            uavs[str(uid)] = {
                "phase": s.phase,
                "error": s.error,
                "abandoned_from_item": s.abandoned_from_seq,
                "lost": s.lost_detail,
                "times_s": t,
                "sweep_time_s_seen_by_gcs": (t["sweep_done"] - t["sweep"]) if "sweep_done" in t and "sweep" in t
                else None,
                "mission_items": len(s.mission.items),
                "fence_items": len(s.mission.fence),
                "subarea_m2": task.subarea.area,
                "planned_length_m": task.plan.length_m,
                "planned_time_s": task.plan.time_s,
                "planned_detour_m": task.plan.extras.get("detour_m", 0.0),
                "lanes": task.plan.lanes,
                "turns": task.plan.turns,
                "uploads": link.uploads,
                "upload_tries": link.upload.tries if link.upload else 0,
                "commands_sent": link.commands_sent,
                "messages_received": link.received,
                "bytes_in": link.bytes_in,
                "bytes_out": link.bytes_out,
                "errors": dict(link.errors),
                "earlier_sorties": self.earlier_sorties.get(uid, []),
            }
        return {
            "planner": self.plan.planner,
            "ticks": self.last_tick + 1,
            "sim_time_s": (self.last_tick + 1) * period_s,
            "packets_out": self.packets_out,
            "malformed": dict(self.bad),
            "detections": {
                "reports": len(self.detections),
                "first_s": self.detections[0]["sent_s"] if self.detections else None,
                "by_uav": sorted({e["uav_id"] for e in self.detections}),
                "events": [e for i, e in enumerate(self.detections)
                           if i == 0 or (e["uav_id"], e["status"]) != (self.detections[i - 1]["uav_id"],
                                                                      self.detections[i - 1]["status"])],
            },
            "fleet_targets": {
                "found": self.fleet_targets.found,
                "expected": self.sc.search.expected_targets,
                "all_found_s": self.targets_found_ns / 1e9 if self.targets_found_ns is not None else None,
                "targets": self.fleet_targets.summary((self.last_tick + 1) * self.sc.period_ns),
                "log": self.fleet_log,
            },
            "coop_relay": self.relay.stats,
            "replans": self.replans,
            "recovery": self.recovery.summary() if self.recovery is not None else [],
            "unassigned_sweeps": [{k: v for k, v in o.items() if k != "mission"} for o in self.orphans],
            "fleet": {str(k): v for k, v in sorted(self.fleet.items())},
            "uavs": uavs,
        }

    def write_results(self) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "gcs.json").write_text(json.dumps(self.summary(), indent=2))


def serve(sc: Scenario, run_id: str, bus: BusSettings, out_dir: Path | None, rerun_mode: str = "none",
          rerun_url: str | None = None) -> int:
    svc = GcsService(sc, run_id, bus, out_dir, rerun_mode, rerun_url)
    log.info("search planned with the %s planner: %d sub-areas, longest planned sweep %.1f s",
             svc.plan.planner, len(svc.plan.tasks), max(t.plan.time_s for t in svc.plan.tasks))
    on_stop_signals(lambda _name: svc.events.put(("stop",)))
    return svc.run()

"""The UAV agent process: one vehicle's autopilot, MAVLink endpoint and mission layer on the bus.

Per tick k, once it holds its own ``UavState(k)`` (the world's signal that the
UAV phase of k has begun) and, if the state says one is pending, the network
bundle the previous network phase sent it:
  1. hand the delivered packets to their consumers (neighbour beacons; the
     GCS's MAVLink bytes to the endpoint's radio link);
  2. MAVLink: stream due telemetry; on mission ticks run the deterministic
     exchange with the mission layer (autopilot batch + marker, mission layer
     batch + marker); then drain external tools (MAVProxy, QGC);
  3. step the autopilot: sensors in, motor commands out;
  4. publish any outgoing packets (beacon, the radio link's MAVLink to the
     GCS) and status changes, and last
     ``PhaseDone(k, uav)`` carrying the actuator command and the count of
     packets sent.
The order is fixed, so a run is reproducible; only an external MAVLink tool
can change its course.

A UAV with ``uavs.autopilot`` 'ardupilot' has ArduCopter SITL in place of the
builtin autopilot and its endpoint
(:class:`services.uav_agent.ardupilot_bridge.ArduPilotVehicle`, the same
methods): step 2 passes on what SITL sent since the last tick and step 3 runs
the tick's SITL frames; the mission layer and the GCS talk to real ArduPilot.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import tempfile
import time
from pathlib import Path

from shared import codec, messages as m
from shared.bus import BusSettings, open_session
from shared.keys import Keys, uav_node
from shared.lifecycle import on_stop_signals
from shared.nofly import TRACK_CLEARANCE_FACTOR, scenario_nofly
from shared.participant import Participant
from shared.scenario import MissionKind, Scenario
from services.uav_agent.ardupilot_bridge import ArduPilotVehicle
from services.uav_agent.autopilot import Autopilot, AutopilotConfig, Mode, Sensors
from services.uav_agent.coop import CoopConfig, Cooperation
from services.uav_agent.mavlink_endpoint import MavlinkEndpoint, load_signing_key
from services.uav_agent.mission_layer import EnergyReturnPlan, IdlePlan, MissionLayer, SquarePlan, TrackingPlan

log = logging.getLogger("mtst.uav_agent.agent")

BEACON_PERIOD_NS = 1_000_000_000
BEACON_STAGGER_NS = 997_000
# SITL's -I for UAV n is this plus n (its ports shift by 10 per instance): set ARDUPILOT_INSTANCE_BASE
# to run two fleets with ArduPilot UAVs on one machine.
ARDUPILOT_INSTANCE_BASE = int(os.environ.get("ARDUPILOT_INSTANCE_BASE", "0"))
RADIO_CHUNK_BYTES = 1024  # MAVLink bytes per network packet to the GCS (whole frames)
GCS_NODE = "gcs"


def autopilot_config(sc: Scenario, uav_id: int) -> AutopilotConfig:
    af = sc.uavs.airframe
    return AutopilotConfig(
        uav_id=uav_id, home_lat_deg=sc.home.lat_deg, home_lon_deg=sc.home.lon_deg, home_alt_m=sc.home.alt_m,
        period_s=sc.period_s, mass_kg=af.mass_kg, max_thrust_per_rotor_n=af.max_thrust_per_rotor_n,
        arm_length_m=af.arm_length_m, torque_per_thrust_m=af.torque_per_thrust_m,
        inertia_kg_m2=af.inertia_kg_m2, motor_time_constant_s=af.motor_time_constant_s,
    )


def configure_autopilot(ap: Autopilot, sc: Scenario, uav_id: int) -> None:
    """Scenario values that map onto autopilot parameters."""
    p = ap.params
    p["SYSID_THISMAV"] = float(uav_id)
    p["FENCE_ENABLE"] = 1.0 if sc.geofence.enabled else 0.0
    p["FENCE_RADIUS"] = float(sc.geofence.radius_m)
    p["FENCE_ALT_MAX"] = float(sc.geofence.alt_max_m)
    # Route every leg round the polygon fences the GCS uploads (the keep-outs), as far from them as
    # the planner keeps its paths.
    p["OA_TYPE"] = 2.0
    p["OA_MARGIN_MAX"] = float(sc.search.keep_out_clearance_m)
    p["FENCE_MARGIN"] = float(sc.search.keep_out_clearance_m)  # tracking and velocity flight stop this far out
    p["WPNAV_SPEED"] = float(sc.mission.speed_m_s * 100.0)
    p["BATT_CAPACITY"] = float(sc.uavs.airframe.battery_capacity_wh)


def coop_config(sc: Scenario) -> CoopConfig:
    c, t = sc.cooperation, sc.tracking
    # Without cooperation.enabled (tracking.multi_target alone) the layer only acts on the fleet's orders.
    on = c.enabled
    return CoopConfig(
        assist=c.assist and on, handover=c.handover and on, lost_after_s=t.lost_after_s,
        assist_helpers=c.assist_helpers, offer_window_s=c.offer_window_s, retry_s=c.retry_s,
        request_retries=c.request_retries, assist_search_s=c.assist_search_s, assist_ring_m=c.assist_ring_m,
        max_helper_distance_m=c.max_helper_distance_m, min_helper_endurance_s=c.min_helper_endurance_s,
        handover_reserve_s=c.handover_reserve_s, home_reserve_s=c.home_reserve_s if on else None,
        relieve_climb_m=c.relieve_climb_m,
        camera_pitch_rad=math.radians(sc.camera.gimbal_pitch_deg), target_max_speed_m_s=c.target_max_speed_m_s,
        altitude_m=t.altitude_m or sc.mission.altitude_m, speed_m_s=sc.mission.speed_m_s,
        outrun=c.outrun and on, track_speed_m_s=t.max_speed_m_s, outrun_ratio=c.outrun_ratio,
        outrun_after_s=c.outrun_after_s, dedup_radius_m=c.dedup_radius_m, fleet=t.multi_target)


def mission_plan(sc: Scenario, uav_id: int):
    # 'search': the GCS flies the vehicle over MAVLink; the mission layer only watches.
    flown_by_others = sc.mission.kind in (MissionKind.IDLE, MissionKind.SEARCH) or uav_id in sc.mission.idle_uavs
    if flown_by_others:
        plan = IdlePlan()
        if sc.mission.kind == MissionKind.SEARCH and sc.search.return_reserve is not None:
            # The energy-aware return (the GCS cannot do it: out of radio range most of the sweep).
            plan = EnergyReturnPlan(plan, sc.search.return_reserve, sc.uavs.airframe.battery_capacity_wh,
                                    sc.mission.speed_m_s, rtl_alt_m=Autopilot.PARAM_DEFAULTS["RTL_ALT"] / 100.0,
                                    nofly=scenario_nofly(sc), origin=(sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m))
    else:
        mi = sc.mission
        plan = SquarePlan(altitude_m=mi.altitude_m, side_m=mi.square_side_m, speed_m_s=mi.speed_m_s,
                          hover_s=mi.hover_s)
    if uav_id in sc.tracking.tracked(sc.uavs.count):
        # An onboard tracker may take the vehicle over; its setpoints go round the keep-outs, kept
        # TRACK_CLEARANCE_FACTOR clearances away (the autopilot refuses targets within one).
        return TrackingPlan(plan, sorties=flown_by_others, nofly=scenario_nofly(sc, TRACK_CLEARANCE_FACTOR),
                            origin=(sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m), speed_m_s=sc.mission.speed_m_s)
    return plan


def done_fields(node: str, uav_id: int, tick: int, sim_time_ns: int, net_tx: int, finished: bool,
                motors, gimbal_pitch_rad: float) -> list:
    """The positional fields of ``PhaseDone(k, uav)`` with the actuator command.

    The agent's hot path: building the two pydantic models costs more than the
    autopilot's step; the world validates the payload when it decodes it
    (tests/test_shared.py checks this equals encoding the models).
    """
    act = [uav_id, tick, sim_time_ns, [float(x) for x in motors], float(gimbal_pitch_rad)]
    return [node, m.Phase.UAV.value, tick, sim_time_ns, net_tx, [], bool(finished), act]



def mode_name(custom_mode: int) -> str:
    """An ArduCopter mode number's name (the builtin's modes by name; others, which only ArduPilot
    flies, as MODE<n>)."""
    try:
        return Mode(custom_mode).name
    except ValueError:
        return f"MODE{int(custom_mode)}"


def sensors_from_state(s: m.UavState) -> Sensors:
    return Sensors(
        sim_time_ns=s.sim_time_ns,
        position_m=s.position_m,  # the message's tuples: numpy arrays of 3 would cost more than they save
        velocity_m_s=s.velocity_m_s,
        quaternion_wxyz=s.quaternion_wxyz,
        angular_velocity_rad_s=s.angular_velocity_rad_s,
        specific_force_m_s2=s.specific_force_m_s2,
        battery_voltage_v=s.battery_voltage_v,
        battery_current_a=s.battery_current_a,
        battery_remaining=s.battery_remaining,
        gimbal_pitch_rad=s.gimbal_pitch_rad,
        on_ground=s.on_ground,
    )


class Agent:
    """One UAV: autopilot, MAVLink endpoint and mission layer, and its tick logic.

    The bus side lives in :class:`AgentHost`, which feeds it states and network
    bundles and gives it its publishers; a host normally carries one agent (one
    process per UAV) and can carry several for sweeps (``--uav-id 1-5``).
    """

    def __init__(self, sc: Scenario, uav_id: int, mavlink_outputs: tuple[tuple[str, int], ...] = (),
                 mavlink_port: int | None = None, signing_key: bytes | None = None,
                 workdir: str | Path | None = None):
        if not 1 <= uav_id <= sc.uavs.count:
            raise ValueError(f"--uav-id {uav_id} is outside 1..{sc.uavs.count} (uavs.count)")
        self.sc = sc
        self.uav_id = uav_id
        self.node = uav_node(uav_id)
        self.public_port = mavlink_port or sc.mavlink_port(uav_id)
        radio = sc.mission.kind == MissionKind.SEARCH
        self.ardupilot: ArduPilotVehicle | None = None
        if sc.uavs.autopilot_of(uav_id) == "ardupilot":
            # ArduCopter SITL in lockstep, its MAVLink bridged to this UAV's links (ardupilot_bridge.py).
            if uav_id in sc.tracking.tracked(sc.uavs.count):
                raise ValueError(f"UAV {uav_id}: an onboard tracker on an 'ardupilot' UAV (uavs.autopilot) is not "
                                 "supported yet; leave it out of tracking.uavs")
            if signing_key is not None:
                raise ValueError(f"UAV {uav_id}: --mavlink-signing-key-file applies to the builtin autopilot; "
                                 "ArduPilot signs with its own key (SETUP_SIGNING from MAVProxy or QGC)")
            root = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="mtst-ardupilot-"))
            self.ardupilot = ArduPilotVehicle(
                sc, uav_id, root / f"uav{uav_id}", ARDUPILOT_INSTANCE_BASE + uav_id, self.public_port,
                sc.mission_link_port(uav_id), outputs=mavlink_outputs, radio=radio)
            self.autopilot = self.ardupilot.autopilot
            self.endpoint = self.ardupilot
        else:
            self.autopilot = Autopilot(autopilot_config(sc, uav_id))
            configure_autopilot(self.autopilot, sc, uav_id)
            self.endpoint = MavlinkEndpoint(self.autopilot, sysid=uav_id, public_port=self.public_port,
                                            mission_port=sc.mission_link_port(uav_id), outputs=mavlink_outputs,
                                            signing_key=signing_key, radio=radio,
                                            start_epoch_s=sc.timing.start_epoch_s)
        self.plan = mission_plan(sc, uav_id)
        self.mission: MissionLayer | None = None
        self.states: dict[int, m.UavState] = {}
        self.bundles: dict[int, m.NetBundle] = {}
        # With an onboard tracker, tick k waits for its report of tick k - 1 (one-tick latency).
        self.tracked = uav_id in sc.tracking.tracked(sc.uavs.count)
        self.reports: dict[int, m.TrackerReport] = {}
        self.tracking_since_ns: int | None = None
        self.next_detect_ns = 0
        self.next_tracks_ns = 0  # next TracksReport (tracking.multi_target) [ns]
        self.detections_heard: dict[int, m.DetectionReport] = {}  # latest report of each other UAV
        self.coop: Cooperation | None = None  # made at the first state (it needs the home position)
        # (tracking.multi_target: the layer acts on the GCS's fleet orders, with or without cooperation.)
        self.cooperative = self.tracked and (sc.cooperation.enabled or sc.tracking.multi_target)
        self.mission_every = sc.mission_every
        self.seq = 0
        self.steps = 0
        # Beacons of different UAVs are spread over the whole period (golden-ratio phases), as
        # free-running radios are; all in the same tick they would contend for the channel at once.
        self.next_beacon_ns = int(((uav_id * 0.6180339887498949) % 1.0) * BEACON_PERIOD_NS)
        self.neighbours: dict[int, m.Beacon] = {}
        self.beacons_heard = 0
        self.malformed = 0
        self.last_status: tuple | None = None
        # Set by a host carrying several agents: PhaseDone fields go there, to be sent together.
        self.done_out: list | None = None

    def open(self) -> None:
        self.endpoint.open()
        kind = f" (ArduCopter SITL, files in {self.ardupilot.sitl.workdir})" if self.ardupilot is not None else ""
        print(f"UAV {self.uav_id}: MAVLink on udp:0.0.0.0:{self.public_port}{kind} "
              f"(e.g. mavproxy.py --master=udpout:127.0.0.1:{self.public_port})", flush=True)
        self.mission = MissionLayer(self.uav_id, self.sc.mission_link_port(self.uav_id), self.plan)

    def close(self) -> None:
        self.endpoint.close()
        if self.mission is not None:
            self.mission.close()

    def attach(self, session, keys: Keys) -> None:
        self.pub_status = session.declare_publisher(keys.uav_status(self.uav_id))
        self.pub_coop = session.declare_publisher(keys.coop_event(self.uav_id)) if self.cooperative else None
        self.pub_tx = session.declare_publisher(keys.net_tx(self.node))
        # A host of several agents sends their reports as one PhaseDoneBatch (done_out): no key of its own then.
        self.pub_done = session.declare_publisher(keys.phase_done(self.node)) if self.done_out is None else None

    def _try_steps(self) -> None:
        for tick in sorted(self.states):
            if self.states[tick].rx_pending and (tick - 1) not in self.bundles:
                return
            if self.tracked and tick > 0 and (tick - 1) not in self.reports:
                return
            self.step(tick)
            self.states.pop(tick)
            self.bundles.pop(tick - 1, None)
            self.reports.pop(tick - 1, None)

    def step(self, tick: int) -> None:
        self.steps += 1
        state = self.states[tick]
        now = state.sim_time_ns
        if self.cooperative and self.coop is None:
            self.coop = Cooperation(self.uav_id, coop_config(self.sc), tuple(state.position_m),
                                    nofly=scenario_nofly(self.sc))
        bundle = self.bundles.get(tick - 1)
        if bundle is not None:
            self._deliver(bundle, state)
        ep = self.endpoint
        ep.publish_telemetry(now)
        if self.tracked and (tick - 1) in self.reports:
            self.mission.tracker = self.reports[tick - 1]
        if self.coop is not None:
            self.coop.homebound = self.autopilot.homeward  # (a sweep's last item is its RTL)
            self.coop.grounded = not self.autopilot.armed
            self._cooperate(now, state)
        if tick % self.mission_every == 0:
            ep.send_marker(now)
            self.mission.step(now)
            ep.read_mission_link()
        ep.poll_external()
        motors, gimbal = self.autopilot.step(sensors_from_state(state))
        sent = 0
        if now >= self.next_beacon_ns:
            self.next_beacon_ns = now + BEACON_PERIOD_NS
            ap = self.autopilot
            beacon = m.Beacon(uav_id=self.uav_id, sim_time_ns=now, position_m=state.position_m,
                              velocity_m_s=state.velocity_m_s, mode=mode_name(ap.mode),
                              battery_remaining=state.battery_remaining)
            # Sent a UAV-specific moment into the tick: radios of different UAVs do not
            # all key up in the same microsecond (they would always collide).
            sent_ns = now + (self.uav_id * BEACON_STAGGER_NS) % (self.sc.period_ns // 2)
            self.pub_tx.put(codec.encode(m.NetPacket(src=self.node, dst="*", seq=self.seq, channel="coop",
                                                     sim_time_ns=sent_ns, payload=codec.encode(beacon))))
            self.seq += 1
            sent += 1
        sent += self._detection_report(tick, now, state)
        sent += self._tracks_report(tick, now, state)
        sent += self._coop_output(now)
        chunks = ep.take_radio_output(RADIO_CHUNK_BYTES)
        if chunks:
            # Second half of the tick, staggered per UAV like the beacons.
            half = self.sc.period_ns // 2
            sent_ns = now + half + (self.uav_id * BEACON_STAGGER_NS) % half
            for c in chunks:
                self.pub_tx.put(codec.encode(m.NetPacket(src=self.node, dst=GCS_NODE, seq=self.seq,
                                                         channel="mavlink", sim_time_ns=sent_ns, payload=c)))
                self.seq += 1
                sent += 1
        self._publish_status(now)
        fields = done_fields(self.node, self.uav_id, tick, now, sent, self.mission.finished, motors, gimbal)
        if self.done_out is None:
            self.pub_done.put(codec.encode_fields(m.PhaseDone, fields))
        else:
            self.done_out.append(fields)

    def _detection_report(self, tick: int, now: int, state: m.UavState) -> int:
        """Broadcast a DetectionReport on taking up a track, each second while tracking, once when lost
        (or when the cooperative layer leaves the target to another UAV)."""
        if not self.tracked:
            return 0
        rep = self.reports.get(tick - 1)
        tracking = rep is not None and rep.guidance == "track" and (self.coop is None or self.coop.holding)
        status = None
        if tracking and (self.tracking_since_ns is None or now >= self.next_detect_ns):
            if self.tracking_since_ns is None:
                self.tracking_since_ns = now
                log.info("UAV %d: tracking the target; telling the GCS and the neighbours", self.uav_id)
            status = "tracking"
        elif not tracking and self.tracking_since_ns is not None:
            self.tracking_since_ns = None
            status = "lost"
        if status is None:
            return 0
        self.next_detect_ns = now + BEACON_PERIOD_NS
        msg = m.DetectionReport(uav_id=self.uav_id, sim_time_ns=now, status=status, uav_position_m=state.position_m,
                                target_position_m=rep.target_position_m if rep is not None else None,
                                target_velocity_m_s=rep.target_velocity_m_s if rep is not None else None,
                                waypoint_m=rep.setpoint_position_m if rep is not None else None,
                                tracking_since_ns=self.tracking_since_ns)
        sent_ns = now + (self.uav_id * BEACON_STAGGER_NS + self.sc.period_ns // 4) % (self.sc.period_ns // 2)
        self.pub_tx.put(codec.encode(m.NetPacket(src=self.node, dst="*", seq=self.seq, channel="detect",
                                                 sim_time_ns=sent_ns, payload=codec.encode(msg))))
        self.seq += 1
        return 1

    def _tracks_report(self, tick: int, now: int, state: m.UavState) -> int:
        """``tracking.multi_target``: the tracker's confirmed tracks to the GCS once a second while it has
        any (a TracksReport on channel 'tracks'; services/gcs/fleet.py fuses them)."""
        if not (self.tracked and self.sc.tracking.multi_target) or now < self.next_tracks_ns:
            return 0
        rep = self.reports.get(tick - 1)
        if rep is None or not rep.tracks:
            return 0
        self.next_tracks_ns = now + BEACON_PERIOD_NS
        followed = next((b.track_id for b in rep.tracks if b.position_m == rep.target_position_m), None)
        msg = m.TracksReport(uav_id=self.uav_id, sim_time_ns=now, uav_position_m=state.position_m,
                             followed_track_id=followed, tracks=rep.tracks)
        sent_ns = now + (self.uav_id * BEACON_STAGGER_NS + self.sc.period_ns // 4) % (self.sc.period_ns // 2)
        self.pub_tx.put(codec.encode(m.NetPacket(src=self.node, dst="gcs", seq=self.seq, channel="tracks",
                                                 sim_time_ns=sent_ns, payload=codec.encode(msg))))
        self.seq += 1
        return 1

    HOVER_POWER_W = 150.0  # for the flight time of a UAV standing on the ground (it draws nothing)

    def _endurance_s(self) -> float | None:
        """Flight time left before the low-battery failsafe [s]: the charge above BATT_LOW, at the
        present draw in flight, at hover power on the ground. (Counted to empty, a UAV that hands
        over with that reserve would meet the BATT_LOW RTL in the middle of the handover.)"""
        s = self.autopilot.sensors
        if s is None:
            return None
        t = self.autopilot.battery_time_remaining_s  # to empty
        if t is None:
            t = s.battery_remaining * self.sc.uavs.airframe.battery_capacity_wh * 3600.0 / self.HOVER_POWER_W
        if s.battery_remaining <= 0.0:
            return 0.0
        low = self.autopilot.params.get("BATT_LOW", 0.0) / 100.0
        return t * max(0.0, s.battery_remaining - low) / s.battery_remaining

    def _cooperate(self, now: int, state: m.UavState) -> None:
        """Step the cooperative layer and hand its command to the mission layer."""
        c = self.coop
        home = c.home_m
        speed = max(1.0, self.sc.mission.speed_m_s)
        home_s = math.hypot(state.position_m[0] - home[0], state.position_m[1] - home[1]) / speed + \
            max(0.0, state.position_m[2]) / 1.5  # horizontal leg at cruise, then the descent
        c.step(now, tuple(state.position_m), self._endurance_s(), self.mission.tracker, home_s)
        self.mission.coop = c.command
        if c.events:
            for e in c.events:
                detail = {k: v for k, v in e.items() if k not in ("t_s", "uav_id", "event")}
                self.pub_coop.put(codec.encode(m.CoopEvent(uav_id=self.uav_id, sim_time_ns=now, event=e["event"],
                                                           role=c.role, detail=json.dumps(detail))))
                log.info("UAV %d: coop %s %s", self.uav_id, e["event"], detail)
            c.events.clear()

    def _coop_output(self, now: int) -> int:
        if self.coop is None:
            return 0
        out = self.coop.take_outbox()
        sent_ns = now + (self.uav_id * BEACON_STAGGER_NS + 3 * self.sc.period_ns // 8) % (self.sc.period_ns // 2)
        for dst, msg in out:
            self.pub_tx.put(codec.encode(m.NetPacket(src=self.node, dst=dst, seq=self.seq, channel="assist",
                                                     sim_time_ns=sent_ns, payload=codec.encode(msg))))
            self.seq += 1
        return len(out)

    def _deliver(self, bundle: m.NetBundle, state: m.UavState) -> None:
        for d in bundle.packets:
            if d.channel == "coop":
                try:
                    b = codec.decode(m.Beacon, d.payload)
                except codec.DecodeError as exc:
                    self.malformed += 1
                    if self.malformed == 1:
                        log.error("UAV %d: malformed beacon from %s (further ones are only counted): %s",
                                  self.uav_id, d.src, exc)
                    continue
                self.neighbours[b.uav_id] = b
                self.beacons_heard += 1
            elif d.channel == "mavlink" and d.src == GCS_NODE:
                self.endpoint.feed_radio(d.payload)
            elif d.channel == "detect":
                try:
                    r = codec.decode(m.DetectionReport, d.payload)
                except codec.DecodeError as exc:
                    self.malformed += 1
                    log.error("UAV %d: malformed detection report from %s: %s", self.uav_id, d.src, exc)
                    continue
                self.detections_heard[r.uav_id] = r
                if self.coop is not None:
                    self.coop.on_detection_report(r)
            elif d.channel == "fleet" and d.src == GCS_NODE:
                try:
                    order = codec.decode(m.FleetOrder, d.payload)
                except codec.DecodeError as exc:
                    self.malformed += 1
                    log.error("UAV %d: malformed fleet order from %s: %s", self.uav_id, d.src, exc)
                    continue
                if self.coop is not None:
                    self.coop.on_fleet_order(order, state.sim_time_ns)
            elif d.channel == "assist":
                try:
                    cm = codec.decode(m.CoopMessage, d.payload)
                except codec.DecodeError as exc:
                    self.malformed += 1
                    log.error("UAV %d: malformed assist message from %s: %s", self.uav_id, d.src, exc)
                    continue
                if self.coop is not None:
                    self.coop.on_message(cm, state.sim_time_ns, tuple(state.position_m), self._endurance_s())
            else:
                self.malformed += 1
                log.error("UAV %d: packet on unknown channel %r from %s", self.uav_id, d.channel, d.src)

    def _publish_status(self, now: int) -> None:
        ap = self.autopilot
        mission = self.mission
        cur = (int(ap.mode), bool(ap.armed), mission.phase, mission.error or "")
        if cur == self.last_status:
            return
        self.last_status = cur
        self.pub_status.put(codec.encode(m.AgentStatus(
            uav_id=self.uav_id, sim_time_ns=now, mode=mode_name(ap.mode), armed=bool(ap.armed),
            mission_phase=mission.phase, detail=mission.error or "")))


class AgentHost:
    """The bus side of one agent process: one Zenoh session for the agents it carries."""

    def __init__(self, sc: Scenario, uav_ids: list[int], run_id: str, bus: BusSettings,
                 mavlink_outputs: tuple[tuple[str, int], ...] = (), mavlink_port: int | None = None,
                 signing_key: bytes | None = None, out_dir: str | Path | None = None):
        if not uav_ids:
            raise ValueError("no UAV ids given")
        if mavlink_port is not None and len(uav_ids) > 1:
            raise ValueError("--mavlink-port applies to a single --uav-id")
        self.sc = sc
        self.keys = Keys(run_id)
        self.bus = bus
        ap_dir = Path(out_dir) / "ardupilot" if out_dir is not None else None
        self.agents = {uid: Agent(sc, uid, mavlink_outputs, mavlink_port, signing_key, workdir=ap_dir)
                       for uid in sorted(set(uav_ids))}
        self.events: "queue.SimpleQueue[tuple]" = queue.SimpleQueue()  # the participant's (serve() stops it)
        self.cpu0: float | None = None
        self.malformed: dict[str, int] = {}
        self.ticks = 0
        # Several agents: their PhaseDone reports of a pass go out as one PhaseDoneBatch (one
        # delivery to the world per process, not per UAV); one agent keeps the plain PhaseDone.
        self.host_name = "agents-" + "_".join(str(u) for u in self.agents)
        self.batch: list | None = [] if len(self.agents) > 1 else None
        for a in self.agents.values():
            a.done_out = self.batch
        self.pub_batch = None

    # ----- bus messages (shared.participant decodes them; the handlers run on its thread) -----
    def _decode_states(self, payload: bytes) -> list[m.UavState]:
        """Validate the envelope and this process's own entries only (the others are not ours to read)."""
        tick, _sim_time_ns, states = codec.unpack(m.UavStates, payload)
        if not isinstance(states, list):
            raise codec.DecodeError("UavStates.states: expected an array")
        mine = []
        for uid in self.agents:
            if len(states) < uid:
                raise codec.DecodeError(f"UavStates: no entry for UAV {uid}")
            st = codec.from_fields(m.UavState, states[uid - 1])
            if st.uav_id != uid or st.tick != tick:
                raise codec.DecodeError(f"UavStates: entry {uid} is UAV {st.uav_id} at tick {st.tick}")
            mine.append(st)
        return mine

    def _on_states(self, states: list[m.UavState]) -> None:
        if self.cpu0 is None:
            self.cpu0 = time.process_time()
        self.ticks += 1
        for st in states:
            self.agents[st.uav_id].states[st.tick] = st

    def _on_rx(self, uav_id: int):
        def handle(bundle: m.NetBundle) -> None:
            self.agents[uav_id].bundles[bundle.tick] = bundle
        return handle

    def _on_tracker(self, uav_id: int, key: str):
        def handle(rep: m.TrackerReport) -> None:
            if rep.uav_id == uav_id:
                self.agents[uav_id].reports[rep.tick] = rep
            else:
                self.participant.count_malformed(key, codec.DecodeError(
                    f"TrackerReport for UAV {rep.uav_id} on UAV {uav_id}'s key"))
        return handle

    def _step_ready(self) -> None:
        for a in self.agents.values():  # in id order: the order is part of the run
            a._try_steps()
        if self.batch:
            self.pub_batch.put(codec.encode_fields(m.PhaseDoneBatch, [self.host_name, self.batch]))
            self.batch.clear()

    def run(self) -> int:
        k = self.keys
        opened: list[Agent] = []
        try:
            for a in self.agents.values():
                a.open()
                opened.append(a)
            with open_session(self.bus) as session:
                p = self.participant = Participant(session, k, self.host_name, events=self.events,
                                                   malformed=self.malformed)
                p.subscribe(k.uav_states(), m.UavStates, self._on_states, decode=self._decode_states)
                for uid, a in self.agents.items():
                    p.subscribe(k.net_rx(a.node), m.NetBundle, self._on_rx(uid))
                for uid, a in self.agents.items():
                    if a.tracked:
                        p.subscribe(k.tracker_report(uid), m.TrackerReport,
                                    self._on_tracker(uid, k.tracker_report(uid)))
                for a in self.agents.values():
                    a.attach(session, k)
                if self.batch is not None:
                    self.pub_batch = session.declare_publisher(k.phase_done_batch(self.host_name))
                # One UAV's process beats as its node (uav<i>), a group's as its host name.
                p.start(m.Phase.UAV, [a.node for a in self.agents.values()],
                        heartbeat_host=None if self.batch is not None else next(iter(self.agents.values())).node)
                try:
                    code = p.run(self._step_ready)
                finally:
                    p.close(self.counts())
                if p.end is not None:
                    cpu = (time.process_time() - self.cpu0) if self.cpu0 is not None else 0.0
                    log.info("UAV %s: run ended (%s) after %d ticks; process CPU %.1f us per tick; "
                             "malformed messages %s", ",".join(str(u) for u in self.agents), p.end.reason.value,
                             self.ticks, cpu * 1e6 / max(1, self.ticks), self.malformed or "none")
                return code
        finally:
            for a in opened:
                a.close()

    def counts(self) -> dict[str, int]:
        """Refused MAVLink per UAV and reason, and each UAV's malformed radio payloads (well-formed
        bundles carrying a payload that does not decode, or an unknown channel) as ``radio:uav<i>``;
        the participant adds the malformed bus payloads per key."""
        out = {}
        for uid, a in self.agents.items():
            out.update({f"mavlink:uav{uid}:{reason}": n for reason, n in a.endpoint.errors.items()})
            if a.malformed:
                out[f"radio:uav{uid}"] = a.malformed
        return out


def serve(sc: Scenario, uav_ids: list[int], run_id: str, bus: BusSettings,
          mavlink_outputs: tuple[tuple[str, int], ...] = (), mavlink_port: int | None = None,
          mavlink_signing_key_file: str | None = None, out_dir: str | None = None) -> int:
    signing_key = load_signing_key(mavlink_signing_key_file) if mavlink_signing_key_file else None
    host = AgentHost(sc, uav_ids, run_id, bus, mavlink_outputs, mavlink_port, signing_key, out_dir)

    on_stop_signals(lambda _name: host.events.put(("stop",)))
    return host.run()

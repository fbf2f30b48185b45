"""Every payload that crosses Zenoh, one frozen pydantic model each.

Frames (one for the whole project):
- world: local ENU (x east, y north, z up), metres, origin at the scenario's
  geodetic home at ground level.
- body: FLU (x forward, y left, z up), attached to the vehicle.
- Quaternions are (w, x, y, z) and rotate body vectors into the world frame
  (``world_from_body``).

Time is the world's simulation clock: integer nanoseconds (``sim_time_ns``).
Motor order everywhere is ArduCopter quad-X: 1 front-right, 2 back-left,
3 front-left, 4 back-right.

The wire encoding lives in :mod:`shared.codec`; each model has a small integer
``SCHEMA_ID`` so a payload of the wrong type on a key is rejected.
"""

from __future__ import annotations

from enum import Enum
from typing import ClassVar

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

# Physical bounds every reader enforces (a payload outside them is malformed, dropped and counted):
# coordinates, velocities and rates within +-WORLD_BOUND (metres, m/s, rad/s), times and ticks
# within what a run can reach, every string within STR_MAX characters.
WORLD_BOUND = 1.0e7
SIM_TIME_MAX_NS = 2**62
TICK_MAX = 2**40
STR_MAX = 4096
PAYLOAD_MAX_BYTES = 65536
UAV_ID_MAX = 10000

Unit = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Coord = Annotated[float, Field(ge=-WORLD_BOUND, le=WORLD_BOUND)]
Vec3 = tuple[Coord, Coord, Coord]
QuatC = Annotated[float, Field(ge=-1.001, le=1.001)]
Quat = tuple[QuatC, QuatC, QuatC, QuatC]


class Message(BaseModel):
    """Base of all Zenoh payloads: frozen, no unknown fields, every float finite, strings bounded."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, str_max_length=STR_MAX)
    SCHEMA_ID: ClassVar[int] = 0


SimTime = Field(ge=0, le=SIM_TIME_MAX_NS, description="Simulation time of this message [ns], world clock")


class Phase(str, Enum):
    UAV = "uav"
    NETWORK = "network"


class Tick(Message):
    """The clock: published by the world when a phase of a sync period starts.

    ``Tick(k, uav)`` on clock/uav opens the UAV phase of period k (states for k
    are already published; agents start on their own UavState instead);
    ``Tick(k, network)`` on clock/network opens its network phase and says how
    many packets each node sent, so the network participant knows when it has them all.
    """

    SCHEMA_ID: ClassVar[int] = 1
    tick: int = Field(ge=0, le=TICK_MAX, description="Sync period index k [count]")
    phase: Phase = Field(default=Phase.UAV, description="Phase of the period that starts now")
    sim_time_ns: int = SimTime
    period_ns: int = Field(gt=0, description="Length of one sync period [ns]")
    rx_nodes: tuple[str, ...] = Field(
        default=(),
        description="UAV phase: nodes that were sent a NetBundle by the previous network phase (net/rx/<node>)",
    )
    tx_counts: tuple[tuple[str, int], ...] = Field(
        default=(),
        description="Network phase: (node, packets it put on net/tx during the UAV phase) [count]",
    )
    lost: tuple[str, ...] = Field(
        default=(),
        description="UAV phase: participants the barrier has dropped so far (barrier.on_participant_loss: drop); "
        "the GCS re-plans a dropped UAV's sweep from this notice",
    )


class UavState(Message):
    """True vehicle state from the world's physics at the start of a tick (the sensors)."""

    SCHEMA_ID: ClassVar[int] = 2
    uav_id: int = Field(ge=1, le=UAV_ID_MAX, description="UAV number (1-based) [count]")
    tick: int = Field(ge=0, le=TICK_MAX, description="Sync period index this state opens [count]")
    sim_time_ns: int = SimTime
    position_m: Vec3 = Field(description="Body origin position, world ENU [m]")
    velocity_m_s: Vec3 = Field(description="Linear velocity, world ENU [m/s]")
    quaternion_wxyz: Quat = Field(description="Attitude world_from_body (body FLU), unit quaternion")
    angular_velocity_rad_s: Vec3 = Field(description="Gyro: angular rate, body FLU [rad/s]")
    specific_force_m_s2: Vec3 = Field(
        description="Accelerometer: specific force, body FLU [m/s^2] (level at rest reads (0, 0, +9.81))"
    )
    battery_voltage_v: float = Field(ge=0, description="Battery terminal voltage [V]")
    battery_current_a: float = Field(description="Battery current draw [A]")
    battery_remaining: float = Field(ge=0, le=1, description="State of charge [fraction 0..1]")
    gimbal_pitch_rad: float = Field(description="Gimbal pitch from nadir [rad] (0 = straight down)")
    on_ground: bool = Field(description="True when the airframe touches the ground")
    rx_pending: bool = Field(
        default=False,
        description="The previous network phase sent this UAV a NetBundle (net/rx/uav<id>); "
        "the agent starts its UAV phase only once it has it",
    )


class UavStates(Message):
    """Every UAV's state at the start of a tick, in one message (the agents' start signal).

    One message instead of one per UAV: each Zenoh delivery costs CPU in every
    process, so per-UAV keys would cost the world N deliveries per tick
    (benchmarks/bench_lockstep.py measures it). Entry i is UAV i+1.
    """

    SCHEMA_ID: ClassVar[int] = 14
    tick: int = Field(ge=0, le=TICK_MAX, description="Sync period index these states open [count]")
    sim_time_ns: int = SimTime
    states: tuple[UavState, ...] = Field(description="UAV states ordered by uav_id, UAV 1 first")


class ActuatorCommand(Message):
    """Motor commands from a UAV's autopilot, held by the world for one sync period."""

    SCHEMA_ID: ClassVar[int] = 3
    uav_id: int = Field(ge=1, le=UAV_ID_MAX, description="UAV number (1-based) [count]")
    tick: int = Field(ge=0, le=TICK_MAX, description="Sync period these commands apply to [count]")
    sim_time_ns: int = SimTime
    motors: tuple[Unit, Unit, Unit, Unit] = Field(
        description="Normalised thrust command per motor, ArduCopter quad-X order [0..1]"
    )
    gimbal_pitch_rad: float = Field(default=0.0, allow_inf_nan=False,
                                    description="Commanded gimbal pitch from nadir [rad]")


class PhaseDone(Message):
    """A participant reports that it finished its phase of a tick."""

    SCHEMA_ID: ClassVar[int] = 4
    participant: str = Field(description="Participant name, as in its liveliness token")
    phase: Phase = Field(description="Which phase of the sync period was finished")
    tick: int = Field(ge=0, le=TICK_MAX, description="Sync period index [count]")
    sim_time_ns: int = SimTime
    net_tx: int = Field(
        default=0, ge=0,
        description="Packets this participant put on net/tx for this tick before this report [count]",
    )
    delivered_to: tuple[str, ...] = Field(
        default=(),
        description="Network phase only: nodes that were sent a NetBundle for this tick",
    )
    finished: bool = Field(
        default=False, description="True when the participant has completed its whole task"
    )
    actuators: ActuatorCommand | None = Field(
        default=None,
        description="UAV agents: the motor commands for this tick (one message closes the agent's phase)",
    )


class PhaseDoneBatch(Message):
    """The ``PhaseDone`` reports of several participants that share a process, in one message.

    An agent process carrying several UAVs (``--agents-per-process``) sends its
    agents' reports for a tick together: the world then takes one delivery per
    process instead of one per UAV (each costs it a Zenoh callback on the
    barrier's critical path). Each report is handled as if it came alone.
    """

    SCHEMA_ID: ClassVar[int] = 19
    host: str = Field(description="The sending process, e.g. 'agents-1_2_3_4_5' or 'trackers-1_2' (for error messages only)")
    reports: tuple[PhaseDone, ...] = Field(min_length=1, description="One report per participant, any order")


class NetPacket(Message):
    """A message handed to the network on net/tx/<src>."""

    SCHEMA_ID: ClassVar[int] = 5
    src: str = Field(description="Sending node id (e.g. 'uav3', 'gcs')")
    dst: str = Field(description="Receiving node id, or '*' for broadcast")
    seq: int = Field(ge=0, description="Per-sender sequence number [count]")
    channel: str = Field(description="Application channel (e.g. 'mavlink', 'coop')")
    sim_time_ns: int = SimTime
    payload: bytes = Field(max_length=PAYLOAD_MAX_BYTES, description="Opaque application bytes")


class NetDelivery(Message):
    SCHEMA_ID: ClassVar[int] = 6
    src: str = Field(description="Sending node id")
    seq: int = Field(ge=0, description="Sender's sequence number [count]")
    channel: str = Field(description="Application channel")
    sent_ns: int = Field(ge=0, description="Simulation time the packet was sent [ns]")
    delivered_ns: int = Field(ge=0, description="Simulated arrival time [ns]")
    payload: bytes = Field(max_length=PAYLOAD_MAX_BYTES, description="Opaque application bytes")


class NetBundle(Message):
    """Everything the network delivers to one node during one network phase."""

    SCHEMA_ID: ClassVar[int] = 7
    dst: str = Field(description="Receiving node id")
    tick: int = Field(ge=0, le=TICK_MAX, description="Tick whose network phase delivered these [count]")
    sim_time_ns: int = SimTime
    packets: tuple[NetDelivery, ...] = Field(description="Deliveries in arrival order")


class TargetTruth(Message):
    """Ground truth of a ground target; agents must never subscribe to this."""

    SCHEMA_ID: ClassVar[int] = 8
    target_id: int = Field(ge=1, description="Target number (1-based)")
    tick: int = Field(ge=0, le=TICK_MAX, description="Sync period index [count]")
    sim_time_ns: int = SimTime
    position_m: Vec3 = Field(description="Target reference point, world ENU [m]")
    velocity_m_s: Vec3 = Field(description="Target velocity, world ENU [m/s]")
    heading_rad: float = Field(description="Heading, counter-clockwise from east [rad]")
    gait_phase: float = Field(
        0.0, ge=0.0, lt=1.0,
        description="Gait cycle phase [cycles, 0..1): distance walked / stride length, mod 1; at 0 and 0.5 "
        "the legs pass each other",
    )


class AgentStatus(Message):
    """A UAV agent's mode and mission-layer phase, published when either changes."""

    SCHEMA_ID: ClassVar[int] = 9
    uav_id: int = Field(ge=1, le=UAV_ID_MAX, description="UAV number (1-based)")
    sim_time_ns: int = SimTime
    mode: str = Field(description="Autopilot flight mode name (ArduCopter naming)")
    armed: bool = Field(description="Motors armed")
    mission_phase: str = Field(description="Mission-layer phase name")
    detail: str = Field(default="", description="Free text for humans")


class EndReason(str, Enum):
    COMPLETED = "completed"
    TIME_LIMIT = "time_limit"
    PARTICIPANT_LOST = "participant_lost"
    PARTICIPANT_TIMEOUT = "participant_timeout"
    STARTUP_TIMEOUT = "startup_timeout"
    INTERRUPTED = "interrupted"
    ERROR = "error"


class RunEnd(Message):
    """Published once by the world when the run ends; every participant then exits."""

    SCHEMA_ID: ClassVar[int] = 10
    tick: int = Field(ge=0, le=TICK_MAX, description="Last tick started [count]")
    sim_time_ns: int = SimTime
    reason: EndReason = Field(description="Why the run ended")
    detail: str = Field(default="", description="Human-readable cause (names participants)")


class Progress(Message):
    """World progress for the launcher's display (wall-clock figures are for humans only)."""

    SCHEMA_ID: ClassVar[int] = 11
    tick: int = Field(ge=0, le=TICK_MAX, description="Current tick [count]")
    sim_time_ns: int = SimTime
    rtf: float = Field(description="Real-time factor so far (sim seconds per wall second)")
    phase: str = Field(description="Phase the barrier is waiting on, 'starting', or 'results: <step>' "
                                   "while the world writes its results after the run")
    participants: tuple[str, ...] = Field(description="Registered participants")
    waiting_on: tuple[str, ...] = Field(default=(), description="Participants whose report the barrier has "
                                                                "waited on for over a second (slow or stuck)")
    waiting_s: float = Field(default=0.0, ge=0, description="Wall time the barrier has waited on them [s]")
    lost: tuple[str, ...] = Field(default=(), description="Participants dropped from the run so far")


class Heartbeat(Message):
    """A participant process's sign of life, once a second, outside simulated time.

    The barrier loses a participant whose liveliness token goes (the process died) or
    that sends no heartbeat for ``barrier.deadline_s`` of wall time (the process is
    stopped or hung); a slow participant keeps beating and is waited for. ``busy``:
    the process's main loop advanced or its main thread used CPU since the last
    heartbeat; otherwise it sat waiting for input (alive, but not working on a tick).
    """

    SCHEMA_ID: ClassVar[int] = 20
    host: str = Field(max_length=200, description="The sending process, e.g. 'uav3' or 'agents-1_2_3' (for messages)")
    participants: tuple[str, ...] = Field(max_length=1000, description="Participant names this process carries, "
                                                                        "as in their liveliness tokens")
    busy: bool = Field(description="Main loop advanced or main thread used CPU since the previous heartbeat")
    beat: int = Field(ge=0, description="Heartbeats sent by this process so far [count]")


class Counts(Message):
    """What one process rejected over the run, sent once as it ends (metrics.json ``rejected``).

    ``counts``: (what, how many), e.g. ``("malformed:mtst/r/uav/*/status", 3)`` for payloads that did
    not validate on a key, ``("mavlink:uav2:bad_crc", 40)`` for refused MAVLink input.
    """

    SCHEMA_ID: ClassVar[int] = 21
    host: str = Field(max_length=200, description="The reporting process, e.g. 'uav3', 'agents-1_2', 'gcs'")
    sim_time_ns: int = SimTime
    counts: tuple[tuple[str, int], ...] = Field(max_length=10000, description="(what, count) pairs [count]")


class StopRequest(Message):
    """Ask the world to end the run (e.g. the launcher on Ctrl-C)."""

    SCHEMA_ID: ClassVar[int] = 12
    reason: EndReason = Field(default=EndReason.INTERRUPTED, description="Reason to record")
    detail: str = Field(default="", description="Who asked and why")


class Beacon(Message):
    """Cooperative-awareness broadcast a UAV sends its neighbours (channel 'coop')."""

    SCHEMA_ID: ClassVar[int] = 13
    uav_id: int = Field(ge=1, le=UAV_ID_MAX, description="Sender UAV number")
    sim_time_ns: int = SimTime
    position_m: Vec3 = Field(description="Sender position, world ENU [m]")
    velocity_m_s: Vec3 = Field(description="Sender velocity, world ENU [m/s]")
    mode: str = Field(description="Sender flight mode name")
    battery_remaining: float = Field(ge=0, le=1, description="Sender state of charge [fraction]")


class TrackBrief(Message):
    """One confirmed track of a multi-target tracker (``tracking.multi_target``), inside a report."""

    SCHEMA_ID: ClassVar[int] = 22
    track_id: int = Field(ge=1, description="The tracker's id for the track (kept for its life, never reused)")
    kind: str = Field("", max_length=32, description="Target kind of its detections ('pedestrian', 'vehicle'; '' any)")
    position_m: Vec3 = Field(description="Estimated target position, world ENU [m] (z = 0)")
    velocity_m_s: Vec3 = Field(description="Estimated target velocity, world ENU [m/s]")
    position_cov_m2: tuple[Coord, Coord, Coord] = Field(description="Position covariance (xx, xy, yy) [m^2]")
    last_update_ns: int = Field(ge=0, le=SIM_TIME_MAX_NS, description="Time of its latest measurement update [ns]")
    confirmed_ns: int = Field(ge=0, le=SIM_TIME_MAX_NS, description="Time it was confirmed [ns]")


class TrackerReport(Message):
    """What a UAV's onboard tracker tells its own agent after each UAV phase (key uav/<id>/tracker).

    Onboard wiring, not radio: it does not go through the network emulator. The
    agent reads report k at the start of tick k + 1 (the tracker's one-tick
    latency), so the exchange is deterministic.
    """

    SCHEMA_ID: ClassVar[int] = 15
    uav_id: int = Field(ge=1, le=UAV_ID_MAX, description="UAV the tracker rides on")
    tick: int = Field(ge=0, le=TICK_MAX, description="Tick whose UAV phase produced it [count]")
    sim_time_ns: int = SimTime
    status: str = Field(description="Track status: searching, tentative, tracking, coasting or lost")
    guidance: str = Field(description="Guidance mode: idle (keep searching), track, or lost (give up, resume)")
    target_position_m: Vec3 | None = Field(None, description="Estimated target position, world ENU [m]")
    target_velocity_m_s: Vec3 | None = Field(None, description="Estimated target velocity, world ENU [m/s]")
    setpoint_position_m: Vec3 | None = Field(None, description="Commanded UAV position, world ENU [m]")
    setpoint_velocity_m_s: Vec3 | None = Field(None, description="Velocity feed-forward, world ENU [m/s]")
    setpoint_yaw_rad: float | None = Field(None, description="Commanded heading, CCW from east [rad]")
    gimbal_pitch_rad: float | None = Field(None, description="Commanded gimbal pitch from nadir [rad]")
    frames: int = Field(0, ge=0, description="Camera frames processed so far [count]")
    tracks: tuple[TrackBrief, ...] = Field(
        (), max_length=64, description="tracking.multi_target: every confirmed track this frame (the followed one "
        "is target_position_m); empty otherwise")


class DetectionReport(Message):
    """A tracking UAV tells the GCS and its neighbours in range (broadcast, channel 'detect').

    Sent when the UAV takes up a confirmed track, then once a second while it tracks
    (with its current waypoint, paper section 5.3), and once when it gives the track up.
    """

    SCHEMA_ID: ClassVar[int] = 16
    uav_id: int = Field(ge=1, le=UAV_ID_MAX, description="Reporting UAV")
    sim_time_ns: int = SimTime
    status: str = Field(description="'tracking' or 'lost'")
    uav_position_m: Vec3 = Field(description="Reporter position, world ENU [m]")
    target_position_m: Vec3 | None = Field(None, description="Estimated target position, world ENU [m]")
    target_velocity_m_s: Vec3 | None = Field(None, description="Estimated target velocity, world ENU [m/s]")
    waypoint_m: Vec3 | None = Field(None, description="Reporter's current waypoint (tracking setpoint), world ENU [m]")
    tracking_since_ns: int | None = Field(
        None, ge=0, description="Simulation time at which the reporter's present hold on the target began [ns] "
        "(who tracked first keeps a target two UAVs found; services/uav_agent/coop.py)")


class TracksReport(Message):
    """A multi-target tracker's confirmed tracks, from its UAV to the GCS once a second (channel 'tracks',
    ``tracking.multi_target`` only); the GCS fuses them into fleet targets (services/gcs/fleet.py)."""

    SCHEMA_ID: ClassVar[int] = 23
    uav_id: int = Field(ge=1, le=UAV_ID_MAX, description="Reporting UAV")
    sim_time_ns: int = SimTime
    uav_position_m: Vec3 = Field(description="Reporter position, world ENU [m]")
    followed_track_id: int | None = Field(None, ge=1, description="The track its guidance follows, if any")
    tracks: tuple[TrackBrief, ...] = Field((), max_length=64, description="Its confirmed tracks")


class FleetOrder(Message):
    """The GCS's fleet assignment for one UAV (channel 'fleet', unicast, once a second;
    ``tracking.multi_target`` only; services/gcs/fleet.py decides it, services/uav_agent/coop.py acts on it).

    ``target_id`` None: no target for this UAV (search). With ``track_id`` it tracks the target
    under that track of its own; without, it is dispatched: it flies to the estimate until its
    tracker has it. Its tracks in ``release_track_ids`` are targets other UAVs have: it does not
    follow them."""

    SCHEMA_ID: ClassVar[int] = 24
    uav_id: int = Field(ge=1, le=UAV_ID_MAX, description="The UAV this order is for")
    sim_time_ns: int = SimTime
    target_id: int | None = Field(None, ge=1, description="Fleet target assigned to it (None: search)")
    track_id: int | None = Field(None, ge=1, description="Its own track of that target (None: dispatched to it)")
    target_position_m: Vec3 | None = Field(None, description="Fleet estimate of the target, world ENU [m]")
    target_velocity_m_s: Vec3 | None = Field(None, description="Its velocity estimate, world ENU [m/s]")
    release_track_ids: tuple[int, ...] = Field((), max_length=64, description="Its tracks of other UAVs' targets")


class CoopMessage(Message):
    """Assist and handover protocol between the UAVs and the GCS (channel 'assist', paper 5.3).

    One request is named by (``requester``, ``request_id``). ``kind``:

    - ``request``: broadcast by the tracking UAV, ``purpose`` 'assist' when it has not seen the
      target for P s, 'handover' when its energy will not last, 'outrun' when the target is
      faster than it can fly (a UAV ahead on the target's path takes it on); repeated with the same id until
      it has a helper or gives up. The GCS re-broadcasts each request it hears once
      (``relayed_by`` 'gcs').
    - ``offer``: a UAV able to help answers (unicast to the requester, or through the GCS).
    - ``assign``: the requester (or, for a request nobody answered, the GCS) picks a helper.
    - ``ack``: the helper accepts (or refuses, ``accepted`` False, when it is busy).
    - ``done``: the request is closed; ``outcome`` 'reacquired', 'handed_over', 'expired' (no
      answer, or no helper found it in time), 'target_lost' (a handover whose requester lost the
      target: an assist request follows) or 'left_for_home' (a handover nobody took in time).

    Receivers act on each (requester, request_id, kind) once: repeats are answered again but
    change nothing (duplicate suppression).
    """

    SCHEMA_ID: ClassVar[int] = 17
    kind: str = Field(pattern=r"^(request|offer|assign|ack|done)$", description="Protocol step")
    purpose: str = Field(pattern=r"^(assist|handover|outrun)$", description="What the requester asks for")
    request_id: int = Field(ge=1, description="Request number, per requester [count]")
    requester: int = Field(ge=1, description="UAV that asked")
    sender: str = Field(description="Node that sent this copy ('uav<i>' or 'gcs')")
    sim_time_ns: int = SimTime
    responder: int | None = Field(None, ge=1, description="offer / ack: the answering UAV; assign: the chosen one")
    target_position_m: Vec3 | None = Field(None, description="Target estimate (request, assign), world ENU [m]")
    target_velocity_m_s: Vec3 | None = Field(None, description="Target velocity estimate, world ENU [m/s]")
    target_time_ns: int | None = Field(None, ge=0, description="Time the target estimate holds for [ns]")
    distance_m: float | None = Field(None, ge=0, description="offer: responder's distance to the target estimate [m]")
    endurance_s: float | None = Field(None, ge=0, description="offer: responder's flight time left [s]")
    accepted: bool = Field(True, description="ack: whether the helper took the task")
    outcome: str = Field("", description="done: reacquired, handed_over, expired, target_lost or left_for_home")
    relayed_by: str = Field("", description="'gcs' on a copy the GCS re-broadcast")


class CoopEvent(Message):
    """What a UAV's cooperative layer did, for the run's record (key uav/<id>/coop; not radio).

    ``event``: role (``role`` is the new one), request_opened, request_sent, request_heard,
    offer_sent, offer_received, assign_sent, assigned, ack_received, refused, assign_refused,
    reacquired, handover_taken, task_closed, task_timeout, request_closed. ``detail``: the
    event's other fields as a JSON object (request_id, requester, helper, outcome, via, ...).
    """

    SCHEMA_ID: ClassVar[int] = 18
    uav_id: int = Field(ge=1, le=UAV_ID_MAX, description="UAV whose cooperative layer logged it")
    sim_time_ns: int = SimTime
    event: str = Field(description="What happened")
    role: str = Field(description="The UAV's role after it: search, track, assist, relieve or return")
    detail: str = Field("{}", description="Other fields, a JSON object")

"""The world server: owns simulation time, runs the barrier, steps the physics.

One sync period k:
  1. publish every UAV's state for k (one UavStates message), the targets'
     truth, then ``Tick(k, uav)``;
  2. UAV phase: wait until every registered UAV-phase participant has reported
     ``PhaseDone(k, uav)`` (agents: with their actuator command and every
     packet they put on net/tx);
  3. publish ``Tick(k, network)`` with each node's packet count, and while the
     network participant works, step the physics through the period;
  4. network phase: wait for every registered network participant's report;
     with none registered the world itself hands each packet over unchanged at
     the start of tick k+1 (the pass-through used until netem exists).

Participants register with liveliness tokens. The barrier waits for a slow
participant as long as it takes: a participant is lost only when its token
disappears (the process died), or when the barrier waits on it and it sends no
progress heartbeat (:mod:`shared.heartbeat`) for ``barrier.deadline_s`` of wall
time (the process is stopped or hung); a phase on which no participant made
progress for that long (every process alive but waiting for input) loses the
participants it waits on too. Each loss is named; the scenario decides whether
the run ends or goes on without the participant (its UAV is then marked lost
and falls).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zenoh

from shared import codec, messages as m
from shared.bus import BusSettings, open_session
from shared.checkpoint import ChunkWriter
from shared.keys import Keys, uav_node
from shared.lifecycle import on_stop_signals
from shared.scenario import LossPolicy, MissionKind, Scenario
from shared.viz import PATH_LIVE_EVERY_S, PATH_PIECE_S, Viz
from services.world.barrier import Barrier
from services.world.physics import Physics

if TYPE_CHECKING:  # the plan's type only: the plan itself is handed in (WorldServer)
    from services.gcs.search import SearchPlan

log = logging.getLogger("mtst.world.server")

GCS_NODE = "gcs"
# The barrier checks the liveness of the participants it waits on this often [s of wall time].
LIVENESS_CHECK_S = 0.5
# The trajectory and the status and coop logs so far go to DIR/partial/ this often [s of wall time],
# so a world killed mid-run loses at most that much of them (shared/checkpoint.py).
CHECKPOINT_S = 5.0
# The search coverage takes the camera frames recorded so far this often [s of simulated time],
# so that little is left to evaluate after the last tick (services/world/search_eval.py).
COVERAGE_EVERY_S = 10.0


def _versions() -> dict[str, str]:
    """Versions of what decides a run's numbers: Python, NumPy, MuJoCo, OpenCV (the trackers)."""
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("numpy", "mujoco", "opencv-python-headless", "eclipse-zenoh", "pymavlink"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "absent"
    return out


def batch_members(host: str) -> frozenset[str]:
    """The participants a PhaseDoneBatch host key may carry: ``agents-1_2_3`` UAVs 1-3,
    ``trackers-4_5`` the trackers of UAVs 4 and 5; nothing for any other name."""
    kind, _, ids = host.partition("-")
    prefix = {"agents": "uav", "trackers": "tracker"}.get(kind)
    if prefix is None or not ids:
        return frozenset()
    parts = ids.split("_")
    if not all(p.isdigit() and len(p) <= 6 for p in parts):
        return frozenset()
    return frozenset(f"{prefix}{int(p)}" for p in parts)


class RunEnded(Exception):
    def __init__(self, reason: m.EndReason, detail: str):
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


@dataclass
class Counters:
    malformed: dict[str, int] = field(default_factory=dict)
    _logged: set[str] = field(default_factory=set)

    def bad(self, key: str, err: Exception) -> None:
        kind = str(key)
        self.malformed[kind] = self.malformed.get(kind, 0) + 1
        if kind not in self._logged:
            self._logged.add(kind)
            log.error("malformed message on %s (further ones on this key are only counted): %s", kind, err)


class BarrierTrace:
    """Wall-clock timestamps of the barrier's critical path, for the benchmark (``mtst world --barrier-trace``).

    ``time.perf_counter_ns`` is CLOCK_MONOTONIC on Linux, one clock for every process
    of the machine, so bench_lockstep.py can line these up with a null agent's own.
    Per tick: states about to be built, about to be put, UAV phase complete; per report
    message: its tick, its arrival in the callback, and when it was decoded.
    """

    def __init__(self, path: Path):
        self.path = path
        self.ticks: list[tuple[int, int, int, int]] = []
        self.reports: list[tuple[int, int, int]] = []

    def write(self) -> None:
        np.savez(self.path, ticks=np.array(self.ticks, dtype=np.int64).reshape(-1, 4),
                 reports=np.array(self.reports, dtype=np.int64).reshape(-1, 3))


class WorldServer:
    def __init__(self, sc: Scenario, run_id: str, bus: BusSettings, out_dir: Path | None,
                 rerun_mode: str = "none", rerun_url: str | None = None, scenario_path: str = "",
                 search_plan: "SearchPlan | None" = None):
        """``search_plan``: a search scenario's plan (services.gcs.search.plan_search, the same pure
        plan the GCS flies), handed in by whoever composes the services (services/cli.py): the world
        scores each UAV on its sub-area but does not import the GCS."""
        self.sc = sc
        self.keys = Keys(run_id)
        self.bus = bus
        self.out_dir = out_dir
        self.scenario_path = scenario_path
        self.physics = Physics(sc)
        self.barrier = Barrier()
        self.events: "queue.SimpleQueue[tuple]" = queue.SimpleQueue()
        self.lock = threading.Lock()  # guards self.barrier between zenoh threads and the main loop
        self.wake = threading.Event()
        self._waiting: m.Phase | None = None
        self.counters = Counters()
        self.uav_of = {uav_node(i): i for i in range(1, sc.uavs.count + 1)}
        self.expected = set(self.uav_of)
        if sc.network.emulated:
            self.expected.add("netem")
        self.search_plan = None
        if sc.mission.kind == MissionKind.SEARCH:
            if search_plan is None:
                raise ValueError("a search scenario's world needs its search plan (services.gcs.search.plan_search)")
            # The same pure plan the GCS computes: the evaluator scores each UAV on its sub-area.
            self.search_plan = search_plan
            self.expected.add(GCS_NODE)
        self.coverage = None  # the search's SearchEvaluation, fed as the run goes (_advance_coverage)
        self._coverage_from = 0  # the first recorded tick it still needs
        if self.search_plan is not None and out_dir is not None:
            from services.world.search_eval import SearchEvaluation, detectable_footprint, pod_curve

            # Coverage snapshots (for Rerun) as often as the evaluation is fed: the map grows live.
            self.coverage = SearchEvaluation(self.search_plan, sc.search.cell_m,
                                             detectable_footprint(sc, self.search_plan.camera),
                                             snapshot_every_s=COVERAGE_EVERY_S, pod_curve=pod_curve(sc))
        self._coverage_every = max(1, int(round(COVERAGE_EVERY_S * 1e9 / sc.period_ns)))
        self.expected |= {f"tracker{u}" for u in sc.tracking.tracked(sc.uavs.count)}
        self.allowed = frozenset(self.expected)  # the scenario's participants: no other token is registered
        self.lost: dict[str, str] = {}
        self.status: dict[int, m.AgentStatus] = {}
        self.status_log: list[dict] = []
        self.coop_log: list[dict] = []  # CoopEvents in arrival order (sorted by time when written)
        self.digest = hashlib.sha256()
        self.tick_wall_s: list[float] = []
        # Wall-time split of each tick (for the benchmark): publish, UAV phase, physics, network phase.
        self.split_s: list[tuple[float, float, float, float]] = []
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
        self.viz = Viz(run_id, rerun_mode, rerun_url, (out_dir / "run.rrd") if out_dir else None)
        self.traj_t: list[int] = []
        self.traj_pos: list[np.ndarray] = []
        self.traj_quat: list[np.ndarray] = []
        self.traj_target: list[np.ndarray] = []
        self.traj_gimbal: list[np.ndarray] = []
        self.traj_soc: list[np.ndarray] = []
        self.net_passthrough = {"sent": 0, "delivered": 0}
        self.stop_requested: m.StopRequest | None = None
        self.tick = 0
        self.end: m.RunEnd | None = None
        self.wall_start = 0.0
        self.cpu0 = 0.0
        self.wall_end = 0.0
        self.trace: BarrierTrace | None = None
        # Liveness (wall clock, never in a simulated path): when each participant was last heard
        # from (registration, report or heartbeat), and when any participant last made progress.
        self.heard: dict[str, float] = {}
        self.progress_at = 0.0
        self.pub_progress = None
        self._ckpt = ChunkWriter(out_dir, "trajectory") if out_dir is not None else None
        self._ckpt_rows = 0
        self._ckpt_at = time.monotonic()

    # ----- bus callbacks (zenoh threads) -----
    # Phase reports and packets go straight into the barrier (under the lock) and
    # wake the main thread only when the phase it waits for is complete: one
    # wake-up per phase instead of one per participant. Everything else is
    # queued for the main thread.
    def _decode(self, model: type[m.Message], sample: zenoh.Sample) -> m.Message | None:
        try:
            return codec.decode(model, sample.payload.to_bytes())
        except codec.DecodeError as exc:
            self._post(("bad", str(sample.key_expr), exc))
            return None

    def _on(self, model: type[m.Message], tag: str):
        def cb(sample: zenoh.Sample) -> None:
            msg = self._decode(model, sample)
            if msg is not None:
                self._post((tag, msg))
        return cb

    def _on_uav(self, model: type[m.Message], tag: str):
        """A message on ``uav/<id>/...`` from a UAV of this scenario, about that same UAV."""
        n = self.sc.uavs.count

        def cb(sample: zenoh.Sample) -> None:
            msg = self._decode(model, sample)
            if msg is None:
                return
            key = str(sample.key_expr)
            if not 1 <= msg.uav_id <= n or key.split("/")[-2] != str(msg.uav_id):
                self._post(("bad", key, ValueError(f"{model.__name__} of UAV {msg.uav_id} on {key} "
                                                   f"(this scenario has UAVs 1-{n})")))
                return
            self._post((tag, msg))
        return cb

    def _on_report(self, model: type[m.Message], tag: str):
        def cb(sample: zenoh.Sample) -> None:
            t_in = time.perf_counter_ns()
            msg = self._decode(model, sample)
            if msg is None:
                return
            if self.trace is not None and tag == "done":
                self.trace.reports.append((msg.tick, t_in, time.perf_counter_ns()))
            who = msg.participant if tag == "done" else msg.src
            key = str(sample.key_expr)
            if key[key.rfind("/") + 1:] != who:  # a report or packet for another participant than its key's
                self._post(("bad", key, ValueError(f"{model.__name__} of {who!r} on {key}")))
                return
            self.progress_at = self.heard[who] = time.monotonic()
            with self.lock:
                if tag == "done":
                    self.barrier.report(msg)
                else:
                    self.barrier.add_tx(msg, msg.sim_time_ns // self.sc.period_ns)
                self._wake_if_complete()
        return cb

    def _on_done_batch(self, sample: zenoh.Sample) -> None:
        """Several participants' reports from one process: each as if it came alone, one completeness check."""
        t_in = time.perf_counter_ns()
        batch = self._decode(m.PhaseDoneBatch, sample)
        if batch is None:
            return
        if self.trace is not None:
            self.trace.reports.append((batch.reports[0].tick, t_in, time.perf_counter_ns()))
        key = str(sample.key_expr)
        carried = batch_members(key[key.rfind("/") + 1:])
        stray = [d.participant for d in batch.reports if d.participant not in carried]
        if stray:  # the access control lets a process put only its own batch key: its members only
            self._post(("bad", key, ValueError(f"PhaseDoneBatch on {key} carries {stray}, not its own participants")))
            return
        self.progress_at = now = time.monotonic()
        for done in batch.reports:
            self.heard[done.participant] = now
        with self.lock:
            for done in batch.reports:
                self.barrier.report(done)
            self._wake_if_complete()

    def _wake_if_complete(self) -> None:
        """(Holding self.lock.) Wake the main thread once the phase it waits for is complete."""
        phase = self._waiting
        if phase is not None and self.barrier.complete(phase, self.uav_of):
            self.wake.set()

    def _post(self, ev: tuple) -> None:
        self.events.put(ev)
        self.wake.set()

    def _on_heartbeat(self, sample: zenoh.Sample) -> None:
        hb = self._decode(m.Heartbeat, sample)
        if hb is None:
            return
        now = time.monotonic()
        for name in hb.participants:
            self.heard[name] = now
        if hb.busy:
            self.progress_at = now

    def _on_token(self, sample: zenoh.Sample) -> None:
        try:
            phase, name = self.keys.parse_participant_token(str(sample.key_expr))
        except ValueError as exc:
            self._post(("bad", str(sample.key_expr), exc))
            return
        if name not in self.allowed:
            self._post(("bad", str(sample.key_expr), ValueError(
                f"participant {name!r} is not one of this scenario's ({len(self.allowed)} expected); ignored")))
            return
        kind = "join" if sample.kind == zenoh.SampleKind.PUT else "leave"
        self._post((kind, phase, name))

    # ----- event handling (main thread) -----
    def _handle(self, ev: tuple) -> None:
        tag = ev[0]
        if tag == "join":
            _, phase, name = ev
            if name in self.lost:
                log.warning("participant %s came back after being dropped; ignored", name)
                return
            with self.lock:
                self.barrier.register(phase, name)
            self.heard[name] = time.monotonic()
            log.info("participant %s registered for the %s phase", name, phase.value)
        elif tag == "leave":
            _, _phase, name = ev
            if self.barrier.is_registered(name):
                self._lose(name, m.EndReason.PARTICIPANT_LOST,
                           f"participant {name} left (liveliness token dropped) during tick {self.tick}")
        elif tag == "status":
            st: m.AgentStatus = ev[1]
            self.status[st.uav_id] = st
            self.status_log.append(st.model_dump(mode="json"))
        elif tag == "coop":
            e: m.CoopEvent = ev[1]
            try:
                detail = json.loads(e.detail)
                if not isinstance(detail, dict):
                    raise ValueError("not a JSON object")
            except ValueError as exc:
                self.counters.bad(self.keys.coop_event(e.uav_id), exc)
                detail = {"detail_unparsed": e.detail}
            self.coop_log.append({**detail, "t_s": e.sim_time_ns / 1e9, "uav_id": e.uav_id, "event": e.event,
                                  "role": e.role})
            if self.viz.enabled:
                self.viz.at(e.sim_time_ns)
                self.viz.coop_event(e.uav_id, e.role, f"{e.event} {e.detail}")
        elif tag == "stop":
            self.stop_requested = ev[1]
        elif tag == "bad":
            self.counters.bad(ev[1], ev[2])

    def _lose(self, name: str, reason: m.EndReason, detail: str) -> None:
        log.error("%s", detail)
        if self.sc.barrier.on_participant_loss == LossPolicy.END or name not in self.uav_of:
            raise RunEnded(reason, detail)
        with self.lock:
            self.barrier.unregister(name)
        self.lost[name] = detail
        self.physics.mark_lost(self.uav_of[name])
        self.expected.discard(name)
        if not any(n in self.uav_of for n in self.barrier.registered[m.Phase.UAV]):
            raise RunEnded(reason, detail + "; no UAV left")

    def _drain(self) -> None:
        while True:
            try:
                ev = self.events.get_nowait()
            except queue.Empty:
                return
            self._handle(ev)

    def _missing(self, phase: m.Phase) -> list[str]:
        with self.lock:
            return self.barrier.missing(phase, self.uav_of)

    def _wait_phase(self, phase: m.Phase) -> None:
        """Until every registered participant of ``phase`` has reported, or a stop request.

        Waits as long as the participants it waits on show signs of life (see the module
        docstring); checks liveness twice a second once the phase has taken half a second.
        """
        start = time.monotonic()
        with self.lock:
            self._waiting = phase
        try:
            while True:
                self.wake.clear()
                self._drain()
                if self.stop_requested is not None:
                    return
                with self.lock:
                    complete = self.barrier.complete(phase, self.uav_of)
                if complete:
                    # What a participant sent before its report (status, cooperation events)
                    # arrived before it, on the same link and priority: take it in now, or
                    # the last tick's status would be lost when the run ends on this tick.
                    self._drain()
                    return
                now = time.monotonic()
                if now - start >= LIVENESS_CHECK_S:
                    self._check_liveness(phase, start, now)
                    self._publish_progress(self.pub_progress, "running", waited_since=start)
                self.wake.wait(LIVENESS_CHECK_S)
        finally:
            with self.lock:
                self._waiting = None

    def _check_liveness(self, phase: m.Phase, start: float, now: float) -> None:
        """Lose the participants ``phase`` waits on that are silent, or all of them if none progresses."""
        d = self.sc.barrier.deadline_s
        missing = self._missing(phase)
        silent = [n for n in missing if now - max(start, self.heard.get(n, start)) > d]
        for name in silent:
            quiet = now - max(start, self.heard.get(name, start))
            self._lose(name, m.EndReason.PARTICIPANT_TIMEOUT,
                       f"participant {name} sent no heartbeat for {quiet:.1f} s while the {phase.value} phase of "
                       f"tick {self.tick} waited on it (barrier.deadline_s = {d:g} s): stopped or hung")
        if silent or now - max(start, self.progress_at) <= d:
            return
        for name in self._missing(phase):
            self._lose(name, m.EndReason.PARTICIPANT_TIMEOUT,
                       f"participant {name} has not reported the {phase.value} phase of tick {self.tick}, and no "
                       f"participant made progress for {d:g} s (barrier.deadline_s): every process is alive but "
                       "waiting for input")

    def _wait_startup(self) -> None:
        deadline = time.monotonic() + self.sc.barrier.startup_timeout_s
        while True:
            self._drain()
            missing = sorted(self.expected - set(self.barrier.participants()))
            if not missing:
                return
            if self.stop_requested is not None:
                raise RunEnded(self.stop_requested.reason, self.stop_requested.detail or "stopped during startup")
            left = deadline - time.monotonic()
            if left <= 0:
                raise RunEnded(m.EndReason.STARTUP_TIMEOUT,
                               f"participants never registered within {self.sc.barrier.startup_timeout_s:g} s: "
                               + ", ".join(missing))
            self.wake.wait(min(left, 0.5))
            self.wake.clear()

    # ----- network pass-through -----
    def _passthrough(self, tick: int, tx: dict[str, list[m.NetPacket]]) -> dict[str, list[m.NetDelivery]]:
        """Hand every packet of this tick to its destination at the start of the next tick."""
        with self.lock:
            nodes = sorted(self.barrier.registered[m.Phase.UAV])
        deliver_ns = (tick + 1) * self.sc.period_ns
        out: dict[str, list[m.NetDelivery]] = {}
        for src in sorted(tx):
            for pkt in tx[src]:
                self.net_passthrough["sent"] += 1
                dsts = [n for n in nodes if n != pkt.src] if pkt.dst == "*" else [pkt.dst]
                for dst in dsts:
                    if dst not in nodes:
                        continue
                    out.setdefault(dst, []).append(m.NetDelivery(
                        src=pkt.src, seq=pkt.seq, channel=pkt.channel, sent_ns=pkt.sim_time_ns,
                        delivered_ns=deliver_ns, payload=pkt.payload))
                    self.net_passthrough["delivered"] += 1
        return out

    # ----- the run -----
    def run(self) -> m.RunEnd:
        sc = self.sc
        k = self.keys
        with open_session(self.bus) as session:
            alive = session.liveliness().declare_token(k.world_alive())
            subs = [
                session.declare_subscriber(k.phase_done(), self._on_report(m.PhaseDone, "done")),
                session.declare_subscriber(k.phase_done_batch(), self._on_done_batch),
                session.declare_subscriber(k.net_tx(), self._on_report(m.NetPacket, "tx")),
                session.declare_subscriber(k.uav_status(), self._on_uav(m.AgentStatus, "status")),
                session.declare_subscriber(k.coop_event(), self._on_uav(m.CoopEvent, "coop")),
                session.declare_subscriber(k.run_stop(), self._on(m.StopRequest, "stop")),
                session.liveliness().declare_subscriber(k.participant_tokens(), self._on_token, history=True),
                session.declare_subscriber(k.heartbeat(), self._on_heartbeat),
            ]
            pub_clock = session.declare_publisher(k.clock(m.Phase.UAV))
            self.pub_net_clock = session.declare_publisher(k.clock(m.Phase.NETWORK))
            pub_state = session.declare_publisher(k.uav_states())
            pub_truth = {j: session.declare_publisher(k.target_truth(j)) for j in range(1, len(sc.targets) + 1)}
            pub_progress = self.pub_progress = session.declare_publisher(k.run_progress())
            pub_rx: dict[str, zenoh.Publisher] = {}
            try:
                self._publish_progress(pub_progress, "starting", force=True)
                self._wait_startup()
                self._setup_viz()
                self._loop(pub_clock, pub_state, pub_truth, pub_progress, pub_rx, session)
                reason, detail = self._end_reason()
            except RunEnded as e:
                reason, detail = e.reason, e.detail
            except Exception as e:  # the run must still end with a reason and its results
                log.exception("world failed")
                reason, detail = m.EndReason.ERROR, f"world error: {type(e).__name__}: {e}"
            self.wall_end = time.monotonic()
            self.end = m.RunEnd(tick=self.tick, sim_time_ns=self.tick * sc.period_ns, reason=reason, detail=detail)
            session.put(k.run_end(), codec.encode(self.end))
            log.info("run ended at tick %d (%.2f s): %s %s; process CPU %.1f us per tick", self.tick,
                     self.tick * sc.period_ns / 1e9, reason.value, detail,
                     (time.process_time() - self.cpu0) * 1e6 / max(1, self.tick))
            self.write_results()
            if self.trace is not None:
                self.trace.write()
            for s in subs:
                s.undeclare()
            alive.undeclare()
        self.viz.close()
        return self.end

    def _end_reason(self) -> tuple[m.EndReason, str]:
        if self.stop_requested is not None:
            return self.stop_requested.reason, self.stop_requested.detail or "stop requested"
        if self._all_finished():
            if self.search_plan is not None:
                if self.sc.search.end == "targets_found":
                    return m.EndReason.COMPLETED, ("the GCS reports the search complete (every expected target "
                                                   "found, or every sweep flown)")
                what = "swept its sub-area" if self.sc.search.end == "sweep" else "swept its sub-area and landed"
                return m.EndReason.COMPLETED, f"the GCS reports every UAV {what}"
            return m.EndReason.COMPLETED, "every UAV's mission layer finished"
        return m.EndReason.TIME_LIMIT, f"reached the time limit of {self.sc.timing.duration_s:g} s"

    def _all_finished(self) -> bool:
        """Every UAV's mission layer is done; in a search, the GCS says every sweep is done."""
        with self.lock:
            if self.search_plan is not None:
                return self.barrier.all_finished({GCS_NODE})
            uavs = {n for n in self.barrier.registered[m.Phase.UAV] if n in self.uav_of}
            return self.barrier.all_finished(uavs)

    def _loop(self, pub_clock, pub_state, pub_truth, pub_progress, pub_rx, session) -> None:
        sc = self.sc
        period = sc.period_ns
        last_tick = int(round(sc.timing.duration_s * 1e9)) // period
        rx_nodes: tuple[str, ...] = ()
        self.wall_start = self._ckpt_at = time.monotonic()
        self.cpu0 = time.process_time()
        pace = sc.timing.realtime_factor_max
        viz_every = max(1, int(round(1e9 / sc.rerun.rate_hz / period)))
        t_prev = time.perf_counter()
        for tick in range(0, last_tick + 1):
            self.tick = tick
            now_ns = tick * period
            if pace:
                lag = self.wall_start + now_ns / 1e9 / pace - time.monotonic()
                if lag > 0:
                    time.sleep(lag)  # pacing for humans only; the result does not depend on it
            with self.lock:
                self.barrier.start_tick(tick)
            t0_ns = time.perf_counter_ns()
            t0 = t0_ns * 1e-9  # (perf_counter's clock)
            # States first, so the agents start while the world does its bookkeeping
            # (the state does not change before the physics step).
            states = codec.encode_fields(m.UavStates, self.physics.uav_states_fields(tick, now_ns, rx_nodes))
            t_put_ns = time.perf_counter_ns()
            pub_state.put(states)
            lost = tuple(sorted(self.lost))
            pub_clock.put(codec.encode(m.Tick(tick=tick, phase=m.Phase.UAV, sim_time_ns=now_ns,
                                              period_ns=period, rx_nodes=rx_nodes, lost=lost)))
            for j, pub in pub_truth.items():
                pub.put(codec.encode(self.physics.target_truth(j - 1, tick, now_ns)))
            self._record(tick, now_ns, viz_every)
            t1 = time.perf_counter()
            self._wait_phase(m.Phase.UAV)
            t2 = time.perf_counter()
            if self.trace is not None:
                self.trace.ticks.append((tick, t0_ns, t_put_ns, time.perf_counter_ns()))
            if self.stop_requested is not None or tick == last_tick or (tick > 0 and self._all_finished()):
                return
            with self.lock:
                actuators = dict(self.barrier.actuators)
                tx = {src: list(p) for src, p in self.barrier.tx.items()}
                network = bool(self.barrier.registered[m.Phase.NETWORK])
            self.physics.apply_all({uid: (cmd.motors, cmd.gimbal_pitch_rad) for uid, cmd in actuators.items()})
            if network:
                counts = tuple(sorted((src, len(p)) for src, p in tx.items()))
                self.pub_net_clock.put(codec.encode(m.Tick(tick=tick, phase=m.Phase.NETWORK, sim_time_ns=now_ns,
                                                           period_ns=period, tx_counts=counts)))
            self.physics.step_tick()
            for sw in self.physics.swaps[self._swaps_logged:]:
                sw["sim_time_s"] = (now_ns + period) / 1e9
                log.info("ground crew: UAV %d gets a full battery at %.1f s (had %.0f %%)", sw["uav_id"],
                         sw["sim_time_s"], 100 * sw["soc_before"])
            self._swaps_logged = len(self.physics.swaps)
            t3 = time.perf_counter()
            if network:
                self._wait_phase(m.Phase.NETWORK)
                with self.lock:
                    rx = sorted({n for d in self.barrier.network_reports() for n in d.delivered_to})
            else:
                bundles = self._passthrough(tick, tx)
                for dst, packets in bundles.items():
                    pub = pub_rx.get(dst)
                    if pub is None:
                        pub = pub_rx[dst] = session.declare_publisher(self.keys.net_rx(dst))
                    pub.put(codec.encode(m.NetBundle(dst=dst, tick=tick, sim_time_ns=now_ns + period,
                                                     packets=tuple(packets))))
                rx = sorted(bundles)
            rx_nodes = tuple(rx)
            t_now = time.perf_counter()
            self.split_s.append((t1 - t0, t2 - t1, t3 - t2, t_now - t3))
            self.tick_wall_s.append(t_now - t_prev)
            t_prev = t_now
            self._publish_progress(pub_progress, "running")
            if self._ckpt is not None and time.monotonic() - self._ckpt_at >= CHECKPOINT_S:
                self._checkpoint()

    _last_progress = 0.0
    _swaps_logged = 0

    def _checkpoint(self) -> None:
        """The trajectory rows since the last checkpoint, and the status and coop logs so far."""
        self._ckpt_at = time.monotonic()
        lo, hi = self._ckpt_rows, len(self.traj_t)
        try:
            if hi > lo:
                self._ckpt.append(t_ns=np.array(self.traj_t[lo:hi], dtype=np.int64),
                                  uav_pos=np.array(self.traj_pos[lo:hi]), uav_quat=np.array(self.traj_quat[lo:hi]),
                                  target_pos=np.array(self.traj_target[lo:hi]),
                                  gimbal_pitch=np.array(self.traj_gimbal[lo:hi]),
                                  battery_soc=np.array(self.traj_soc[lo:hi]))
                self._ckpt_rows = hi
            self._ckpt.json("status_log", self.status_log)
            if self.coop_log:
                self._ckpt.json("coop_log", sorted(self.coop_log, key=lambda e: (e["t_s"], e["uav_id"])))
        except OSError as exc:  # a full disk must not end the run; the final write will say more
            log.error("checkpoint of the results so far failed: %s", exc)

    def _publish_progress(self, pub, phase: str, force: bool = False, waited_since: float | None = None) -> None:
        """At most twice a second (``force``: now); ``waited_since``: the barrier waits since then."""
        now = time.monotonic()
        if pub is None or (not force and now - self._last_progress < 0.5):
            return
        self._last_progress = now
        wall = (self.wall_end or now) - self.wall_start if self.wall_start else 0.0
        sim = self.tick * self.sc.period_ns / 1e9
        waiting: tuple[str, ...] = ()
        if waited_since is not None and self._waiting is not None:
            waiting = tuple(self._missing(self._waiting))
        with self.lock:
            participants = self.barrier.participants()
        pub.put(codec.encode(m.Progress(tick=self.tick, sim_time_ns=self.tick * self.sc.period_ns,
                                        rtf=sim / wall if wall > 0 else 0.0, phase=phase,
                                        participants=participants, waiting_on=waiting,
                                        waiting_s=now - waited_since if waiting else 0.0,
                                        lost=tuple(sorted(self.lost)))))

    def _setup_viz(self) -> None:
        """The static scene, the layout (blueprint) and, in a search, the plan: the same pure plan
        the GCS computes and uploads, so it is on the map before the first UAV takes off."""
        v = self.viz
        if not v.enabled:
            return
        from shared.viz import ViewSpec, blueprint

        sc = self.sc
        half = max(200.0, sc.geofence.radius_m / 4)
        if self.search_plan is not None:
            half = max(half, *(abs(c) + 50.0 for c in self.search_plan.region.bounds))
        v.ground(half)
        for i in range(1, sc.uavs.count + 1):
            v.uav_body(i, sc.uavs.airframe.arm_length_m)
        for j in range(1, len(sc.targets) + 1):
            v.target_body(j)
        tracked = list(sc.tracking.tracked(sc.uavs.count))
        v.series_styles(sc.uavs.count, tracked)
        v.send_blueprint(blueprint(ViewSpec(bounds=self._view_bounds(), n_uavs=sc.uavs.count,
                                            search_map=self.coverage is not None, cameras=tracked,
                                            network=sc.network.emulated, coop=sc.cooperation.enabled,
                                            replans=self.search_plan is not None and sc.gcs.replan)))
        if self.search_plan is not None:
            plan = self.search_plan
            to_px = self.coverage.map_px if self.coverage is not None else None
            v.search_plan([np.asarray(t.subarea.exterior.coords) for t in plan.tasks],
                          [np.asarray(t.plan.waypoints) for t in plan.tasks], plan.altitude_m, to_px)
            if to_px is not None:
                v.map_uav_styles(sc.uavs.count)
                o, e = to_px(np.array([[0.0, 0.0], [1.0, 1.0]]))  # (the map is affine in x and y)
                v.map_frame(o, e - o)  # for the GCS's re-plans, drawn in metres

    def _view_bounds(self) -> tuple[float, float, float, float]:
        """What the 3D view is framed on [m, world ENU]: the search region, or the UAVs' start
        positions and the targets' areas, with a margin."""
        if self.search_plan is not None:
            return tuple(float(c) for c in self.search_plan.region.bounds)
        pts = [self.physics.data.qpos[self.physics.qadr[:, None] + np.arange(2)].reshape(-1, 2),
               np.asarray(self.physics.target_pos)[:, :2].reshape(-1, 2)]
        xy = np.concatenate(pts)
        lo, hi = xy.min(axis=0) - 20.0, xy.max(axis=0) + 20.0
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def _record(self, tick: int, now_ns: int, viz_every: int) -> None:
        """Digest, trajectory and visual log of the state at the start of ``tick``."""
        ph = self.physics
        self.digest.update(tick.to_bytes(8, "little"))
        ph.digest_update(self.digest)
        d = ph.data
        pos = d.qpos[ph.qadr[:, None] + np.arange(3)].copy()
        quat = d.qpos[ph.qadr[:, None] + np.arange(3, 7)].copy()
        self.traj_t.append(now_ns)
        self.traj_pos.append(pos)
        self.traj_quat.append(quat)
        self.traj_target.append(ph.target_pos.copy())
        self.traj_gimbal.append(ph.gimbal.copy())
        self.traj_soc.append(ph.energy_j / ph.capacity_j)
        if self.coverage is not None and tick and tick % self._coverage_every == 0:
            self._advance_coverage()
            if self.coverage is not None:
                self.coverage.log_snapshots(self.viz)
        chunk_ticks = viz_every * 20
        if self.viz.enabled and tick and tick % chunk_ticks == 0:
            self._viz_chunk(tick, now_ns, viz_every, chunk_ticks)

    _viz_wall = None  # (wall time, tick) of the last visual-log chunk, for the RTF series

    def _viz_chunk(self, tick: int, now_ns: int, viz_every: int, chunk_ticks: int) -> None:
        """Visual log in chunks of 20 samples: columns cost one Rerun call per UAV per chunk
        instead of one per UAV per sample. Reads the recorded state only."""
        v = self.viz
        sl = slice(tick - chunk_ticks + viz_every, tick + 1, viz_every)
        t = np.array(self.traj_t[sl])
        p = np.array(self.traj_pos[sl])
        v.uav_poses(t, p, np.array(self.traj_quat[sl]))
        v.targets(t, np.array(self.traj_target[sl]))
        wall = time.monotonic()
        rtf = None
        if self._viz_wall is not None and wall > self._viz_wall[0]:
            rtf = (tick - self._viz_wall[1]) * self.sc.period_ns / 1e9 / (wall - self._viz_wall[0])
        self._viz_wall = (wall, tick)
        v.fleet(t, np.array(self.traj_soc[sl]), rtf)
        if self.coverage is not None:
            v.map_uavs(t, self.coverage.map_px(p[:, :, :2].reshape(-1, 2)).reshape(len(t), -1, 2))
        v.at(now_ns)
        # The path in pieces of PATH_PIECE_S, each re-logged whole as it grows (live every
        # PATH_LIVE_EVERY_S, and each piece's last state once the next one begins).
        piece_ticks = max(chunk_ticks, int(round(PATH_PIECE_S * 1e9 / self.sc.period_ns)) // chunk_ticks * chunk_ticks)
        piece = (tick - 1) // piece_ticks
        live_every = max(1, int(round(PATH_LIVE_EVERY_S * 1e9 / self.sc.period_ns)) // chunk_ticks)
        live = (tick // chunk_ticks) % live_every == 0
        if piece and tick - chunk_ticks <= piece * piece_ticks:  # the first chunk of a new piece
            done = np.array(self.traj_pos[(piece - 1) * piece_ticks:piece * piece_ticks + 1:viz_every])
            for i in range(self.physics.n):
                v.uav_path(i + 1, piece - 1, done[:, i, :], file=False)  # (the file has it whole already)
        seg = np.array(self.traj_pos[piece * piece_ticks:tick + 1:viz_every])
        for i in range(self.physics.n):
            v.uav_path(i + 1, piece, seg[:, i, :], live=live)

    # ----- results -----
    def metrics(self) -> dict:
        """metrics.json's run-level part. ``state_digest`` is reproducible for the same scenario,
        seed and ``versions`` (the MuJoCo version changes the physics bit for bit)."""
        sc = self.sc
        ticks = np.array(self.tick_wall_s) * 1e3 if self.tick_wall_s else np.zeros(1)
        sim_s = self.tick * sc.period_ns / 1e9
        wall_s = (self.wall_end or time.monotonic()) - (self.wall_start or time.monotonic())
        return {
            "scenario": sc.name,
            "scenario_path": self.scenario_path,
            "seed": sc.seed,
            "run_id": self.keys.run_id,
            "uavs": sc.uavs.count,
            "end_reason": self.end.reason.value if self.end else None,
            "end_detail": self.end.detail if self.end else "",
            "sim_time_s": sim_s,
            "wall_time_s": wall_s,
            "rtf": sim_s / wall_s if wall_s > 0 else 0.0,
            "barrier": {
                "ticks": self.tick,
                "sync_period_ms": sc.timing.sync_period_ms,
                "physics_rate_hz": sc.timing.physics_rate_hz,
                "tick_wall_ms_p50": float(np.percentile(ticks, 50)),
                "tick_wall_ms_p99": float(np.percentile(ticks, 99)),
                "split_ms_p50": self._split_p50(),
                "participants": list(self.barrier.participants()),
                "stale_reports": self.barrier.stale_reports,
                "future_reports": self.barrier.future_reports,
            },
            "lost": self.lost,
            "malformed_messages": dict(self.counters.malformed),
            "network": {"backend": "passthrough", **self.net_passthrough},
            "state_digest": self.digest.hexdigest(),
            "versions": _versions(),
            "battery_swaps": list(self.physics.swaps),
            "energy_drawn_wh": {str(i + 1): round(float(e) / 3600.0, 3)
                                for i, e in enumerate(self.physics.energy_drawn_j)},
        }

    def _split_p50(self) -> dict[str, float]:
        if not self.split_s:
            return {}
        a = np.array(self.split_s) * 1e3
        med = np.percentile(a, 50, axis=0)
        return {"publish": float(med[0]), "uav_phase": float(med[1]), "physics": float(med[2]),
                "network_phase": float(med[3])}

    def write_results(self) -> None:
        if self.out_dir is None:
            return
        out = self.out_dir
        out.mkdir(parents=True, exist_ok=True)
        self._results_phase("metrics")
        met = self.metrics()
        # Write what is certain first, so that a failure below loses nothing.
        (out / "metrics.json").write_text(json.dumps(met, indent=2))
        (out / "status_log.json").write_text(json.dumps(self.status_log, indent=1))
        if self.sc.cooperation.enabled or self.sc.tracking.multi_target:  # (multi: the fleet orders acted on)
            log_sorted = sorted(self.coop_log, key=lambda e: (e["t_s"], e["uav_id"]))
            (out / "coop_log.json").write_text(json.dumps(log_sorted, indent=1))
        if self.traj_t:
            self._results_phase("trajectory")
            # Written under a temporary name and renamed: a process killed mid-write leaves no
            # half file (and the checkpoint in partial/, discarded only after this, keeps it all).
            tmp = out / "trajectory.npz.part"
            with open(tmp, "wb") as f:
                np.savez_compressed(f, t_ns=np.array(self.traj_t, dtype=np.int64),
                                    uav_pos=np.array(self.traj_pos), uav_quat=np.array(self.traj_quat),
                                    target_pos=np.array(self.traj_target), gimbal_pitch=np.array(self.traj_gimbal),
                                    battery_soc=np.array(self.traj_soc))
            os.replace(tmp, out / "trajectory.npz")
        if self._ckpt is not None:
            self._ckpt.discard()  # the final status log and trajectory are written
        try:
            from services.world.evaluate import flight_metrics
            self._results_phase("flight")
            met["flight"] = flight_metrics(self.sc, out)
        except Exception as exc:  # evaluation must not lose the run's results
            log.exception("flight evaluation failed")
            met["flight"] = {"error": f"{type(exc).__name__}: {exc}"}
        (out / "metrics.json").write_text(json.dumps(met, indent=2))
        if self.search_plan is not None and self.traj_t:
            try:
                met["coverage"] = self._evaluate_search(out)
            except Exception as exc:  # as above: keep what is already written
                log.exception("coverage evaluation failed")
                met["coverage"] = {"error": f"{type(exc).__name__}: {exc}"}
            (out / "metrics.json").write_text(json.dumps(met, indent=2))

    def _results_phase(self, step: str) -> None:
        """Tell the launcher's display which results step the world is on (after the last tick)."""
        self._publish_progress(self.pub_progress, f"results: {step}", force=True)

    def _advance_coverage(self, final: bool = False) -> None:
        """Feed the coverage evaluation the ticks recorded since it last needed one (during the run:
        its cost spread over the run; ``final``: the last frames). A failure is logged and leaves
        the evaluation to the results step, from the whole trajectory."""
        ev, i0 = self.coverage, self._coverage_from
        try:
            used = ev.advance(np.array(self.traj_t[i0:], dtype=np.int64), np.array(self.traj_pos[i0:]),
                              np.array(self.traj_quat[i0:]), np.array(self.traj_gimbal[i0:]), final=final)
        except Exception:
            log.exception("coverage evaluation during the run failed; evaluating at the end instead")
            self.coverage = None
            return
        self._coverage_from = i0 + used

    def _evaluate_search(self, out: Path) -> dict:
        from services.world.search_eval import SearchEvaluation, detectable_footprint, pod_curve

        t0 = time.perf_counter()
        self._results_phase("coverage")
        t = np.array(self.traj_t, dtype=np.int64)
        pos = np.array(self.traj_pos)
        if self.coverage is not None:
            self._advance_coverage(final=True)
        ev = self.coverage
        if ev is None:  # not fed during the run (or that failed): every frame now
            ev = SearchEvaluation(self.search_plan, self.sc.search.cell_m,
                                  detectable_footprint(self.sc, self.search_plan.camera), pod_curve=pod_curve(self.sc))
            ev.run(t, pos, np.array(self.traj_quat), np.array(self.traj_gimbal))
        res = ev.metrics(t, pos, np.array(self.traj_gimbal))
        t_eval = time.perf_counter() - t0
        self._results_phase("plots")
        ev.write_png(out / "coverage.png", pos, title=f"Search coverage: {self.sc.name} (seed {self.sc.seed})")
        self._results_phase("rerun")
        if ev is self.coverage:
            ev.log_snapshots(self.viz)  # the last map; the rest went out as the run went
        else:  # evaluated only now: the plan and every map
            ev.log_rerun(self.viz)
        log.info("coverage %.2f %% of %.0f m^2 (%d camera frames; %.1f s after the last tick, plots %.1f s)",
                 100 * res["fraction"], res["region_m2"], res["camera_frames"], t_eval,
                 time.perf_counter() - t0 - t_eval)
        det = res["detectable"] or {}
        if "fraction" in det:
            log.info("coverage where a target would be detectable (>= %.0f px): %.2f %%",
                     det["min_px"], 100 * det["fraction"])
        if det.get("pod") is not None:
            log.info("probability of detection over the region (measured POD curve): mean %.3f, %.2f %% at >= 0.95",
                     det["pod"]["mean"], 100 * det["pod"]["fraction_ge_0_95"])
        return res


def serve(sc: Scenario, run_id: str, bus: BusSettings, out_dir: Path | None, rerun_mode: str,
          rerun_url: str | None, scenario_path: str, barrier_trace: Path | None = None,
          search_plan: "SearchPlan | None" = None) -> int:
    server = WorldServer(sc, run_id, bus, out_dir, rerun_mode, rerun_url, scenario_path, search_plan)
    if barrier_trace is not None:
        server.trace = BarrierTrace(barrier_trace)

    on_stop_signals(lambda name: server._post(("stop", m.StopRequest(
        reason=m.EndReason.INTERRUPTED, detail=f"world received signal {name}"))))
    end = server.run()
    return 0 if end.reason in (m.EndReason.COMPLETED, m.EndReason.TIME_LIMIT) else 1

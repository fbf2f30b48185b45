"""Software in the loop without the bus: Physics + Autopilot + MavlinkEndpoint + MissionLayer in one process.

It composes the world's physics (:mod:`services.world.physics`) with the agent's modules, so it
lives above both services (as :mod:`services.cli` does), not inside either.

The per-tick order is the agent's (:meth:`services.uav_agent.agent.Agent.step`):
sensors from the physics, MAVLink telemetry, the deterministic mission-link
exchange on mission ticks, external MAVLink tools, the autopilot step, then
the physics advances one sync period. Without pacing a run is a pure function
of the scenario (and of what external tools send, if any).

``realtime_factor`` paces the loop to at most that many simulated seconds per
wall second, so that MAVProxy, QGroundControl or a pymavlink script can fly
the vehicles on their public UDP ports; while it waits it serves those tools.
Pacing is the only use of the wall clock here and never changes what is
computed, only when.
"""

from __future__ import annotations

import logging
import os
import select
import tempfile
import time
from pathlib import Path
from typing import Callable

from shared.scenario import Scenario
from shared import geometry
from services.uav_agent.agent import autopilot_config, configure_autopilot, mission_plan, sensors_from_state
from services.uav_agent.ardupilot import ArduPilotSitl, resolve_binary
from services.uav_agent.ardupilot_bridge import ArduPilotVehicle
from services.uav_agent.autopilot import Autopilot
from services.uav_agent.mavlink_endpoint import MavlinkEndpoint
from services.uav_agent.mission_layer import MissionLayer, Plan
from services.world.physics import Physics

log = logging.getLogger("mtst.sitl")


class Sitl:
    """All UAVs of a scenario flown in one process; see the module docstring.

    ``plans`` overrides the scenario's mission plan per UAV; ``ports`` maps a
    UAV to (public MAVLink port, mission-link port) instead of the scenario's.

    A UAV with ``uavs.autopilot`` 'ardupilot' is flown by ArduCopter SITL
    (:class:`services.uav_agent.ardupilot.ArduPilotSitl`, instance ``ardupilot_instance_base + uav id``,
    working files under ``workdir``): it has no builtin autopilot, endpoint or mission layer here;
    its MAVLink is SITL's own, on TCP ``ardupilot[uid].mavlink_port``. With ``ardupilot_bridge``
    it is flown as on the bus instead (:class:`services.uav_agent.ardupilot_bridge.ArduPilotVehicle`
    in ``bridged[uid]``, also its endpoint and autopilot): SITL's MAVLink on the UAV's public UDP
    port and its mission layer, the battery the world's.
    """

    def __init__(self, sc: Scenario, plans: dict[int, Plan] | None = None,
                 ports: dict[int, tuple[int, int]] | None = None, outputs: tuple[tuple[str, int], ...] = (),
                 realtime_factor: float | None = None, bind_host: str = "0.0.0.0",
                 workdir: str | Path | None = None, ardupilot_instance_base: int = 0,
                 ardupilot_bridge: bool = False):
        if realtime_factor is not None and not realtime_factor > 0:
            raise ValueError(f"realtime_factor must be > 0, got {realtime_factor}")
        self.sc = sc
        self.physics = Physics(sc)
        self.period_ns = sc.period_ns
        self.mission_every = sc.mission_every
        self.realtime_factor = realtime_factor
        self.ids = list(range(1, sc.uavs.count + 1))
        plans = plans or {}
        ports = ports or {}
        self.autopilots: dict[int, Autopilot] = {}
        self.endpoints: dict[int, MavlinkEndpoint] = {}
        self.plans: dict[int, Plan] = {}
        self.ports: dict[int, tuple[int, int]] = {}
        self.ardupilot: dict[int, ArduPilotSitl] = {}
        ap_ids = [uid for uid in self.ids if sc.uavs.autopilot_of(uid) == "ardupilot"]
        if ap_ids:
            binary = resolve_binary(sc.uavs.ardupilot_binary, os.environ.get("ARDUPILOT_SITL"))
            root = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="mtst-ardupilot-"))
        self.bridged: dict[int, ArduPilotVehicle] = {}
        if ardupilot_bridge:
            for uid in ap_ids:
                pub, mis = ports.get(uid, (sc.mavlink_port(uid), sc.mission_link_port(uid)))
                self.ports[uid] = (pub, mis)
                v = ArduPilotVehicle(sc, uid, root / f"uav{uid}", ardupilot_instance_base + uid, pub, mis,
                                     outputs=outputs, bind_host=bind_host, radio=False, binary=str(binary))
                self.bridged[uid] = v
                self.endpoints[uid] = v
                self.autopilots[uid] = v.autopilot
                self.plans[uid] = plans.get(uid) or mission_plan(sc, uid)
            ap_ids = []
        for uid in ap_ids:
            x, y = sc.start_positions()[uid - 1]
            lat, lon, alt = geometry.enu_to_geodetic(x, y, 0.0, sc.home.lat_deg, sc.home.lon_deg, sc.home.alt_m)
            # Yaw 90: the world's UAVs start with the nose east (body x along world x).
            self.ardupilot[uid] = ArduPilotSitl(binary, root / f"uav{uid}", ardupilot_instance_base + uid,
                                                (lat, lon, alt, 90.0), (x, y, 0.0), sysid=uid,
                                                start_epoch_s=sc.timing.start_epoch_s)
        for uid in self.ids:
            if uid in self.ardupilot or uid in self.bridged:
                continue
            ap = Autopilot(autopilot_config(sc, uid))
            configure_autopilot(ap, sc, uid)
            self.autopilots[uid] = ap
            pub, mis = ports.get(uid, (sc.mavlink_port(uid), sc.mission_link_port(uid)))
            self.ports[uid] = (pub, mis)
            self.endpoints[uid] = MavlinkEndpoint(ap, sysid=uid, public_port=pub, mission_port=mis,
                                                  outputs=outputs, bind_host=bind_host,
                                                  start_epoch_s=sc.timing.start_epoch_s)
            self.plans[uid] = plans.get(uid) or mission_plan(sc, uid)
        self.missions: dict[int, MissionLayer] = {}
        self.tick = 0
        self._wall0: float | None = None

    @property
    def sim_time_ns(self) -> int:
        """Simulation time of the next tick."""
        return self.tick * self.period_ns

    # ----- lifecycle -----
    def open(self) -> "Sitl":
        try:
            for sitl in self.ardupilot.values():
                sitl.start()
            for uid in self.endpoints:
                self.endpoints[uid].open()
                self.missions[uid] = MissionLayer(uid, self.ports[uid][1], self.plans[uid])
        except Exception:
            self.close()
            raise
        return self

    def close(self) -> None:
        for ep in self.endpoints.values():
            ep.close()
        for ml in self.missions.values():
            ml.close()
        for sitl in self.ardupilot.values():
            sitl.close()

    def __enter__(self) -> "Sitl":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # ----- running -----
    def step(self) -> None:
        """One sync period for every UAV."""
        tick, now = self.tick, self.sim_time_ns
        ph = self.physics
        for uid in self.ids:
            state = ph.uav_state(uid, tick, now)
            if uid in self.ardupilot:
                ph.apply(uid, self.ardupilot[uid].step_tick(state, now, self.period_ns), 0.0)
                continue
            ep = self.endpoints[uid]
            ep.publish_telemetry(now)
            if tick % self.mission_every == 0:
                ep.send_marker(now)
                self.missions[uid].step(now)
                ep.read_mission_link()
            ep.poll_external()
            motors, gimbal = self.autopilots[uid].step(sensors_from_state(state))
            ph.apply(uid, motors, gimbal)
        ph.step_tick()
        self.tick += 1
        if self.realtime_factor is not None:
            self._pace()

    def _pace(self) -> None:
        """Wait until wall time catches up with simulated time, serving external tools meanwhile."""
        if self._wall0 is None:
            self._wall0 = time.monotonic() - self.sim_time_ns / 1e9 / self.realtime_factor
        due = self._wall0 + self.sim_time_ns / 1e9 / self.realtime_factor
        by_fd = {ep.fileno(): ep for ep in self.endpoints.values()}
        while True:
            remaining = due - time.monotonic()
            if remaining <= 0:
                return
            readable, _, _ = select.select(list(by_fd), [], [], remaining)
            for fd in readable:
                by_fd[fd].poll_external()

    def run(self, until: Callable[["Sitl"], bool] | None = None, max_sim_s: float | None = None) -> bool:
        """Step until ``until(self)`` holds (returns True) or ``max_sim_s`` passes (False).

        ``max_sim_s`` defaults to the scenario's duration; without ``until`` it runs that long and returns True.
        """
        limit_ns = int((self.sc.timing.duration_s if max_sim_s is None else max_sim_s) * 1e9)
        end_ns = self.sim_time_ns + limit_ns
        while self.sim_time_ns < end_ns:
            self.step()
            if until is not None and until(self):
                return True
        return until is None

    def finished(self) -> bool:
        """Every mission layer has finished its plan."""
        return all(ml.finished for ml in self.missions.values())


def run_sitl(sc: Scenario, until: Callable[[Sitl], bool] | None = None, max_sim_s: float | None = None,
             **kwargs) -> Sitl:
    """Open a :class:`Sitl`, run it (by default until every mission layer finished), close it, return it."""
    sitl = Sitl(sc, **kwargs)
    with sitl:
        sitl.run(until or Sitl.finished, max_sim_s)
    return sitl

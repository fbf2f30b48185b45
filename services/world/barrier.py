"""The time barrier's bookkeeping, free of any bus: who is registered, who is done.

A tick k has two phases. Every participant registered for the UAV phase
(agents, later the GCS and trackers) must report ``PhaseDone(k, uav)``; then
every participant registered for the network phase (netem, or the world's own
pass-through when none is) reports ``PhaseDone(k, network)``. The world's
server feeds registrations and reports in and asks what is still missing.

A UAV agent's report carries its actuator command for the tick (a report
without one does not count), and a report announcing ``net_tx`` packets only
counts once that many packets from it have arrived, so nothing sent during a
phase can be overtaken by the report that closes it, whatever order the bus
delivers them in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from shared import messages as m

# A report or packet more than this many ticks ahead of the barrier cannot come from a participant
# that follows the clock: it is dropped and counted (kept, it would only fill memory).
EARLY_TICKS = 2


@dataclass
class _PhaseState:
    done: dict[str, m.PhaseDone] = field(default_factory=dict)


class Barrier:
    def __init__(self) -> None:
        self.registered: dict[m.Phase, set[str]] = {m.Phase.UAV: set(), m.Phase.NETWORK: set()}
        self.tick = 0
        self._phase: dict[m.Phase, _PhaseState] = {m.Phase.UAV: _PhaseState(), m.Phase.NETWORK: _PhaseState()}
        self._early: list[m.PhaseDone] = []
        self.actuators: dict[int, m.ActuatorCommand] = {}
        self.tx: dict[str, list[m.NetPacket]] = {}
        self._early_tx: list[m.NetPacket] = []
        self.finished: set[str] = set()
        self.stale_reports = 0
        self.future_reports = 0

    # ----- membership -----
    def register(self, phase: m.Phase, name: str) -> None:
        self.registered[m.Phase(phase)].add(name)

    def unregister(self, name: str) -> bool:
        """Remove a participant from every phase; True if it was registered."""
        found = False
        for names in self.registered.values():
            if name in names:
                names.discard(name)
                found = True
        for ph in self._phase.values():
            ph.done.pop(name, None)
        self.finished.discard(name)
        return found

    def is_registered(self, name: str) -> bool:
        return any(name in names for names in self.registered.values())

    def participants(self) -> tuple[str, ...]:
        return tuple(sorted(set().union(*self.registered.values())))

    # ----- reports -----
    def start_tick(self, tick: int) -> None:
        self.tick = tick
        for ph in self._phase.values():
            ph.done.clear()
        self.actuators = {}
        self.tx = {}
        early, self._early = self._early, []
        early_tx, self._early_tx = self._early_tx, []
        for p in early_tx:
            self.add_tx(p, tick)
        for d in early:
            self.report(d)

    def add_tx(self, pkt: m.NetPacket, tick_of_packet: int) -> None:
        if tick_of_packet == self.tick:
            self.tx.setdefault(pkt.src, []).append(pkt)
        elif tick_of_packet > self.tick + EARLY_TICKS:
            self.future_reports += 1
        elif tick_of_packet > self.tick:
            self._early_tx.append(pkt)
        else:
            self.stale_reports += 1

    def report(self, done: m.PhaseDone) -> None:
        if done.tick > self.tick + EARLY_TICKS:
            self.future_reports += 1
            return
        if done.tick > self.tick:
            self._early.append(done)
            return
        if done.tick < self.tick:
            self.stale_reports += 1
            return
        self._phase[done.phase].done[done.participant] = done
        if done.actuators is not None and done.actuators.tick == done.tick:
            self.actuators[done.actuators.uav_id] = done.actuators
        if done.finished:
            self.finished.add(done.participant)
        else:
            self.finished.discard(done.participant)

    def _complete(self, phase: m.Phase, name: str, uav_of: dict[str, int]) -> bool:
        d = self._phase[phase].done.get(name)
        if d is None:
            return False
        if phase == m.Phase.UAV and name in uav_of and uav_of[name] not in self.actuators:
            return False
        if d.net_tx and len(self.tx.get(name, ())) < d.net_tx:
            return False
        return True

    def missing(self, phase: m.Phase, uav_of: dict[str, int]) -> list[str]:
        """Registered participants of ``phase`` whose report for the current tick is not complete."""
        return sorted(n for n in self.registered[phase] if not self._complete(phase, n, uav_of))

    def complete(self, phase: m.Phase, uav_of: dict[str, int]) -> bool:
        """Whether :meth:`missing` is empty, stopping at the first incomplete report (the world asks
        after every report it receives)."""
        return all(self._complete(phase, n, uav_of) for n in self.registered[phase])

    def network_reports(self) -> list[m.PhaseDone]:
        return list(self._phase[m.Phase.NETWORK].done.values())

    def all_finished(self, names: set[str]) -> bool:
        return bool(names) and names <= self.finished

"""Every Zenoh key expression of the project is built here, and only here.

All keys live under ``mtst/<run_id>/`` so several runs can share a router.
``KEY_SCHEMAS`` maps each key pattern to its payload model; tests check that
every key a service publishes has a schema.
"""

from __future__ import annotations

import re

from shared import messages as m

ROOT = "mtst"
_ID = re.compile(r"^[A-Za-z0-9_\-]+$")


def _check(part: str, what: str) -> str:
    if not _ID.match(part):
        raise ValueError(f"{what} {part!r} is not a valid key chunk (letters, digits, '_' and '-')")
    return part


def uav_node(uav_id: int) -> str:
    """Network node / participant name of a UAV."""
    return f"uav{int(uav_id)}"


class Keys:
    """Key builders for one run."""

    def __init__(self, run_id: str):
        self.run_id = _check(run_id, "run id")
        self.prefix = f"{ROOT}/{self.run_id}"

    # --- world ---
    def clock(self, phase: "m.Phase | str" = m.Phase.UAV) -> str:
        return f"{self.prefix}/clock/{m.Phase(phase).value}"

    def uav_states(self) -> str:
        return f"{self.prefix}/world/uavs"

    def target_truth(self, target_id: int | str = "*") -> str:
        return f"{self.prefix}/world/truth/target/{target_id}"

    def world_alive(self) -> str:
        """Liveliness token of the world server (agents exit when it disappears)."""
        return f"{self.prefix}/world/alive"

    def run_end(self) -> str:
        return f"{self.prefix}/run/end"

    def run_progress(self) -> str:
        return f"{self.prefix}/run/progress"

    def run_counts(self, host: str = "*") -> str:
        """A process's counts of rejected input, sent once as it ends (Counts)."""
        return f"{self.prefix}/run/counts/{host if host == '*' else _check(host, 'host')}"

    def run_stop(self) -> str:
        return f"{self.prefix}/run/stop"

    # --- agents ---
    def uav_status(self, uav_id: int | str = "*") -> str:
        return f"{self.prefix}/uav/{uav_id}/status"

    def coop_event(self, uav_id: int | str = "*") -> str:
        """A UAV's cooperative-layer events (CoopEvent), recorded by the world."""
        return f"{self.prefix}/uav/{uav_id}/coop"

    def tracker_report(self, uav_id: int | str = "*") -> str:
        """The onboard tracker's reports to its agent (TrackerReport)."""
        return f"{self.prefix}/uav/{uav_id}/tracker"

    # --- barrier ---
    def participant_token(self, phase: m.Phase, name: str) -> str:
        return f"{self.prefix}/barrier/participant/{m.Phase(phase).value}/{_check(name, 'participant')}"

    def participant_tokens(self) -> str:
        return f"{self.prefix}/barrier/participant/**"

    def phase_done(self, name: str = "*") -> str:
        return f"{self.prefix}/barrier/done/{name if name == '*' else _check(name, 'participant')}"

    def phase_done_batch(self, host: str = "*") -> str:
        """Where a process carrying several participants sends their reports together (PhaseDoneBatch)."""
        return f"{self.prefix}/barrier/done_batch/{host if host == '*' else _check(host, 'host')}"

    def heartbeat(self, host: str = "*") -> str:
        """A participant process's progress heartbeat (Heartbeat), for the barrier's liveness check."""
        return f"{self.prefix}/barrier/heartbeat/{host if host == '*' else _check(host, 'host')}"

    def parse_participant_token(self, key: str) -> tuple[m.Phase, str]:
        head = f"{self.prefix}/barrier/participant/"
        if not key.startswith(head):
            raise ValueError(f"{key!r} is not a participant token of run {self.run_id!r}")
        phase, _, name = key[len(head):].partition("/")
        return m.Phase(phase), name

    # --- network ---
    def net_tx(self, node: str = "*") -> str:
        return f"{self.prefix}/net/tx/{node if node == '*' else _check(node, 'node')}"

    def net_rx(self, node: str = "*") -> str:
        return f"{self.prefix}/net/rx/{node if node == '*' else _check(node, 'node')}"

    def node_of(self, key: str) -> str:
        """Last chunk of a key (the node or participant it names)."""
        return str(key).rsplit("/", 1)[-1]


# Key pattern (relative to mtst/<run_id>/) -> payload model.
KEY_SCHEMAS: dict[str, type[m.Message]] = {
    "clock/*": m.Tick,
    "world/uavs": m.UavStates,
    "world/truth/target/*": m.TargetTruth,
    "run/end": m.RunEnd,
    "run/progress": m.Progress,
    "run/stop": m.StopRequest,
    "run/counts/*": m.Counts,
    "uav/*/status": m.AgentStatus,
    "uav/*/tracker": m.TrackerReport,
    "uav/*/coop": m.CoopEvent,
    "barrier/done/*": m.PhaseDone,
    "barrier/heartbeat/*": m.Heartbeat,
    "net/tx/*": m.NetPacket,
    "net/rx/*": m.NetBundle,
}
# Liveliness only (no payload).
LIVELINESS_PATTERNS = ("barrier/participant/*/*", "world/alive")


def schema_for(run_keys: Keys, key: str) -> type[m.Message]:
    """Model for a concrete key, or KeyError naming the key."""
    rel = str(key)[len(run_keys.prefix) + 1:] if str(key).startswith(run_keys.prefix + "/") else None
    if rel is None:
        raise KeyError(f"{key!r} is outside run {run_keys.run_id!r}")
    parts = rel.split("/")
    for pattern, model in KEY_SCHEMAS.items():
        pp = pattern.split("/")
        if len(pp) == len(parts) and all(a == "*" or a == b for a, b in zip(pp, parts)):
            return model
    raise KeyError(f"no schema for key {key!r}")

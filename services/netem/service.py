"""The network emulator process: the barrier's network phase, through the link model.

Per tick k, on ``Tick(k, network)`` (which says how many packets each node put
on net/tx during the UAV phase) and once it holds all of them and the UAV
positions at the start of k:
  1. step the link model over [k T, (k+1) T) with those positions and packets;
  2. publish one NetBundle per receiving node on net/rx/<node> (everything that
     arrived during the period; agents read it at the start of k+1, never
     before its arrival time);
  3. report ``PhaseDone(k, network)`` naming the nodes that got a bundle.
A malformed or oversized packet is counted and logged once per sender, and
never reaches the model.
"""

from __future__ import annotations

import json
import logging
import queue
from pathlib import Path

import numpy as np
import zenoh

from shared import codec, messages as m
from shared.bus import BusSettings, open_session
from shared.keys import Keys, uav_node
from shared.lifecycle import on_stop_signals
from shared.scenario import MissionKind, Scenario
from services.netem.link import DcfLinkModel, DropReason

log = logging.getLogger("mtst.netem")

PARTICIPANT = "netem"
MAX_PAYLOAD_BYTES = 2304  # 802.11 MSDU limit


class NetemService:
    def __init__(self, sc: Scenario, run_id: str, bus: BusSettings, out_dir: Path | None):
        self.sc = sc
        self.keys = Keys(run_id)
        self.bus = bus
        self.out_dir = out_dir
        self.model = DcfLinkModel(seed=sc.seed + sc.network.seed_offset)
        self.events: "queue.SimpleQueue[tuple]" = queue.SimpleQueue()
        self.tx: dict[int, list[m.NetPacket]] = {}
        self.positions: dict[int, dict[str, tuple[float, float, float]]] = {}
        self.ticks: dict[int, m.Tick] = {}
        self.bad: dict[str, int] = {}
        self.log_events: list[tuple[int, str, str, int, str, int]] = []  # (sent_ns, src, dst, seq, outcome, t_ns)
        self.steps = 0
        # Ground nodes: the GCS's antenna when a search mission has one.
        self.fixed_nodes: dict[str, tuple[float, float, float]] = {}
        if sc.mission.kind == MissionKind.SEARCH:
            self.fixed_nodes["gcs"] = tuple(float(c) for c in sc.gcs.position_m)

    # ----- bus callbacks -----
    def _on_tx(self, sample: zenoh.Sample) -> None:
        src = self.keys.node_of(str(sample.key_expr))
        raw = sample.payload.to_bytes()
        try:
            pkt = codec.decode(m.NetPacket, raw)
            if pkt.src != src:
                raise codec.DecodeError(f"NetPacket.src {pkt.src!r} sent on the key of {src!r}")
            if len(pkt.payload) > MAX_PAYLOAD_BYTES:
                raise codec.DecodeError(f"payload of {len(pkt.payload)} B exceeds {MAX_PAYLOAD_BYTES} B")
        except codec.DecodeError as exc:
            self.events.put(("bad", src, exc))
            return
        self.events.put(("tx", pkt))

    def _on_tick(self, sample: zenoh.Sample) -> None:
        try:
            self.events.put(("tick", codec.decode(m.Tick, sample.payload.to_bytes())))
        except codec.DecodeError as exc:
            self.events.put(("bad", "clock", exc))

    def _on_states(self, sample: zenoh.Sample) -> None:
        try:
            msg = codec.decode(m.UavStates, sample.payload.to_bytes())
        except codec.DecodeError as exc:
            self.events.put(("bad", "world", exc))
            return
        pos = {uav_node(s.uav_id): s.position_m for s in msg.states}
        pos.update(self.fixed_nodes)
        self.events.put(("pos", msg.tick, pos))

    def _on_end(self, sample: zenoh.Sample) -> None:
        self.events.put(("end",))

    # ----- the phase -----
    def _ready(self, tick: m.Tick) -> bool:
        if tick.tick not in self.positions:
            return False
        have: dict[str, int] = {}
        for p in self.tx.get(tick.tick, ()):
            have[p.src] = have.get(p.src, 0) + 1
        return all(have.get(src, 0) >= n for src, n in tick.tx_counts)

    def _run_phase(self, tick: m.Tick, pub_done, pubs: dict, session) -> None:
        k, period = tick.tick, tick.period_ns
        t0, t1 = k * period, (k + 1) * period
        packets = self.tx.pop(k, [])
        positions = self.positions.pop(k)
        res = self.model.step(t0, t1, positions, packets)
        self.steps += 1
        bundles: dict[str, list[m.NetDelivery]] = {}
        for d in res.deliveries:
            bundles.setdefault(d.dst, []).append(m.NetDelivery(
                src=d.src, seq=d.seq, channel=d.channel, sent_ns=d.sent_ns, delivered_ns=d.delivered_ns,
                payload=d.payload))
            self.log_events.append((d.sent_ns, d.src, d.dst, d.seq, "delivered", d.delivered_ns))
        for dr in res.drops:
            self.log_events.append((dr.sent_ns, dr.src, dr.dst, dr.seq, dr.reason.value, dr.drop_ns))
        for dst, items in sorted(bundles.items()):
            pub = pubs.get(dst)
            if pub is None:
                pub = pubs[dst] = session.declare_publisher(self.keys.net_rx(dst))
            pub.put(codec.encode(m.NetBundle(dst=dst, tick=k, sim_time_ns=t1, packets=tuple(items))))
        pub_done.put(codec.encode(m.PhaseDone(participant=PARTICIPANT, phase=m.Phase.NETWORK, tick=k,
                                              sim_time_ns=t0, delivered_to=tuple(sorted(bundles)))))

    def run(self) -> int:
        k = self.keys
        with open_session(self.bus) as session:
            subs = [
                session.declare_subscriber(k.net_tx(), self._on_tx),
                session.declare_subscriber(k.clock(m.Phase.NETWORK), self._on_tick),
                session.declare_subscriber(k.uav_states(), self._on_states),
                session.declare_subscriber(k.run_end(), self._on_end),
            ]
            pub_done = session.declare_publisher(k.phase_done(PARTICIPANT))
            pubs: dict = {}
            token = session.liveliness().declare_token(k.participant_token(m.Phase.NETWORK, PARTICIPANT))
            try:
                while True:
                    ev = self.events.get()
                    tag = ev[0]
                    if tag == "tx":
                        p = ev[1]
                        self.tx.setdefault(p.sim_time_ns // self.sc.period_ns, []).append(p)
                    elif tag == "pos":
                        self.positions[ev[1]] = ev[2]
                    elif tag == "tick":
                        self.ticks[ev[1].tick] = ev[1]
                    elif tag == "bad":
                        self.bad[ev[1]] = self.bad.get(ev[1], 0) + 1
                        if self.bad[ev[1]] == 1:
                            log.error("malformed or oversized message from %s (further ones are only counted): %s",
                                      ev[1], ev[2])
                    elif tag in ("end", "stop"):
                        break
                    for t in sorted(self.ticks):
                        if not self._ready(self.ticks[t]):
                            break
                        self._run_phase(self.ticks.pop(t), pub_done, pubs, session)
                        for old in [x for x in self.positions if x < t]:
                            self.positions.pop(old)
            finally:
                token.undeclare()
                for s in subs:
                    s.undeclare()
        self.write_results()
        return 0

    def metrics(self) -> dict:
        sent = delivered = 0
        drops: dict[str, int] = {}
        lat: list[int] = []
        links = {}
        for (src, dst), c in sorted(self.model.counters.items()):
            sent += c.sent
            delivered += c.delivered
            for r, n in c.dropped.items():
                drops[DropReason(r).value] = drops.get(DropReason(r).value, 0) + n
            lat.extend(c.latency_ns)
            links[f"{src}->{dst}"] = {"sent": c.sent, "delivered": c.delivered,
                                      "dropped": {DropReason(r).value: n for r, n in c.dropped.items()}}
        lat_ms = np.array(lat) / 1e6 if lat else np.zeros(1)
        return {
            "backend": "netem",
            "pdr": delivered / sent if sent else None,
            "latency_ms_p50": float(np.percentile(lat_ms, 50)),
            "latency_ms_p95": float(np.percentile(lat_ms, 95)),
            "sent": sent,
            "delivered": delivered,
            "dropped": drops,
            "malformed": dict(self.bad),
            "links": links,
            "steps": self.steps,
        }

    def write_results(self) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "network.json").write_text(json.dumps(self.metrics(), indent=2))
        (self.out_dir / "network_events.json").write_text(json.dumps(self.log_events))


def serve(sc: Scenario, run_id: str, bus: BusSettings, out_dir: Path | None) -> int:
    svc = NetemService(sc, run_id, bus, out_dir)

    on_stop_signals(lambda _name: svc.events.put(("stop",)))
    return svc.run()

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

Observability: ``network.json`` (per link: sent, delivered, drops by reason;
latency percentiles; the wall-clock cost of each phase, ``phase_ms_p50/p99``,
and of the model step alone), ``network_events.json`` (every packet's fate),
and in Rerun (``network.rrd`` beside them, and the live viewer when given) the
links that carried traffic in each second of simulated time, drawn between
the nodes and coloured by their delivery ratio in that second (green 1 ...
red 0), with the per-second PDR as a scalar.
"""

from __future__ import annotations

import json
import logging
import queue
import time
from pathlib import Path

import numpy as np
import zenoh

from shared import codec, messages as m
from shared.bus import BusSettings, open_session
from shared.checkpoint import ChunkWriter
from shared.heartbeat import declare_heartbeat, publish_counts
from shared.keys import Keys, uav_node
from shared.lifecycle import on_stop_signals
from shared.scenario import MissionKind, NetworkBackend, Scenario
from shared.viz import Viz
from services.netem.link import DcfLinkModel, DropReason

log = logging.getLogger("mtst.netem.service")

PARTICIPANT = "netem"
# network.json so far goes to DIR/partial/ this often [s of wall time] (shared/checkpoint.py).
CHECKPOINT_S = 5.0
MAX_PAYLOAD_BYTES = 2304  # 802.11 MSDU limit
VIZ_WINDOW_NS = 1_000_000_000  # links are drawn per second of simulated time


def link_model(sc: Scenario) -> DcfLinkModel:
    """The DCF link model the scenario's ``network`` section describes."""
    from services.netem.phy import dsss, ht_mcs
    from services.netem.radio import NakagamiFading, NoFading, RayleighFading

    n = sc.network
    mode = dsss(float(n.phy[5:])) if n.phy.startswith("dsss_") else ht_mcs(int(n.phy[6:]))
    fading = {"none": NoFading(), "rayleigh": RayleighFading(), "nakagami": NakagamiFading(m=n.nakagami_m)}[n.fading]
    return DcfLinkModel(seed=sc.seed + n.seed_offset, mode=mode, fading=fading, max_retries=n.max_retries,
                        queue_limit=n.queue_limit, queue_age_ns=int(round(n.queue_age_ms * 1e6)))


def quality_color(pdr: float) -> tuple[int, int, int]:
    """Green (all delivered) through yellow to red (nothing delivered)."""
    p = min(1.0, max(0.0, pdr))
    return (int(round(255 * min(1.0, 2.0 * (1.0 - p)))), int(round(255 * min(1.0, 2.0 * p))), 40)


class NetemService:
    def __init__(self, sc: Scenario, run_id: str, bus: BusSettings, out_dir: Path | None,
                 rerun_mode: str = "none", rerun_url: str | None = None):
        self.sc = sc
        self.keys = Keys(run_id)
        self.bus = bus
        self.out_dir = out_dir
        seed = sc.seed + sc.network.seed_offset
        if sc.network.backend == NetworkBackend.NS3:
            from services.netem.ns3_backend import Ns3LinkModel

            self.model = Ns3LinkModel(seed=seed)
        else:
            self.model = link_model(sc)
        self.events: "queue.SimpleQueue[tuple]" = queue.SimpleQueue()
        self.tx: dict[int, list[m.NetPacket]] = {}
        self.positions: dict[int, dict[str, tuple[float, float, float]]] = {}
        self.ticks: dict[int, m.Tick] = {}
        self.bad: dict[str, int] = {}
        self.log_events: list[tuple[int, str, str, int, str, int]] = []  # (sent_ns, src, dst, seq, outcome, t_ns)
        self.steps = 0
        self.phase_s: list[float] = []  # wall time of each network phase (model step + publishing)
        self.model_s: list[float] = []  # of the model step alone
        self.viz = Viz(run_id, rerun_mode, rerun_url, (out_dir / "network.rrd") if out_dir else None,
                       process="netem")
        self._win: dict[tuple[str, str], list[int]] = {}  # (src, dst) -> [sent, delivered] this window
        self._win_end_ns = VIZ_WINDOW_NS
        self._last_pos: dict[str, tuple[float, float, float]] = {}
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
        w0 = time.perf_counter()
        res = self.model.step(t0, t1, positions, packets)
        w1 = time.perf_counter()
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
        self.model_s.append(w1 - w0)
        self.phase_s.append(time.perf_counter() - w0)
        if self.viz.enabled:
            self._viz_links(t1, positions, res)

    def _viz_links(self, t_end_ns: int, positions, res) -> None:
        """Count this step's outcomes per directed link; at each second's end draw the links."""
        self._last_pos = positions
        for d in res.deliveries:
            c = self._win.setdefault((d.src, d.dst), [0, 0])
            c[0] += 1
            c[1] += 1
        for dr in res.drops:
            if dr.dst is not None and dr.dst != "*":
                self._win.setdefault((dr.src, dr.dst), [0, 0])[0] += 1
        if t_end_ns < self._win_end_ns:
            return
        # Undirected segments: both directions' counts together.
        pairs: dict[tuple[str, str], list[int]] = {}
        for (a, b), (n_sent, n_ok) in self._win.items():
            c = pairs.setdefault(tuple(sorted((a, b))), [0, 0])
            c[0] += n_sent
            c[1] += n_ok
        strips, colors, total = [], [], [0, 0]
        for (a, b), (n_sent, n_ok) in sorted(pairs.items()):
            if a in positions and b in positions and n_sent:
                strips.append([positions[a], positions[b]])
                colors.append(quality_color(n_ok / n_sent))
                total[0] += n_sent
                total[1] += n_ok
        self.viz.at(self._win_end_ns)
        self.viz.links(strips, colors, total[1] / total[0] if total[0] else None)
        self._win = {}
        self._win_end_ns += VIZ_WINDOW_NS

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
            hb = declare_heartbeat(session, k, PARTICIPANT, [PARTICIPANT])
            token = session.liveliness().declare_token(k.participant_token(m.Phase.NETWORK, PARTICIPANT))
            try:
                while True:
                    ev = hb.get(self.events)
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
                        self._checkpoint()
                        for old in [x for x in self.positions if x < t]:
                            self.positions.pop(old)
            finally:
                publish_counts(session, k, PARTICIPANT, {f"malformed:{key}": n for key, n in self.bad.items()})
                hb.close()
                token.undeclare()
                for s in subs:
                    s.undeclare()
        self.write_results()
        self.viz.close()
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
        ph = np.array(self.phase_s) * 1e3 if self.phase_s else np.zeros(1)
        mo = np.array(self.model_s) * 1e3 if self.model_s else np.zeros(1)
        return {
            "backend": "netem",
            "link_model": "ns3" if self.sc.network.backend == NetworkBackend.NS3 else "dcf",
            "pdr": delivered / sent if sent else None,
            "latency_ms_p50": float(np.percentile(lat_ms, 50)),
            "latency_ms_p95": float(np.percentile(lat_ms, 95)),
            "sent": sent,
            "delivered": delivered,
            "dropped": drops,
            "malformed": dict(self.bad),
            "links": links,
            "steps": self.steps,
            "phase_ms_p50": float(np.percentile(ph, 50)),
            "phase_ms_p99": float(np.percentile(ph, 99)),
            "model_step_ms_p50": float(np.percentile(mo, 50)),
            "model_step_ms_p99": float(np.percentile(mo, 99)),
        }

    _ckpt: ChunkWriter | None = None
    _ckpt_at = 0.0

    def _checkpoint(self) -> None:
        """network.json so far into DIR/partial/, every CHECKPOINT_S of wall time (a killed netem keeps it)."""
        if self.out_dir is None or time.monotonic() - self._ckpt_at < CHECKPOINT_S:
            return
        if self._ckpt is None:
            self._ckpt = ChunkWriter(self.out_dir, "network")
        self._ckpt_at = time.monotonic()
        try:
            self._ckpt.json("network", self.metrics())
        except OSError as exc:
            log.error("network checkpoint failed: %s", exc)

    def write_results(self) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "network.json").write_text(json.dumps(self.metrics(), indent=2))
        (self.out_dir / "network_events.json").write_text(json.dumps(self.log_events))
        if self._ckpt is not None:
            self._ckpt.discard()


def serve(sc: Scenario, run_id: str, bus: BusSettings, out_dir: Path | None, rerun_mode: str = "none",
          rerun_url: str | None = None) -> int:
    svc = NetemService(sc, run_id, bus, out_dir, rerun_mode, rerun_url)

    on_stop_signals(lambda _name: svc.events.put(("stop",)))
    return svc.run()

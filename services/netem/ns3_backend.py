"""Optional ns-3 backend: the same :class:`LinkModel` interface, driven by real ns-3.

Needs the PyPI package ``ns3`` (official cppyy bindings; ``pip install
'cf-uavs-mtst[ns3]'``). The first import of ``ns`` takes 10-60 s (cling parses
the ns-3 headers); this module imports it only when a model is built.

The network is that of the ns-3 reference measured for this project (docs/network.md): ad hoc
802.11b, ``ConstantRateWifiManager`` at one DSSS rate (11 Mb/s by default) for
data, control and broadcast (``NonUnicastMode``; ns-3 would otherwise send
broadcasts at 1 Mb/s), YansWifiChannel with constant-speed propagation delay and
LogDistance loss (40.05 dB at 1 m, exponent 2.417: the 250 m ``cal250``
cliff), ns-3's default 16.0206 dBm transmit power and -82 dBm preamble
detection threshold, no fading, IPv4 only with static (permanent) ARP entries,
one UDP socket per node on port 9. Payloads are not copied into ns-3: each
packet is a zero-filled ns-3 packet of the payload's size whose uid maps back
to our packet (and its bytes) here.

Each ``step`` moves the nodes, schedules every packet's ``SendTo`` at its
``sim_time_ns`` and runs the simulator to ``t_end_ns`` (``Simulator::Stop`` +
``Run``); socket receptions become :class:`Delivery` objects with ns-3's
arrival time. Nodes are created as their names first appear (in positions, or
as a unicast destination); a node missing from a step's positions is parked
out of everyone's range (10^7 m away) for that step.

Drops and their reasons:

- ``queue_full`` / ``queue_age``: ns-3's ``WifiMac::DroppedMpdu`` with
  FAILED_ENQUEUE / EXPIRED_LIFETIME (WifiMacQueue: 500 packets, 500 ms);
  also ``queue_full`` if the UDP socket refuses a send.
- unicast at the retry limit: ``range`` if the destination's mean received
  power (same LogDistance, positions of the step the drop lands in) is below
  the threshold; else ``collision`` if the destination's PHY failed to receive
  an attempt of this frame (``PhyRxDrop`` or ``RxError`` addressed to it);
  else ``retries`` (e.g. only ACKs were lost).
- broadcast, per receiver (the nodes in positions, less the sender), decided
  100 us after the sender's ``PhyTxEnd`` (receptions are in by then): ``range``
  if out of range on mean power, else ``collision`` (ns-3 has no other way to
  lose an in-range frame without fading; a receiver that was itself
  transmitting counts as a collision, as in :class:`DcfLinkModel`).

Timing: ns-3 draws an initial backoff when a node is created, so a node's
first frame within its first ~1 ms may wait up to CWmin slots (a 0.9 ms
first latency instead of 0.661 ms); a process's first model build and step
also JIT-compile the glue below (about 10 s, on top of the ``ns`` import).

Not attributed: whether a collision was with a hidden terminal; drops inside
ns-3 outside these traces (none seen with this stack). Only one model can run
per process: ns-3's simulator is a process-wide singleton, so building a
model destroys the previous one's simulation (stepping the old one then
raises).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np

from .link import (
    BROADCAST,
    Delivery,
    Drop,
    DropReason,
    LinkCounters,
    LinkModel,
    PacketLike,
    StepResult,
    Vec3,
)
from .phy import PhyMode, dsss
from .radio import DEFAULT_SENSITIVITY_DBM, DEFAULT_TX_POWER_DBM, LogDistance

log = logging.getLogger("mtst.netem.ns3_backend")

PARK_SPACING_M = 1e7          # parked nodes sit this far from the scene and from each other
BROADCAST_SETTLE_NS = 100_000  # receptions of a broadcast end within this after its PhyTxEnd (30 km)
_DSSS_MODES = {1.0: "DsssRate1Mbps", 2.0: "DsssRate2Mbps", 5.5: "DsssRate5_5Mbps", 11.0: "DsssRate11Mbps"}
_MAC_DROP = {0: DropReason.QUEUE_FULL, 1: DropReason.QUEUE_AGE}  # WifiMacDropReason
_RETRY_LIMIT = 2

_CPP = r"""
#include <vector>
#include <unordered_map>
namespace mtst {
using namespace ns3;

class Net
{
  public:
    // Event logs, flattened; Python drains and clears them after each run.
    std::vector<int64_t> rx;        // (receiver index, uid, t_ns)
    std::vector<int64_t> macDrop;   // (uid, WifiMacDropReason, t_ns)
    std::vector<int64_t> txEnd;     // (uid, t_ns), data frames only
    std::vector<int64_t> phyFail;   // (receiver index, uid), data frames addressed to it
    std::vector<int64_t> sendFail;  // (uid, t_ns)

    Net(std::string dataMode, double refLossDb, double exponent, double txPowerDbm, double rxThresholdDbm,
        int64_t stream)
        : m_nextStream(stream)
    {
        YansWifiChannelHelper ch;
        ch.SetPropagationDelay("ns3::ConstantSpeedPropagationDelayModel");
        ch.AddPropagationLoss("ns3::LogDistancePropagationLossModel", "Exponent", DoubleValue(exponent),
                              "ReferenceDistance", DoubleValue(1.0), "ReferenceLoss", DoubleValue(refLossDb));
        m_phy.SetChannel(ch.Create());
        m_phy.Set("TxPowerStart", DoubleValue(txPowerDbm));
        m_phy.Set("TxPowerEnd", DoubleValue(txPowerDbm));
        m_phy.SetPreambleDetectionModel("ns3::ThresholdPreambleDetectionModel",
                                        "MinimumRssi", DoubleValue(rxThresholdDbm));
        m_wifi.SetStandard(WIFI_STANDARD_80211b);
        m_wifi.SetRemoteStationManager("ns3::ConstantRateWifiManager", "DataMode", StringValue(dataMode),
                                       "ControlMode", StringValue(dataMode), "NonUnicastMode",
                                       StringValue(dataMode));
        m_mac.SetType("ns3::AdhocWifiMac");
        m_internet.SetIpv6StackInstall(false);
        m_addr.SetBase("10.0.0.0", "255.0.0.0");
    }

    int AddNode(double x, double y, double z)
    {
        int idx = (int)m_nodes.size();
        Ptr<Node> n = CreateObject<Node>();
        Ptr<ConstantPositionMobilityModel> mob = CreateObject<ConstantPositionMobilityModel>();
        mob->SetPosition(Vector(x, y, z));
        n->AggregateObject(mob);
        NetDeviceContainer d = m_wifi.Install(m_phy, m_mac, n);
        m_nextStream += m_wifi.AssignStreams(d, m_nextStream);
        m_internet.Install(n);
        Ipv4InterfaceContainer ifc = m_addr.Assign(d);
        Ptr<WifiNetDevice> dev = DynamicCast<WifiNetDevice>(d.Get(0));
        Ptr<Ipv4L3Protocol> ip = n->GetObject<Ipv4L3Protocol>();
        Ptr<ArpCache> cache = ip->GetInterface(ip->GetInterfaceForDevice(dev))->GetArpCache();
        Ipv4Address addr = ifc.GetAddress(0);
        Mac48Address mac = Mac48Address::ConvertFrom(dev->GetAddress());
        for (size_t j = 0; j < m_nodes.size(); ++j)
        {
            Permanent(cache, m_ips[j], m_macs[j]);
            Permanent(m_caches[j], addr, mac);
        }
        Ptr<Socket> s = Socket::CreateSocket(n, UdpSocketFactory::GetTypeId());
        s->Bind(InetSocketAddress(Ipv4Address::GetAny(), PORT));
        s->SetAllowBroadcast(true);
        s->SetRecvCallback(MakeCallback(&Net::OnRecv, this).Bind(idx));
        bool ok = dev->GetMac()->TraceConnectWithoutContext("DroppedMpdu", MakeCallback(&Net::OnMacDrop, this));
        ok = ok && dev->GetPhy()->TraceConnectWithoutContext("PhyTxEnd", MakeCallback(&Net::OnTxEnd, this));
        ok = ok && dev->GetPhy()->TraceConnectWithoutContext("PhyRxDrop",
                                                             MakeCallback(&Net::OnPhyRxDrop, this).Bind(idx));
        ok = ok && dev->GetPhy()->GetState()->TraceConnectWithoutContext(
                       "RxError", MakeCallback(&Net::OnRxError, this).Bind(idx));
        NS_ABORT_MSG_UNLESS(ok, "mtst: could not connect an ns-3 trace source");
        m_nodes.push_back(n);
        m_mob.push_back(mob);
        m_sockets.push_back(s);
        m_ips.push_back(addr);
        m_macs.push_back(mac);
        m_caches.push_back(cache);
        return idx;
    }

    void SetPosition(int idx, double x, double y, double z)
    {
        m_mob[idx]->SetPosition(Vector(x, y, z));
    }

    // Schedule a send of `size` zero bytes at absolute time tNs; dst < 0 is broadcast. Returns the packet uid.
    uint64_t Send(int src, int dst, uint32_t size, int64_t tNs)
    {
        Ptr<Packet> p = Create<Packet>(size);
        Address to = InetSocketAddress(dst < 0 ? Ipv4Address::GetBroadcast() : m_ips[dst], PORT);
        Simulator::ScheduleWithContext(m_nodes[src]->GetId(), NanoSeconds(tNs) - Simulator::Now(),
                                       &Net::DoSend, this, src, p, to);
        return p->GetUid();
    }

    void RunUntil(int64_t tNs)
    {
        Simulator::Stop(NanoSeconds(tNs) - Simulator::Now());
        Simulator::Run();
    }

    int64_t NowNs() const
    {
        return Simulator::Now().GetNanoSeconds();
    }

  private:
    static const uint16_t PORT = 9;

    static void Permanent(Ptr<ArpCache> cache, Ipv4Address ip, Mac48Address mac)
    {
        ArpCache::Entry* e = cache->Add(ip);
        e->SetMacAddress(mac);
        e->MarkPermanent();
    }

    void DoSend(int src, Ptr<Packet> p, Address to)
    {
        if (m_sockets[src]->SendTo(p, 0, to) < 0)
        {
            sendFail.push_back((int64_t)p->GetUid());
            sendFail.push_back(Simulator::Now().GetNanoSeconds());
        }
    }

    void OnRecv(int idx, Ptr<Socket> s)
    {
        Address from;
        Ptr<Packet> p;
        while ((p = s->RecvFrom(from)))
        {
            rx.push_back(idx);
            rx.push_back((int64_t)p->GetUid());
            rx.push_back(Simulator::Now().GetNanoSeconds());
        }
    }

    void OnMacDrop(WifiMacDropReason reason, Ptr<const WifiMpdu> mpdu)
    {
        if (!mpdu->GetHeader().IsData())
            return;
        macDrop.push_back((int64_t)mpdu->GetPacket()->GetUid());
        macDrop.push_back((int64_t)reason);
        macDrop.push_back(Simulator::Now().GetNanoSeconds());
    }

    void OnTxEnd(Ptr<const Packet> p)
    {
        WifiMacHeader h;
        if (p->PeekHeader(h) && h.IsData())
        {
            txEnd.push_back((int64_t)p->GetUid());
            txEnd.push_back(Simulator::Now().GetNanoSeconds());
        }
    }

    void Failed(int idx, Ptr<const Packet> p)
    {
        WifiMacHeader h;
        if (p && p->GetSize() >= 10 && p->PeekHeader(h) && h.IsData() && h.GetAddr1() == m_macs[idx])
        {
            phyFail.push_back(idx);
            phyFail.push_back((int64_t)p->GetUid());
        }
    }

    void OnPhyRxDrop(int idx, Ptr<const Packet> p, WifiPhyRxfailureReason)
    {
        Failed(idx, p);
    }

    void OnRxError(int idx, Ptr<const Packet> p, double)
    {
        Failed(idx, p);
    }

    WifiHelper m_wifi;
    YansWifiPhyHelper m_phy;
    WifiMacHelper m_mac;
    InternetStackHelper m_internet;
    Ipv4AddressHelper m_addr;
    int64_t m_nextStream;
    std::vector<Ptr<Node>> m_nodes;
    std::vector<Ptr<ConstantPositionMobilityModel>> m_mob;
    std::vector<Ptr<Socket>> m_sockets;
    std::vector<Ipv4Address> m_ips;
    std::vector<Mac48Address> m_macs;
    std::vector<Ptr<ArpCache>> m_caches;
};

}  // namespace mtst
"""

_ns = None           # the ``ns`` namespace once loaded
_active: "Ns3LinkModel | None" = None


def _load():
    """Import ns-3 (slow, once per process) and compile the glue class."""
    global _ns
    if _ns is None:
        try:
            from ns import ns
        except ImportError as exc:
            raise ImportError("the ns-3 backend needs the 'ns3' package: pip install 'cf-uavs-mtst[ns3]'") from exc
        ns.cppyy.cppdef(_CPP)
        _ns = ns
    return _ns


def _drain(vec, width: int) -> list[tuple[int, ...]]:
    """Read a flattened std::vector<int64_t> as tuples of ``width`` and clear it."""
    n = vec.size()
    if n == 0:
        return []
    flat = list(vec)
    vec.clear()
    return [tuple(flat[i:i + width]) for i in range(0, n, width)]


@dataclass
class _InFlight:
    src: str
    dst: str
    seq: int
    channel: str
    sent_ns: int
    payload: bytes
    received: set[str] = field(default_factory=set)
    tx_end_ns: int | None = None

    @property
    def broadcast(self) -> bool:
        return self.dst == BROADCAST


class Ns3LinkModel(LinkModel):
    """ns-3.44 ad hoc 802.11b behind :class:`LinkModel` (see the module docstring).

    ``seed`` pins ns-3's random streams (RngSeedManager seed ``seed + 1``, run 1,
    streams assigned per device in creation order), so a seed and the order
    in which names first appear fix the result.
    """

    def __init__(
        self,
        seed: int = 0,
        mode: PhyMode | None = None,
        propagation: LogDistance | None = None,
        tx_power_dbm: float = DEFAULT_TX_POWER_DBM,
        rx_threshold_dbm: float = DEFAULT_SENSITIVITY_DBM,
    ) -> None:
        global _active
        self.mode = mode or dsss(11.0)
        if self.mode.kind != "dsss" or self.mode.rate_mbps not in _DSSS_MODES:
            raise ValueError(f"the ns-3 backend supports 802.11b DSSS modes only, got {self.mode.name}")
        self.propagation = propagation or LogDistance()
        if not isinstance(self.propagation, LogDistance):
            raise ValueError(f"the ns-3 backend supports LogDistance propagation only, got {self.propagation!r}")
        self.tx_power_dbm = tx_power_dbm
        self.rx_threshold_dbm = rx_threshold_dbm
        ns = _load()
        if _active is not None:
            _active._closed = True
        ns.Simulator.Destroy()  # fresh clock, event list and node list
        ns.RngSeedManager.SetSeed(seed + 1)
        ns.RngSeedManager.SetRun(1)
        p = self.propagation
        if p.reference_distance_m != 1.0:
            raise ValueError("the ns-3 backend uses a 1 m LogDistance reference distance")
        self._net = ns.cppyy.gbl.mtst.Net(_DSSS_MODES[self.mode.rate_mbps], p.reference_loss_db, p.exponent,
                                tx_power_dbm, rx_threshold_dbm, 0)
        _active = self
        self._closed = False
        self._index: dict[str, int] = {}
        self._names: list[str] = []
        self._counters: dict[tuple[str, str], LinkCounters] = {}
        self._inflight: dict[int, _InFlight] = {}
        self._phy_fail: dict[int, set[int]] = {}
        self._pending: list[Delivery] = []
        self._now_ns = 0
        self._present: list[str] = []
        self._xyz = np.zeros((0, 3))
        self._row: dict[str, int] = {}

    @property
    def counters(self) -> Mapping[tuple[str, str], LinkCounters]:
        return self._counters

    def close(self) -> None:
        """Destroy the ns-3 simulation (also done by building the next model)."""
        global _active
        if not self._closed:
            self._closed = True
            _ns.Simulator.Destroy()
            if _active is self:
                _active = None

    # -- step -------------------------------------------------------------

    def step(self, t_start_ns: int, t_end_ns: int, positions: Mapping[str, Vec3],
             packets: Iterable[PacketLike]) -> StepResult:
        if self._closed:
            raise RuntimeError("this Ns3LinkModel was closed (ns-3 runs one simulation per process)")
        if t_end_ns <= t_start_ns:
            raise ValueError(f"empty step [{t_start_ns}, {t_end_ns})")
        if t_start_ns < self._now_ns:
            raise ValueError(f"step starts at {t_start_ns} ns, before the previous end {self._now_ns} ns")
        arrivals = sorted(packets, key=lambda p: (p.sim_time_ns, p.src, p.seq))
        for p in arrivals:
            if not t_start_ns <= p.sim_time_ns < t_end_ns:
                raise ValueError(f"packet {p.src}#{p.seq} sent at {p.sim_time_ns} ns, outside "
                                 f"[{t_start_ns}, {t_end_ns})")
            if p.src not in positions:
                raise ValueError(f"packet from {p.src!r}, which has no position")
            if p.dst == p.src:
                raise ValueError(f"packet {p.src}#{p.seq} is addressed to its sender")
        self._place(positions, [p.dst for p in arrivals if p.dst != BROADCAST])
        net = self._net
        for p in arrivals:
            payload = bytes(p.payload)
            dst_idx = -1 if p.dst == BROADCAST else self._index[p.dst]
            uid = int(net.Send(self._index[p.src], dst_idx, len(payload), p.sim_time_ns))
            self._inflight[uid] = _InFlight(p.src, p.dst, p.seq, p.channel, p.sim_time_ns, payload)
            if p.dst != BROADCAST:
                self._counter(p.src, p.dst).sent += 1
        net.RunUntil(t_end_ns)
        self._now_ns = t_end_ns
        drops: list[Drop] = []
        self._collect(drops, t_end_ns)
        ready = [d for d in self._pending if d.delivered_ns < t_end_ns]
        self._pending = [d for d in self._pending if d.delivered_ns >= t_end_ns]
        ready.sort(key=lambda d: (d.delivered_ns, d.dst, d.src, d.seq))
        drops.sort(key=lambda d: d.drop_ns)
        return StepResult(tuple(ready), tuple(drops))

    # -- internals --------------------------------------------------------

    def _counter(self, src: str, dst: str) -> LinkCounters:
        c = self._counters.get((src, dst))
        if c is None:
            c = self._counters[(src, dst)] = LinkCounters()
        return c

    def _park(self, idx: int) -> Vec3:
        return (PARK_SPACING_M * (idx + 1), 0.0, 0.0)

    def _place(self, positions: Mapping[str, Vec3], destinations: list[str]) -> None:
        """Create unseen nodes (positions first, sorted; then unknown destinations, parked) and move all."""
        net = self._net
        for name in sorted(positions):
            if name not in self._index:
                x, y, z = (float(v) for v in positions[name])
                self._index[name] = int(net.AddNode(x, y, z))
                self._names.append(name)
        for name in sorted(set(destinations) - set(self._index)):
            idx = len(self._names)
            self._index[name] = int(net.AddNode(*self._park(idx)))
            self._names.append(name)
        for name, idx in self._index.items():
            x, y, z = (float(v) for v in positions[name]) if name in positions else self._park(idx)
            net.SetPosition(idx, x, y, z)
        self._present = sorted(positions)
        self._xyz = np.array([positions[n] for n in self._present], dtype=float).reshape(-1, 3)
        self._row = {n: k for k, n in enumerate(self._present)}

    def _in_range(self, src: str, dst: str) -> bool:
        """Mean received power at ``dst`` from ``src`` reaches the threshold (positions of this step)."""
        a, b = self._row.get(src), self._row.get(dst)
        if a is None or b is None:
            return False
        d = float(np.linalg.norm(self._xyz[a] - self._xyz[b]))
        loss = float(self.propagation.path_loss_db(np.array([d]))[0])
        return self.tx_power_dbm - loss >= self.rx_threshold_dbm

    def _finish(self, uid: int) -> None:
        self._inflight.pop(uid, None)
        self._phy_fail.pop(uid, None)

    def _collect(self, drops: list[Drop], t_end_ns: int) -> None:
        net = self._net
        for ridx, uid in _drain(net.phyFail, 2):
            if uid in self._inflight:
                self._phy_fail.setdefault(uid, set()).add(ridx)
        for ridx, uid, t in _drain(net.rx, 3):
            f = self._inflight.get(uid)
            dst = self._names[ridx]
            if f is None or dst == f.src or dst in f.received:
                continue  # duplicate, or a frame already settled
            f.received.add(dst)
            c = self._counter(f.src, dst)
            c.delivered += 1
            c.latency_ns.append(t - f.sent_ns)
            self._pending.append(Delivery(f.src, dst, f.seq, f.channel, f.sent_ns, t, f.payload, f.broadcast))
            if not f.broadcast:
                self._finish(uid)
        for uid, reason, t in _drain(net.macDrop, 3):
            f = self._inflight.get(uid)
            if f is None:
                continue  # delivered already (its ACK was lost), or not ours
            if reason == _RETRY_LIMIT and not f.broadcast:
                if not self._in_range(f.src, f.dst):
                    why = DropReason.RANGE
                elif self._index[f.dst] in self._phy_fail.get(uid, ()):
                    why = DropReason.COLLISION
                else:
                    why = DropReason.RETRIES
            else:
                why = _MAC_DROP.get(reason, DropReason.RETRIES)
            if f.broadcast:
                self._counter(f.src, BROADCAST).sent += 1
            self._counter(f.src, f.dst).drop(why)
            drops.append(Drop(f.src, f.dst, f.seq, f.channel, f.sent_ns, t, why))
            self._finish(uid)
        for uid, t in _drain(net.sendFail, 2):
            f = self._inflight.get(uid)
            if f is not None:
                log.warning("ns-3 UDP socket refused packet %s#%d", f.src, f.seq)
                if f.broadcast:
                    self._counter(f.src, BROADCAST).sent += 1
                self._counter(f.src, f.dst).drop(DropReason.QUEUE_FULL)
                drops.append(Drop(f.src, f.dst, f.seq, f.channel, f.sent_ns, t, DropReason.QUEUE_FULL))
                self._finish(uid)
        for uid, t in _drain(net.txEnd, 2):
            f = self._inflight.get(uid)
            if f is not None and f.broadcast and f.tx_end_ns is None:
                f.tx_end_ns = t
        settled = [uid for uid, f in self._inflight.items()
                   if f.broadcast and f.tx_end_ns is not None and f.tx_end_ns + BROADCAST_SETTLE_NS < t_end_ns]
        for uid in settled:
            f = self._inflight[uid]
            for r in sorted((set(self._present) | f.received) - {f.src}):
                c = self._counter(f.src, r)
                c.sent += 1
                if r not in f.received:
                    why = DropReason.COLLISION if self._in_range(f.src, r) else DropReason.RANGE
                    c.drop(why)
                    drops.append(Drop(f.src, r, f.seq, f.channel, f.sent_ns, f.tx_end_ns, why))
            self._finish(uid)

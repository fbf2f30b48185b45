"""Link model: CSMA/CA medium access on shared channels, event-driven, deterministic.

``LinkModel.step(t_start_ns, t_end_ns, positions, packets)`` takes the packets
sent during one network phase and returns what arrives before ``t_end_ns``
(with its simulated arrival time) and what was dropped and why. Traffic that
is still queued, or on the air, at ``t_end_ns`` carries over to the next step;
nothing is delivered before its computed arrival time
(queueing + channel access + airtime + propagation).

:class:`DcfLinkModel` is 802.11 DCF as ns-3 runs it for ad hoc Wi-Fi:

- channel: nodes share a channel when a carrier-sense graph connects them
  (mean received power >= ``cs_threshold_dbm``, by default the reception
  threshold, i.e. 250 m); each connected group is one collision domain.
  Hidden terminals inside a group are not modelled: everyone in a group hears
  everyone (exact for the reference's 10 nodes within 1 m).
- access: a frame arriving at an idle node whose medium has been idle for
  DIFS goes out at once; otherwise random backoff in slots, counters frozen
  while the medium is busy, post-backoff after every transmission.
  Transmissions starting within ``vulnerable_ns`` of each other collide
  (no capture); after a collision the others defer EIFS.
- unicast: ACK after SIFS; up to ``max_retries`` retransmissions with binary
  exponential backoff, then a drop ('range' when the receiver is out of
  range on mean power, 'collision' when the last attempt collided, else
  'retries'). Broadcast: one transmission, no ACK, no retries; each receiver
  gets it or not ('range' / 'collision').
- queue: per-node FIFO with a length limit ('queue_full') and an age limit
  ('queue_age', ns-3's 500 ms WifiMacQueue MaxDelay), checked before every
  transmission attempt (retries included) and on enqueue.

Simplifications: a transmission's outcome is decided when it starts, with
the positions of the step it starts in (it may be delivered in the next
step); nodes joining a collision in the last ``vulnerable_ns`` of a step with
a packet of the next step are not seen; no capture, no hidden terminals, no
rate adaptation, no RTS/CTS, no A-MPDU.

Randomness (backoff, fading) comes from one ``numpy.random.Generator(PCG64(seed))``;
events are processed in a fixed order, so a seed fixes the result.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Iterable, Mapping, Protocol

import numpy as np

from .phy import PhyMode, dsss
from .radio import (
    DEFAULT_SENSITIVITY_DBM,
    DEFAULT_TX_POWER_DBM,
    Fading,
    LogDistance,
    NoFading,
    Propagation,
    Reception,
    ThresholdReception,
)

BROADCAST = "*"
SPEED_OF_LIGHT_M_S = 299_792_458.0
Vec3 = tuple[float, float, float]


class DropReason(str, Enum):
    RANGE = "range"
    COLLISION = "collision"
    RETRIES = "retries"
    QUEUE_FULL = "queue_full"
    QUEUE_AGE = "queue_age"


class PacketLike(Protocol):
    """What the model reads from a packet (``shared.messages.NetPacket`` fits)."""

    src: str
    dst: str
    seq: int
    channel: str
    sim_time_ns: int
    payload: bytes


@dataclass(frozen=True)
class Delivery:
    src: str
    dst: str          # the receiving node (for a broadcast: each receiver)
    seq: int
    channel: str
    sent_ns: int
    delivered_ns: int
    payload: bytes
    broadcast: bool = False


@dataclass(frozen=True)
class Drop:
    src: str
    dst: str          # the packet's destination ('*' for a broadcast dropped from the queue)
    seq: int
    channel: str
    sent_ns: int
    drop_ns: int
    reason: DropReason


@dataclass(frozen=True)
class StepResult:
    deliveries: tuple[Delivery, ...]  # in arrival order
    drops: tuple[Drop, ...]           # in drop-time order


@dataclass
class LinkCounters:
    """Per (src, dst) link. A broadcast counts on (src, receiver) for each receiver
    it was transmitted to, and on (src, '*') when it was dropped before transmission."""

    sent: int = 0
    delivered: int = 0
    dropped: dict[DropReason, int] = field(default_factory=dict)
    latency_ns: list[int] = field(default_factory=list)

    def drop(self, reason: DropReason) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1


class LinkModel(ABC):
    """The network emulator's core: one call per network phase."""

    @abstractmethod
    def step(self, t_start_ns: int, t_end_ns: int, positions: Mapping[str, Vec3],
             packets: Iterable[PacketLike]) -> StepResult:
        """Accept packets sent in [t_start_ns, t_end_ns) at ``positions`` (world ENU [m]);
        return deliveries arriving before ``t_end_ns`` and drops decided by then."""

    @property
    @abstractmethod
    def counters(self) -> Mapping[tuple[str, str], LinkCounters]:
        """Counters per (src, dst) link since construction."""


@dataclass
class _Frame:
    src: str
    dst: str
    seq: int
    channel: str
    sent_ns: int
    payload: bytes
    airtime_ns: int


@dataclass
class _Node:
    queue: deque = field(default_factory=deque)
    backoff: int = 0          # remaining slots, as of max(idle_from, count_from)
    count_from: int = 0       # earliest time the countdown runs from [ns]
    idle_from: int = 0        # medium idle (after DIFS/EIFS) from here, as this node senses it [ns]
    cw: int = 31
    retries: int = 0
    tx_at: int | None = None  # when the head frame goes on the air [ns]


class DcfLinkModel(LinkModel):
    def __init__(
        self,
        seed: int = 0,
        mode: PhyMode | None = None,
        propagation: Propagation | None = None,
        fading: Fading | None = None,
        reception: Reception | None = None,
        tx_power_dbm: float = DEFAULT_TX_POWER_DBM,
        cs_threshold_dbm: float = DEFAULT_SENSITIVITY_DBM,
        max_retries: int = 7,
        queue_limit: int = 500,
        queue_age_ns: int = 500_000_000,
        vulnerable_ns: int = 5_000,
    ) -> None:
        self.mode = mode or dsss(11.0)
        self.propagation = propagation or LogDistance()
        self.fading = fading or NoFading()
        self.reception = reception or ThresholdReception()
        self.tx_power_dbm = tx_power_dbm
        self.cs_threshold_dbm = cs_threshold_dbm
        self.max_retries = max_retries
        self.queue_limit = queue_limit
        self.queue_age_ns = queue_age_ns
        self.vulnerable_ns = vulnerable_ns
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self._nodes: dict[str, _Node] = {}
        self._counters: dict[tuple[str, str], LinkCounters] = {}
        self._pending: list[Delivery] = []
        self._now_ns = 0
        # per-step geometry
        self._names: list[str] = []
        self._index: dict[str, int] = {}
        self._power_dbm = np.zeros((0, 0))
        self._dist_m = np.zeros((0, 0))
        self._component: dict[str, int] = {}
        self._members: dict[int, list[str]] = {}

    # -- public -----------------------------------------------------------

    @property
    def counters(self) -> Mapping[tuple[str, str], LinkCounters]:
        return self._counters

    def queued(self, node: str) -> int:
        n = self._nodes.get(node)
        return len(n.queue) if n else 0

    def step(self, t_start_ns: int, t_end_ns: int, positions: Mapping[str, Vec3],
             packets: Iterable[PacketLike]) -> StepResult:
        if t_end_ns <= t_start_ns:
            raise ValueError(f"empty step [{t_start_ns}, {t_end_ns})")
        if t_start_ns < self._now_ns:
            raise ValueError(f"step starts at {t_start_ns} ns, before the previous end {self._now_ns} ns")
        self._set_geometry(positions)
        arrivals = sorted(packets, key=lambda p: (p.sim_time_ns, p.src, p.seq))
        for p in arrivals:
            if not t_start_ns <= p.sim_time_ns < t_end_ns:
                raise ValueError(f"packet {p.src}#{p.seq} sent at {p.sim_time_ns} ns, outside "
                                 f"[{t_start_ns}, {t_end_ns})")
            if p.src not in self._index:
                raise ValueError(f"packet from {p.src!r}, which has no position")
        drops: list[Drop] = []
        i = 0
        while True:
            t_tx, who = self._next_tx()
            t_arr = arrivals[i].sim_time_ns if i < len(arrivals) else math.inf
            if t_arr <= t_tx and t_arr < t_end_ns:
                self._arrive(arrivals[i], drops)
                i += 1
            elif t_tx < t_end_ns:
                self._transmit(t_tx, who, drops)
            else:
                break
        self._now_ns = t_end_ns
        ready = [d for d in self._pending if d.delivered_ns < t_end_ns]
        self._pending = [d for d in self._pending if d.delivered_ns >= t_end_ns]
        ready.sort(key=lambda d: (d.delivered_ns, d.dst, d.src, d.seq))
        drops.sort(key=lambda d: d.drop_ns)
        return StepResult(tuple(ready), tuple(drops))

    # -- geometry ---------------------------------------------------------

    def _set_geometry(self, positions: Mapping[str, Vec3]) -> None:
        names = sorted(positions)
        self._names = names
        self._index = {n: k for k, n in enumerate(names)}
        for n in names:
            if n not in self._nodes:
                self._nodes[n] = _Node(cw=self.mode.cw_min)
        xyz = np.array([positions[n] for n in names], dtype=float).reshape(len(names), 3)
        diff = xyz[:, None, :] - xyz[None, :, :]
        self._dist_m = np.sqrt((diff ** 2).sum(axis=2))
        self._power_dbm = self.tx_power_dbm - self.propagation.path_loss_db(self._dist_m)
        hears = self._power_dbm >= self.cs_threshold_dbm
        comp = [-1] * len(names)
        members: dict[int, list[str]] = {}
        for k in range(len(names)):
            if comp[k] >= 0:
                continue
            comp[k] = k
            stack, group = [k], []
            while stack:
                a = stack.pop()
                group.append(a)
                for b in np.flatnonzero(hears[a]):
                    if comp[b] < 0:
                        comp[b] = k
                        stack.append(int(b))
            members[k] = [names[a] for a in sorted(group)]
        self._component = {names[k]: comp[k] for k in range(len(names))}
        self._members = members

    # -- events -----------------------------------------------------------

    def _next_tx(self) -> tuple[float, str | None]:
        best: float = math.inf
        who = None
        for name in self._names:
            t = self._nodes[name].tx_at
            if t is not None and t < best:
                best, who = t, name
        return best, who

    def _counter(self, src: str, dst: str) -> LinkCounters:
        c = self._counters.get((src, dst))
        if c is None:
            c = self._counters[(src, dst)] = LinkCounters()
        return c

    def _drop(self, f: _Frame, t_ns: int, reason: DropReason, drops: list[Drop], dst: str | None = None) -> None:
        d = dst if dst is not None else f.dst
        self._counter(f.src, d).drop(reason)
        drops.append(Drop(f.src, d, f.seq, f.channel, f.sent_ns, t_ns, reason))

    def _purge_expired(self, node: _Node, t_ns: int, drops: list[Drop]) -> None:
        q = node.queue
        while q and t_ns - q[0].sent_ns > self.queue_age_ns:
            self._drop(q.popleft(), t_ns, DropReason.QUEUE_AGE, drops)
            node.retries = 0  # the contention window stays as it is (ns-3 resets it only on success or retry limit)

    def _draw_backoff(self, cw: int) -> int:
        return int(self._rng.integers(0, cw + 1))

    def _arrive(self, p: PacketLike, drops: list[Drop]) -> None:
        t = p.sim_time_ns
        node = self._nodes[p.src]
        f = _Frame(p.src, p.dst, p.seq, p.channel, t, bytes(p.payload), self.mode.data_ns(len(p.payload)))
        if f.dst != BROADCAST:
            self._counter(f.src, f.dst).sent += 1
        if node.tx_at is None or node.tx_at > t:
            self._purge_expired(node, t, drops)
        if len(node.queue) >= self.queue_limit:
            if f.dst == BROADCAST:
                self._counter(f.src, BROADCAST).sent += 1
            self._drop(f, t, DropReason.QUEUE_FULL, drops)
            return
        was_empty = not node.queue
        node.queue.append(f)
        if not was_empty:
            return
        self._bring_counter_to(node, t)
        if node.backoff == 0:
            if t >= node.idle_from - self.mode.difs_ns:
                # medium idle and no backoff pending: access after DIFS (ns-3: 661 us = DIFS + airtime)
                node.tx_at = max(t + self.mode.difs_ns, node.idle_from)
                return
            node.backoff = self._draw_backoff(node.cw)
        node.count_from = t
        node.tx_at = max(node.idle_from, t) + node.backoff * self.mode.slot_ns

    def _bring_counter_to(self, node: _Node, t_ns: int) -> None:
        """Count the idle slots elapsed before ``t_ns`` off the backoff counter."""
        start = max(node.idle_from, node.count_from)
        if node.backoff > 0 and t_ns > start:
            node.backoff = max(0, node.backoff - (t_ns - start) // self.mode.slot_ns)
            node.count_from = t_ns

    def _transmit(self, t: int, first: str, drops: list[Drop]) -> None:
        mode = self.mode
        comp = self._members[self._component[first]]
        group = []
        for name in comp:
            n = self._nodes[name]
            if n.tx_at is not None and n.tx_at < t + self.vulnerable_ns:
                self._purge_expired(n, n.tx_at, drops)
                if n.queue:
                    group.append(name)
                else:
                    n.tx_at = None
        if not group:
            return
        tx_idx = [self._index[g] for g in group]
        collided = len(group) > 1
        outcomes = []  # (name, frame, start, data_end, busy_end, per-receiver results)
        for name in group:
            n = self._nodes[name]
            f = n.queue[0]
            start = n.tx_at
            s = self._index[name]
            receivers = ([r for r in self._names if r != name] if f.dst == BROADCAST
                         else [f.dst])
            results = []
            if receivers:
                known = [r for r in receivers if r in self._index]
                ridx = np.array([self._index[r] for r in known], dtype=int)
                mean = self._power_dbm[s, ridx] if len(known) else np.zeros(0)
                power = mean + self.fading.gain_db(self._rng, len(known))
                ok = self.reception.received(power, mode.min_rx_dbm)
                in_range = mean >= mode.min_rx_dbm
                k = 0
                for r in receivers:
                    if r not in self._index:
                        results.append((r, False, DropReason.RANGE, 0))
                        continue
                    ri = self._index[r]
                    interfered = any(j != s and (j == ri or self._power_dbm[j, ri] >= self.cs_threshold_dbm)
                                     for j in tx_idx)
                    if interfered:
                        reason = DropReason.COLLISION
                    elif not ok[k]:
                        # a fade on an in-range unicast link ends, after the retries, as 'retries';
                        # a broadcast gets one try, so a fade is a plain 'range' loss
                        reason = (DropReason.RETRIES if in_range[k] and f.dst != BROADCAST
                                  else DropReason.RANGE)
                    else:
                        reason = None
                    prop_ns = int(round(self._dist_m[s, ri] / SPEED_OF_LIGHT_M_S * 1e9))
                    results.append((r, reason is None, reason, prop_ns))
                    k += 1
            data_end = start + f.airtime_ns
            if f.dst == BROADCAST:
                busy_end = data_end
            elif results and results[0][1]:
                busy_end = data_end + mode.sifs_ns + mode.ack_ns + 2 * results[0][3]
            else:
                busy_end = data_end + mode.ack_timeout_ns
            outcomes.append((name, f, start, data_end, busy_end, results))
        busy_end_all = max(o[4] for o in outcomes)
        idle_from = busy_end_all + mode.difs_ns
        if collided:
            idle_from = max(idle_from, max(o[3] for o in outcomes) + mode.eifs_ns)
        t0 = min(o[2] for o in outcomes)
        for name in comp:
            n = self._nodes[name]
            if name not in group:
                self._bring_counter_to(n, t0)
            n.idle_from = idle_from
        for name, f, start, data_end, busy_end, results in outcomes:
            n = self._nodes[name]
            done = True
            if f.dst == BROADCAST:
                for r, ok, reason, prop_ns in results:
                    c = self._counter(f.src, r)
                    c.sent += 1
                    if ok:
                        self._deliver(f, r, data_end + prop_ns, c, broadcast=True)
                    else:
                        self._drop(f, data_end, reason, drops, dst=r)
            else:
                r, ok, reason, prop_ns = results[0]
                if ok:
                    self._deliver(f, r, data_end + prop_ns, self._counter(f.src, r))
                elif reason is DropReason.RANGE and r not in self._index:
                    self._drop(f, data_end, reason, drops)
                elif n.retries < self.max_retries:
                    n.retries += 1
                    n.cw = min(2 * n.cw + 1, mode.cw_max)
                    done = False
                else:
                    self._drop(f, busy_end, reason, drops)
            if done:
                n.queue.popleft()
                n.retries = 0
                n.cw = mode.cw_min
            n.backoff = self._draw_backoff(n.cw)
            n.count_from = idle_from
        for name in comp:
            n = self._nodes[name]
            n.tx_at = (max(n.idle_from, n.count_from) + n.backoff * mode.slot_ns) if n.queue else None

    def _deliver(self, f: _Frame, dst: str, t_ns: int, c: LinkCounters, broadcast: bool = False) -> None:
        c.delivered += 1
        c.latency_ns.append(t_ns - f.sent_ns)
        self._pending.append(Delivery(f.src, dst, f.seq, f.channel, f.sent_ns, t_ns, f.payload, broadcast))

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
from itertools import chain
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field
from enum import Enum
from typing import Iterable, Mapping, NamedTuple, Protocol

import numpy as np
from scipy.spatial import cKDTree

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


class Delivery(NamedTuple):
    """One packet arriving at one node (a named tuple: a swarm's step makes many)."""

    src: str
    dst: str          # the receiving node (for a broadcast: each receiver)
    seq: int
    channel: str
    sent_ns: int
    delivered_ns: int
    payload: bytes
    broadcast: bool = False


class Drop(NamedTuple):
    """One packet lost, for one destination (a named tuple: a swarm's step makes many)."""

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


class _Frame:
    __slots__ = ("src", "dst", "seq", "channel", "sent_ns", "payload", "airtime_ns")

    def __init__(self, src: str, dst: str, seq: int, channel: str, sent_ns: int, payload: bytes,
                 airtime_ns: int) -> None:
        self.src, self.dst, self.seq, self.channel = src, dst, seq, channel
        self.sent_ns, self.payload, self.airtime_ns = sent_ns, payload, airtime_ns


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of the undirected graph on ``n`` nodes with edges ``a[i]-b[i]``:
    each node's label is the smallest node of its component (hooking and pointer jumping)."""
    lab = np.arange(n)
    while len(a):
        la, lb = lab[a], lab[b]
        differ = la != lb
        if not differ.any():
            break
        la, lb = la[differ], lb[differ]
        low = np.minimum(la, lb)
        lab[np.maximum(la, lb)] = low  # hook the higher root under a lower one (any will do)
        while True:
            up = lab[lab]
            if np.array_equal(up, lab):
                break
            lab = up
    return lab


# Up to this many nodes the geometry is computed for every pair; above, from a k-d tree.
DENSE_MAX_NODES = 24
# A collision domain of up to this many nodes is updated in plain Python, a larger one with numpy.
SMALL_GROUP = 8
_NEVER = np.iinfo(np.int64).max  # tx_at of a node with nothing to send


class DcfLinkModel(LinkModel):
    """802.11 DCF (see the module's docstring).

    Node state (backoff, windows, next transmission time) lives in arrays, so a
    transmission updates its collision domain with a few vectorised operations;
    the carrier-sense graph is built each step from a k-d tree over the positions
    (pairs within the carrier-sense range only), and received power is computed
    per transmitter for the nodes it is sent to. ``propagation.path_loss_db``
    must be non-decreasing in distance (the k-d tree's radius comes from
    ``propagation.range_m``).
    """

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
        # pairs farther apart than this neither hear nor receive each other on mean power (a margin over
        # the bisection's answer)
        budget_db = tx_power_dbm - min(cs_threshold_dbm, self.mode.min_rx_dbm)
        self._reach_m = self.propagation.range_m(budget_db) * (1 + 1e-6) + 1e-3
        self._ack_timeout_ns = self.mode.ack_timeout_ns
        self._airtime: dict[int, int] = {}  # payload bytes -> data frame airtime [ns]
        self._power_at_0 = float(tx_power_dbm - self.propagation.path_loss_db(np.zeros(1))[0])
        self._rng = np.random.Generator(np.random.PCG64(seed))
        # no fading, threshold reception: a unicast's outcome is one comparison (no draws either way)
        self._plain = type(self.fading) is NoFading and type(self.reception) is ThresholdReception
        self._counters: dict[tuple[str, str], LinkCounters] = {}
        self._pending: list[Delivery] = []
        self._now_ns = 0
        # per node, by the id it got when first seen
        self._gid: dict[str, int] = {}
        self._queues: list[deque] = []
        self._backoff = np.zeros(0, dtype=np.int64)     # remaining slots, as of max(idle_from, count_from)
        self._count_from = np.zeros(0, dtype=np.int64)  # earliest time the countdown runs from [ns]
        self._idle_from = np.zeros(0, dtype=np.int64)   # medium idle (after DIFS/EIFS) from here, as this node senses it [ns]
        self._cw = np.zeros(0, dtype=np.int64)
        self._retries = np.zeros(0, dtype=np.int64)
        self._tx_at = np.zeros(0, dtype=np.int64)       # when the head frame goes on the air [ns]; _NEVER: idle
        self._qlen = np.zeros(0, dtype=np.int64)        # len(self._queues[g])
        # per-step geometry (positions are the step's, in name order)
        self._names: list[str] = []
        self._index: dict[str, int] = {}
        self._cur = np.zeros(0, dtype=np.int64)         # gid of each position
        self._identity = True                           # self._cur == arange(len(self._names))
        self._arange = np.zeros(0, dtype=np.int64)
        self._xyz = np.zeros((0, 3))
        self._label = np.zeros(0, dtype=np.int64)       # component of each position
        self._members: dict[int, np.ndarray] = {}       # component -> its positions, in name order
        self._edges: np.ndarray | None = None           # carrier-sense pairs (a * n + b, a < b), sorted
        self._rows: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # position -> (distance [m], power [dBm]) to all
        self._dist = np.zeros((0, 0))                   # [m] between positions within reach, else inf
        self._power = np.zeros((0, 0))                  # mean received power [dBm] within reach, else -inf
        self._hears = np.zeros((0, 0), dtype=bool)      # mean power >= the carrier-sense threshold

    # -- public -----------------------------------------------------------

    @property
    def counters(self) -> Mapping[tuple[str, str], LinkCounters]:
        return self._counters

    def queued(self, node: str) -> int:
        g = self._gid.get(node)
        return len(self._queues[g]) if g is not None else 0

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

    def _add_node(self, name: str) -> None:
        g = len(self._queues)
        self._gid[name] = g
        self._queues.append(deque())
        if g == len(self._tx_at):
            grow = max(8, g)
            for attr, fill in (("_backoff", 0), ("_count_from", 0), ("_idle_from", 0), ("_cw", self.mode.cw_min),
                               ("_retries", 0), ("_tx_at", _NEVER), ("_qlen", 0)):
                setattr(self, attr, np.concatenate([getattr(self, attr), np.full(grow, fill, dtype=np.int64)]))

    def _set_geometry(self, positions: Mapping[str, Vec3]) -> None:
        names = sorted(positions)
        n = len(names)
        if names != self._names:
            self._names = names
            self._index = {nm: k for k, nm in enumerate(names)}
            for nm in names:
                if nm not in self._gid:
                    self._add_node(nm)
            self._cur = np.array([self._gid[nm] for nm in names], dtype=np.int64)
            self._arange = np.arange(n)
            self._identity = bool((self._cur == self._arange).all())  # gid == position: skip the mapping
            self._edges = None
        xyz = np.fromiter(chain.from_iterable(positions[nm] for nm in names), dtype=float, count=3 * n).reshape(n, 3)
        self._xyz = xyz
        self._rows = {}
        if n <= DENSE_MAX_NODES or not math.isfinite(self._reach_m):
            # few nodes: every pair (a k-d tree costs more than it saves)
            self._dist = np.sqrt(((xyz[:, None, :] - xyz[None, :, :]) ** 2).sum(axis=2))
            self._power = self.tx_power_dbm - self.propagation.path_loss_db(self._dist)
            self._hears = self._power >= self.cs_threshold_dbm
            a, b = np.triu(self._hears, 1).nonzero()
        else:
            # pairs within reach (heard or received on mean power) from the k-d tree; the rest are
            # inf m and -inf dBm apart
            pairs = cKDTree(xyz).query_pairs(self._reach_m, output_type="ndarray")
            a, b = pairs[:, 0], pairs[:, 1]
            dist = np.sqrt(((xyz[a] - xyz[b]) ** 2).sum(axis=1))
            power = self.tx_power_dbm - self.propagation.path_loss_db(dist)
            self._dist = np.full((n, n), np.inf)
            self._dist[a, b] = self._dist[b, a] = dist
            np.fill_diagonal(self._dist, 0.0)
            self._power = np.full((n, n), -np.inf)
            self._power[a, b] = self._power[b, a] = power
            np.fill_diagonal(self._power, self._power_at_0)
            self._hears = self._power >= self.cs_threshold_dbm
            hears = power >= self.cs_threshold_dbm
            a, b = a[hears], b[hears]
        # carrier-sense graph (edges a < b): its components are the collision domains
        edges = np.sort(a * n + b)
        if self._edges is None or not np.array_equal(edges, self._edges):  # the graph changed
            self._edges = edges
            self._label = _components(n, a, b)
            self._members = {}

    def _component(self, s: int) -> np.ndarray:
        """Positions sharing the channel with position ``s`` (``s`` included), in name order."""
        lab = int(self._label[s])
        m = self._members.get(lab)
        if m is None:
            m = self._members[lab] = (self._label == lab).nonzero()[0]
        return m

    def _row(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Distance [m] and mean received power [dBm] from position ``s`` to every position, beyond reach too."""
        r = self._rows.get(s)
        if r is None:
            dist = np.sqrt(((self._xyz - self._xyz[s]) ** 2).sum(axis=1))
            r = self._rows[s] = (dist, self.tx_power_dbm - self.propagation.path_loss_db(dist))
        return r

    # -- events -----------------------------------------------------------

    def _next_tx(self) -> tuple[float, int]:
        """(time, position) of the earliest pending transmission; the first name wins a tie."""
        if not self._names:
            return math.inf, -1
        tx = self._tx_at[:len(self._names)] if self._identity else self._tx_at[self._cur]
        k = int(tx.argmin())
        t = int(tx[k])
        return (math.inf, -1) if t == _NEVER else (t, k)

    def _counter(self, src: str, dst: str) -> LinkCounters:
        c = self._counters.get((src, dst))  # (inlined in the broadcast loop of _transmit)
        if c is None:
            c = self._counters[(src, dst)] = LinkCounters()
        return c

    def _drop(self, f: _Frame, t_ns: int, reason: DropReason, drops: list[Drop], dst: str | None = None) -> None:
        d = dst if dst is not None else f.dst
        self._counter(f.src, d).drop(reason)
        drops.append(Drop(f.src, d, f.seq, f.channel, f.sent_ns, t_ns, reason))

    def _purge_expired(self, g: int, t_ns: int, drops: list[Drop]) -> None:
        q = self._queues[g]
        while q and t_ns - q[0].sent_ns > self.queue_age_ns:
            self._drop(q.popleft(), t_ns, DropReason.QUEUE_AGE, drops)
            self._qlen[g] -= 1
            self._retries[g] = 0  # the contention window stays as it is (ns-3 resets it only on success or retry limit)

    def _draw_backoff(self, cw: int) -> int:
        return int(self._rng.integers(0, cw + 1))

    def _arrive(self, p: PacketLike, drops: list[Drop]) -> None:
        t = p.sim_time_ns
        g = self._gid[p.src]
        size = len(p.payload)
        airtime = self._airtime.get(size)
        if airtime is None:
            airtime = self._airtime[size] = self.mode.data_ns(size)
        f = _Frame(p.src, p.dst, p.seq, p.channel, t, bytes(p.payload), airtime)
        if f.dst != BROADCAST:
            self._counter(f.src, f.dst).sent += 1
        q = self._queues[g]
        if q and t - q[0].sent_ns > self.queue_age_ns and int(self._tx_at[g]) > t:
            self._purge_expired(g, t, drops)
        if len(q) >= self.queue_limit:
            if f.dst == BROADCAST:
                self._counter(f.src, BROADCAST).sent += 1
            self._drop(f, t, DropReason.QUEUE_FULL, drops)
            return
        was_empty = not q
        q.append(f)
        self._qlen[g] += 1
        if not was_empty:
            return
        idle_from = int(self._idle_from[g])
        backoff = int(self._backoff[g])
        start = max(idle_from, int(self._count_from[g]))
        if backoff > 0 and t > start:  # count the idle slots elapsed before t off the backoff counter
            backoff = self._backoff[g] = max(0, backoff - (t - start) // self.mode.slot_ns)
            self._count_from[g] = t
        if backoff == 0:
            if t >= idle_from - self.mode.difs_ns:
                # medium idle and no backoff pending: access after DIFS (ns-3: 661 us = DIFS + airtime)
                self._tx_at[g] = max(t + self.mode.difs_ns, idle_from)
                return
            backoff = self._backoff[g] = self._draw_backoff(int(self._cw[g]))
        self._count_from[g] = t
        self._tx_at[g] = max(idle_from, t) + backoff * self.mode.slot_ns

    def _bring_counters_to(self, gs: np.ndarray | slice, t_ns: int) -> None:
        """Count the idle slots elapsed before ``t_ns`` off the backoff counters of nodes ``gs``."""
        start = np.maximum(self._idle_from[gs], self._count_from[gs])
        backoff = self._backoff[gs]
        run = (backoff > 0) & (start < t_ns)
        if len(run) and run[run.argmax()]:  # any (the method call is far cheaper than .any() on short arrays)
            backoff[run] = np.maximum(0, backoff[run] - (t_ns - start[run]) // self.mode.slot_ns)
            self._backoff[gs] = backoff
            self._count_from[gs] = np.where(run, t_ns, self._count_from[gs])

    def _transmit(self, t: int, first: int, drops: list[Drop]) -> None:
        mode = self.mode
        comp = self._component(first)  # positions, in name order
        comp_g = comp if self._identity else self._cur[comp]
        # the state arrays' part for this component: a slice (a view, cheaper) when it is everyone
        sel = slice(0, len(comp)) if self._identity and len(comp) == len(self._names) else comp_g
        group: list[int] = []  # positions of this transmission's senders, in name order
        for k in (self._tx_at[sel] < t + self.vulnerable_ns).nonzero()[0].tolist():
            pos, g = int(comp[k]), int(comp_g[k])
            q = self._queues[g]
            if q and int(self._tx_at[g]) - q[0].sent_ns > self.queue_age_ns:
                self._purge_expired(g, int(self._tx_at[g]), drops)
            if q:
                group.append(pos)
            else:
                self._tx_at[g] = _NEVER
        if not group:
            return
        collided = len(group) > 1
        outcomes = []  # (position, frame, start, data_end, busy_end, per-receiver results)
        names = self._names
        cs = self.cs_threshold_dbm
        for s in group:
            g = s if self._identity else int(self._cur[s])
            f = self._queues[g][0]
            start = int(self._tx_at[g])
            data_end = start + f.airtime_ns
            if f.dst == BROADCAST:
                # everyone else, in name order
                ridx = self._arange[self._arange != s]
                if self._plain:
                    dist = self._dist[s, ridx]
                    ok = self._power[s, ridx] >= mode.min_rx_dbm
                else:
                    dist, power_row = self._row(s)
                    dist = dist[ridx]
                    power = power_row[ridx] + self.fading.gain_db(self._rng, len(ridx))
                    ok = np.asarray(self.reception.received(power, mode.min_rx_dbm))
                if collided:
                    interfered = np.zeros(len(ridx), dtype=bool)
                    for j in group:
                        if j != s:
                            interfered |= (ridx == j) | self._hears[j, ridx]
                    ok &= ~interfered
                # per receiver: 0 delivered, 1 collision, 2 range (one try, so a fade is a plain
                # 'range' loss); the arrival time where delivered
                code = np.where(ok, 0, 2)
                if collided:
                    code[interfered] = 1
                prop = np.rint(np.where(ok, dist, 0.0) / SPEED_OF_LIGHT_M_S * 1e9).astype(np.int64)
                results = (names[:s] + names[s + 1:], code.tolist(), (prop + data_end).tolist())
                busy_end = data_end
            else:
                r = self._index.get(f.dst)
                if r is None:
                    res = (f.dst, False, DropReason.RANGE, 0)
                else:
                    if self._plain or self._power[s, r] > -np.inf:
                        d_m, mean = float(self._dist[s, r]), float(self._power[s, r])
                    else:  # beyond reach on mean power, within it on a fade
                        d_m, mean = self._row(s)[0][r], self._row(s)[1][r]
                    if self._plain:
                        okk = mean >= mode.min_rx_dbm
                    else:
                        okk = bool(self.reception.received(mean + self.fading.gain_db(self._rng, 1),
                                                           mode.min_rx_dbm)[0])
                    if collided and any(j != s and (j == r or self._hears[j, r]) for j in group):
                        reason = DropReason.COLLISION
                    elif not okk:
                        # a fade on an in-range unicast link ends, after the retries, as 'retries'
                        reason = DropReason.RETRIES if mean >= mode.min_rx_dbm else DropReason.RANGE
                    else:
                        reason = None
                    res = (f.dst, reason is None, reason,
                           int(round(float(d_m) / SPEED_OF_LIGHT_M_S * 1e9)) if reason is None else 0)
                results = [res]
                if res[1]:
                    busy_end = data_end + mode.sifs_ns + mode.ack_ns + 2 * res[3]
                else:
                    busy_end = data_end + self._ack_timeout_ns
            outcomes.append((s, f, start, data_end, busy_end, results))
        busy_end_all = max(o[4] for o in outcomes)
        idle_from = busy_end_all + mode.difs_ns
        if collided:
            idle_from = max(idle_from, max(o[3] for o in outcomes) + mode.eifs_ns)
        t0 = min(o[2] for o in outcomes)
        # the senders' counters too: their backoff and count_from are set anew below
        small = len(comp) <= SMALL_GROUP
        if small:  # a few nodes: plain Python over them costs less than numpy's calls
            gl = comp_g.tolist()
            slot = mode.slot_ns
            for gg in gl:
                bo = int(self._backoff[gg])
                st = max(int(self._idle_from[gg]), int(self._count_from[gg]))
                if bo > 0 and t0 > st:
                    self._backoff[gg] = max(0, bo - (t0 - st) // slot)
                    self._count_from[gg] = t0
                self._idle_from[gg] = idle_from
        else:
            self._bring_counters_to(sel, t0)
            self._idle_from[sel] = idle_from
        for s, f, start, data_end, busy_end, results in outcomes:
            g = s if self._identity else int(self._cur[s])
            done = True
            if f.dst == BROADCAST:
                counters, pending = self._counters, self._pending
                src, seq, channel, sent_ns, payload = f.src, f.seq, f.channel, f.sent_ns, f.payload
                lost = (None, DropReason.COLLISION, DropReason.RANGE)
                for r, code, t_ns in zip(*results):
                    c = counters.get((src, r))
                    if c is None:
                        c = counters[(src, r)] = LinkCounters()
                    c.sent += 1
                    if code == 0:
                        c.delivered += 1
                        c.latency_ns.append(t_ns - sent_ns)
                        pending.append(Delivery(src, r, seq, channel, sent_ns, t_ns, payload, True))
                    else:
                        reason = lost[code]
                        c.dropped[reason] = c.dropped.get(reason, 0) + 1
                        drops.append(Drop(src, r, seq, channel, sent_ns, data_end, reason))
            else:
                r, ok, reason, prop_ns = results[0]
                if ok:
                    self._deliver(f, r, data_end + prop_ns, self._counter(f.src, r))
                elif reason is DropReason.RANGE and r not in self._index:
                    self._drop(f, data_end, reason, drops)
                elif int(self._retries[g]) < self.max_retries:
                    self._retries[g] += 1
                    self._cw[g] = min(2 * int(self._cw[g]) + 1, mode.cw_max)
                    done = False
                else:
                    self._drop(f, busy_end, reason, drops)
            if done:
                self._queues[g].popleft()
                self._qlen[g] -= 1
                self._retries[g] = 0
                self._cw[g] = mode.cw_min
            self._backoff[g] = self._draw_backoff(int(self._cw[g]))
            self._count_from[g] = idle_from
        if small:
            for gg in gl:
                self._tx_at[gg] = (max(idle_from, int(self._count_from[gg])) + int(self._backoff[gg]) * slot
                                   if self._qlen[gg] > 0 else _NEVER)
            return
        due = np.maximum(self._count_from[sel], idle_from) + self._backoff[sel] * mode.slot_ns
        due[self._qlen[sel] == 0] = _NEVER
        self._tx_at[sel] = due

    def _deliver(self, f: _Frame, dst: str, t_ns: int, c: LinkCounters, broadcast: bool = False) -> None:
        c.delivered += 1
        c.latency_ns.append(t_ns - f.sent_ns)
        self._pending.append(Delivery(f.src, dst, f.seq, f.channel, f.sent_ns, t_ns, f.payload, broadcast))

"""The optional ns-3 backend (services/netem/ns3_backend.py) against the ns-3.44
reference measured for this project (docs/network.md): range cliff, light-load latency,
broadcast, determinism. `make test` installs the ``ns3`` extra, so these always run."""

from __future__ import annotations

import pytest

# `make test` installs the ns3 extra: a missing ns-3 is a failure here, not a skip.


NS3_LIGHT_LOAD_LATENCY_MS = 0.661  # contention.csv R0.4 at 1 pkt/s; reference_pdr at 0..240 m
STEP_NS = 10_000_000
FIRST_SEND_NS = 100_000_000  # after every node's initial backoff (ns-3 draws one at start-up)


def _run(model, positions, sends, *, tail_ns=600_000_000):
    """Step ``model`` in 10 ms steps through ``sends`` (Packets); returns (deliveries, drops)."""
    sends = sorted(sends, key=lambda p: p.sim_time_ns)
    t_last = sends[-1].sim_time_ns + tail_ns
    deliveries, drops, t, i = [], [], 0, 0
    while t < t_last:
        pkts = []
        while i < len(sends) and sends[i].sim_time_ns < t + STEP_NS:
            pkts.append(sends[i])
            i += 1
        res = model.step(t, t + STEP_NS, positions, pkts)
        for d in res.deliveries:
            assert t <= d.delivered_ns < t + STEP_NS
        deliveries += res.deliveries
        drops += res.drops
        t += STEP_NS
    return deliveries, drops


def _pair(distance_m):
    return {"a": (0.0, 0.0, 10.0), "b": (distance_m, 0.0, 10.0)}


def _unicasts(n, payload_bytes=512, interval_ns=50_000_000):
    from services.netem.traffic import Packet

    return [Packet("a", "b", k, "test", FIRST_SEND_NS + k * interval_ns + 1_234, bytes([k % 256]) * payload_bytes)
            for k in range(n)]


def test_delivers_at_200m():
    from services.netem.ns3_backend import Ns3LinkModel

    sends = _unicasts(20)
    deliveries, drops = _run(Ns3LinkModel(seed=1), _pair(200.0), sends)
    assert [d.seq for d in deliveries] == list(range(20))
    assert [d.payload for d in deliveries] == [p.payload for p in sends]
    assert not drops


def test_nothing_at_300m_and_drops_say_range():
    from services.netem import DropReason
    from services.netem.ns3_backend import Ns3LinkModel

    model = Ns3LinkModel(seed=1)
    deliveries, drops = _run(model, _pair(300.0), _unicasts(20))
    assert not deliveries
    assert sorted(d.seq for d in drops) == list(range(20))
    assert {d.reason for d in drops} == {DropReason.RANGE}
    c = model.counters[("a", "b")]
    assert (c.sent, c.delivered, c.dropped) == (20, 0, {DropReason.RANGE: 20})


def test_light_load_latency_of_one_512_byte_packet():
    from services.netem.ns3_backend import Ns3LinkModel

    deliveries, _ = _run(Ns3LinkModel(seed=1), _pair(100.0), _unicasts(1))
    (d,) = deliveries
    assert (d.delivered_ns - d.sent_ns) * 1e-6 == pytest.approx(NS3_LIGHT_LOAD_LATENCY_MS, abs=0.005)


def test_broadcast_reaches_nodes_in_range_only():
    from services.netem import DropReason
    from services.netem.link import BROADCAST
    from services.netem.ns3_backend import Ns3LinkModel
    from services.netem.traffic import Packet

    positions = {"a": (0.0, 0.0, 10.0), "b": (100.0, 0.0, 10.0), "c": (0.0, 200.0, 10.0), "far": (400.0, 0.0, 10.0)}
    sends = [Packet("a", BROADCAST, k, "beacon", FIRST_SEND_NS + k * 100_000_000, bytes(120)) for k in range(5)]
    model = Ns3LinkModel(seed=1)
    deliveries, drops = _run(model, positions, sends)
    assert sorted((d.dst, d.seq) for d in deliveries) == sorted((r, k) for r in "bc" for k in range(5))
    assert all(d.broadcast for d in deliveries)
    assert sorted((d.dst, d.seq, d.reason) for d in drops) == [("far", k, DropReason.RANGE) for k in range(5)]
    assert model.counters[("a", "far")].sent == 5


def test_unicast_to_an_unseen_node_is_a_range_drop():
    from services.netem import DropReason
    from services.netem.ns3_backend import Ns3LinkModel
    from services.netem.traffic import Packet

    deliveries, drops = _run(Ns3LinkModel(seed=1), {"a": (0.0, 0.0, 10.0)},
                             [Packet("a", "ghost", 0, "test", FIRST_SEND_NS, bytes(64))])
    assert not deliveries
    assert [(d.dst, d.reason) for d in drops] == [("ghost", DropReason.RANGE)]


def test_same_seed_same_result():
    from services.netem.ns3_backend import Ns3LinkModel
    from services.netem.traffic import run_contention

    a = run_contention(Ns3LinkModel(seed=3), 50, duration_s=1.0, warmup_s=0.2)
    b = run_contention(Ns3LinkModel(seed=3), 50, duration_s=1.0, warmup_s=0.2)
    assert a == b


def test_stepping_a_replaced_model_raises():
    from services.netem.ns3_backend import Ns3LinkModel

    old = Ns3LinkModel(seed=1)
    Ns3LinkModel(seed=1)
    with pytest.raises(RuntimeError, match="closed"):
        old.step(0, STEP_NS, _pair(10.0), [])

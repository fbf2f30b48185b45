"""The network emulator's pure core against the ns-3.44 reference figures measured for this
project (docs/network.md): range cliff, light-load latency, 10-node contention."""

from __future__ import annotations

import numpy as np
import pytest


NS3_LIGHT_LOAD_LATENCY_MS = 0.661   # contention.csv R0.4, 1 pkt/s; reference_pdr at 0..240 m
NS3_SATURATION_GOODPUT_MBPS = 3.82  # contention.csv R0.4 unicast, 100..1000 pkt/s per node
STEP_NS = 10_000_000


def _pair_run(model, distance_m, *, n_packets=200, interval_ns=50_000_000, dst="b", payload_bytes=512,
              others=None):
    """'a' sends n_packets to dst every interval_ns; returns (deliveries, drops)."""
    from services.netem.traffic import Packet

    positions = {"a": (0.0, 0.0, 10.0), "b": (distance_m, 0.0, 10.0)}
    positions.update(others or {})
    sends = {k * interval_ns + 1_234: k for k in range(n_packets)}
    deliveries, drops = [], []
    t = 0
    t_last = max(sends) + 600_000_000
    times = sorted(sends)
    i = 0
    while t < t_last:
        pkts = []
        while i < len(times) and times[i] < t + STEP_NS:
            pkts.append(Packet("a", dst, sends[times[i]], "test", times[i], bytes(payload_bytes)))
            i += 1
        res = model.step(t, t + STEP_NS, positions, pkts)
        for d in res.deliveries:
            assert t <= d.delivered_ns < t + STEP_NS
        deliveries += res.deliveries
        drops += res.drops
        t += STEP_NS
    return deliveries, drops


@pytest.mark.parametrize("distance_m", [1.0, 50.0, 150.0, 200.0, 240.0, 245.0])
def test_pdr_inside_range(distance_m):
    from services.netem import DcfLinkModel

    deliveries, drops = _pair_run(DcfLinkModel(seed=1), distance_m)
    assert len(deliveries) / 200 >= 0.99
    assert not drops


@pytest.mark.parametrize("distance_m", [255.0, 300.0, 1000.0])
def test_pdr_beyond_range(distance_m):
    from services.netem import DcfLinkModel, DropReason

    model = DcfLinkModel(seed=1)
    deliveries, drops = _pair_run(model, distance_m)
    assert len(deliveries) / 200 <= 0.01
    assert {d.reason for d in drops} == {DropReason.RANGE}
    c = model.counters[("a", "b")]
    assert (c.sent, c.delivered, c.dropped[DropReason.RANGE]) == (200, 0, 200)


def test_cliff_at_250m_for_11b_11mbps():
    from services.netem import LogDistance, dsss

    prop = LogDistance()
    budget = 16.0206 - dsss(11.0).min_rx_dbm
    assert prop.range_m(budget) == pytest.approx(250.4, abs=0.5)  # ns-3 cal250: 250.41 m


def test_light_load_latency_matches_ns3():
    from services.netem import DcfLinkModel

    model = DcfLinkModel(seed=1)
    deliveries, _ = _pair_run(model, 10.0)
    lat_ms = np.array([d.delivered_ns - d.sent_ns for d in deliveries]) * 1e-6
    assert lat_ms.mean() == pytest.approx(NS3_LIGHT_LOAD_LATENCY_MS, rel=0.10)
    assert np.all(lat_ms >= 0.6)  # never before DIFS + airtime
    c = model.counters[("a", "b")]
    assert c.delivered == len(c.latency_ns) == 200


def test_traffic_in_flight_carries_over_and_is_never_early():
    """Steps shorter than one frame: the delivery comes in a later step, at its arrival time."""
    from services.netem import DcfLinkModel, dsss
    from services.netem.traffic import Packet

    model = DcfLinkModel(seed=1)
    positions = {"a": (0.0, 0.0, 0.0), "b": (10.0, 0.0, 0.0)}
    step_ns = 100_000
    res = model.step(0, step_ns, positions, [Packet("a", "b", 0, "test", 10, bytes(512))])
    assert res.deliveries == () and res.drops == ()
    got = []
    t = step_ns
    while not got:
        got = model.step(t, t + step_ns, positions, []).deliveries
        for d in got:
            assert d.delivered_ns >= t
        t += step_ns
    airtime_ns = dsss(11.0).data_ns(512)
    assert got[0].delivered_ns - got[0].sent_ns >= airtime_ns + dsss(11.0).difs_ns
    assert got[0].delivered_ns - got[0].sent_ns == pytest.approx(661_000, rel=0.01)


def test_contention_saturation_goodput_and_latency_growth():
    from services.netem import DcfLinkModel
    from services.netem.traffic import run_contention

    results = {pps: run_contention(DcfLinkModel(seed=2), pps, duration_s=3.0, warmup_s=0.5)
               for pps in (5, 50, 75, 150, 500)}
    sat = results[500]
    assert sat.goodput_mbps == pytest.approx(NS3_SATURATION_GOODPUT_MBPS, rel=0.15)
    assert results[150].goodput_mbps == pytest.approx(NS3_SATURATION_GOODPUT_MBPS, rel=0.15)
    means = [results[p].mean_latency_ms for p in (5, 50, 75, 150)]
    assert means == sorted(means) and means[-1] > 10 * means[0]
    # queued no longer than the 500 ms age limit (+ the last frame's airtime and retries' slack)
    assert 400.0 < sat.mean_latency_ms <= 501.0
    assert sat.p95_latency_ms <= 501.0
    assert results[5].pdr == 1.0 and sat.pdr < 0.3


def test_queue_age_and_full_drops_are_reported():
    from services.netem import DcfLinkModel, DropReason
    from services.netem.traffic import run_contention

    model = DcfLinkModel(seed=3, queue_limit=20)
    run_contention(model, 1000, duration_s=1.0, warmup_s=0.0)
    reasons = {}
    for c in model.counters.values():
        for r, k in c.dropped.items():
            reasons[r] = reasons.get(r, 0) + k
    assert reasons.get(DropReason.QUEUE_FULL, 0) > 0
    model = DcfLinkModel(seed=3)
    run_contention(model, 1000, duration_s=1.0, warmup_s=0.0)
    lat = [x for c in model.counters.values() for x in c.latency_ns]
    assert sum(c.dropped.get(DropReason.QUEUE_AGE, 0) for c in model.counters.values()) > 0
    assert max(lat) <= 500_000_000 + 2_000_000


def _fading(name):
    """The fading model a test is parametrized with, by name."""
    from services.netem import NakagamiFading, NoFading, RayleighFading

    return {"rayleigh": lambda: RayleighFading(), "nakagami2": lambda: NakagamiFading(m=2.0),
            "nakagami3": lambda: NakagamiFading(m=3.0), "none": lambda: NoFading()}[name]()


def _fading_run(seed, fading):
    from services.netem import DcfLinkModel

    model = DcfLinkModel(seed=seed, fading=fading)
    deliveries, drops = _pair_run(model, 265.0, n_packets=100)
    return [(d.seq, d.delivered_ns) for d in deliveries], [(d.seq, d.reason) for d in drops]


@pytest.mark.parametrize("fading", ["rayleigh", "nakagami2"])
def test_same_seed_same_result_other_seed_differs(fading):
    fading = _fading(fading)
    a = _fading_run(7, fading)
    assert a == _fading_run(7, fading)
    assert a != _fading_run(8, fading)
    assert 0 < len(a[0]) < 100  # soft edge: some delivered, some not


@pytest.mark.parametrize("fading", ["rayleigh", "nakagami3", "none"])
def test_fading_has_unit_mean_power(fading):
    g = _fading(fading).gain_db(np.random.Generator(np.random.PCG64(0)), 200_000)
    assert np.mean(10 ** (g / 10)) == pytest.approx(1.0, rel=0.02)


def test_rayleigh_soft_edge_like_ns3():
    """ns-3 cal250_rayleigh, 11b unicast: PDR 0.956 at 250 m, 90% crossing at 280 m."""
    from services.netem import DcfLinkModel, RayleighFading

    d250, _ = _pair_run(DcfLinkModel(seed=4, fading=RayleighFading()), 250.0, n_packets=300)
    d330, _ = _pair_run(DcfLinkModel(seed=4, fading=RayleighFading()), 330.0, n_packets=300)
    assert len(d250) / 300 == pytest.approx(0.956, abs=0.04)
    assert 0.3 < len(d330) / 300 < 0.8


def test_broadcast_has_no_retries():
    """Same fading edge: unicast retries up to 7 times, broadcast goes out once."""
    from services.netem import DcfLinkModel, DropReason, RayleighFading
    from services.netem.link import BROADCAST

    uni, _ = _pair_run(DcfLinkModel(seed=5, fading=RayleighFading()), 250.0, n_packets=300)
    model = DcfLinkModel(seed=5, fading=RayleighFading())
    far = {"c": (2000.0, 0.0, 10.0)}
    bc, drops = _pair_run(model, 250.0, n_packets=300, dst=BROADCAST, others=far)
    to_b = [d for d in bc if d.dst == "b"]
    assert all(d.broadcast for d in bc) and not [d for d in bc if d.dst == "c"]
    assert len(uni) / 300 > 0.9
    assert len(to_b) / 300 == pytest.approx(np.exp(-1.0), abs=0.08)  # one try: P(gain >= 0 dB)
    # each broadcast is sent once per receiver and never retried
    assert model.counters[("a", "b")].sent == 300 and model.counters[("a", "c")].sent == 300
    assert {d.reason for d in drops} == {DropReason.RANGE}
    assert model.counters[("a", "c")].dropped == {DropReason.RANGE: 300}


def test_broadcast_contention_pdr_like_ns3():
    """contention.csv bcast11 R0.4: per-receiver PDR 0.998 at 20 pkt/s, 0.95 at 100."""
    from services.netem import DcfLinkModel
    from services.netem.traffic import run_contention

    r20 = run_contention(DcfLinkModel(seed=6), 20, duration_s=2.0, warmup_s=0.2, broadcast=True)
    r100 = run_contention(DcfLinkModel(seed=6), 100, duration_s=2.0, warmup_s=0.2, broadcast=True)
    assert r20.pdr >= 0.98
    assert r100.pdr == pytest.approx(0.95, abs=0.04)


def test_separate_channels_do_not_contend():
    """Two saturated pairs 2 km apart each get a full channel; 100 m apart they share one."""
    from services.netem import DcfLinkModel
    from services.netem.traffic import Packet

    def goodput(sep_m):
        model = DcfLinkModel(seed=9)
        pos = {"a": (0.0, 0, 0), "b": (5.0, 0, 0), "c": (sep_m, 0, 0), "d": (sep_m + 5.0, 0, 0)}
        rng = np.random.Generator(np.random.PCG64(1))
        delivered = 0
        for k in range(100):
            t = k * STEP_NS
            pk = [Packet(s, d, k * 100 + j, "x", int(ts), bytes(512))
                  for s, d in (("a", "b"), ("c", "d"))
                  for j, ts in enumerate(np.sort(rng.integers(t, t + STEP_NS, 20)))]
            delivered += len(model.step(t, t + STEP_NS, pos, pk).deliveries)
        return delivered
    assert goodput(2000.0) > 1.7 * goodput(100.0)


def test_ht_mcs_modes():
    from services.netem import DcfLinkModel, LogDistance, dsss, ht_mcs

    m1, m7 = ht_mcs(1), ht_mcs(7)
    assert m7.data_ns(512) < m1.data_ns(512) < dsss(11.0).data_ns(512)
    prop = LogDistance()
    assert prop.range_m(16.0206 - m1.min_rx_dbm) == pytest.approx(250.4, abs=0.5)
    assert prop.range_m(16.0206 - m7.min_rx_dbm) == pytest.approx(140.0, abs=5.0)  # ns-3: 140 m
    d, _ = _pair_run(DcfLinkModel(seed=1, mode=m7), 200.0, n_packets=50)
    assert d == []
    d, _ = _pair_run(DcfLinkModel(seed=1, mode=m7), 100.0, n_packets=50)
    assert len(d) == 50
    with pytest.raises(ValueError):
        ht_mcs(8)
    with pytest.raises(ValueError):
        dsss(3.0)


def test_rejects_packets_outside_the_step_and_unknown_senders():
    from services.netem import DcfLinkModel
    from services.netem.traffic import Packet

    model = DcfLinkModel()
    pos = {"a": (0.0, 0, 0), "b": (1.0, 0, 0)}
    with pytest.raises(ValueError):
        model.step(0, 100, pos, [Packet("a", "b", 0, "x", 100, b"")])
    with pytest.raises(ValueError):
        model.step(0, 100, pos, [Packet("z", "b", 0, "x", 5, b"")])
    model.step(0, 100, pos, [])
    with pytest.raises(ValueError):
        model.step(50, 150, pos, [])


def test_unknown_destination_is_a_range_drop():
    from services.netem import DcfLinkModel, DropReason
    from services.netem.traffic import Packet

    model = DcfLinkModel()
    res = model.step(0, STEP_NS, {"a": (0.0, 0, 0)}, [Packet("a", "ghost", 0, "x", 5, b"hi")])
    assert [d.reason for d in res.drops] == [DropReason.RANGE]


def test_accepts_shared_netpacket():
    from services.netem import DcfLinkModel

    from shared.messages import NetPacket
    model = DcfLinkModel()
    p = NetPacket(src="uav1", dst="gcs", seq=0, channel="mavlink", sim_time_ns=1000, payload=b"x" * 40)
    res = model.step(0, STEP_NS, {"uav1": (0.0, 0, 10), "gcs": (30.0, 0, 0)}, [p])
    assert [(d.src, d.dst, d.payload) for d in res.deliveries] == [("uav1", "gcs", b"x" * 40)]


def test_scenario_network_section_builds_the_model():
    from services.netem.link import BROADCAST

    from shared.scenario import ScenarioError, parse_scenario
    from services.netem.service import link_model

    def model(**network):
        return link_model(parse_scenario({"network": {"backend": "netem", **network}}))

    assert model().mode.name == "80211b_DSSS11"
    m7 = model(phy="ht_mcs7", queue_limit=3, max_retries=2)
    assert m7.mode.name == "80211n_MCS7" and m7.max_retries == 2
    d, _ = _pair_run(m7, 200.0, n_packets=20)
    assert d == []  # MCS7 reaches ~140 m only
    d, _ = _pair_run(model(), 200.0, n_packets=20)
    assert len(d) == 20
    soft, _ = _pair_run(model(fading="rayleigh"), 200.0, n_packets=200, dst=BROADCAST)
    assert 0 < len(soft) < 200  # fading gives the edge a slope (broadcast: no retries to hide it)
    with pytest.raises(ScenarioError, match="network.phy"):
        model(phy="ht_mcs9")

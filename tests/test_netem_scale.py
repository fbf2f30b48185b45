"""The link model at swarm scale gives the same packets' fates as before its spatial index.

The digests were recorded from the model as it was before the index (commit 66a5048's
services/netem/link.py) on ``benchmarks/bench_netem_curve.py``'s per-step workload
(``traffic.swarm_steps``: UAVs over a 1 km square, 20 pkt/s unicast + 2 Hz broadcast
each, 10 ms steps) and on the ns-3 contention experiment; every delivery and every drop
(who, sequence number, send and arrival/drop time, reason) goes into the digest.
"""

from __future__ import annotations

import hashlib

import pytest

# (nodes, steps, fading) -> (deliveries, drops, digest), recorded before the spatial index
RECORDED = {
    (9, 300, "none"): (71, 756, "36963210b86372fc"),
    (9, 300, "rayleigh"): (145, 716, "67ec87b77c41a1e4"),
    (27, 100, "none"): (108, 808, "2747dd3508adeeb2"),
    (27, 100, "rayleigh"): (122, 827, "2956754fc8526459"),
    (100, 300, "none"): (3638, 22381, "8734ce72fd6e0d74"),
    (100, 300, "rayleigh"): (3620, 23179, "83946d7bb0c7eac4"),
}
# (broadcast, pps per node) -> (sent, delivered, mean latency ms, p95 ms): 10 nodes within 1 m, 1 s
CONTENTION = {
    (False, 20): (179, 179, 0.8601056648044693, 1.9100767999999997),
    (False, 200): (1560, 933, 425.7948965841372, 499.4769792),
    (True, 20): (1611, 1611, 0.7723030440720048, 1.4643294999999998),
    (True, 200): (14040, 8595, 119.35823010168703, 269.0439053),
}


def _digest(model, n_nodes, n_steps):
    from services.netem.traffic import swarm_steps

    h = hashlib.sha256()
    n_del = n_drop = 0
    for _, res in swarm_steps(model, n_nodes, n_steps):
        for d in res.deliveries:
            h.update(repr((d.src, d.dst, d.seq, d.sent_ns, d.delivered_ns, d.broadcast)).encode())
            n_del += 1
        for d in res.drops:
            h.update(repr((d.src, d.dst, d.seq, d.sent_ns, d.drop_ns, d.reason.value)).encode())
            n_drop += 1
    return n_del, n_drop, h.hexdigest()[:16]


@pytest.mark.parametrize("case", sorted(RECORDED), ids=lambda c: f"{c[0]}x{c[1]}-{c[2]}")
def test_swarm_workload_fates_as_recorded(case):
    from services.netem import DcfLinkModel, NoFading, RayleighFading

    n, steps, fading = case
    model = DcfLinkModel(seed=1, fading=RayleighFading() if fading == "rayleigh" else NoFading())
    assert _digest(model, n, steps) == RECORDED[case]


@pytest.mark.parametrize("case", sorted(CONTENTION))
def test_contention_as_recorded(case):
    from services.netem import DcfLinkModel
    from services.netem.traffic import run_contention

    broadcast, pps = case
    r = run_contention(DcfLinkModel(seed=1), pps, duration_s=1.0, warmup_s=0.2, broadcast=broadcast)
    assert (r.sent, r.delivered, r.mean_latency_ms, r.p95_latency_ms) == CONTENTION[case]

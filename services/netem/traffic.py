"""Synthetic traffic and the contention experiment of the ns-3 reference.

Used by the tests and ``benchmarks/bench_netem_curve.py``; no part of the
model. ``run_contention`` mirrors ns-3's contention.csv ``ring`` rows: n nodes
close together, node i sends Poisson 512-byte UDP packets to node i+1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .link import BROADCAST, LinkModel


@dataclass(frozen=True)
class Packet:
    """A minimal packet (same fields the model reads from ``NetPacket``)."""

    src: str
    dst: str
    seq: int
    channel: str
    sim_time_ns: int
    payload: bytes


def poisson_times_ns(rng: np.random.Generator, rate_hz: float, t0_ns: int, t1_ns: int) -> np.ndarray:
    n = rng.poisson(rate_hz * (t1_ns - t0_ns) * 1e-9)
    return np.sort(rng.integers(t0_ns, t1_ns, size=n))


@dataclass(frozen=True)
class ContentionResult:
    pps_per_node: float
    offered_mbps: float
    goodput_mbps: float
    pdr: float
    mean_latency_ms: float
    p95_latency_ms: float
    sent: int
    delivered: int


def run_contention(model: LinkModel, pps_per_node: float, *, n_nodes: int = 10, duration_s: float = 10.0,
                   warmup_s: float = 1.0, payload_bytes: int = 512, step_ns: int = 10_000_000,
                   broadcast: bool = False, traffic_seed: int = 1, radius_m: float = 0.4) -> ContentionResult:
    """Step ``model`` through Poisson traffic; stats over packets sent after ``warmup_s``."""
    rng = np.random.Generator(np.random.PCG64(traffic_seed))
    names = [f"n{k:02d}" for k in range(n_nodes)]
    ang = 2 * np.pi * np.arange(n_nodes) / n_nodes
    positions = {n: (radius_m * float(np.cos(a)), radius_m * float(np.sin(a)), 0.0) for n, a in zip(names, ang)}
    payload = bytes(payload_bytes)
    seqs = dict.fromkeys(names, 0)
    t_end_ns = int(duration_s * 1e9)
    warm_ns = int(warmup_s * 1e9)
    sent = delivered = 0
    latencies = []
    tracked: set[tuple[str, int]] = set()
    t = 0
    # let queues drain for one age limit after the last send
    while t < t_end_ns + 600_000_000:
        t1 = t + step_ns
        pkts = []
        if t < t_end_ns:
            for k, n in enumerate(names):
                dst = BROADCAST if broadcast else names[(k + 1) % n_nodes]
                for ts in poisson_times_ns(rng, pps_per_node, t, t1):
                    pkts.append(Packet(n, dst, seqs[n], "bench", int(ts), payload))
                    if ts >= warm_ns:
                        tracked.add((n, seqs[n]))
                        sent += (n_nodes - 1) if broadcast else 1
                    seqs[n] += 1
        res = model.step(t, t1, positions, pkts)
        for d in res.deliveries:
            if (d.src, d.seq) in tracked:
                delivered += 1
                latencies.append(d.delivered_ns - d.sent_ns)
        t = t1
    span_s = duration_s - warmup_s
    lat = np.array(latencies, dtype=float) * 1e-6
    per_rx = (n_nodes - 1) if broadcast else 1
    return ContentionResult(
        pps_per_node=pps_per_node,
        offered_mbps=n_nodes * pps_per_node * payload_bytes * 8 / 1e6,
        goodput_mbps=delivered / per_rx * payload_bytes * 8 / span_s / 1e6,
        pdr=delivered / sent if sent else float("nan"),
        mean_latency_ms=float(lat.mean()) if len(lat) else float("nan"),
        p95_latency_ms=float(np.percentile(lat, 95)) if len(lat) else float("nan"),
        sent=sent, delivered=delivered,
    )


def swarm_positions(n_nodes: int, t_ns: int, seed: int | None = None) -> dict[str, tuple[float, float, float]]:
    """``uav1..uavN`` spread over a 1 km square at 30 m, each flying straight at up to 8 m/s
    (the per-step cost workload of ``benchmarks/bench_netem_curve.py``); positions at ``t_ns``."""
    rng = np.random.Generator(np.random.PCG64(n_nodes if seed is None else seed))
    base = rng.uniform(0, 1000, size=(n_nodes, 2))
    vel = rng.uniform(-8, 8, size=(n_nodes, 2))
    xy = base + vel * (t_ns * 1e-9)
    return {f"uav{i + 1}": (float(xy[i, 0]), float(xy[i, 1]), 30.0) for i in range(n_nodes)}


def swarm_steps(model: LinkModel, n_nodes: int, n_steps: int = 300, step_ns: int = 10_000_000,
                unicast_hz: float = 20.0, broadcast_hz: float = 2.0, payload_bytes: int = 200):
    """Step ``model`` through the swarm workload: ``n_nodes`` UAVs (see :func:`swarm_positions`),
    each sending Poisson unicast at ``unicast_hz`` to a random other UAV and broadcast at
    ``broadcast_hz``. Yields ``(packets, StepResult)`` per step; traffic is seeded by ``n_nodes``."""
    rng = np.random.Generator(np.random.PCG64(n_nodes))
    names = [f"uav{k + 1}" for k in range(n_nodes)]
    base = rng.uniform(0, 1000, size=(n_nodes, 2))
    vel = rng.uniform(-8, 8, size=(n_nodes, 2))
    seq = dict.fromkeys(names, 0)
    payload = bytes(payload_bytes)
    for k in range(n_steps):
        t = k * step_ns
        xy = base + vel * (t * 1e-9)
        positions = {n: (float(xy[i, 0]), float(xy[i, 1]), 30.0) for i, n in enumerate(names)}
        pkts = []
        for i, n in enumerate(names):
            for ts in poisson_times_ns(rng, unicast_hz, t, t + step_ns):
                dst = names[(i + 1 + int(rng.integers(n_nodes - 1))) % n_nodes]
                pkts.append(Packet(n, dst, seq[n], "coop", int(ts), payload))
                seq[n] += 1
            for ts in poisson_times_ns(rng, broadcast_hz, t, t + step_ns):
                pkts.append(Packet(n, BROADCAST, seq[n], "coop", int(ts), payload))
                seq[n] += 1
        yield pkts, model.step(t, t + step_ns, positions, pkts)

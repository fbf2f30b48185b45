"""Probability of detection (POD) per search pass against the target's cross-track offset.

A POD curve is measured, not derived: ``benchmarks/bench_search_scan.py`` flies straight lane
passes at a scenario's search geometry (altitude, speed, gimbal pitch, search frame rate) over
its scene and counts the passes in which the detector found a walker at a given lateral offset
from the lane at least twice (what a track needs). The scenario carries the curve it measured
(``search.pod_curve``); the coverage evaluator maps it over the flown paths and the coverage
planner can space lanes by it (``search.lane_pod``).

The curve is a step function of ``|offset|`` [m]: bin k holds ``pod[k]`` for offsets in
``(edge[k-1], edge[k]]`` (the first bin from 0); beyond the last edge nothing was measured and
the POD is taken as 0. Pure: numbers in, numbers out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class PodCurve:
    """POD per pass by ``|cross-track offset|``: ``edges_m`` strictly increasing upper bin edges
    [m] (> 0), ``pod`` the probability in each bin [0, 1]."""

    edges_m: tuple[float, ...]
    pod: tuple[float, ...]

    def __post_init__(self) -> None:
        e, p = np.asarray(self.edges_m, dtype=float), np.asarray(self.pod, dtype=float)
        if e.ndim != 1 or len(e) == 0 or len(e) != len(p):
            raise ValueError(f"a POD curve needs as many bin edges as POD values (got {len(e)} and {len(p)})")
        if not (np.all(np.isfinite(e)) and e[0] > 0 and np.all(np.diff(e) > 0)):
            raise ValueError(f"POD curve bin edges must be positive and strictly increasing [m]: {list(e)}")
        if not (np.all(np.isfinite(p)) and np.all((p >= 0) & (p <= 1))):
            raise ValueError(f"POD values must lie in [0, 1]: {list(p)}")

    @classmethod
    def from_pairs(cls, pairs: Sequence[Sequence[float]]) -> "PodCurve":
        """From ``[[edge_m, pod], ...]`` (the scenario's ``search.pod_curve``)."""
        return cls(tuple(float(a) for a, _ in pairs), tuple(float(b) for _, b in pairs))

    @property
    def max_offset_m(self) -> float:
        """The farthest offset the curve covers [m]; beyond it the POD is 0."""
        return float(self.edges_m[-1])

    def at(self, offset_m) -> np.ndarray:
        """POD at these offsets [m] (the sign is ignored; NaN or beyond the last edge: 0)."""
        d = np.abs(np.asarray(offset_m, dtype=float))
        k = np.searchsorted(np.asarray(self.edges_m), d, side="left")
        table = np.append(np.asarray(self.pod, dtype=float), 0.0)
        out = table[np.minimum(k, len(self.pod))]
        return np.where(np.isnan(d), 0.0, out)

    def reach_m(self, min_pod: float) -> float:
        """The largest offset out to which every bin holds at least ``min_pod`` [m] (0: the first
        bin is already below it)."""
        reach = 0.0
        for edge, p in zip(self.edges_m, self.pod):
            if p < min_pod:
                break
            reach = edge
        return float(reach)

"""Radio: propagation, fading and reception, one small interface each.

Defaults reproduce ns-3.44's ``cal250`` setting: LogDistance path loss with a
reference loss of 40.05 dB at 1 m (2.4 GHz) and exponent 2.417, ns-3's default
transmit power of 16.0206 dBm and its -82 dBm preamble-detection threshold,
which puts the reception cliff of 802.11b 11 Mb/s at 250.4 m.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

DEFAULT_TX_POWER_DBM = 16.0206
DEFAULT_SENSITIVITY_DBM = -82.0


class Propagation(ABC):
    """Mean path loss as a function of distance."""

    @abstractmethod
    def path_loss_db(self, distance_m: np.ndarray) -> np.ndarray:
        """Path loss [dB] for each distance [m]."""

    def range_m(self, budget_db: float) -> float:
        """Largest distance whose loss stays within ``budget_db`` (bisection)."""
        lo, hi = 0.0, 1.0
        while float(self.path_loss_db(np.array([hi]))[0]) <= budget_db:
            hi *= 2.0
            if hi > 1e9:
                return math.inf
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if float(self.path_loss_db(np.array([mid]))[0]) <= budget_db:
                lo = mid
            else:
                hi = mid
        return lo


@dataclass(frozen=True)
class LogDistance(Propagation):
    """L(d) = L0 + 10 n log10(d / d0); distances below d0 get L0 (ns-3 semantics)."""

    reference_loss_db: float = 40.05
    exponent: float = 2.417
    reference_distance_m: float = 1.0

    def path_loss_db(self, distance_m: np.ndarray) -> np.ndarray:
        d = np.maximum(np.asarray(distance_m, dtype=float), self.reference_distance_m)
        return self.reference_loss_db + 10.0 * self.exponent * np.log10(d / self.reference_distance_m)


class Fading(ABC):
    """Random power gain [dB] added to the mean received power, one draw per reception."""

    @abstractmethod
    def gain_db(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` independent gains [dB]."""


class NoFading(Fading):
    def gain_db(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return np.zeros(n)


@dataclass(frozen=True)
class NakagamiFading(Fading):
    """Nakagami-m amplitude: power gain ~ Gamma(m, 1/m), unit mean."""

    m: float = 1.0

    def gain_db(self, rng: np.random.Generator, n: int) -> np.ndarray:
        g = rng.gamma(self.m, 1.0 / self.m, size=n)
        return 10.0 * np.log10(np.maximum(g, 1e-30))


class RayleighFading(NakagamiFading):
    """Rayleigh amplitude (Nakagami m = 1): exponential power gain, unit mean."""

    def __init__(self) -> None:
        super().__init__(m=1.0)


class Reception(ABC):
    """Decides from the received power whether a frame is received."""

    @abstractmethod
    def received(self, rx_power_dbm: np.ndarray, min_rx_dbm: float) -> np.ndarray:
        """Boolean array: frame received at this power, for a mode needing ``min_rx_dbm``."""


@dataclass(frozen=True)
class ThresholdReception(Reception):
    """Received when the power reaches the mode's threshold (ns-3's preamble threshold for robust modes)."""

    def received(self, rx_power_dbm: np.ndarray, min_rx_dbm: float) -> np.ndarray:
        return np.asarray(rx_power_dbm) >= min_rx_dbm

"""Network emulator: a pure, deterministic Wi-Fi link model (no Zenoh here).

The parts, each behind one small interface so they can be swapped:

- :mod:`.radio` -- propagation (path loss), fading and reception (received
  power against a threshold);
- :mod:`.phy` -- PHY modes: frame airtime and inter-frame spacing for 802.11b
  DSSS and 802.11n HT;
- :mod:`.link` -- the medium access (CSMA/CA DCF on shared channels, per-node
  FIFO queues, unicast retries, broadcast) and the ``LinkModel.step`` that the
  network service calls once per network phase.

Calibrated against the ns-3.44 reference figures measured for this project (docs/network.md;
the contention rows are in benchmarks/data/ns3_contention.csv).
"""

from .link import Delivery, DcfLinkModel, Drop, DropReason, LinkCounters, LinkModel, StepResult
from .phy import PhyMode, dsss, ht_mcs
from .radio import (
    Fading,
    LogDistance,
    NakagamiFading,
    NoFading,
    Propagation,
    RayleighFading,
    Reception,
    ThresholdReception,
)

__all__ = [
    "Delivery", "DcfLinkModel", "Drop", "DropReason", "LinkCounters", "LinkModel", "StepResult",
    "PhyMode", "dsss", "ht_mcs",
    "Fading", "LogDistance", "NakagamiFading", "NoFading", "Propagation", "RayleighFading",
    "Reception", "ThresholdReception",
]

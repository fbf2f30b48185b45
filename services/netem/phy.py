"""PHY modes: frame airtime and the DCF timing constants that go with them.

802.11b DSSS (long preamble, as ns-3's default): 144 us preamble + 48 us PLCP
header at 1 Mb/s, then the MPDU at the data rate; ACK at the data rate (see
``PhyMode.ack_rate_mbps``).
802.11n HT-mixed, 20 MHz, 800 ns guard interval, one stream, 2.4 GHz.
Light-load latency of a 512-byte UDP payload at 11 Mb/s is DIFS + airtime
= 50 + 610.9 us, ns-3 measures 661 us.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# UDP 8 + IPv4 20 + LLC/SNAP 8: bytes the stack adds to an application payload.
NET_OVERHEAD_BYTES = 36
ACK_BYTES = 14


@dataclass(frozen=True)
class PhyMode:
    """One data mode with its MAC timing. Times in nanoseconds."""

    name: str
    rate_mbps: float
    slot_ns: int
    sifs_ns: int
    cw_min: int
    cw_max: int
    mac_header_bytes: int  # MAC header + FCS
    min_rx_dbm: float      # received power needed for this mode [dBm]
    kind: str              # "dsss" or "ht"
    ht_bits_per_symbol: int = 0
    # ns-3 answers a unicast at the highest basic rate not above the data rate
    # (11b: all four DSSS/HR-DSSS rates are mandatory); with an 11 Mb/s ACK the
    # 10-node saturation goodput lands on ns-3's 3.82 Mb/s, a 1 Mb/s ACK gives 3.3.
    ack_rate_mbps: float = 11.0

    @property
    def difs_ns(self) -> int:
        return self.sifs_ns + 2 * self.slot_ns

    def frame_ns(self, mpdu_bytes: int) -> int:
        """Airtime of a frame whose MPDU (header + body + FCS) has ``mpdu_bytes``."""
        if self.kind == "dsss":
            return 192_000 + math.ceil(mpdu_bytes * 8 * 1000 / self.rate_mbps)
        symbols = math.ceil((16 + 8 * mpdu_bytes + 6) / self.ht_bits_per_symbol)
        return 36_000 + 4_000 * symbols

    def data_ns(self, payload_bytes: int) -> int:
        """Airtime of a data frame carrying an application payload of ``payload_bytes``."""
        return self.frame_ns(payload_bytes + NET_OVERHEAD_BYTES + self.mac_header_bytes)

    def _ack_at_ns(self, rate_mbps: float) -> int:
        if self.kind == "dsss":
            return 192_000 + math.ceil(ACK_BYTES * 8 * 1000 / rate_mbps)
        symbols = math.ceil((16 + 8 * ACK_BYTES + 6) / 24)  # legacy 6 Mb/s OFDM ACK
        return 20_000 + 4_000 * symbols

    @property
    def ack_ns(self) -> int:
        return self._ack_at_ns(self.ack_rate_mbps)

    @property
    def eifs_ns(self) -> int:
        """Deferral after a frame that could not be decoded: SIFS + ACK at the lowest rate + DIFS."""
        return self.sifs_ns + self._ack_at_ns(1.0) + self.difs_ns

    @property
    def ack_timeout_ns(self) -> int:
        return self.sifs_ns + self.ack_ns + self.slot_ns


_DSSS_RATES = (1.0, 2.0, 5.5, 11.0)
_HT_NDBPS = (26, 52, 78, 104, 156, 208, 234, 260)
# Received power each HT MCS needs: robust ones share the -82 dBm preamble
# threshold (ns-3 cal250: MCS0/1 cliff at 250 m); MCS7 from ns-3's 140 m.
_HT_MIN_RX_DBM = (-82.0, -82.0, -80.5, -79.0, -77.5, -76.5, -76.2, -75.9)


def dsss(rate_mbps: float = 11.0) -> PhyMode:
    if rate_mbps not in _DSSS_RATES:
        raise ValueError(f"802.11b DSSS rate must be one of {_DSSS_RATES}, got {rate_mbps}")
    return PhyMode(name=f"80211b_DSSS{rate_mbps:g}", rate_mbps=rate_mbps, slot_ns=20_000,
                   sifs_ns=10_000, cw_min=31, cw_max=1023, mac_header_bytes=28,
                   min_rx_dbm=-82.0, kind="dsss")


def ht_mcs(mcs: int = 1) -> PhyMode:
    if not 0 <= mcs < len(_HT_NDBPS):
        raise ValueError(f"802.11n MCS must be 0..7 (one stream), got {mcs}")
    ndbps = _HT_NDBPS[mcs]
    return PhyMode(name=f"80211n_MCS{mcs}", rate_mbps=ndbps / 4.0, slot_ns=9_000, sifs_ns=10_000,
                   cw_min=15, cw_max=1023, mac_header_bytes=30, min_rx_dbm=_HT_MIN_RX_DBM[mcs],
                   kind="ht", ht_bits_per_symbol=ndbps)

"""The launcher's progress display: a bar on a terminal, plain lines elsewhere.

On a terminal two lines are redrawn in place, about once a second::

    paper  [##########----------------]  412.3 / 3000 s  14 %  RTF 0.52  ETA 1h23m  running
    9 UAVs: 6 AUTO sweep, 2 GUIDED track, 1 RTL return | waiting on tracker1 for 3 s

Elsewhere (a pipe, a log file, CI) one plain line is printed every ``plain_every_s``
and on every change of phase. The formatting is pure (:func:`bar_line`,
:func:`fleet_line`); :class:`ProgressDisplay` only decides when and how to print.
Wall-clock figures here are for humans; nothing reads them back.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from dataclasses import dataclass, field

BAR_WIDTH = 28
# The fleet line names the participants the barrier waits on once it has waited this long [s]
# (shorter waits are the ordinary pace of a loaded machine).
SLOW_WAIT_S = 5.0


def human_s(seconds: float) -> str:
    """``75`` -> ``1m15s``; ``5000`` -> ``1h23m``; ``9`` -> ``9s``."""
    s = int(round(max(0.0, seconds)))
    if s >= 3600:
        return f"{s // 3600}h{(s % 3600) // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


@dataclass
class FleetView:
    """What the display knows of the run: the world's last Progress and each UAV's last status."""

    name: str
    bound_s: float
    sim_s: float = 0.0
    rtf: float = 0.0
    phase: str = "starting"
    participants: int = 0
    waiting_on: tuple[str, ...] = ()
    waiting_s: float = 0.0
    lost: tuple[str, ...] = ()
    uavs: dict[int, tuple[str, str]] = field(default_factory=dict)  # uav id -> (mode, mission phase)
    n_uavs: int = 0


def bar_line(v: FleetView, width: int = BAR_WIDTH) -> str:
    frac = min(1.0, v.sim_s / v.bound_s) if v.bound_s > 0 else 0.0
    filled = int(round(frac * width))
    eta = ""
    if v.rtf > 0 and v.phase == "running":
        eta = f"  ETA <= {human_s((v.bound_s - v.sim_s) / v.rtf)}"
    return (f"{v.name}  [{'#' * filled}{'-' * (width - filled)}]  {v.sim_s:.1f} / {v.bound_s:g} s  "
            f"{100 * frac:3.0f} %  RTF {v.rtf:.2f}{eta}  {v.phase}")


def fleet_line(v: FleetView) -> str:
    groups = Counter(v.uavs.values())
    # (A mission phase of 'idle' is a mission layer the GCS drives: the mode says what the UAV does.)
    parts = [f"{n} {mode}" + (f" {phase}" if phase != "idle" else "")
             for (mode, phase), n in sorted(groups.items(), key=lambda kv: (-kv[1], kv[0]))]
    heard = len(v.uavs)
    head = f"{v.n_uavs} UAVs" + (f" ({v.n_uavs - heard} not heard yet)" if heard < v.n_uavs else "")
    line = head + (": " + ", ".join(parts) if parts else "")
    if v.lost:
        line += " | lost: " + ", ".join(v.lost)
    if v.waiting_on and v.waiting_s >= SLOW_WAIT_S:
        line += f" | waiting on {', '.join(v.waiting_on[:4])}{' ...' if len(v.waiting_on) > 4 else ''} " \
                f"for {human_s(v.waiting_s)}"
    return line


class ProgressDisplay:
    """Prints :class:`FleetView` snapshots to ``stream``: redrawn in place on a terminal."""

    def __init__(self, stream=None, tty: bool | None = None, every_s: float = 1.0, plain_every_s: float = 10.0):
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty() if tty is None else tty
        self.every_s = every_s
        self.plain_every_s = plain_every_s
        self._last = -1e9
        self._last_phase: str | None = None
        self._drawn = 0  # lines of the last in-place drawing

    def show(self, v: FleetView, force: bool = False) -> None:
        now = time.monotonic()
        changed = v.phase != self._last_phase
        every = self.every_s if self.tty else self.plain_every_s
        if not (force or changed or now - self._last >= every):
            return
        self._last, self._last_phase = now, v.phase
        lines = [bar_line(v), fleet_line(v)]
        if self.tty:
            up = f"\x1b[{self._drawn - 1}A" if self._drawn > 1 else ""
            self.stream.write("\r" + up + "\n".join("\x1b[2K" + ln for ln in lines))
            self._drawn = len(lines)
        else:
            self.stream.write(" | ".join(lines) + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own, below the bar (which is redrawn after it)."""
        if self.tty and self._drawn:
            self.stream.write("\n")
            self._drawn = 0
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._drawn:
            self.stream.write("\n")
            self._drawn = 0
        self.stream.flush()

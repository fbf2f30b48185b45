"""A participant's progress heartbeat: how the barrier tells a slow process from a dead one.

The world's barrier waits for every participant's report of a tick, however long
that takes. It loses a participant only when the participant's liveliness token
goes (the process died) or when the participant sends no heartbeat for
``barrier.deadline_s`` of wall time (the process is stopped, or hung in its own
code). Slow is not dead: a process on a loaded machine, or busy rendering for a
long tick, keeps beating.

:class:`ProgressHeartbeat` sends one heartbeat per period from a daemon thread,
and only while the process's main thread shows a sign of life since the last
one: its loop advanced (:meth:`ProgressHeartbeat.advance`, or an event taken
with :meth:`ProgressHeartbeat.get`), it used CPU, or it sits waiting for input
in :meth:`ProgressHeartbeat.get`. A SIGSTOPped process sends nothing (no thread
runs); a main thread blocked anywhere else without using CPU sends nothing.

Heartbeats are wall-clock liveness only: nothing in a simulated path reads them.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

log = logging.getLogger("mtst.shared.heartbeat")

PERIOD_S = 1.0
# Main-thread CPU below this over a period is not a sign of life (the thread's own wake-ups).
MIN_CPU_S = 1e-3


def _thread_cpu_clock(ident: int) -> Callable[[], float]:
    """The CPU time of thread ``ident`` [s]; where the OS has no per-thread clock, the process's."""
    try:
        clk = time.pthread_getcpuclockid(ident)
        time.clock_gettime(clk)
        return lambda: time.clock_gettime(clk)
    except (AttributeError, OSError):
        return time.process_time


class ProgressHeartbeat:
    """Calls ``send(busy)`` once per ``period_s`` while the creating thread shows a sign of life.

    ``busy`` is True when the loop advanced or the thread used CPU since the last call, False
    when it only waited for input in :meth:`get`. Create it on the thread whose progress it
    vouches for (the service's main loop), then :meth:`start` it; :meth:`close` stops it.
    An exception from ``send`` is logged once and otherwise ignored (liveness is best effort:
    the barrier's deadline decides).
    """

    def __init__(self, send: Callable[[bool], None], period_s: float = PERIOD_S):
        if not period_s > 0:
            raise ValueError(f"heartbeat period {period_s!r} s: must be > 0")
        self._send = send
        self.period_s = float(period_s)
        self._cpu = _thread_cpu_clock(threading.get_ident())
        self._count = 0
        self._waiting = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._send_failed = False
        self.sent = 0
        # The longest the process was frozen (no thread ran: SIGSTOP, a suspended VM) beyond the
        # heartbeat period [s of wall time], and when it woke from it (time.monotonic()).
        self.frozen_s = 0.0
        self.frozen_until = 0.0

    def advance(self) -> None:
        """The main loop made progress (call it inside long computations too)."""
        self._count += 1

    def get(self, q: "queue.SimpleQueue | queue.Queue"):
        """``q.get()``, counted as waiting for input while it blocks and as progress once it returns."""
        self._waiting = True
        try:
            return q.get()
        finally:
            self._waiting = False
            self._count += 1

    def start(self) -> "ProgressHeartbeat":
        self._thread = threading.Thread(target=self._run, name="heartbeat", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2 * self.period_s)

    def __enter__(self) -> "ProgressHeartbeat":
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.close()

    def beat_due(self, last_count: int, last_cpu: float) -> tuple[bool | None, int, float]:
        """(busy, or None for no sign of life; the count and CPU seen now)."""
        try:
            count, cpu = self._count, self._cpu()
        except OSError:  # the thread has ended: nothing to vouch for
            return None, last_count, last_cpu
        if count != last_count or cpu - last_cpu >= MIN_CPU_S:
            return True, count, cpu
        return (False if self._waiting else None), count, cpu

    def frozen_recently(self, within_s: float = 60.0, min_s: float = 5.0) -> float:
        """How long the process was frozen, if for at least ``min_s`` and no more than ``within_s`` ago; else 0."""
        if self.frozen_s >= min_s and time.monotonic() - self.frozen_until <= within_s:
            return self.frozen_s
        return 0.0

    def _run(self) -> None:
        _, count, cpu = self.beat_due(-1, 0.0)
        t_prev = time.monotonic()
        while not self._stop.wait(self.period_s):
            t = time.monotonic()
            gap, t_prev = t - t_prev - self.period_s, t
            if gap > 2 * self.period_s:  # no thread of the process ran for that long
                self.frozen_s, self.frozen_until = gap, t
            busy, count, cpu = self.beat_due(count, cpu)
            if busy is None:
                continue
            try:
                self._send(busy)
                self.sent += 1
            except Exception as exc:  # noqa: BLE001 - a closing session, a full queue: never fatal
                if not self._send_failed:
                    self._send_failed = True
                    log.warning("heartbeat not sent (further failures are silent): %s", exc)


def world_gone_cause(session, keys, hb: ProgressHeartbeat | None = None, timeout_s: float = 2.0) -> str:
    """Why this process saw the world's liveliness token go: the world ended, or this process was cut off.

    A process frozen for seconds just before (``hb`` saw no thread run: SIGSTOP, a suspended
    machine) was cut off: its Zenoh session lapsed and the barrier dropped it. Otherwise the bus is
    asked for the world's token: still there means this process's link was down, not that the world
    went away.
    """
    frozen = hb.frozen_recently() if hb is not None else 0.0
    if frozen:
        return (f"this process was frozen for {frozen:.0f} s (stopped, or its machine suspended), so its Zenoh "
                "session lapsed: it was cut off from the run and the world went on without it")
    try:
        alive = any(True for _ in session.liveliness().get(keys.world_alive(), timeout=timeout_s))
    except Exception:  # noqa: BLE001 - a closing session: the plain reading
        alive = False
    if alive:
        return ("this process was cut off from the run (its link was down for longer than the Zenoh session "
                "lease) and the world went on without it")
    return "the world server went away"


def publish_counts(session, keys, host: str, counts: dict[str, int], sim_time_ns: int = 0) -> None:
    """Put a process's counts of rejected input (:class:`~shared.messages.Counts`) once, as it ends.

    Best effort: a session already closing is not an error (the counts are in the process's log too).
    """
    from shared import codec, messages as m

    pairs = tuple(sorted((str(k)[:1000], int(v)) for k, v in counts.items()))[:10000]
    try:
        session.put(keys.run_counts(host), codec.encode(m.Counts(host=host, sim_time_ns=max(0, sim_time_ns),
                                                                 counts=pairs)))
    except Exception as exc:  # noqa: BLE001
        log.warning("counts of rejected input not sent: %s", exc)


def declare_heartbeat(session, keys, host: str, participants, period_s: float = PERIOD_S) -> ProgressHeartbeat:
    """A started :class:`ProgressHeartbeat` putting :class:`~shared.messages.Heartbeat` on ``keys.heartbeat(host)``.

    Call it on the service's main-loop thread; ``session`` is an open Zenoh session.
    """
    from shared import codec, messages as m

    pub = session.declare_publisher(keys.heartbeat(host))
    names = tuple(participants)
    hb: ProgressHeartbeat

    def send(busy: bool) -> None:
        pub.put(codec.encode(m.Heartbeat(host=host, participants=names, busy=busy, beat=hb.sent)))

    hb = ProgressHeartbeat(send, period_s)
    return hb.start()

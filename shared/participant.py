"""One participant runtime: what every service process of a run does with the bus besides its own work.

A :class:`Participant` lives on an open Zenoh session (:func:`shared.bus.open_session`) and holds:

* **subscriptions** (:meth:`Participant.subscribe`): each sample on a key is decoded into its
  message model (:func:`shared.codec.decode`, which validates it) in Zenoh's thread and queued;
  its handler runs on the participant's own thread, in arrival order, so the service's state is
  only ever touched from one thread. A sample that fails to decode is counted per key
  (``malformed``, published at the end as ``malformed:<key>`` in the process's counts) and
  logged the first time only;
* **the run's end**: a valid ``run/end`` from the world (kept as :attr:`Participant.end`; a
  malformed one is counted like any other and ends nothing), a stop request (:meth:`Participant.stop`, e.g.
  from a signal handler), or the world's liveliness token going away (the cause named by
  :func:`shared.heartbeat.world_gone_cause`: the world ended, or this process was cut off);
* **liveliness and the progress heartbeat** (:meth:`Participant.start`): a token per
  barrier participant this process carries, declared after every subscription is in place, and
  the heartbeat thread that tells the world this process still advances
  (:func:`shared.heartbeat.declare_heartbeat`);
* **the loop** (:meth:`Participant.run`): wait for the next event, hand it to its handler, then
  call the service's ``after_each`` (e.g. step every tick that is ready), until the run ends;
* **the close** (:meth:`Participant.close`): the process's counts of rejected input, then the
  heartbeat, the tokens and the subscriptions go, in that order.

Nothing here reads the simulation: which tick a message belongs to is the handler's business.
"""

from __future__ import annotations

import logging
import queue
from typing import Callable, Iterable

import zenoh

from shared import codec, messages as m
from shared.heartbeat import ProgressHeartbeat, declare_heartbeat, publish_counts, world_gone_cause

log = logging.getLogger("mtst.shared.participant")

STOP = ("stop",)


class Participant:
    """One process's part in a run; see the module docstring.

    ``host``: the process's name on the bus (its heartbeat and counts key). ``events``: the queue
    the subscriptions feed (a service may put its own ``("stop",)`` there, e.g. from a signal
    handler); ``malformed``: the dict that counts rejected input per key (a service may count its
    own rejections, e.g. inside radio packets, in the same dict).
    """

    def __init__(self, session, keys, host: str, events: "queue.SimpleQueue | None" = None,
                 malformed: dict[str, int] | None = None):
        self.session = session
        self.keys = keys
        self.host = host
        self.events: queue.SimpleQueue = events if events is not None else queue.SimpleQueue()
        self.malformed: dict[str, int] = malformed if malformed is not None else {}
        self.hb: ProgressHeartbeat | None = None
        self.end = None  # the world's RunEnd, once the loop ended on it
        self._subs: list = []
        self._tokens: list = []

    # ----- what a service declares -----
    def subscribe(self, key: str, model, handler: Callable,
                  decode: Callable[[bytes], object] | None = None) -> None:
        """Decode every sample on ``key`` as ``model`` and call ``handler(message)`` on the
        participant's thread; a sample that does not decode is counted under its key.

        ``decode(payload)``, when given, replaces ``codec.decode(model, payload)`` (e.g. to read
        only this process's entries of a fleet-wide message); it raises
        :class:`shared.codec.DecodeError` for input it rejects and runs in Zenoh's thread."""
        dec = decode if decode is not None else (lambda payload: codec.decode(model, payload))

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                self.events.put((handler, dec(sample.payload.to_bytes())))
            except codec.DecodeError as exc:
                self.events.put(("bad", str(sample.key_expr), exc))

        self._subs.append(self.session.declare_subscriber(key, on_sample))

    def start(self, phase, participants: Iterable[str], heartbeat_host: str | None = None) -> None:
        """Watch the run's end and the world's token, start the heartbeat and declare the
        liveliness token of each barrier participant (``phase``) this process carries. Call it
        after every :meth:`subscribe`: the world counts a participant in from its token on.
        ``heartbeat_host``: the heartbeat's key when it is not ``host`` (a one-UAV agent process
        beats as its node, ``uav<i>``, as the bus's access rules expect)."""
        k = self.keys
        names = list(participants)
        self._subs.append(self.session.declare_subscriber(k.run_end(), self._on_end))
        self._subs.append(self.session.liveliness().declare_subscriber(k.world_alive(), self._on_world))
        self.hb = declare_heartbeat(self.session, k, heartbeat_host or self.host, names)
        self._tokens = [self.session.liveliness().declare_token(k.participant_token(phase, n)) for n in names]

    def stop(self) -> None:
        """End :meth:`run` after the event it is handling (thread-safe; signal handlers may call it)."""
        self.events.put(STOP)

    # ----- the loop -----
    def run(self, after_each: Callable[[], None] | None = None) -> int:
        """Handle events until the run ends: 0 on ``run/end`` or :meth:`stop`, 1 when the world's
        token went away. ``after_each()`` runs after every handled message or malformed count."""
        while True:
            ev = self.hb.get(self.events) if self.hb is not None else self.events.get()
            tag = ev[0]
            if callable(tag):
                tag(ev[1])
            elif tag == "bad":
                self.count_malformed(ev[1], ev[2])
            elif tag == "world_gone":
                log.error("%s; exiting", world_gone_cause(self.session, self.keys, self.hb))
                return 1
            elif tag == "end":
                self.end = ev[1]
                return 0
            elif tag == "stop":
                return 0
            if after_each is not None:
                after_each()

    def count_malformed(self, key: str, exc) -> None:
        self.malformed[key] = self.malformed.get(key, 0) + 1
        if self.malformed[key] == 1:
            log.error("malformed message on %s (further ones are only counted): %s", key, exc)

    def close(self, counts: dict[str, int] | None = None, sim_time_ns: int = 0) -> None:
        """Publish the process's counts of rejected input (``malformed:<key>`` and ``counts``), then
        stop the heartbeat and undeclare the tokens and subscriptions."""
        allc = {f"malformed:{key}": n for key, n in self.malformed.items()}
        allc.update(counts or {})
        publish_counts(self.session, self.keys, self.host, allc, sim_time_ns)
        if self.hb is not None:
            self.hb.close()
        for tok in self._tokens:
            tok.undeclare()
        for s in self._subs:
            s.undeclare()

    # ----- the run's end -----
    def _on_end(self, sample: zenoh.Sample) -> None:
        try:
            self.events.put(("end", codec.decode(m.RunEnd, sample.payload.to_bytes())))
        except codec.DecodeError as exc:  # a rogue's run/end: counted, the run goes on
            self.events.put(("bad", str(sample.key_expr), exc))

    def _on_world(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self.events.put(("world_gone",))

"""Exact-stamp synchronisation of a node's input topics, with rejection of out-of-order and stale inputs.

The simulator stamps every message of tick k with the same sim time, so a controller runs once per
tick when it holds one message with that stamp on each of its topics. :class:`StampSync` collects
messages by stamp and calls back with the complete set; it drops incomplete sets older than a
complete one (a lost message in realtime mode) and bounds the number of pending stamps.

Faults (only when the owner passes ``on_reject`` / ``on_faulted``)
------------------------------------------------------------------
* **Out-of-order stamps.** A message whose stamp is not after the last tick already answered (a
  duplicate, a straggler, a clock that went backwards), or a second message for the same pending tick
  on one topic, is *rejected*: ``on_reject(topic, stamp_ns, reason)`` (the reason does not contain
  the stamps, so that a repeating problem reads the same; :attr:`StampSync.last_complete` has the
  last tick answered). The topic then holds the fault
  until it delivers a valid message again.
* **Stale topics.** A topic that delivered nothing for more than ``input_timeout`` wall seconds (counted
  from the first message on any topic) is *stale*.
* A pending tick that lacks only topics holding a fault or stale, and has waited :data:`FAULT_GRACE`
  wall seconds (the valid message may still be on its way: a fault that came before the tick's own
  message, or a topic that is just coming back, must not spoil it), is answered as a *faulted tick*:
  ``on_faulted(stamp_ns, msgs, {topic: reason})``. In lockstep this is what lets the controller
  answer a tick with a mis-stamped message, or with a dead sensor topic, with a safe command, so the
  run goes on.

The grace and staleness rules need a clock tick when no message arrives: the owner calls
:meth:`StampSync.poll` from a timer.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

from biped_core.layout import Topic

from .stamps import ns_from_stamp
from .topics import create_subscription

#: Wall seconds a pending tick waits for the message of a topic that holds a fault before it is
#: answered as a faulted tick.
FAULT_GRACE = 0.02


class StampSync:
    """Subscribe to ``topics`` and call ``callback(stamp_ns, {topic name: msg})`` once per complete stamp.

    Parameters
    ----------
    node : rclpy.node.Node
    topics : sequence of Topic
        Topics of the table; every one must carry a ``header``.
    callback : callable
        ``callback(stamp_ns, msgs)``; ``msgs`` maps each topic name to its message of that stamp.
    max_pending : int
        Incomplete stamps kept at most (the oldest is dropped first). Default 32.
    on_reject : callable, optional
        ``on_reject(topic, stamp_ns, reason)`` for an out-of-order message. Without it such messages are
        dropped silently (and no faults are tracked).
    on_faulted : callable, optional
        ``on_faulted(stamp_ns, msgs, faults)`` for a tick answered without some topics (``msgs`` holds
        the topics that delivered, ``faults`` maps the others to the reason).
    input_timeout : float, optional
        Wall seconds after which a silent topic is stale (None: never).
    clock : callable
        Wall clock in seconds (default ``time.monotonic``).
    best_effort : bool
        Subscribe best effort (a lost message is skipped; its tick is never complete and is dropped
        after ``max_pending`` newer ones) instead of reliable.
    fast_decode : bool
        Subscribe raw and hand on read-only views decoded from the CDR bytes
        (:func:`biped_ros.topics.create_subscription`); the controller nodes do.

    Attributes
    ----------
    dropped : int
        Incomplete stamps dropped so far.
    out_of_order : dict
        ``{topic: messages rejected for their stamp}``.
    last_complete : int or None
        Stamp (ns) of the last tick answered (complete or faulted).
    """

    def __init__(
        self,
        node,
        topics: Sequence[Topic],
        callback: Callable[[int, dict], None],
        max_pending: int = 32,
        *,
        on_reject: Callable[[str, int, str], None] | None = None,
        on_faulted: Callable[[int, dict, dict], None] | None = None,
        input_timeout: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        best_effort: bool = False,
        fast_decode: bool = False,
    ):
        self._names = tuple(t.name for t in topics)
        self._callback = callback
        self._max_pending = int(max_pending)
        self._pending: dict[int, dict] = {}
        self._created: dict[int, float] = {}
        self.last_complete: int | None = None
        self.dropped = 0
        self.out_of_order = {name: 0 for name in self._names}
        self._on_reject = on_reject
        self._on_faulted = on_faulted
        self._timeout = input_timeout
        self._clock = clock
        self._held: dict[str, str] = {}  # topic -> reason of its last rejected message
        self._last_arrival: dict[str, float] = {}
        self._armed_at: float | None = None
        #: During ``on_faulted``: the missing topics that are stale (the others hold a rejected message).
        self.stale_faults: set[str] = set()
        self.subscriptions = [
            create_subscription(node, t, self._make_handler(t.name), best_effort=best_effort, fast_decode=fast_decode) for t in topics
        ]

    @property
    def topic_names(self) -> tuple[str, ...]:
        return self._names

    def _make_handler(self, name: str):
        def handler(msg):
            self._add(name, msg)

        return handler

    # --- staleness ------------------------------------------------------------------------------------

    def silence(self, now: float | None = None) -> dict[str, float]:
        """``{topic: wall seconds since its last message}`` (from the first message on any topic; empty before)."""
        if self._armed_at is None:
            return {}
        now = self._clock() if now is None else now
        return {n: now - self._last_arrival.get(n, self._armed_at) for n in self._names}

    def stale_topics(self, now: float | None = None) -> dict[str, float]:
        """Topics silent for more than ``input_timeout``: ``{topic: seconds of silence}``."""
        if self._timeout is None:
            return {}
        return {n: s for n, s in self.silence(now).items() if s > self._timeout}

    # --- messages -------------------------------------------------------------------------------------

    def _add(self, name: str, msg) -> None:
        now = self._clock()
        if self._armed_at is None:
            self._armed_at = now
        self._last_arrival[name] = now
        ns = ns_from_stamp(msg.header.stamp)
        reason = None
        if self.last_complete is not None and ns <= self.last_complete:
            reason = "stamp not after the last tick answered (out of order or duplicate)"
        elif name in self._pending.get(ns, {}):
            reason = "a second message with the stamp of a pending tick (duplicate)"
        if reason is not None:
            self.out_of_order[name] += 1
            if self._on_reject is None:
                return  # legacy behaviour: a duplicate or a straggler is dropped silently
            self._held[name] = reason
            self._on_reject(name, ns, reason)
            self.poll(now)
            return
        self._held.pop(name, None)
        slot = self._pending.get(ns)
        if slot is None:
            slot = self._pending[ns] = {}
            self._created[ns] = now
        slot[name] = msg
        if len(slot) == len(self._names):
            self._complete(ns, None)
        else:
            if len(self._pending) > self._max_pending:
                oldest = min(self._pending)
                self._discard(oldest)
                self.dropped += 1
            self.poll(now)

    def _discard(self, ns: int) -> dict:
        self._created.pop(ns, None)
        return self._pending.pop(ns)

    def _complete(self, ns: int, faults: dict | None) -> None:
        slot = self._discard(ns)
        stale = [k for k in self._pending if k < ns]
        for k in stale:
            self._discard(k)
        self.dropped += len(stale)
        self.last_complete = ns
        if faults:
            for name in faults:
                self._held.pop(name, None)
            assert self._on_faulted is not None
            try:
                self._on_faulted(ns, slot, faults)
            finally:
                self.stale_faults.clear()
        else:
            self._callback(ns, slot)

    def poll(self, now: float | None = None) -> None:
        """Answer the newest pending tick as faulted if the fault rules allow it (call from a timer)."""
        if self._on_faulted is None or not self._pending:
            return
        now = self._clock() if now is None else now
        ns = max(self._pending)
        if now - self._created[ns] < FAULT_GRACE:
            return
        stale = self.stale_topics(now)
        slot = self._pending[ns]
        missing = [n for n in self._names if n not in slot]
        if not all(n in self._held or n in stale for n in missing):
            return
        faults = {}
        for n in missing:
            if n in self._held:
                faults[n] = self._held[n]
            else:
                faults[n] = f"no message for more than {self._timeout:g} s (stale)"
                self.stale_faults.add(n)
        self._complete(ns, faults)

"""Exact-stamp synchronisation of a node's input topics: :class:`biped_core.controller_shell.StampCollector`
bound to subscriptions (see there for the rules on out-of-order and stale inputs)."""

from __future__ import annotations

import time
from typing import Callable, Sequence

from biped_core.controller_shell import FAULT_GRACE, StampCollector
from biped_core.layout import Topic

from .stamps import ns_from_stamp
from .topics import create_subscription

__all__ = ["FAULT_GRACE", "StampSync"]


class StampSync(StampCollector):
    """Subscribe to ``topics`` and call ``callback(stamp_ns, {topic name: msg})`` once per complete stamp.

    Parameters
    ----------
    node : rclpy.node.Node
    topics : sequence of Topic
        Topics of the table; every one must carry a ``header``.
    callback, max_pending, on_reject, on_faulted, input_timeout, clock
        As :class:`~biped_core.controller_shell.StampCollector`.
    best_effort : bool
        Subscribe best effort (a lost message is skipped; its tick is never complete and is dropped
        after ``max_pending`` newer ones) instead of reliable.
    fast_decode : bool
        Subscribe raw and hand on read-only views decoded from the CDR bytes
        (:func:`biped_ros.topics.create_subscription`).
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
        super().__init__(
            [t.name for t in topics], callback, max_pending, on_reject=on_reject, on_faulted=on_faulted, input_timeout=input_timeout, clock=clock
        )
        self.subscriptions = [
            create_subscription(node, t, self._make_handler(t.name), best_effort=best_effort, fast_decode=fast_decode) for t in topics
        ]

    def _make_handler(self, name: str):
        def handler(msg):
            self.add(name, ns_from_stamp(msg.header.stamp), msg)

        return handler

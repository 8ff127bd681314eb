"""Subscriptions that know who sent each message: the publisher GID that rclpy does not hand on.

rclpy's message info (``source_timestamp``, sequence numbers) leaves out ``rmw_message_info_t.
publisher_gid``, and the EventsExecutor takes messages in C++. So a :class:`PinnedSubscription` is two
readers of the same topic and QoS in the node:

* a *data* reader made with rclpy's own binding but not given to the executor, from which
  :meth:`PinnedSubscription.drain` takes every sample with ``rcl_take_serialized_message`` (through
  ``ctypes`` on the ``librcl`` rclpy loaded), getting the bytes and the writer's GID;
* a *wake-up* subscription (raw, its bytes unused) whose callback drains the data reader, and whose
  ``matched`` event reports a publisher joining or leaving the topic (the graph event of
  :class:`biped_core.pinning.PublisherPins`).

Each sample arrives at both readers from the same receive thread; if the wake-up runs before the data
reader has the sample, a task of the node's executor drains again, and again, until the sample is there
(or :data:`OWED_GIVE_UP` passed: lost at the data reader), so that a node whose loop stays in the
executor (:func:`biped_ros.spin.spin_for`) is not held up; the node's loop may also drain
(:meth:`PinnedInputs.poll`): a sample is never left behind. The data reader creates before the wake-up
one, so Fast DDS, which serves a participant's readers in creation order, normally delivers to it first.

One reader per topic instead (a ``rclpy.waitable.Waitable`` over the data reader, taken by the executor)
was tried and measured: the EventsExecutor runs a task for every event of a waitable, and per message that
costs more than the second reader (``bench/bench_pinned.py --one-reader``, ``docs/speed.md``).
"""

from __future__ import annotations

import ctypes
import os
import sys
import time
from typing import Callable

from biped_core.layout import Topic

from .topics import message_class, qos

#: ``RCL_RET_OK``.
_OK = 0
#: Wall s after which an owed sample is given up (it was lost at the data reader: best effort).
OWED_GIVE_UP = 0.05
#: Keep-last depth of both readers of a pinned input. A keyless topic's reader history is shared by all
#: its writers, so a foreign writer at the tick rate that lags and then bursts (the rogue of the intrusion
#: tests answers every /gait/phase it hears, up to its own backlog of 10) could push the pinned writer's
#: sample of the current tick out of a depth-10 history before it is taken: the tick would never be
#: answered (a 50-step default run with that rogue fell into a lockstep timeout at step 33 on the loaded
#: machine). 50 keeps room for the pinned writer's samples behind several such bursts.
PINNED_DEPTH = 50
#: Wall s: the spin timeout of a node's loop while a sample is owed.
OWED_POLL = 5e-4


class _Alloc(ctypes.Structure):
    _fields_ = [(n, ctypes.c_void_p) for n in ("allocate", "deallocate", "reallocate", "zero_allocate", "state")]


class _Bytes(ctypes.Structure):  # rcutils_uint8_array_t (= rcl_serialized_message_t)
    _fields_ = [("buffer", ctypes.POINTER(ctypes.c_uint8)), ("buffer_length", ctypes.c_size_t),
                ("buffer_capacity", ctypes.c_size_t), ("allocator", _Alloc)]  # fmt: skip


class _Gid(ctypes.Structure):  # rmw_gid_t (RMW_GID_STORAGE_SIZE 16 in Jazzy)
    _fields_ = [("implementation_identifier", ctypes.c_char_p), ("data", ctypes.c_uint8 * 16)]


class _Info(ctypes.Structure):  # rmw_message_info_t
    _fields_ = [("source_timestamp", ctypes.c_int64), ("received_timestamp", ctypes.c_int64),
                ("publication_sequence_number", ctypes.c_uint64), ("reception_sequence_number", ctypes.c_uint64),
                ("publisher_gid", _Gid), ("from_intra_process", ctypes.c_bool)]  # fmt: skip


class PinningUnavailable(RuntimeError):
    """The rcl library of this rclpy could not be bound (publisher pinning needs it)."""


_LIB = None


def _rcl():
    global _LIB
    if _LIB is None:
        libdir = os.path.join(sys.prefix, "lib")
        try:
            rcl = ctypes.CDLL(os.path.join(libdir, "librcl.so"))
            cu = ctypes.CDLL(os.path.join(libdir, "librcutils.so"))
        except OSError as err:
            raise PinningUnavailable(f"cannot load librcl/librcutils from {libdir}: {err} (publisher pinning needs them)") from None
        rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Bytes), ctypes.POINTER(_Info), ctypes.c_void_p]
        rcl.rcl_take_serialized_message.restype = ctypes.c_int
        cu.rcutils_get_default_allocator.restype = _Alloc
        cu.rcutils_uint8_array_init.argtypes = [ctypes.POINTER(_Bytes), ctypes.c_size_t, ctypes.POINTER(_Alloc)]
        cu.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Bytes)]
        _LIB = (rcl, cu)
    return _LIB


class PinnedSubscription:
    """``callback(msg, gid)`` for every message of ``topic``, with the GID of its publisher.

    Parameters
    ----------
    node : rclpy.node.Node
    topic : Topic
    callback : callable
        ``callback(msg, gid bytes)``.
    decode : callable
        ``decode(raw bytes) -> message``.
    on_graph : callable, optional
        ``on_graph()`` when a publisher matches or unmatches (the ``matched`` event).
    best_effort : bool
    clock : callable
        Wall clock, s (for :data:`OWED_GIVE_UP`).

    Attributes
    ----------
    wakeup : rclpy Subscription
        The executor's subscription (its ``get_publisher_count`` counts the matched publishers).
    """

    def __init__(self, node, topic: Topic, callback: Callable, decode: Callable, *, on_graph: Callable | None = None,
                 best_effort: bool = False, clock: Callable[[], float] = time.monotonic):  # fmt: skip
        from rclpy.event_handler import SubscriptionEventCallbacks
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.type_support import check_for_type_support

        self._rcl, cu = _rcl()
        cls = message_class(topic.msg_type)
        check_for_type_support(cls)
        profile = qos(PINNED_DEPTH, best_effort=best_effort)
        with node.handle:
            self._data = _rclpy.Subscription(node.handle, cls, topic.name, profile.get_c_qos_profile())
        with self._data:
            self._ptr = ctypes.c_void_p(self._data.pointer)
        self._buf, self._info = _Bytes(), _Info()
        self._take_args = (self._ptr, ctypes.byref(self._buf), ctypes.byref(self._info), None)  # built once: a take per message
        self._gid = self._info.publisher_gid.data
        alloc = cu.rcutils_get_default_allocator()
        if cu.rcutils_uint8_array_init(ctypes.byref(self._buf), 1024, ctypes.byref(alloc)) != _OK:
            raise PinningUnavailable("cannot allocate the serialized-message buffer")
        self._cu = cu
        self._callback, self._decode, self._clock, self._node = callback, decode, clock, node
        self.topic = topic
        self._balance = 0  # wake-ups minus samples taken
        self._owed_since = 0.0
        events = SubscriptionEventCallbacks(matched=(lambda _info: on_graph())) if on_graph else None
        self.wakeup = node.create_subscription(cls, topic.name, self._on_wakeup, profile, raw=True, event_callbacks=events)

    def get_publisher_count(self) -> int:
        """Publishers matched by both readers (a sample reaches the data reader only once it matched)."""
        with self._data:
            data = self._data.get_publisher_count()
        return min(data, self.wakeup.get_publisher_count())

    @property
    def owed(self) -> int:
        """Wake-ups whose sample the data reader did not hand on yet (0: nothing pending)."""
        return max(0, self._balance)

    def _on_wakeup(self, _raw) -> None:
        self._balance += 1
        if self._balance == 1:
            self._owed_since = self._clock()
        self.drain()
        if self._balance > 0:
            self._retry_soon()

    def _retry_soon(self) -> None:
        executor = self._node.executor
        if executor is not None:
            executor.create_task(self._retry)

    def _retry(self) -> None:
        """The owed sample is in flight to the data reader (served by the same receive thread): take it."""
        self.drain()
        if self._balance > 0:
            self._retry_soon()

    def drain(self) -> int:
        """Take every sample the data reader holds and hand it on; returns how many."""
        n = 0
        take, args, buf, gid = self._rcl.rcl_take_serialized_message, self._take_args, self._buf, self._gid
        while take(*args) == _OK:
            n += 1
            self._callback(self._decode(ctypes.string_at(buf.buffer, buf.buffer_length)), bytes(gid))
        # negative: samples taken ahead of their own wake-ups (which will then find nothing)
        self._balance -= n
        if self._balance > 0 and self._clock() - self._owed_since > OWED_GIVE_UP:
            self._balance = 0  # lost at the data reader (best effort): nothing will come
        return n

    def destroy(self, node) -> None:
        node.destroy_subscription(self.wakeup)
        self._data.destroy_when_not_in_use()
        self._cu.rcutils_uint8_array_fini(ctypes.byref(self._buf))


class PinnedInputs:
    """A node's control-loop inputs, pinned to one publisher per topic (:class:`biped_core.pinning.PublisherPins`).

    Parameters
    ----------
    node : rclpy.node.Node
    topics : sequence of Topic
    handler : callable
        ``handler(topic name, msg)`` for each accepted message.
    expected : mapping
        ``{topic name: node name}`` of the publishers to pin.
    allow_sole : bool
        Pin a topic's only publisher when the expected node does not publish it (the controllers: test
        drivers and replay tools stand in for the simulator).
    best_effort : bool
    clock : callable
        Wall clock, s (of the diagnostics rate limit).

    ERROR events (a foreign publisher in the graph, a dropped message) are logged (throttled) and
    published on ``/diagnostics`` as the status ``'<node>: publisher pinning'`` with the counts as
    values (nothing is published there while no intrusion happened; the publisher exists from the start,
    so that the readers of ``/diagnostics`` have matched it when one happens).
    """

    def __init__(self, node, topics, handler: Callable, *, expected, allow_sole: bool, best_effort: bool = False,
                 clock: Callable[[], float] = time.monotonic):  # fmt: skip
        from biped_core.pinning import PublisherPins

        from biped_bag.cdr import decoder
        from .diagnostics import DiagnosticsReporter

        self._node = node
        self._reporter = DiagnosticsReporter(node, f"{node.get_name()}: publisher pinning", ", ".join(expected), 1.0, clock)
        self.pins = PublisherPins(expected, self._lookup, self._on_event, allow_sole=allow_sole)
        self.subs = []
        for t in topics:
            cls = message_class(t.msg_type)
            fast = decoder(t.msg_type, cls)
            decode = fast or (lambda raw, cls=cls: _deserialize(raw, cls))
            accept, name = self.pins.accept, t.name

            def on_msg(msg, gid, name=name, accept=accept):
                if accept(name, gid):
                    handler(name, msg)

            self.subs.append(PinnedSubscription(node, t, on_msg, decode, on_graph=lambda name=name: self.pins.update(name),
                                                best_effort=best_effort, clock=clock))  # fmt: skip

    @property
    def wakeups(self) -> list:
        """The executor's subscriptions (for matching checks and QoS)."""
        return [s.wakeup for s in self.subs]

    def _lookup(self, topic: str):
        return [(i.node_name, bytes(i.endpoint_gid)[:16]) for i in self._node.get_publishers_info_by_topic(topic)]

    def _on_event(self, level: str, topic: str, message: str) -> None:
        log = self._node.get_logger()
        if level != "ERROR":
            log.info(message)
            return
        log.error(message, throttle_duration_sec=1.0)
        from .diagnostics import ERROR

        self._reporter.update(ERROR, message, self._values(), 0)

    def _values(self) -> dict:
        values = {"dropped": self.pins.dropped}
        for t, by_node in self.pins.foreign_messages.items():
            for who, n in by_node.items():
                values[f"dropped {t} from {who}"] = n
        for t, pubs in self.pins.foreign_publishers.items():
            if pubs:
                values[f"foreign publishers of {t}"] = ", ".join(sorted(pubs))
        return values

    def pin(self) -> None:
        """Pin every topic from the graph as it is now (the simulator: when the graph is complete)."""
        for t in self.pins.expected:
            self.pins.update(t)

    def poll(self) -> bool:
        """Hand on the samples the wake-ups missed (an empty take costs a few us); True while some are
        still owed (the caller then polls again soon)."""
        owed = False
        for s in self.subs:
            s.drain()
            owed = owed or bool(s.owed)
        return owed

    def heartbeat(self) -> None:
        self._reporter.heartbeat(self._values)

    def destroy(self) -> None:
        for s in self.subs:
            s.destroy(self._node)
        self.subs = []


def _deserialize(raw: bytes, cls):
    from rclpy.serialization import deserialize_message

    return deserialize_message(raw, cls)

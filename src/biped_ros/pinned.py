"""Subscriptions that know who sent each message: the publisher GID that rclpy does not hand on.

rclpy's message info (``source_timestamp``, sequence numbers) leaves out ``rmw_message_info_t.
publisher_gid``, and the EventsExecutor takes the messages of its subscriptions in C++. So a
:class:`PinnedSubscription` is ONE reader of the topic, made with rclpy's own binding but handed to the
executor as a :class:`rclpy.waitable.Waitable` rather than as a subscription: the executor registers its
new-message callback on the reader as it does for a subscription, and when a sample is there it calls
the waitable's ``take_data``, which takes every sample the reader holds with
``rcl_take_serialized_message`` (through ``ctypes`` on the ``librcl`` rclpy loaded), getting the bytes
and the writer's GID, and hands each one on. A ``matched`` event handler on the same reader reports a
publisher joining or leaving the topic (the graph event of :class:`biped_core.pinning.PublisherPins`).

Each message reaches the node once (one DDS reader, one history, one wake-up of the executor): the
transport cost of a plain raw subscription plus the take through ``ctypes``.
"""

from __future__ import annotations

import ctypes
import os
import sys
import time
from typing import Callable

from rclpy.waitable import NumberOfEntities, Waitable

from biped_core.layout import Topic

from .topics import message_class, qos

#: ``RCL_RET_OK``.
_OK = 0
#: Keep-last depth of the reader of a pinned input. A keyless topic's reader history is shared by all
#: its writers, so a foreign writer at the tick rate that lags and then bursts (the rogue of the intrusion
#: tests answers every /gait/phase it hears, up to its own backlog of 10) could push the pinned writer's
#: sample of the current tick out of a depth-10 history before it is taken: the tick would never be
#: answered (a 50-step default run with that rogue fell into a lockstep timeout at step 33 on the loaded
#: machine). 50 keeps room for the pinned writer's samples behind several such bursts.
PINNED_DEPTH = 50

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


class PinnedSubscription(Waitable):
    """``callback(msg, gid)`` for every message of ``topic``, with the GID of its publisher.

    A waitable of the node (:class:`rclpy.waitable.Waitable`, added by the constructor) holding one rcl
    subscription; works with the EventsExecutor and rclpy's wait-set executors alike.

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

    Attributes
    ----------
    topic_name : str
        The reader's topic.
    qos_profile : rclpy.qos.QoSProfile
        The reader's QoS.
    """

    def __init__(self, node, topic: Topic, callback: Callable, decode: Callable, *, on_graph: Callable | None = None,
                 best_effort: bool = False):  # fmt: skip
        from rclpy.event_handler import EventHandler, QoSSubscriptionEventType
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.type_support import check_for_type_support

        super().__init__(node.default_callback_group)
        self._rcl, cu = _rcl()
        cls = message_class(topic.msg_type)
        check_for_type_support(cls)
        self.qos_profile = qos(PINNED_DEPTH, best_effort=best_effort)
        with node.handle:
            self._data = _rclpy.Subscription(node.handle, cls, topic.name, self.qos_profile.get_c_qos_profile())
        with self._data:
            self._ptr = ctypes.c_void_p(self._data.pointer)
            self.topic_name = self._data.get_topic_name()
        self._buf, self._info = _Bytes(), _Info()
        self._take_args = (self._ptr, ctypes.byref(self._buf), ctypes.byref(self._info), None)  # built once: a take per message
        self._gid = self._info.publisher_gid.data
        alloc = cu.rcutils_get_default_allocator()
        if cu.rcutils_uint8_array_init(ctypes.byref(self._buf), 1024, ctypes.byref(alloc)) != _OK:
            raise PinningUnavailable("cannot allocate the serialized-message buffer")
        self._cu = cu
        self._callback, self._decode = callback, decode
        self.topic = topic
        self._index = None
        self._entities = NumberOfEntities(num_subs=1)
        self._matched = None
        if on_graph is not None:
            self._matched = EventHandler(callback_group=node.default_callback_group, callback=lambda _info: on_graph(),
                                         event_type=QoSSubscriptionEventType.RCL_SUBSCRIPTION_MATCHED, parent_impl=self._data)  # fmt: skip
            node.add_waitable(self._matched)
        node.add_waitable(self)

    def get_publisher_count(self) -> int:
        """Publishers matched by the reader."""
        with self._data:
            return self._data.get_publisher_count()

    # --- the Waitable API (what the executor calls) -----------------------------------------------------

    def get_num_entities(self):
        return self._entities

    def add_to_wait_set(self, wait_set) -> None:
        with self._data:
            self._index = wait_set.add_subscription(self._data)

    def is_ready(self, wait_set) -> bool:
        return self._index is not None and wait_set.is_ready("subscription", self._index)

    def take_data(self) -> None:
        # the samples are handed on here, at once: the EventsExecutor runs ``execute`` as a task at its
        # next turn, which would delay each message by one spin
        self.drain()

    async def execute(self, _taken) -> None:
        return None

    def __enter__(self):
        self._data.__enter__()

    def __exit__(self, t, v, tb):
        self._data.__exit__(t, v, tb)

    # ----------------------------------------------------------------------------------------------------

    def drain(self) -> int:
        """Take every sample the reader holds and hand it on; returns how many."""
        n = 0
        take, args, buf, gid = self._rcl.rcl_take_serialized_message, self._take_args, self._buf, self._gid
        while take(*args) == _OK:
            n += 1
            self._callback(self._decode(ctypes.string_at(buf.buffer, buf.buffer_length)), bytes(gid))
        return n

    def destroy(self, node) -> None:
        node.remove_waitable(self)
        if self._matched is not None:
            node.remove_waitable(self._matched)
            self._matched.destroy()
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
                                                best_effort=best_effort))  # fmt: skip

    @property
    def readers(self) -> list:
        """The input readers (:class:`PinnedSubscription`: ``topic_name``, ``qos_profile``, ``get_publisher_count``)."""
        return list(self.subs)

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

    def heartbeat(self) -> None:
        self._reporter.heartbeat(self._values)

    def destroy(self) -> None:
        for s in self.subs:
            s.destroy(self._node)
        self.subs = []


def _deserialize(raw: bytes, cls):
    from rclpy.serialization import deserialize_message

    return deserialize_message(raw, cls)

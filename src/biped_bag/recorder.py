"""The ``recorder`` node: record every topic of the graph into a rosbag2-layout MCAP bag.

Command line (console script ``biped-recorder``, or ``python -m biped_bag.recorder``)::

    biped-recorder --bag DIR [--topics T [T ...]] [--exclude REGEX] [--include-hidden]
                   [--compression {zstd,lz4,none}] [--chunk-size BYTES] [--flush-period S]
                   [--depth N] [--poll-period S] [--no-parameter-snapshot] [--snapshot-timeout S]
                   [--use-sim-time] [--max-duration S] [--executor {events,single}] [--stats]
                   [--foxglove [PORT] [--foxglove-host HOST] [--max-rate HZ]] [--ros-args ...]

``DIR`` must not exist (or be empty). The node is called ``recorder`` (``--ros-args -r __node:=NAME``
renames it). It stops and finalizes the bag on SIGINT or SIGTERM (or after ``--max-duration``); exit
status 0 then, 2 for a bad argument or an existing ``DIR``.

What it does
------------
* Polls the graph every ``--poll-period`` s (0.1) and subscribes to every topic that has at least one
  publisher (all of them, or those named by ``--topics``; hidden ``/_...`` topics only with
  ``--include-hidden``), including ``/clock``, ``/rosout``, ``/parameter_events`` and topics that
  appear later. The subscriptions are raw (``raw=True``): the CDR bytes are written as received, never
  deserialized. The message class (needed for the type support) is imported from ``pkg.msg``.
* QoS, as rosbag2 adapts it: reliable if every publisher offers reliable (else best effort),
  transient local if every publisher offers it (so latched data are received), keep-last with
  ``--depth`` (2000: 2 s at 1 kHz of slack for the writer before the reader history overwrites).
  The publishers' offered profiles are stored in the channel metadata and ``metadata.yaml``.
* Callbacks only append ``(topic, log time, bytes)`` to a queue; a writer thread compresses and
  writes (:class:`biped_bag.writer.BagWriter`). Sequence = the publisher's sequence number (mod 2^32,
  so gaps reveal losses upstream of the recorder).
* Log time, wall-time mode (default): the DDS reception timestamp of the message; publish time = its
  source timestamp.
* Log time, ``--use-sim-time`` (``biped-run`` in lockstep passes it; what ``ros2 bag record
  --use-sim-time`` is for): the message's sim time, read from its bytes without decoding
  (:func:`biped_bag.cdr.stamp_reader`: ``header.stamp``, the ``/clock`` value, the first marker's
  stamp), and for a message without one (``/rosout``, ``/parameter_events``, the snapshot) the latest
  ``/clock`` received (0 before the first). ``biped-bag info`` then shows the sim-time duration and
  Foxglove plots on sim time; publish time = log time.

Live view
---------
``--foxglove [PORT]`` (8765; ``biped-run --foxglove`` passes it when the run records a bag) also serves
the graph over the Foxglove WebSocket protocol from this process (:class:`biped_bag.live_view.LiveFeed`):
every recorded topic is a channel with its ``ros2msg`` schema, and each message the recorder writes to the
bag is also offered to the viewers, at its log time (sim time with ``--use-sim-time``), the newest of each
watched channel ``--max-rate`` times a second (100; 0: every message). It adds no DDS reader: the viewers
get what the recorder receives anyway. A viewer never holds up or loses a bag message (the sends run on a
thread of their own; see :class:`~biped_bag.live_view.LiveFeed`).

Initial parameter values
------------------------
``/parameter_events`` carries only *changes*. So that a bag says which gains were in effect from its
first message on, the recorder calls ``list_parameters`` + ``get_parameters`` of every node it
discovers (at start and later) and writes the answer as one ``rcl_interfaces/msg/ParameterEvent`` on
the extra topic ``/recorder/parameters`` (``node`` = fully qualified node name, every parameter in
``new_parameters``, ``stamp`` = the recorder's ROS time, log time = reception of the answer). Together
with the recorded ``/parameter_events`` this gives every value at any time
(:func:`biped_bag.bag.parameters_at`, ``biped-bag params BAG``). A change that races with the
snapshot appears in both, in time order, so the merged history stays right. Nodes without parameter
services are given up after ``--snapshot-timeout`` s (30) with a warning.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from rclpy.node import Node

from biped_bag.errors import BagArgumentError, BagExistsError, MessageTypeError
from biped_bag.format import (
    LOG_CLOCK_KEY,
    PARAMETER_EVENT_TYPE,
    PARAMETER_SNAPSHOT_TOPIC,
    import_message_class,
    qos_to_dict,
)
from biped_bag.writer import COMPRESSIONS, DEFAULT_CHUNK_SIZE, DEFAULT_FLUSH_PERIOD, BagWriter

DEFAULT_DEPTH = 2000
DEFAULT_POLL_PERIOD = 0.1
#: s; a controller under load (7 sessions on 2 cores) took 15 s from appearing to answering.
DEFAULT_SNAPSHOT_TIMEOUT = 30.0
NODE_NAME = "recorder"


@dataclass
class RecorderOptions:
    """Options of :class:`Recorder` (the command-line flags of the module docstring)."""

    topics: Sequence[str] | None = None
    exclude: str | None = None
    include_hidden: bool = False
    depth: int = DEFAULT_DEPTH
    poll_period: float = DEFAULT_POLL_PERIOD
    parameter_snapshot: bool = True
    snapshot_timeout: float = DEFAULT_SNAPSHOT_TIMEOUT
    use_sim_time: bool = False
    #: Subscribe best effort whatever the publishers offer (the live view: a slow viewer must never make a
    #: reliable publisher wait; a bag needs reliable).
    best_effort: bool = False
    #: Subscribe to a topic only while the writer asks for it (the live view: ``writer.wanted(key)``, true
    #: while a client is subscribed to the channel); the topic is still added (``writer.add_topic``, the
    #: channel advertised) as soon as it has a publisher. Checked at every poll.
    on_demand: bool = False
    #: s; > 0: sample instead of receiving every message (the live view at ``--max-rate``): each topic is
    #: read by a depth-1 reader that no executor waits on, and every ``sample_period`` the newest sample of
    #: each is taken, so DDS overwrites the others without waking Python (a 1 kHz topic viewed at 100 Hz
    #: costs 100 takes per second, not 1,000 callbacks). 0: every message (a bag).
    sample_period: float = 0.0

    def validate(self) -> None:
        """Raise :class:`BagArgumentError` for out-of-range values."""
        if self.depth < 1:
            raise BagArgumentError(f"--depth must be >= 1, got {self.depth}")
        if not self.poll_period > 0:
            raise BagArgumentError(f"--poll-period must be > 0 s, got {self.poll_period}")
        if not self.snapshot_timeout > 0:
            raise BagArgumentError(f"--snapshot-timeout must be > 0 s, got {self.snapshot_timeout}")
        if not (math.isfinite(self.sample_period) and self.sample_period >= 0):
            raise BagArgumentError(f"the sample period must be a finite number >= 0 s, got {self.sample_period}")
        if self.exclude is not None:
            try:
                re.compile(self.exclude)
            except re.error as exc:
                raise BagArgumentError(f"--exclude {self.exclude!r} is not a valid regular expression: {exc}") from None
        for t in self.topics or ():
            if not t.startswith("/"):
                raise BagArgumentError(f"--topics: {t!r} is not an absolute topic name (write '/{t}')")


def subscription_qos(offered: Sequence[Any], depth: int, best_effort: bool = False) -> Any:
    """The QoS to request so that every offering publisher matches (rosbag2's adaptation).

    Parameters
    ----------
    offered : sequence of rclpy.qos.QoSProfile
        The publishers' profiles.
    depth : int
        Keep-last depth of the subscription.
    best_effort : bool
        Best effort even when every publisher is reliable.
    """
    from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy

    all_reliable = not best_effort and bool(offered) and all(p.reliability == QoSReliabilityPolicy.RELIABLE for p in offered)
    all_latched = bool(offered) and all(p.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=QoSHistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=QoSReliabilityPolicy.RELIABLE if all_reliable else QoSReliabilityPolicy.BEST_EFFORT,
        durability=QoSDurabilityPolicy.TRANSIENT_LOCAL if all_latched else QoSDurabilityPolicy.VOLATILE,
    )


def is_hidden(name: str) -> bool:
    """A topic or node name with a component starting with ``_`` (ROS hidden names)."""
    return any(part.startswith("_") for part in name.split("/") if part)


@dataclass
class _Snapshot:
    """Progress of the parameter snapshot of one node."""

    deadline: float
    list_client: Any = None
    get_client: Any = None
    state: str = "waiting"  # waiting -> listing -> getting -> done | failed
    names: list[str] = field(default_factory=list)


@functools.lru_cache(maxsize=None)
def _has_own_stamp(type_name: str) -> bool:
    """Messages of this type carry their sim time (a header stamp, the /clock value, a marker's stamp)."""
    from biped_bag.cdr import stamp_reader
    from biped_bag.format import message_definition

    return stamp_reader(type_name, message_definition(type_name)) is not None


def _fqn(name: str, namespace: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


class Recorder(Node):
    """The recorder node (see the module docstring).

    Parameters
    ----------
    writer : BagWriter
        Where messages go; the caller closes it after the node is stopped.
    options : RecorderOptions
    context : rclpy.context.Context, optional
    node_name : str
    use_message_info : bool
        Take the log time from the DDS reception timestamp (and record source timestamp and sequence
        number) via two-argument callbacks; ``False`` stamps messages with the wall time at the callback,
        for executors that do not pass message info (rclpy 7.1.6's EventsExecutor fails on it).
    """

    def __init__(
        self,
        writer: BagWriter,
        options: RecorderOptions,
        *,
        context: Any = None,
        node_name: str = NODE_NAME,
        use_message_info: bool = True,
    ):
        super().__init__(node_name, context=context)
        options.validate()
        self._use_message_info = use_message_info
        self._writer = writer
        self._opts = options
        self._exclude = re.compile(options.exclude) if options.exclude else None
        self._wanted = set(options.topics) if options.topics else None
        self._subs: dict[str, Any] = {}
        self._sub_qos: dict[str, Any] = {}
        #: every topic added to the writer: name -> (key, type name, message class)
        self._topics: dict[str, tuple[int, str, Any]] = {}
        self._pub_counts: dict[str, int] = {}
        self._skipped: set[str] = set()
        self._snapshots: dict[str, _Snapshot] = {}
        self._own_fqn = _fqn(self.get_name(), self.get_namespace())
        self._snapshot_key: int | None = None
        #: Latest /clock time received, ns (sim-time recording: the log time of messages without a stamp).
        self._clock_ns = [0]
        if options.parameter_snapshot:
            from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

            latched = QoSProfile(
                depth=100, reliability=QoSReliabilityPolicy.RELIABLE, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL
            )
            self._snapshot_key = writer.add_topic(PARAMETER_SNAPSHOT_TOPIC, PARAMETER_EVENT_TYPE, [qos_to_dict(latched)])
        #: Sampling mode: the readers live on a second node of the same context (one DDS participant) that
        #: no executor spins, so their samples wake nothing; ``_sample`` takes the newest of each.
        self._sampler = None
        self._callbacks: dict[str, Callable[..., None]] = {}
        self._sample_timer = None
        if options.sample_period > 0:
            self._sampler = Node(f"{node_name}_sampler", context=context)
            self._sample_timer = self.create_timer(options.sample_period, self._sample)
        self.get_logger().info(f"recording to {writer.bag_dir}")
        self._timer = self.create_timer(options.poll_period, self._poll)
        self._poll()

    # --- topics ------------------------------------------------------------------------------------------

    def _selected(self, name: str) -> bool:
        if name == PARAMETER_SNAPSHOT_TOPIC:
            return False  # written by the recorder itself
        if self._wanted is not None:
            return name in self._wanted
        if is_hidden(name) and not self._opts.include_hidden:
            return False
        return not (self._exclude and self._exclude.search(name))

    def _log_now(self) -> int:
        """The log time of a message the recorder makes itself: the latest /clock in sim-time mode, else now."""
        return self._clock_ns[0] if self._opts.use_sim_time else time.time_ns()

    def _make_sim_time_callback(self, key: int, type_name: str) -> Callable[..., None]:
        """Log time = the message's own time (header stamp, /clock value, first marker's stamp), else the
        latest /clock; the wall-clock reception goes to the latency statistics only."""
        from biped_bag.cdr import CLOCK_TYPE, stamp_reader
        from biped_bag.format import message_definition

        write = self._writer.write
        now = time.time_ns
        clock = self._clock_ns
        stamp_of = stamp_reader(type_name, message_definition(type_name))
        is_clock = type_name == CLOCK_TYPE

        # a sink that can say nobody listens (the live view without a client) skips the message early
        active = getattr(self._writer, "active", None)

        def on_message(data: bytes, info: Any = None) -> None:
            if active is not None and not is_clock and not active(key):
                return
            t = stamp_of(data) if stamp_of is not None else None
            if t is None:
                t = clock[0]
            elif is_clock and t > clock[0]:
                clock[0] = t
            seq = (info.get("publication_sequence_number") or 0) & 0xFFFFFFFF if info is not None else 0
            write(key, t, data, None, seq, now())

        if self._use_message_info:
            return on_message
        return lambda data: on_message(data)

    def _make_callback(self, key: int, type_name: str = "") -> Callable[..., None]:
        if self._opts.use_sim_time:
            return self._make_sim_time_callback(key, type_name)
        write = self._writer.write
        now = time.time_ns

        if not self._use_message_info:

            def on_message_plain(data: bytes) -> None:
                write(key, now(), data)

            return on_message_plain

        def on_message(data: bytes, info: Any) -> None:
            write(
                key,
                info.get("received_timestamp") or now(),
                data,
                info.get("source_timestamp") or None,
                (info.get("publication_sequence_number") or 0) & 0xFFFFFFFF,
            )

        return on_message

    def _subscribe(self, name: str, type_name: str) -> None:
        """Add topic ``name`` to the writer (once it has a publisher) and subscribe, or with ``on_demand``
        leave the subscription to :meth:`_sync_demand`."""
        pubs = self.get_publishers_info_by_topic(name)
        if not pubs:
            return  # wait for a publisher: its QoS decides ours
        try:
            msg_class = import_message_class(type_name)
        except MessageTypeError as exc:
            self.get_logger().warning(f"not recording {name}: {exc}")
            self._skipped.add(name)
            return
        key = self._writer.add_topic(name, type_name, [qos_to_dict(p.qos_profile) for p in pubs])
        self._topics[name] = (key, type_name, msg_class)
        if self._opts.on_demand:
            self.get_logger().info(f"offering {name} [{type_name}] (subscribed while a client wants it)")
            return
        self._open(name)

    def _open(self, name: str) -> bool:
        """Create the subscription of an added topic; False if it has no publisher at the moment."""
        key, type_name, msg_class = self._topics[name]
        pubs = self.get_publishers_info_by_topic(name)
        if not pubs:
            return False
        depth = 1 if self._sampler is not None else self._opts.depth  # sampling: only the newest sample counts
        qos = subscription_qos([p.qos_profile for p in pubs], depth, self._opts.best_effort)
        callback = self._make_callback(key, type_name)
        owner = self if self._sampler is None else self._sampler
        self._subs[name] = owner.create_subscription(msg_class, name, callback, qos, raw=True)
        self._callbacks[name] = callback
        self._sub_qos[name] = qos
        self._pub_counts[name] = len(pubs)
        self.get_logger().info(
            f"recording {name} [{type_name}] ({qos.reliability.short_key}, {qos.durability.short_key}, "
            f"depth {qos.depth}, {len(pubs)} publisher(s))"
        )
        return True

    def _close(self, name: str) -> None:
        (self if self._sampler is None else self._sampler).destroy_subscription(self._subs.pop(name))
        self._callbacks.pop(name, None)
        self._sub_qos.pop(name, None)
        self._pub_counts.pop(name, None)
        self.get_logger().info(f"stopped recording {name} (no client wants it)")

    def _sync_demand(self) -> None:
        """``on_demand``: subscribe to the topics the writer wants, drop the others. In sim-time mode /clock
        is also kept while a wanted topic has no stamp of its own (its log time is the latest /clock)."""
        from biped_bag.cdr import CLOCK_TYPE

        wanted = {name for name, (key, _, _) in self._topics.items() if self._writer.wanted(key)}
        if self._opts.use_sim_time and any(not _has_own_stamp(self._topics[n][1]) for n in wanted):
            wanted |= {n for n, (_, t, _) in self._topics.items() if t == CLOCK_TYPE}
        for name in sorted(set(self._subs) - wanted):
            self._close(name)
        for name in sorted(wanted - set(self._subs)):
            self._open(name)

    def _check_new_publishers(self, name: str) -> None:
        """Warn when a publisher that the existing subscription cannot match appears."""
        from rclpy.qos import QoSDurabilityPolicy, QoSReliabilityPolicy

        pubs = self.get_publishers_info_by_topic(name)
        if len(pubs) == self._pub_counts.get(name, 0):
            return
        self._pub_counts[name] = len(pubs)
        qos = self._sub_qos[name]
        for p in pubs:
            o = p.qos_profile
            if (qos.reliability == QoSReliabilityPolicy.RELIABLE and o.reliability != QoSReliabilityPolicy.RELIABLE) or (
                qos.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL and o.durability != QoSDurabilityPolicy.TRANSIENT_LOCAL
            ):
                self.get_logger().warning(
                    f"publisher {_fqn(p.node_name, p.node_namespace)} on {name} offers "
                    f"{o.reliability.short_key}/{o.durability.short_key}, incompatible with the recorder's "
                    f"{qos.reliability.short_key}/{qos.durability.short_key} subscription: its messages are NOT "
                    f"recorded (start the recorder after all publishers, or give them the same QoS)"
                )

    def _sample(self) -> None:
        """Sampling mode: hand the newest sample of every open reader to its callback (/clock first, so
        that a stampless message sampled in the same round is logged at the newest clock)."""
        from biped_bag.cdr import CLOCK_TYPE

        order = sorted(self._subs, key=lambda n: self._topics[n][1] != CLOCK_TYPE)
        for name in order:
            self._take(name)

    def _take(self, name: str) -> bool:
        """Take one sample from the reader of ``name`` and hand it to its callback; False if it held none."""
        sub = self._subs[name]
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
        if taken is None:
            return False
        if self._use_message_info:
            self._callbacks[name](taken[0], taken[1])
        else:
            self._callbacks[name](taken[0])
        return True

    def _poll(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self._topics:
                if name in self._subs:
                    self._check_new_publishers(name)
                continue
            if name in self._skipped or not self._selected(name):
                continue
            if len(types) != 1:
                self.get_logger().warning(f"not recording {name}: it has several types {types}")
                self._skipped.add(name)
                continue
            self._subscribe(name, types[0])
        if self._opts.on_demand:
            self._sync_demand()
        if self._snapshot_key is not None:
            self._poll_snapshots()

    # --- parameter snapshots ---------------------------------------------------------------------------------

    def _poll_snapshots(self) -> None:
        from rcl_interfaces.srv import GetParameters, ListParameters

        present = {_fqn(n, ns) for n, ns in self.get_node_names_and_namespaces()}
        present.discard(self._own_fqn)
        now = time.monotonic()
        for fqn in list(self._snapshots):
            snap = self._snapshots[fqn]
            if fqn not in present and snap.state in ("done", "failed"):
                del self._snapshots[fqn]  # a node that comes back gets a new snapshot
        for fqn in sorted(present):
            if is_hidden(fqn):
                continue
            snap = self._snapshots.get(fqn)
            if snap is None:
                snap = self._snapshots[fqn] = _Snapshot(
                    deadline=now + self._opts.snapshot_timeout,
                    list_client=self.create_client(ListParameters, f"{fqn}/list_parameters"),
                    get_client=self.create_client(GetParameters, f"{fqn}/get_parameters"),
                )
            if snap.state in ("done", "failed"):
                continue
            if now > snap.deadline:
                self.get_logger().warning(
                    f"no parameter snapshot of {fqn}: its parameter services did not answer within "
                    f"{self._opts.snapshot_timeout} s (parameter changes on /parameter_events are still recorded)"
                )
                self._finish_snapshot(snap, "failed")
                continue
            if snap.state == "waiting" and snap.list_client.service_is_ready() and snap.get_client.service_is_ready():
                snap.state = "listing"
                request = ListParameters.Request()
                request.depth = ListParameters.Request.DEPTH_RECURSIVE
                future = snap.list_client.call_async(request)
                future.add_done_callback(lambda f, fqn=fqn, snap=snap: self._on_list(fqn, snap, f))

    def _finish_snapshot(self, snap: _Snapshot, state: str) -> None:
        snap.state = state
        for client in (snap.list_client, snap.get_client):
            if client is not None:
                self.destroy_client(client)
        snap.list_client = snap.get_client = None

    def _on_list(self, fqn: str, snap: _Snapshot, future: Any) -> None:
        from rcl_interfaces.srv import GetParameters

        if snap.state != "listing":
            return
        result = future.result()
        if result is None:
            snap.state = "waiting"
            return
        snap.names = list(result.result.names)
        snap.state = "getting"
        future = snap.get_client.call_async(GetParameters.Request(names=snap.names))
        future.add_done_callback(lambda f: self._on_get(fqn, snap, f))

    def _on_get(self, fqn: str, snap: _Snapshot, future: Any) -> None:
        from rcl_interfaces.msg import Parameter, ParameterEvent

        from biped_bag.cdr import serialize

        if snap.state != "getting":
            return
        result = future.result()
        if result is None:
            snap.state = "waiting"
            return
        event = ParameterEvent()
        event.stamp = self.get_clock().now().to_msg()
        event.node = fqn
        event.new_parameters = [Parameter(name=n, value=v) for n, v in zip(snap.names, result.values)]
        assert self._snapshot_key is not None
        self._writer.write(self._snapshot_key, self._log_now(), serialize(event, PARAMETER_EVENT_TYPE), None, 0, time.time_ns())  # exact bytes: rosbags reads them
        self._finish_snapshot(snap, "done")
        self.get_logger().info(f"captured {len(snap.names)} parameters of {fqn}")

    # --- shutdown ------------------------------------------------------------------------------------------------

    def drain(self) -> int:
        """Hand every sample still waiting in the readers' histories to its callback; return how many.

        What DDS has received (and acknowledged) but the executor has not delivered yet would be lost with
        the subscription: a recorder that lags under load and is stopped right after the run. Each reader
        is emptied in its own order. Sampling readers (the live view) are skipped: only their newest sample
        counts.
        """
        if self._sampler is not None:
            return 0
        n = 0
        for name in list(self._subs):
            while self._take(name):
                n += 1
        return n

    def stop(self) -> None:
        """Stop recording: record what the readers still hold (:meth:`drain`), then destroy the timer,
        subscriptions and clients (the bag stays open)."""
        left = self.drain()
        if left:
            print(f"[recorder] recorded {left} messages still waiting in the readers at stop", file=sys.stderr, flush=True)
        self.destroy_timer(self._timer)
        if self._sample_timer is not None:
            self.destroy_timer(self._sample_timer)
            self._sample_timer = None
        owner = self if self._sampler is None else self._sampler
        for sub in self._subs.values():
            owner.destroy_subscription(sub)
        self._subs.clear()
        self._callbacks.clear()
        for snap in self._snapshots.values():
            if snap.state not in ("done", "failed"):
                self._finish_snapshot(snap, "failed")

    def destroy_node(self) -> None:
        if self._sampler is not None:
            self._sampler.destroy_node()
            self._sampler = None
        super().destroy_node()

    @property
    def recorded_topics(self) -> list[str]:
        """The topics subscribed to now."""
        return sorted(self._subs)

    @property
    def offered_topics(self) -> list[str]:
        """Every topic added to the writer (with ``on_demand``: advertised, whether subscribed or not)."""
        return sorted(self._topics)


# --- command line -----------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="biped-recorder",
        description="Record every topic of the ROS 2 graph (or --topics) into a rosbag2-layout MCAP bag.",
        epilog="ROS arguments go after --ros-args (e.g. --ros-args -r __node:=recorder2).",
    )
    p.add_argument("--bag", required=True, help="output bag directory (must not exist or be empty)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="record only these topics (default: all)")
    p.add_argument("--exclude", metavar="REGEX", help="do not record topics matching this regular expression")
    p.add_argument("--include-hidden", action="store_true", help="also record hidden topics (/_...)")
    p.add_argument("--compression", choices=sorted(COMPRESSIONS), default="zstd", help="MCAP chunk compression (zstd)")
    p.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK_SIZE, help="uncompressed bytes per chunk (1 MiB)")
    p.add_argument(
        "--flush-period", type=float, default=DEFAULT_FLUSH_PERIOD,
        help=f"close and flush the open chunk after this many seconds: bounds the loss on SIGKILL ({DEFAULT_FLUSH_PERIOD})",
    )
    p.add_argument("--depth", type=int, default=DEFAULT_DEPTH, help=f"keep-last depth of the subscriptions ({DEFAULT_DEPTH})")
    p.add_argument("--poll-period", type=float, default=DEFAULT_POLL_PERIOD, help="graph polling period, s (0.1)")
    p.add_argument("--no-parameter-snapshot", action="store_true", help="do not write /recorder/parameters")
    p.add_argument("--snapshot-timeout", type=float, default=DEFAULT_SNAPSHOT_TIMEOUT, help=f"s to wait for a node's parameter services ({DEFAULT_SNAPSHOT_TIMEOUT:g})")
    p.add_argument(
        "--use-sim-time", action="store_true",
        help="log every message at its sim time (its header stamp, else the latest /clock), so the bag's "
             "duration and every viewer's timeline are sim time; default: the wall-clock reception time",
    )
    p.add_argument("--max-duration", type=float, help="stop and finalize after this many (wall-clock) seconds")
    p.add_argument(
        "--executor", choices=("events", "single"), default="events",
        help="rclpy executor: 'events' (rclpy.experimental.EventsExecutor, fastest) or 'single' (SingleThreadedExecutor)",
    )
    p.add_argument("--stats", action="store_true", help="print writer statistics as one JSON line on stdout at exit")
    from biped_bag.live_view import DEFAULT_HOST, DEFAULT_MAX_RATE, DEFAULT_PORT

    p.add_argument("--foxglove", type=int, nargs="?", const=DEFAULT_PORT, metavar="PORT",
                   help=f"also serve the recorded topics live over the Foxglove WebSocket protocol on PORT ({DEFAULT_PORT}; "
                        "0: any free port); open ws://localhost:PORT in Foxglove")
    p.add_argument("--foxglove-host", default=DEFAULT_HOST, metavar="HOST",
                   help=f"with --foxglove: interface to bind ({DEFAULT_HOST}; 0.0.0.0 serves other machines)")
    p.add_argument("--max-rate", type=float, default=DEFAULT_MAX_RATE, metavar="HZ",
                   help=f"with --foxglove: the newest message of each viewed topic goes to the viewers this many times a "
                        f"second of wall time ({DEFAULT_MAX_RATE:g}; 0: every message); the bag gets every message")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM (or ``--max-duration``); see the module docstring."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(["biped-recorder", *argv])[1:])
    options = RecorderOptions(
        topics=args.topics,
        exclude=args.exclude,
        include_hidden=args.include_hidden,
        depth=args.depth,
        poll_period=args.poll_period,
        parameter_snapshot=not args.no_parameter_snapshot,
        snapshot_timeout=args.snapshot_timeout,
        use_sim_time=args.use_sim_time,
    )
    try:
        options.validate()
        if args.max_duration is not None and not args.max_duration > 0:
            raise BagArgumentError(f"--max-duration must be > 0 s, got {args.max_duration}")
        if args.foxglove is not None and not 0 <= args.foxglove <= 65535:
            raise BagArgumentError(f"--foxglove PORT must be 0..65535, got {args.foxglove}")
        if not (math.isfinite(args.max_rate) and args.max_rate >= 0):
            raise BagArgumentError(f"--max-rate must be a finite number >= 0 Hz (0: every message), got {args.max_rate!r}")
        sink = None
        if args.foxglove is not None:  # the server first: a port in use fails before the bag directory exists
            from biped_bag.live_view import FoxgloveSink, LiveViewError

            try:
                sink = FoxgloveSink(args.foxglove, args.foxglove_host, 0.0)  # the feed keeps the rate
            except LiveViewError as exc:
                raise BagArgumentError(str(exc)) from None
        try:
            writer = BagWriter(args.bag, compression=args.compression, chunk_size=args.chunk_size,
                               flush_period=args.flush_period, custom_data={LOG_CLOCK_KEY: "sim" if args.use_sim_time else "wall"})
        except BaseException:
            if sink is not None:
                sink.close()
            raise
    except (BagArgumentError, BagExistsError, OSError) as exc:
        print(f"biped-recorder: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    feed = None
    if sink is not None:
        from biped_bag.live_view import LiveFeed

        feed = LiveFeed(writer, sink, args.max_rate)
        print(f"[recorder] serving the graph on ws://{args.foxglove_host}:{sink.port} (Foxglove: Open connection -> "
              f"Foxglove WebSocket)", file=sys.stderr, flush=True)

    import signal

    from rclpy.signals import SignalHandlerOptions

    # SIGINT / SIGTERM end the loop, not the context: the readers must stay valid for the drain at stop
    stop: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, _frame: stop.append(signum)) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=["biped-recorder", *argv], signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    try:
        node = Recorder(writer if feed is None else feed, options, use_message_info=args.executor != "events")
        if args.executor == "events":
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)
        # spin_once in a loop rather than spin(): EventsExecutor.spin() of rclpy 7.1.6 busy-loops
        # without firing timers or honouring signals; spin_once behaves.
        deadline = time.monotonic() + args.max_duration if args.max_duration is not None else None
        while rclpy.ok() and not stop:
            if deadline is not None and time.monotonic() >= deadline:
                break
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.stop()
        if feed is not None:
            feed.close()
            print(f"[recorder] {feed.summary()}", file=sys.stderr, flush=True)
        info = writer.close()
        if node is not None:
            counts = ", ".join(f"{t.name}: {t.message_count}" for t in info.topics)
            print(
                f"[recorder] bag {writer.bag_dir} finalized: {info.message_count} messages, "
                f"{info.duration_ns / 1e9:.3f} s ({counts})",
                file=sys.stderr,
            )
        if args.stats:
            print(json.dumps(writer.stats().as_dict()), flush=True)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The live view: serve the running graph over the Foxglove WebSocket protocol, from the recorder or a bridge.

Two ways to serve it, one server (:class:`FoxgloveSink`, on ``foxglove-sdk``):

* **From the recorder** (:class:`LiveFeed`; ``biped-recorder --foxglove PORT``, what ``biped-run
  --foxglove`` starts when the run records a bag, the default). The recorder already has a reliable
  subscription to every topic and receives every message; each message it writes to the bag is also
  offered to the live view, which keeps it only if a client watches its channel (one set lookup
  otherwise) and sends the newest message of each watched channel ``--max-rate`` times a second from a
  thread of its own. No DDS reader and no process is added to the graph.
* **As a bridge** (the ``foxglove_bridge`` node below; ``biped-run --foxglove --no-bag``, or stand-alone
  on a graph that someone else records), with its own on-demand subscriptions.

Command line of the bridge (``python -m biped_bag.live_view``)::

    python -m biped_bag.live_view [--port 8765] [--host 127.0.0.1] [--wall-time] [--ros-args ...]

Then open Foxglove (the desktop app or the web app), "Open connection" -> "Foxglove WebSocket",
``ws://localhost:8765`` (``docs/bags.md``); ``ros2_ws/foxglove_layout.json`` is the layout for it.

The bridge is the recorder (:class:`biped_bag.recorder.Recorder`: the same graph polling, raw subscriptions and
sim-time stamps; its subscriptions best effort, so that a slow viewer never makes the graph's reliable
publishers wait) with a Foxglove server in place of the bag writer
(:class:`FoxgloveSink`, on ``foxglove-sdk``): every topic of the graph becomes a channel whose schema is
the topic's full ``ros2msg`` definition (the one a bag stores) and whose messages are the CDR bytes as
DDS delivered them, never decoded or re-encoded, at their sim time (``--wall-time``: the reception time).
Subscriptions on demand, as ``foxglove_bridge`` does: every graph topic is advertised as a channel as soon
as it has a publisher, but the bridge's ROS subscription to it exists only while at least one client is
subscribed to that channel (the server listener's ``on_subscribe`` / ``on_unsubscribe``, which the server
also calls for a client that disconnects; the recorder polls :meth:`FoxgloveSink.wanted` every
``--poll-period``, so a subscription follows a client's within 0.1 s). An open server without a viewer
therefore adds no reader to any topic of the graph, and a viewer of ``/biped/state`` only one reader on
that topic. At ``--max-rate R`` (100 Hz by default) the bridge samples: each viewed topic's reader keeps
only its newest sample (depth 1) and is not waited on by the executor; a timer takes the newest sample
of every reader R times a second (:attr:`biped_bag.recorder.RecorderOptions.sample_period`). A 1 kHz
topic then costs the bridge 100 takes per second instead of 1,000 callbacks, the 900 others being
overwritten inside DDS; ``--max-rate 0`` receives every message. In sim-time mode ``/clock`` is also subscribed while a client watches a topic without a stamp
of its own (``/rosout``, ``/parameter_events``: their log time is the latest ``/clock``). No parameter
snapshot (there is no bag to keep it in).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from collections import deque
from typing import Any, Callable, Sequence

from biped_bag.format import SCHEMA_ENCODING, SERIALIZATION_FORMAT, message_definition

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
#: Niceness increment of the bridge process (it yields the CPU to the graph's nodes).
DEFAULT_NICE = 10
#: Hz of wall time per channel sent to the viewers (see :class:`FoxgloveSink`).
DEFAULT_MAX_RATE = 100.0
NODE_NAME = "foxglove_bridge"


class LiveViewError(RuntimeError):
    """The Foxglove server could not start (port in use, foxglove-sdk missing)."""


class FoxgloveSink:
    """A Foxglove WebSocket server with the writer interface the recorder needs (``add_topic``, ``write``).

    Parameters
    ----------
    port : int
        TCP port (0: any free port; :attr:`port` tells which).
    host : str
        Interface to bind (``0.0.0.0`` to serve other machines).
    max_rate : float
        Hz of wall time: at most this many messages per second per channel go to the clients (the first
        one after each 1 / max_rate s; the others of a 1 kHz topic are dropped before they are sent).
        0: every message. A screen shows 60 frames a second; what the clients do not get, the bag has.
    """

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, max_rate: float = DEFAULT_MAX_RATE):
        if not (math.isfinite(max_rate) and max_rate >= 0):
            raise LiveViewError(f"--max-rate must be a finite number >= 0 Hz (0: every message), got {max_rate!r}")
        self._min_gap_ns = int(round(1e9 / max_rate)) if max_rate > 0 else 0
        self._next_ns: list[int] = []
        try:
            import foxglove
        except ImportError as exc:
            raise LiveViewError(f"the live view needs foxglove-sdk ({exc}); run ros2_ws/bootstrap.sh") from None
        self._foxglove = foxglove
        self._lock = threading.Lock()
        #: channel id -> ids of the clients subscribed to it (updated by the server's thread)
        self._clients: dict[int, set[int]] = {}
        #: channel id -> key (the index :meth:`add_topic` returned)
        self._key_of: dict[int, int] = {}
        #: keys of the channels at least one client is subscribed to; replaced (never mutated) by the
        #: server's thread, so a reader on another thread tests membership without a lock
        self.watched: frozenset[int] = frozenset()
        try:
            self._server = foxglove.start_server(name="biped graph", host=host, port=int(port), server_listener=_Listener(self))
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise LiveViewError(f"cannot serve the live view on {host}:{port} ({exc}); pick another --foxglove PORT") from None
        self._channels: list[Any] = []
        self.bag_dir = f"ws://{host}:{self.port}"  # what the recorder logs as its destination (a Path would drop a /)
        self.messages = 0
        self.throttled = 0

    @property
    def port(self) -> int:
        return int(self._server.port)

    def add_topic(self, name: str, type_name: str, offered_qos_profiles: Sequence[dict] | None = None) -> int:
        """A channel for topic ``name`` (schema ``type_name`` in ``ros2msg``, messages in ``cdr``); returns its key."""
        fg = self._foxglove
        schema = fg.Schema(name=type_name, encoding=SCHEMA_ENCODING, data=message_definition(type_name).encode("utf-8"))
        channel = fg.Channel(name, schema=schema, message_encoding=SERIALIZATION_FORMAT)
        self._channels.append(channel)
        self._next_ns.append(0)
        key = len(self._channels) - 1
        with self._lock:
            self._key_of[channel.id()] = key
            self._update_watched()  # a client may have subscribed between the advertisement and now
        return key

    def wanted(self, key: int) -> bool:
        """At least one client is subscribed to the channel of topic ``key`` (the recorder, in on-demand
        mode, keeps a ROS subscription to the topic exactly while this holds)."""
        return key in self.watched

    def subscribed_channels(self) -> dict[str, int]:
        """``{topic: number of clients subscribed}`` for the channels with at least one."""
        with self._lock:
            counts = {cid: len(c) for cid, c in self._clients.items() if c}
        return {ch.topic(): counts[ch.id()] for ch in self._channels if ch.id() in counts}

    def _client_subscribed(self, client_id: int, channel_id: int, on: bool) -> None:
        with self._lock:
            clients = self._clients.setdefault(channel_id, set())
            if on:
                clients.add(client_id)
            else:
                clients.discard(client_id)
            self._update_watched()

    def _update_watched(self) -> None:
        """Recompute :attr:`watched` (called with the lock held)."""
        self.watched = frozenset(self._key_of[cid] for cid, c in self._clients.items() if c and cid in self._key_of)

    def active(self, key: int) -> bool:
        """A client is subscribed to topic ``key`` (the recorder skips the message otherwise)."""
        return self._channels[key].has_sinks()

    def write(self, key: int, log_time_ns: int, data: bytes, publish_time_ns: int | None = None, sequence: int = 0,
              receive_ns: int | None = None) -> None:
        """Send one message to the subscribed clients (nothing when none is, or when the channel sent one
        less than 1 / max_rate s of wall time ago)."""
        ch = self._channels[key]
        if not ch.has_sinks():
            return
        if self._min_gap_ns:
            t = receive_ns if receive_ns is not None else time.monotonic_ns()
            if t < self._next_ns[key]:
                self.throttled += 1
                return
            self._next_ns[key] = t + self._min_gap_ns
        ch.log(bytes(data), log_time=int(log_time_ns))
        self.messages += 1

    def close(self) -> None:
        for ch in self._channels:
            ch.close()
        self._server.stop()


class _Listener:
    """The foxglove server listener (``foxglove.websocket.ServerListener`` protocol): keeps the sink's
    record of which client is subscribed to which channel. Called on the server's thread: it only updates
    the record, the recorder's executor thread creates and destroys the subscriptions."""

    def __init__(self, sink: FoxgloveSink):
        self._sink = sink

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self._sink._client_subscribed(client.id, channel.id, True)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self._sink._client_subscribed(client.id, channel.id, False)


#: s a :class:`LiveFeed` thread sleeps while no client watches any channel (how soon a new viewer's first
#: message can go out; 10 wake-ups a second of an idle thread).
IDLE_WAIT = 0.1
#: s between two sends of a :class:`LiveFeed` at ``max_rate`` 0 (every message, in batches).
EVERY_MESSAGE_PERIOD = 0.01
#: messages a :class:`LiveFeed` at ``max_rate`` 0 holds for a sink that does not keep up; the oldest
#: beyond go (the bag has them all).
EVERY_MESSAGE_BACKLOG = 10_000
#: s :meth:`LiveFeed.close` waits for its thread (a sink whose write blocks does not hold up the bag).
CLOSE_TIMEOUT = 2.0


class LiveFeed:
    """The recorder's writer when the recorder also serves the live view (``biped-recorder --foxglove``).

    Every message goes to the bag writer first, exactly as without a live view; then, if a client watches
    its channel (one lookup in the sink's :attr:`FoxgloveSink.watched` set, the whole cost when nobody
    watches), it is kept as the channel's newest message (a dict store, replacing the one before). A thread
    of the feed sends the newest message of every watched channel ``max_rate`` times a second of wall
    time (newest wins: a 1 kHz topic viewed at 100 Hz sends every tenth message or so, never a backlog,
    with at most 1 / max_rate s of delay), at the log time the recorder gave it (the sim time in a
    sim-time recording). So the recorder's executor thread never calls into the WebSocket server: a sink
    that is slow, blocks or raises delays or loses only what the viewers see, never a bag message. The
    first error of the sink is reported (``report``), the others are only counted (:attr:`errors`).

    Parameters
    ----------
    bag : biped_bag.writer.BagWriter
        The bag; closed by the caller (after :meth:`close`).
    sink : FoxgloveSink
        Or any object with ``add_topic(name, type_name) -> key``, a ``watched`` set of keys and
        ``write(key, log_time_ns, data)``, ``close()``.
    max_rate : float
        Hz of wall time per channel (0: every message, sent in batches every
        :data:`EVERY_MESSAGE_PERIOD` s, the oldest beyond :data:`EVERY_MESSAGE_BACKLOG` dropped).
    report : callable of str, optional
        Where the sink's first error goes (default: a line on stderr).
    """

    def __init__(self, bag: Any, sink: Any, max_rate: float = DEFAULT_MAX_RATE, report: Callable[[str], None] | None = None):
        if not (math.isfinite(max_rate) and max_rate >= 0):
            raise LiveViewError(f"--max-rate must be a finite number >= 0 Hz (0: every message), got {max_rate!r}")
        self._bag = bag
        self._bag_write = bag.write
        self._sink = sink
        self.bag_dir = bag.bag_dir
        self.max_rate = float(max_rate)
        self._period = 1.0 / max_rate if max_rate > 0 else EVERY_MESSAGE_PERIOD
        #: key -> (log time, bytes) of the newest message of each watched channel not yet sent (max_rate > 0)
        self._newest: dict[int, tuple[int, bytes]] = {}
        #: (key, log time, bytes) of every watched message not yet sent (max_rate 0)
        self._every: deque | None = deque(maxlen=EVERY_MESSAGE_BACKLOG) if max_rate == 0 else None
        self._names: dict[str, int] = {}
        self._report = report or (lambda text: print(f"[recorder] {text}", file=sys.stderr, flush=True))
        #: messages the sink accepted, and the calls that raised
        self.sent = 0
        self.errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    def add_topic(self, name: str, type_name: str, offered_qos_profiles: Sequence[dict] = ()) -> int:
        """The topic in the bag and a channel for it in the sink, under one key."""
        if name in self._names:
            return self._names[name]
        key = self._bag.add_topic(name, type_name, offered_qos_profiles)
        sink_key = self._sink.add_topic(name, type_name)
        if sink_key != key:
            raise LiveViewError(f"topic {name}: bag key {key} but live-view key {sink_key}; give LiveFeed a fresh "
                                "bag writer and sink (every topic must be added through the feed)")
        self._names[name] = key
        return key

    def write(self, key: int, log_time_ns: int, data: bytes, publish_time_ns: int | None = None, sequence: int = 0,
              receive_ns: int | None = None) -> None:
        """Record one message (:meth:`biped_bag.writer.BagWriter.write`) and, if a client watches its channel,
        keep it for the viewers."""
        self._bag_write(key, log_time_ns, data, publish_time_ns, sequence, receive_ns)
        if key in self._sink.watched:
            if self._every is None:
                self._newest[key] = (log_time_ns, data)
            else:
                self._every.append((key, log_time_ns, data))

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._sink.watched and not self._newest and not self._every:
                self._stop.wait(IDLE_WAIT)
                continue
            self._stop.wait(self._period)
            self._send_pending()

    def _send_pending(self) -> None:
        """Hand what is pending to the sink (pop by pop: a message stored meanwhile waits for the next round)."""
        if self._every is None:
            for key in list(self._newest):
                item = self._newest.pop(key, None)
                if item is not None:
                    self._send(key, *item)
        else:
            every = self._every
            while every:
                self._send(*every.popleft())

    def _send(self, key: int, log_time_ns: int, data: bytes) -> None:
        try:
            self._sink.write(key, log_time_ns, data)
            self.sent += 1
        except Exception as exc:  # noqa: BLE001 - a viewer's failure must never reach the recording
            self.errors += 1
            if self.errors == 1:
                self._report(f"live view: sending to the viewers failed ({type(exc).__name__}: {exc}); the bag is "
                             "not affected, further errors are counted, not reported")

    def summary(self) -> str:
        """One line: what went to the viewers."""
        how = f"the newest of each watched channel at {self.max_rate:g} Hz" if self.max_rate else "every message"
        errors = f", {self.errors} failed sends" if self.errors else ""
        return f"live view: {self.sent} messages sent ({how}){errors}"

    def close(self) -> None:
        """Stop the thread (waiting at most :data:`CLOSE_TIMEOUT` s for a blocked sink) and close the sink;
        the bag is left to the caller."""
        self._stop.set()
        self._thread.join(CLOSE_TIMEOUT)
        if self._thread.is_alive():
            self._report(f"live view: the sink did not return within {CLOSE_TIMEOUT:g} s; closing it anyway "
                         "(the bag is not affected)")
        try:
            self._sink.close()
        except Exception as exc:  # noqa: BLE001
            self._report(f"live view: closing the server failed ({type(exc).__name__}: {exc})")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="biped-live-view",
        description="Serve every topic of the running ROS 2 graph over the Foxglove WebSocket protocol "
                    "(raw CDR with its ros2msg schema); open ws://HOST:PORT in Foxglove.",
        epilog="ROS arguments go after --ros-args.",
    )
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port of the WebSocket server ({DEFAULT_PORT}; 0: any free port)")
    p.add_argument("--host", default=DEFAULT_HOST, help=f"interface to bind ({DEFAULT_HOST}; 0.0.0.0 serves other machines)")
    p.add_argument("--wall-time", action="store_true", help="stamp messages with their reception time instead of their sim time")
    p.add_argument("--max-rate", type=float, default=DEFAULT_MAX_RATE,
                   help=f"sample each viewed topic at this rate, Hz of wall time: its newest message goes to the viewers, "
                        f"the older ones never wake the bridge ({DEFAULT_MAX_RATE:g}; 0: every message, each by a callback)")
    p.add_argument("--nice", type=int, default=DEFAULT_NICE,
                   help=f"lower the bridge's CPU priority by this much (os.nice; {DEFAULT_NICE}): a viewer must not take "
                        "CPU from the control loop; 0 keeps the priority")
    p.add_argument("--poll-period", type=float, default=0.1, help="graph polling period, s (0.1)")
    p.add_argument("--executor", choices=("events", "single"), default="events",
                   help="rclpy executor: 'events' (EventsExecutor, fastest; default) or 'single' (SingleThreadedExecutor)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the bridge until SIGINT/SIGTERM. Exit status 0, or 2 for a bad argument or a port in use."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.utilities import remove_ros_args

    from biped_bag.errors import BagArgumentError
    from biped_bag.recorder import Recorder, RecorderOptions

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(["biped-live-view", *argv])[1:])
    # --max-rate R > 0: sample each viewed topic at R Hz (its newest message; the others never reach Python);
    # 0: every message, each by a callback.
    sample_period = 1.0 / args.max_rate if args.max_rate > 0 and math.isfinite(args.max_rate) else 0.0
    options = RecorderOptions(poll_period=args.poll_period, parameter_snapshot=False, use_sim_time=not args.wall_time, depth=100,
                              best_effort=True, on_demand=True, sample_period=sample_period)
    try:
        options.validate()
        if not 0 <= args.port <= 65535:
            raise BagArgumentError(f"--port must be 0..65535, got {args.port}")
        if not 0 <= args.nice <= 19:
            raise BagArgumentError(f"--nice must be 0..19, got {args.nice}")
        if args.nice:
            os.nice(args.nice)
        if not (math.isfinite(args.max_rate) and args.max_rate >= 0):
            raise LiveViewError(f"--max-rate must be a finite number >= 0 Hz (0: every message), got {args.max_rate!r}")
        # sampling already sends at most one message per channel and period: no second throttle in the sink
        sink = FoxgloveSink(args.port, args.host, 0.0 if sample_period else args.max_rate)
    except (BagArgumentError, LiveViewError) as exc:
        print(f"biped-live-view: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(f"[foxglove_bridge] serving the graph on ws://{args.host}:{sink.port} (Foxglove: Open connection -> "
          f"Foxglove WebSocket)", file=sys.stderr, flush=True)
    rclpy.init(args=["biped-live-view", *argv])
    node = executor = None
    try:
        node = Recorder(sink, options, node_name=NODE_NAME, use_message_info=False)
        if args.executor == "events":
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.stop()
        sink.close()
        how = (f"sampled at {args.max_rate:g} Hz (newer messages replace older ones in the reader)" if sample_period else
               f"{sink.throttled} above --max-rate not sent")
        print(f"[foxglove_bridge] stopped: {sink.messages} messages sent, {how}", file=sys.stderr, flush=True)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        time.sleep(0)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The ``foxglove_bridge`` node: serve the running graph live over the Foxglove WebSocket protocol.

Command line (``biped-run --foxglove [PORT]`` and ``run_walking.sh --foxglove [PORT]`` start it; or
``python -m biped_bag.live_view``)::

    python -m biped_bag.live_view [--port 8765] [--host 127.0.0.1] [--wall-time] [--ros-args ...]

Then open Foxglove (the desktop app or the web app), "Open connection" -> "Foxglove WebSocket",
``ws://localhost:8765`` (``docs/bags.md``); ``ros2_ws/foxglove_layout.json`` is the layout for it.

It is the recorder (:class:`biped_bag.recorder.Recorder`: the same graph polling, raw subscriptions and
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
from typing import Any, Sequence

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
        self._channels.append(fg.Channel(name, schema=schema, message_encoding=SERIALIZATION_FORMAT))
        self._next_ns.append(0)
        return len(self._channels) - 1

    def wanted(self, key: int) -> bool:
        """At least one client is subscribed to the channel of topic ``key`` (the recorder, in on-demand
        mode, keeps a ROS subscription to the topic exactly while this holds)."""
        cid = self._channels[key].id()
        with self._lock:
            return bool(self._clients.get(cid))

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

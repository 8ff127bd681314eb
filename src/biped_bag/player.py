"""The ``player`` node: republish a bag's messages with their recorded timing (``ros2_ws/replay.sh``).

Command line (``./ros2_ws/replay.sh`` or ``python -m biped_bag.player``)::

    replay.sh BAG [--rate R] [--topics T [T ...]] [--loop] [--depth N]
              [--wait-for-subscribers S] [--delay S] [--ros-args ...]
    replay.sh BAG --compare human_controller|prosthesis_controller [--params FILE]
              [--tolerance 1e-9] [--tick-timeout S] [--log FILE]

With ``--compare`` the bag is not played into the current graph: one controller node is re-driven from
it in a fresh domain and its commands are compared with the recorded ones
(:mod:`biped_bag.replay_compare`; exit 0 identical, 1 different, 2 error). Otherwise:

* Messages are published in log-time order, message ``i`` at ``t0 + (log_time_i - log_time_0) / R``
  (wall clock), as the recorded CDR bytes (raw publishing: nothing is re-serialized).
* ``/clock`` is one of the recorded topics and is replayed like the others, so nodes started with
  ``use_sim_time:=true`` are driven by the recorded simulation time (scaled by ``R`` in wall time).
* QoS per topic: the recorded publishers' reliability and durability (transient local is kept, so
  latched topics stay latched), keep-last ``--depth`` (1000) so a subscriber that lags at high rates
  does not lose messages.
* ``/recorder/parameters`` (the recorder's parameter snapshots) is not replayed unless named in
  ``--topics``: it describes the recording, it is not graph traffic.
* ``--wait-for-subscribers S``: before playing, wait up to ``S`` s until every publisher has a
  subscriber (e.g. a recorder started before the player), then play; ``--delay S``: sleep ``S`` s
  after creating the publishers (discovery), like ``ros2 bag play --delay``.
* ``--loop`` plays the bag again and again; Ctrl-C (SIGINT) or SIGTERM stops cleanly at any time.
  At the end the player waits (up to 5 s) until reliable subscribers acknowledged every message.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from typing import Any, Sequence

from biped_core.layout import ALLOWED_SUBSCRIPTIONS
from biped_bag.bag import Bag, open_bag
from biped_bag.errors import BagArgumentError, MessageTypeError
from biped_bag.format import PARAMETER_SNAPSHOT_TOPIC, TopicInfo, import_message_class
from biped_bag.qos import qos_from_dict

DEFAULT_DEPTH = 1000
_SLEEP_SLICE = 0.05  # s: longest uninterrupted sleep, so that Ctrl-C is handled promptly


def playback_qos(topic: TopicInfo, depth: int) -> Any:
    """Offer what the recorded publishers offered (first profile; rosbag2 does the same) with keep-last ``depth``."""
    from rclpy.qos import QoSProfile

    if topic.offered_qos_profiles:
        return qos_from_dict(topic.offered_qos_profiles[0], depth=depth)
    return QoSProfile(depth=depth)


class Player:
    """Republish a bag. Built by :func:`main`; usable from Python with an existing rclpy context.

    Parameters
    ----------
    bag : Bag
    node : rclpy.node.Node
        Node that owns the publishers.
    rate : float
        Playback speed factor (> 0).
    topics : sequence of str, optional
        Only these topics (all but ``/recorder/parameters`` by default).
    depth : int
        Keep-last depth of the publishers.

    Raises
    ------
    BagArgumentError
        ``rate <= 0`` or a requested topic not in the bag.
    """

    def __init__(self, bag: Bag, node: Any, *, rate: float = 1.0, topics: Sequence[str] | None = None, depth: int = DEFAULT_DEPTH):
        if not rate > 0:
            raise BagArgumentError(f"--rate must be > 0, got {rate}")
        if depth < 1:
            raise BagArgumentError(f"--depth must be >= 1, got {depth}")
        names = {t.name for t in bag.info.topics}
        if topics:
            missing = [t for t in topics if t not in names]
            if missing:
                raise BagArgumentError(
                    f"topics {missing} are not in bag {str(bag.path)!r}; it has: {', '.join(sorted(names))}"
                )
            selected = list(topics)
        else:
            selected = [t.name for t in bag.info.topics if t.name != PARAMETER_SNAPSHOT_TOPIC]
        self.bag = bag
        self.node = node
        self.rate = float(rate)
        self.publishers: dict[str, Any] = {}
        self.published: dict[str, int] = {}
        for t in bag.info.topics:
            if t.name not in selected or t.message_count == 0:
                continue
            try:
                cls = import_message_class(t.type)
            except MessageTypeError as exc:
                node.get_logger().warning(f"not replaying {t.name}: {exc}")
                continue
            self.publishers[t.name] = node.create_publisher(cls, t.name, playback_qos(t, depth))
            self.published[t.name] = 0
        self._stop = False

    def stop(self) -> None:
        """Ask :meth:`play` to return (thread- and signal-safe)."""
        self._stop = True

    @property
    def stopped(self) -> bool:
        return self._stop

    def wait_for_subscribers(self, timeout: float) -> bool:
        """Wait until every publisher has a subscriber; ``False`` on timeout or stop."""
        deadline = time.monotonic() + timeout
        while not self._stop:
            if all(p.get_subscription_count() > 0 for p in self.publishers.values()):
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return False

    def _sleep_until(self, target: float) -> None:
        while not self._stop:
            dt = target - time.perf_counter()
            if dt <= 0:
                return
            time.sleep(min(dt, _SLEEP_SLICE))

    def play(self, loop: bool = False) -> int:
        """Publish the bag (again and again with ``loop``); returns the number of messages published."""
        total = 0
        topics = list(self.publishers)
        if not topics:
            return 0
        while not self._stop:
            t0_wall: float | None = None
            t0_log = 0
            for topic, log_ns, data in self.bag.messages(topics, raw=True):
                if self._stop:
                    break
                if t0_wall is None:
                    t0_wall, t0_log = time.perf_counter(), log_ns
                self._sleep_until(t0_wall + (log_ns - t0_log) / 1e9 / self.rate)
                if self._stop:
                    break
                self.publishers[topic].publish(data)
                self.published[topic] += 1
                total += 1
            if not loop:
                break
        return total

    def wait_for_acks(self, timeout: float = 5.0) -> None:
        """Wait until reliable subscribers have acknowledged everything published."""
        from rclpy.duration import Duration

        for p in self.publishers.values():
            p.wait_for_all_acked(Duration(seconds=timeout))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="replay.sh", description="Republish a bag with its recorded timing.")
    p.add_argument("bag", help="bag directory (holding metadata.yaml and the .mcap file)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (1.0)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics")
    p.add_argument("--loop", action="store_true", help="play again and again until Ctrl-C")
    p.add_argument("--depth", type=int, default=DEFAULT_DEPTH, help=f"keep-last depth of the publishers ({DEFAULT_DEPTH})")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S", help="wait up to S s for a subscriber on every topic")
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="sleep S s after creating the publishers")
    g = p.add_argument_group("controller regression replay (biped_bag.replay_compare)")
    g.add_argument("--compare", metavar="NODE", choices=sorted(ALLOWED_SUBSCRIPTIONS),
                   help="re-drive this controller node alone from the bag and compare its commands with the recorded ones")
    g.add_argument("--params", metavar="FILE", help="with --compare: parameters (e.g. gains) over the recorded ones")
    g.add_argument("--tolerance", type=float, default=1e-9, help="with --compare: max |difference| accepted, N m (1e-9)")
    g.add_argument("--tick-timeout", type=float, default=5.0, help="with --compare: s to wait for each answer (5)")
    g.add_argument("--log", metavar="FILE", help="with --compare: write the replayed node's output here")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the player; see the module docstring. Exit status 0, 2 for a bad bag or argument."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(remove_ros_args(["replay.sh", *argv])[1:])
    if args.compare:
        from biped_bag.replay_compare import run as run_compare

        if args.loop or args.topics or args.rate != 1.0:
            print("replay: --compare drives the node in lockstep: --rate, --topics and --loop do not apply", file=sys.stderr)
            return 2
        return run_compare(args)
    if args.params:
        print("replay: --params needs --compare NODE", file=sys.stderr)
        return 2
    try:
        bag = open_bag(args.bag)
        bag.summary()  # an unfinalized .mcap fails here, with the fix in the message
        if args.delay < 0 or args.wait_for_subscribers < 0:
            raise BagArgumentError("--delay and --wait-for-subscribers must be >= 0 s")
    except (OSError, ValueError, LookupError) as exc:
        print(f"replay: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    # our own handlers: the player loop is not an executor, so it must see the signal itself
    rclpy.init(args=["replay.sh", *argv], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("player")
    player = None
    try:
        try:
            player = Player(bag, node, rate=args.rate, topics=args.topics, depth=args.depth)
        except BagArgumentError as exc:
            print(f"replay: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 2
        previous = {s: signal.signal(s, lambda *_: player.stop()) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            if args.delay:
                player._sleep_until(time.perf_counter() + args.delay)
            if args.wait_for_subscribers and not player.wait_for_subscribers(args.wait_for_subscribers):
                if not player.stopped:
                    lonely = [t for t, p in player.publishers.items() if p.get_subscription_count() == 0]
                    node.get_logger().warning(f"no subscriber after {args.wait_for_subscribers} s on {lonely}; playing anyway")
            t0 = time.perf_counter()
            try:
                n = player.play(loop=args.loop)
            except (OSError, ValueError, LookupError) as exc:  # a damaged chunk met while playing
                print(f"replay: {type(exc).__name__}: {exc}", file=sys.stderr)
                return 2
            elapsed = time.perf_counter() - t0
            if not player.stopped:
                player.wait_for_acks()
            counts = ", ".join(f"{t}: {c}" for t, c in player.published.items())
            print(f"[player] published {n} messages in {elapsed:.3f} s ({counts})", file=sys.stderr)
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

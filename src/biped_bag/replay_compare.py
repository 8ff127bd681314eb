"""Controller regression replay: re-drive one controller node from a bag and compare its commands.

::

    replay.sh BAG --compare human_controller|prosthesis_controller [--params FILE]
              [--tolerance 1e-9] [--tick-timeout S] [--log FILE]

1. The controller node is started alone, as its own process, in a fresh ROS domain (a random id, not
   the caller's), with the parameters recorded in the bag at the start: the recorder's snapshot of the
   node on ``/recorder/parameters`` (:func:`recorded_parameters`), so that the replay reproduces the
   run. Without ``--params`` the changes accepted later (``/parameter_events``, e.g. from
   ``biped-set-gains``) are set again at the same point of the sensor stream, so the node stages them
   and applies them at the same impact as it did. ``--params FILE`` replaces some or all of the start
   values instead (e.g. a candidate gain set; checked like ``biped-run --gains``), and no recorded
   change is replayed. The node's ``input_timeout`` is raised to 0.6 x ``--tick-timeout``
   (:func:`replay_input_timeout`): the player's pauses are not silent sensors.
2. Only the node's own sensor topics (``layout.ALLOWED_SUBSCRIPTIONS``) are played, as the recorded
   bytes, in tick order (each topic's messages in recorded order, :func:`tick_order`) and in lockstep
   with the node's answers: when tick k's messages are all
   out (or the next tick begins), the player waits for the node's command stamped k -- if the run
   recorded one -- before it goes on. Out-of-order or mis-stamped messages of the run are played where
   they were, so faults replay too.
3. The replayed commands are compared with the recorded ones of the same stamps (safe commands
   included; the ``stale`` ones, which depend on wall-clock pauses, are skipped). The report gives
   the number of ticks compared and max |difference| per joint (N m).

Exit status: 0 every compared command within ``--tolerance`` (1e-9 N m: identical gains reproduce
bit for bit) and none missing; 1 a difference above it or a command that did not come; 2 an error (bag
or parameter file unusable, the node did not start, nothing to compare).
"""

from __future__ import annotations

import os
import random
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from biped_core.layout import ALLOWED_SUBSCRIPTIONS

from biped_bag.bag import Bag, open_bag, parameter_history
from biped_ros.param_files import ParameterFileError, controller_parameters, write_parameter_file

EXIT_SAME = 0
EXIT_DIFFERENT = 1
EXIT_ERROR = 2
DEFAULT_TOLERANCE = 1e-9
#: Wall seconds to wait for the replayed node's answer to a tick (a faulted tick takes FAULT_GRACE).
DEFAULT_TICK_TIMEOUT = 5.0
STARTUP_TIMEOUT = 60.0
#: Parameters of the run that are not handed to the replayed node.
NOT_REPLAYED = ("stats_file", "use_sim_time", "start_type_description_service")


#: The replayed node's stale threshold is at least this fraction of the tick timeout (see
#: :func:`replay_input_timeout`).
STALE_FRACTION_OF_TICK_TIMEOUT = 0.6


def replay_input_timeout(recorded: float | None, tick_timeout: float) -> float:
    """The ``input_timeout`` (s) the replayed node gets: the recorded one, raised to
    ``STALE_FRACTION_OF_TICK_TIMEOUT * tick_timeout``.

    Staleness is wall time. In the run a topic went stale when its sensor was silent; in the replay every
    topic is silent while the player waits for an answer or is paused by a loaded machine, and a topic
    counted stale there turns the next tick, whose messages are still on their way, into a faulted one
    (a safe command the run did not give). Raised, a pause must be that long to count, and a topic that
    died in the run still goes stale in the replay before the player gives up on the tick. 0 (never
    stale) stays 0.
    """
    from biped_ros.controller_node import DEFAULT_INPUT_TIMEOUT

    recorded = DEFAULT_INPUT_TIMEOUT if recorded is None else float(recorded)
    if recorded == 0.0:
        return 0.0
    return max(recorded, STALE_FRACTION_OF_TICK_TIMEOUT * float(tick_timeout))


class CompareError(RuntimeError):
    """The replay cannot run (the message says why and how to fix it)."""


@dataclass
class SensorMessage:
    topic: str
    log_time_ns: int
    stamp_ns: int
    data: bytes


@dataclass
class CompareResult:
    """Outcome of a comparison.

    Attributes
    ----------
    node : str
    joints : tuple of str
    compared : int
        Ticks whose command was both recorded and replayed.
    max_abs_diff : (3,) array
        N m, per joint, over the compared ticks.
    missing : list of int
        Stamps (ns) with a recorded command that the replayed node did not answer.
    extra : list of int
        Stamps the replayed node answered that have no recorded command.
    kind_mismatches : int
        Ticks answered by the control law in one run and by the safe command in the other (the kinds of
        the commands' status, ``/<subsystem>/command_status``).
    first_kind_mismatch : tuple or None
        ``(t in s, recorded kind, replayed kind)`` of the first of them.
    parameters : dict
        The parameters the replayed node was started with.
    changes_applied : int
        Recorded parameter changes set again during the replay.
    """

    node: str
    joints: tuple
    compared: int = 0
    max_abs_diff: np.ndarray = field(default_factory=lambda: np.zeros(3))
    missing: list = field(default_factory=list)
    extra: list = field(default_factory=list)
    kind_mismatches: int = 0
    first_kind_mismatch: tuple | None = None
    parameters: dict = field(default_factory=dict)
    changes_applied: int = 0

    def ok(self, tolerance: float) -> bool:
        return self.compared > 0 and not self.missing and bool(np.all(self.max_abs_diff <= tolerance))

    def format(self, tolerance: float) -> str:
        diffs = ", ".join(f"{j} {d:.3g}" for j, d in zip(self.joints, self.max_abs_diff))
        lines = [
            f"compared {self.compared} ticks of {self.node}; max |u_replay - u_recorded|: {diffs} N m",
        ]
        if self.missing:
            lines.append(f"{len(self.missing)} recorded commands were not replayed (first at t = {self.missing[0] / 1e9:.4f} s)")
        if self.extra:
            lines.append(f"{len(self.extra)} replayed commands have no recorded counterpart")
        if self.kind_mismatches:
            lines.append(f"{self.kind_mismatches} ticks answered by the control law in one run and the safe command in the other"
                         + (" (first at t = {:.4f} s: recorded {}, replayed {})".format(*self.first_kind_mismatch)
                            if self.first_kind_mismatch else ""))
        verdict = "identical" if self.ok(tolerance) else "DIFFERENT"
        lines.append(f"result: {verdict} (tolerance {tolerance:g} N m)")
        return "\n".join(lines)


# --- what the bag holds ----------------------------------------------------------------------------------


def _subsystem(node: str):
    from biped_core.layout import SUBSYSTEMS

    from biped_ros.topics import NODE_OF_SUBSYSTEM

    for sub in SUBSYSTEMS:
        if NODE_OF_SUBSYSTEM[sub.name] == node:
            return sub
    raise CompareError(f"--compare {node!r}: not a controller node; choose one of {sorted(ALLOWED_SUBSCRIPTIONS)}")


def sensor_messages(bag: Bag, node: str) -> list[SensorMessage]:
    """The node's sensor messages (its ``ALLOWED_SUBSCRIPTIONS``), raw, with their stamps, in tick order:
    :func:`tick_order` of the log-time order."""
    from rclpy.serialization import deserialize_message

    from biped_ros.stamps import ns_from_stamp
    from biped_ros.topics import message_class, topic

    names = sorted(ALLOWED_SUBSCRIPTIONS[node])
    present = {t.name for t in bag.info.topics if t.message_count > 0}
    lacking = [n for n in names if n not in present]
    if lacking:
        raise CompareError(f"bag {str(bag.path)!r} has no messages on {lacking}: {node} cannot be driven from it")
    classes = {n: message_class(topic(n).msg_type) for n in names}
    out = []
    for name, log_ns, data in bag.messages(names, raw=True):
        stamp = ns_from_stamp(deserialize_message(data, classes[name]).header.stamp)
        out.append(SensorMessage(name, log_ns, stamp, bytes(data)))
    return tick_order(out)


def tick_order(msgs: list[SensorMessage]) -> list[SensorMessage]:
    """Merge the topics' streams by stamp, each topic's own messages kept in their recorded order.

    A wall-clock bag logs each message when the recorder received it, and the recorder's reader of one
    topic can fall behind another's: tick k's IMU logged after tick k+1's phase. The controller did not
    see that order (in lockstep tick k+1 is sent only after tick k was answered), and a replay in log
    order would hold tick k until its answer times out. Within a topic the recorded order is the order
    of delivery (one reliable writer), so a mis-stamped message stays where its topic delivered it.
    """
    import heapq

    streams: dict[str, list[SensorMessage]] = {}
    for m in msgs:
        streams.setdefault(m.topic, []).append(m)
    return list(heapq.merge(*streams.values(), key=lambda m: m.stamp_ns))


def command_kinds(statuses) -> dict[int, str]:
    """``{stamp: kind}`` from command-status messages (``/<subsystem>/command_status``, in order).

    A command whose stamp has no status is the control law's (see
    :func:`biped_ros.conversions.command_status_msg`); a status that does not parse is skipped.
    """
    from biped_ros.conversions import MessageError, command_kind_from_status

    out = {}
    for msg in statuses:
        try:
            stamp, kind = command_kind_from_status(msg)
        except MessageError:
            continue
        out[stamp] = kind
    return out


def recorded_commands(bag: Bag, node: str) -> dict[int, tuple[np.ndarray, str]]:
    """``{stamp: (torques, kind)}`` of the node's recorded commands, ``kind`` ``'control_law'`` or ``'safe'``
    (the ``'stale'`` ones, held while the inputs were silent and answering no tick, left out).

    The kinds come from the bag's ``/<subsystem>/command_status``; bags recorded before that topic existed
    marked safe and stale commands in ``header.frame_id`` (``'safe'``, ``'stale'``), which is read then.
    """
    from biped_ros.conversions import COMMAND_LAW, COMMAND_STALE
    from biped_ros.stamps import ns_from_stamp
    from biped_ros.topics import command_status_topic, command_topic

    sub = _subsystem(node)
    name, status = command_topic(sub).name, command_status_topic(sub).name
    present = {t.name for t in bag.info.topics}
    if name not in present:
        raise CompareError(f"bag {str(bag.path)!r} has no {name} topic: nothing to compare with")
    kinds = command_kinds(msg for _t, _l, msg in bag.messages([status])) if status in present else {}
    out = {}
    for _topic, _log, msg in bag.messages([name]):
        stamp = ns_from_stamp(msg.header.stamp)
        kind = kinds.get(stamp) or (msg.header.frame_id or COMMAND_LAW)  # old bags: the kind in frame_id
        if kind == COMMAND_STALE:
            continue
        out[stamp] = (np.array(msg.effort, dtype=float), kind)
    return out


def recorded_parameters(bag: Bag, node: str) -> tuple[dict[str, Any], int]:
    """The node's parameter values when the recorder first discovered it (its snapshot on
    ``/recorder/parameters``), and the log time of that snapshot.

    These are the values the node was started with, normally before tick 0 (``biped-run`` starts the
    recorder first): a gain change accepted later is staged by the node and applied at an impact, so it
    is replayed as a change (:func:`recorded_changes`), not as a start value.

    Raises
    ------
    CompareError
        If the bag has no snapshot of the node.
    """
    fqn = "/" + node
    snaps = [c for c in parameter_history(bag) if c.node == fqn and c.source == "snapshot"]
    if not snaps:
        raise CompareError(
            f"bag {str(bag.path)!r} has no parameter snapshot of {fqn} on /recorder/parameters "
            f"(recorded with --no-parameter-snapshot?); pass the gains with --params FILE"
        )
    t = min(c.log_time_ns for c in snaps)
    return {c.name: c.value for c in snaps if c.log_time_ns == t}, t


def recorded_changes(bag: Bag, node: str, after_ns: int) -> list[tuple[int, dict[str, Any]]]:
    """Accepted parameter changes of the node after ``after_ns``: ``[(log time, {name: value}), ...]``."""
    fqn = "/" + node
    out: list[tuple[int, dict]] = []
    for c in parameter_history(bag):
        if c.node != fqn or c.source not in ("changed", "new") or c.log_time_ns <= after_ns or c.name in NOT_REPLAYED:
            continue
        if out and out[-1][0] == c.log_time_ns:
            out[-1][1][c.name] = c.value
        else:
            out.append((c.log_time_ns, {c.name: c.value}))
    return out


def node_parameters(recorded: dict[str, Any], node: str) -> dict[str, Any]:
    """The recorded values the replayed node is started with: its gains and settings (doubles as floats)."""
    from biped_ros.param_files import _controller_types

    types = _controller_types(_subsystem(node))
    out = {}
    for name, value in recorded.items():
        if name in NOT_REPLAYED or name not in types:
            continue
        out[name] = [float(v) for v in value] if isinstance(value, list) and types[name] is list else value
    return out


# --- the replay ---------------------------------------------------------------------------------------------


def _fresh_domain() -> int:
    caller = os.environ.get("ROS_DOMAIN_ID", "").strip()
    choices = [d for d in range(10, 102) if str(d) != caller]
    return random.SystemRandom().choice(choices)


def compare(
    bag_path: str,
    node: str,
    *,
    params_file: str | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
    tick_timeout: float = DEFAULT_TICK_TIMEOUT,
    log_path: str | None = None,
    progress=print,
) -> CompareResult:
    """Replay ``bag_path`` into a fresh ``node`` process and compare; see the module docstring.

    Raises
    ------
    CompareError, ParameterFileError, biped_bag.errors.* (OSError / ValueError)
        When the replay cannot run.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from biped_ros.conversions import effort_command_from_msg
    from biped_ros.launcher import ProcessGroup, describe_returncode
    from biped_ros.run_walking import NODE_MODULES
    from biped_ros.stamps import ns_from_stamp
    from biped_ros.topics import command_status_topic, command_topic, create_publisher, qos, sensor_topics

    sub = _subsystem(node)
    bag = open_bag(bag_path)
    bag.summary()
    msgs = sensor_messages(bag, node)
    rec_cmds = recorded_commands(bag, node)
    if not rec_cmds:
        raise CompareError(f"bag {bag_path!r} holds no command of {node}: nothing to compare with")
    first_log = msgs[0].log_time_ns
    overrides = controller_parameters(params_file, sub) if params_file else {}
    if params_file and not overrides:
        raise CompareError(f"--params {params_file!r} has no parameters for {node} (no '/{node}:' or '/**:' section)")
    try:
        recorded, t_params = recorded_parameters(bag, node)
    except CompareError:
        if not params_file:
            raise
        recorded, t_params = {}, first_log
    params = node_parameters(recorded, node)
    params["input_timeout"] = replay_input_timeout(params.get("input_timeout"), tick_timeout)
    params.update(overrides)
    changes = [] if params_file else recorded_changes(bag, node, t_params)
    result = CompareResult(node, sub.input_names, parameters=dict(params))

    domain = _fresh_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    with tempfile.TemporaryDirectory(prefix="replay-compare-") as tmp:
        pfile = write_parameter_file(os.path.join(tmp, "params.yaml"), {node: params})
        log_path = log_path or os.path.join(tmp, f"{node}.log")
        argv = [sys.executable, "-m", NODE_MODULES[node], "--ros-args", "--params-file", str(pfile)]
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=domain)
        group = ProcessGroup(env, grace=3.0)
        driver = None
        try:
            child = group.start(node, argv, log_path=log_path)
            driver = rclpy.create_node("replay_compare", context=ctx)
            pubs = {t.name: create_publisher(driver, t) for t in sensor_topics(node)}
            got: dict[int, np.ndarray] = {}
            statuses: list = []

            def on_command(msg):
                got[ns_from_stamp(msg.header.stamp)] = effort_command_from_msg(sub, msg)

            cmd_topic, status_topic = command_topic(sub), command_status_topic(sub)
            from biped_ros.topics import message_class

            cmd_sub = driver.create_subscription(message_class(cmd_topic.msg_type), cmd_topic.name, on_command, qos(1000))
            driver.create_subscription(message_class(status_topic.msg_type), status_topic.name, statuses.append, qos(1000))
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(driver)

            def spin_until(pred, timeout):
                deadline = time.monotonic() + timeout
                while not pred():
                    if child.returncode is not None:
                        tail = open(log_path).read()[-2000:] if os.path.exists(log_path) else ""
                        raise CompareError(f"{node} exited ({describe_returncode(child.returncode)}) during the replay:\n{tail}")
                    if time.monotonic() > deadline:
                        return False
                    executor.spin_once(timeout_sec=0.005)
                return True

            # >= 2: a controller's pinned input is two readers (biped_ros.pinned: data + wake-up), both must match
            ready = lambda: all(p.get_subscription_count() >= 2 for p in pubs.values()) and cmd_sub.get_publisher_count() >= 1  # noqa: E731
            if not spin_until(ready, STARTUP_TIMEOUT):
                raise CompareError(f"{node} did not come up within {STARTUP_TIMEOUT:g} s on ROS_DOMAIN_ID={domain}")
            client = AsyncParameterClient(driver, node)
            if changes and not client.wait_for_services(timeout_sec=10.0):
                raise CompareError(f"the parameter services of {node} did not appear")
            spin_until(lambda: False, 0.2)  # discovery is not atomic: let every reader match
            progress(
                f"replay: {node} on ROS_DOMAIN_ID={domain}, {len(msgs)} sensor messages, {len(rec_cmds)} recorded commands, "
                + ("parameters from " + (f"{params_file} over the recording" if params_file else "the recording"))
            )

            highest = None
            seen: dict[int, set] = {}
            awaited: set[int] = set()
            n_topics = len(pubs)

            def await_answer(stamp):
                awaited.add(stamp)
                if stamp in rec_cmds:
                    spin_until(lambda: stamp in got, tick_timeout)

            for m in msgs:
                while changes and changes[0][0] <= m.log_time_ns:
                    _t, values = changes.pop(0)
                    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
                    spin_until(future.done, 10.0)
                    result.changes_applied += 1
                if highest is not None and m.stamp_ns > highest and highest not in awaited:
                    await_answer(highest)
                pubs[m.topic].publish(m.data)
                if highest is None or m.stamp_ns > highest:
                    highest = m.stamp_ns
                seen.setdefault(m.stamp_ns, set()).add(m.topic)
                if m.stamp_ns == highest and len(seen[highest]) == n_topics and highest not in awaited:
                    await_answer(highest)
            if highest is not None and highest not in awaited:
                await_answer(highest)
            spin_until(lambda: False, 0.1)  # late answers (e.g. a faulted last tick)
        finally:
            group.stop_all()
            if driver is not None:
                driver.destroy_node()
            rclpy.try_shutdown(context=ctx)

    from biped_ros.conversions import COMMAND_LAW, COMMAND_STALE

    kinds = command_kinds(statuses)
    replayed = {k: (u, kinds.get(k, COMMAND_LAW)) for k, u in got.items() if kinds.get(k) != COMMAND_STALE}
    diffs = []
    for stamp in sorted(rec_cmds):
        if stamp not in replayed:
            result.missing.append(stamp)
            continue
        (u_rec, f_rec), (u_rep, f_rep) = rec_cmds[stamp], replayed[stamp]
        diffs.append(np.abs(u_rep - u_rec))
        if f_rec != f_rep:
            result.kind_mismatches += 1
            if result.first_kind_mismatch is None:
                result.first_kind_mismatch = (stamp / 1e9, f_rec, f_rep)
    result.extra = sorted(set(replayed) - set(rec_cmds))
    result.compared = len(diffs)
    if diffs:
        result.max_abs_diff = np.max(np.array(diffs), axis=0)
    return result


def run(args) -> int:
    """The ``--compare`` mode of ``replay.sh`` (``args`` from :func:`biped_bag.player.build_parser`)."""
    try:
        result = compare(
            args.bag,
            args.compare,
            params_file=args.params,
            tolerance=args.tolerance,
            tick_timeout=args.tick_timeout,
            log_path=args.log,
        )
    except (CompareError, ParameterFileError, OSError, ValueError, LookupError) as exc:
        print(f"replay: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(result.format(args.tolerance), flush=True)
    return EXIT_SAME if result.ok(args.tolerance) else EXIT_DIFFERENT

"""ROS graph introspection: which node subscribes to or publishes what.

All functions read the graph as the given node sees it (discovery is asynchronous: a node that has
just started may not be visible yet; poll with :func:`wait_until`).
"""

from __future__ import annotations

import time
from typing import Callable, Iterable, Mapping


def node_names(node) -> set[str]:
    """Names of the nodes in the graph (without namespaces)."""
    return {name for name, _ns in node.get_node_names_and_namespaces()}


def subscriptions_of_node(node, node_name: str, namespace: str = "/") -> set[str]:
    """Topic names ``node_name`` subscribes to (empty when the node is not in the graph).

    Uses ``Node.get_subscriber_names_and_types_by_node``. rclpy adds no infrastructure subscription
    of its own (``/parameter_events`` is published, not subscribed; ``/clock`` is subscribed only with
    ``use_sim_time``), so the result is exactly what the node's code subscribed to.
    """
    try:
        return {name for name, _types in node.get_subscriber_names_and_types_by_node(node_name, namespace)}
    except Exception as err:  # rclpy raises NodeNameNonExistentError (an RCLError) for an unknown node
        if type(err).__name__ in ("NodeNameNonExistentError", "RCLError"):
            return set()
        raise


def subscribers_of(node, topic_name: str) -> set[str]:
    """Names of the nodes subscribed to ``topic_name``."""
    return {info.node_name for info in node.get_subscriptions_info_by_topic(topic_name)}


def publishers_of(node, topic_name: str) -> set[str]:
    """Names of the nodes publishing on ``topic_name``."""
    return {info.node_name for info in node.get_publishers_info_by_topic(topic_name)}


def missing_endpoints(
    node,
    subscriptions: Mapping[str, Iterable[str]] | None = None,
    publications: Mapping[str, Iterable[str]] | None = None,
) -> dict[str, list[str]]:
    """What is not (yet) in the graph.

    Parameters
    ----------
    subscriptions : mapping
        ``{node name: topics it must subscribe to}``.
    publications : mapping
        ``{node name: topics it must publish}``.

    Returns
    -------
    dict
        ``{node name: ["subscription to /a", "publisher of /b", ...]}`` for every node with something
        missing; empty when everything is there.
    """
    missing: dict[str, list[str]] = {}
    for who, topics in (subscriptions or {}).items():
        for t in sorted(topics):
            if who not in subscribers_of(node, t):
                missing.setdefault(who, []).append(f"subscription to {t}")
    for who, topics in (publications or {}).items():
        for t in sorted(topics):
            if who not in publishers_of(node, t):
                missing.setdefault(who, []).append(f"publisher of {t}")
    return missing


def describe_missing(missing: Mapping[str, list[str]], present: set[str]) -> str:
    """``'prosthesis_controller (not in the graph): no subscription to /a, publisher of /b'``, one per node, '; '-joined."""
    parts = []
    for who in sorted(missing):
        where = "in the graph, but" if who in present else "not in the graph"
        parts.append(f"{who} ({where}): no {', '.join(missing[who])}")
    return "; ".join(parts)


def wait_until(predicate: Callable[[], bool], spin_once: Callable[[float], None], timeout: float, poll: float = 0.05) -> bool:
    """Spin (``spin_once(poll)``) until ``predicate()`` is true or ``timeout`` wall seconds passed; return it."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        spin_once(min(poll, max(0.0, deadline - time.monotonic())))


def wait_for_graph(
    node,
    publishers: Mapping[str, object],
    subscriptions: Iterable[object],
    required_subscriptions: Mapping[str, Iterable[str]],
    required_publications: Mapping[str, Iterable[str]],
    listeners: Iterable[str],
    listened_topics: Iterable[str],
    spin_once: Callable[[float], None],
    timeout: float,
) -> None:
    """Spin until the graph is complete and matched (the simulator's start condition).

    Complete: every node of ``required_subscriptions`` / ``required_publications`` has its endpoints,
    and every node of ``listeners`` (e.g. a recorder) subscribes to every topic of ``listened_topics``.
    Matched: each of our ``publishers`` (``{topic: publisher}``) matches every subscription endpoint the
    graph shows, and each of our ``subscriptions`` has a publisher.

    Raises
    ------
    biped_core.scheduler.StartupTimeout
        Naming every node that is missing and what it does not subscribe to / publish.
    """
    import os

    from biped_core.scheduler import StartupTimeout

    listened = set(listened_topics)
    listeners = list(listeners)
    subscriptions = list(subscriptions)

    def listeners_missing():
        out = {}
        for n in listeners:
            lacking = listened - subscriptions_of_node(node, n)
            if lacking:
                out[n] = [f"subscription to {t}" for t in sorted(lacking)]
        return out

    def matched():  # by endpoints, not nodes: a pinned input is two readers of the node (biped_ros.pinned)
        if any(pub.get_subscription_count() < len(node.get_subscriptions_info_by_topic(name)) for name, pub in publishers.items()):
            return False
        return all(s.get_publisher_count() >= 1 for s in subscriptions)

    def ready():
        return not missing_endpoints(node, required_subscriptions, required_publications) and not listeners_missing() and matched()

    if not wait_until(ready, spin_once, timeout):
        missing = missing_endpoints(node, required_subscriptions, required_publications)
        missing.update(listeners_missing())
        detail = describe_missing(missing, node_names(node)) or "endpoints discovered but not matched"
        raise StartupTimeout(f"startup timeout after {timeout:g} s on ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}: {detail}")


def flush_writers(publishers: Iterable[object], timeout: float) -> bool:
    """Wait until every matched reader acknowledged every sample of ``publishers`` (at most ``timeout``
    wall s in all); True when all did.

    Before a node exits: samples a slow reader (a recorder under load) has not taken yet are lost with
    the writer. Fast DDS readers acknowledge on the writer's heartbeat, so this can take up to a
    heartbeat period (3 s by default; the simulator sets 0.1 s, :func:`use_prompt_acks`); the simulator
    calls it only when it has listeners that must hear every message.
    """
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout
    ok = True
    for pub in publishers:
        left = max(0.0, deadline - time.monotonic())
        ok = getattr(pub, "publisher", pub).wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
    return ok


#: s between the periodic heartbeats of this process's reliable Fast DDS writers with :func:`use_prompt_acks`
#: (Fast DDS's default: 3 s). A reader acknowledges a writer's last samples only when a heartbeat asks,
#: so :func:`flush_writers` at the end of a run waited up to a whole default period (2 to 3 s) for the
#: recorder's acknowledgements, while the controllers' inputs were silent: longer than their
#: ``input_timeout`` (0.5 s), so every default run ended with one stale-input event on each controller and
#: a safe command stamped seconds after the last tick. 0.1 s bounds the flush of a recorder that keeps up
#: to about 0.1 s; the cost is ten heartbeats a second per writer, against its thousand samples.
PROMPT_ACK_HEARTBEAT_PERIOD = 0.1
#: The environment variables Fast DDS reads its XML profiles file from (the first set one wins).
FASTDDS_PROFILES_ENV = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")

_PROMPT_ACK_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="biped_prompt_acks" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>{sec}</sec><nanosec>{nanosec}</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""


def use_prompt_acks(period: float = PROMPT_ACK_HEARTBEAT_PERIOD, env: dict | None = None) -> str | None:
    """Before ``rclpy.init``: give this process's Fast DDS writers a heartbeat every ``period`` s (a default
    XML profile in a temporary file, removed at exit), so that :func:`flush_writers` returns as soon as the
    readers have the samples. Returns the file, or None when the environment already names a profiles file
    (the caller's own Fast DDS configuration is left alone). Another RMW ignores it."""
    import atexit
    import os
    import tempfile

    env = os.environ if env is None else env
    if not (0 < period < 3):
        raise ValueError(f"the heartbeat period must be in (0, 3) s (Fast DDS's default is 3 s), got {period!r}")
    if any(env.get(name) for name in FASTDDS_PROFILES_ENV):
        return None
    ns = int(round(period * 1e9))
    fd, path = tempfile.mkstemp(prefix="biped_fastdds_", suffix=".xml")
    with os.fdopen(fd, "w") as fh:
        fh.write(_PROMPT_ACK_PROFILE.format(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000))
    env[FASTDDS_PROFILES_ENV[1]] = path

    def remove(p=path):
        try:
            os.unlink(p)
        except OSError:
            pass

    atexit.register(remove)
    return path

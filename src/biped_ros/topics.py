"""The node graph's topics, node names, message classes and QoS, bound once from :mod:`biped_core.layout`.

Every topic constant below is looked up in :data:`biped_core.layout.TOPICS` with
:func:`biped_core.layout.topic` (a misspelt name fails at import), and every node name is read from
the table's ``publisher`` column or from :data:`biped_core.layout.ALLOWED_SUBSCRIPTIONS`. Nodes import
these constants; no other module of the ROS edge spells a topic or node name.

QoS: every topic is reliable, keep-last, volatile. Subscriptions keep the last 10 messages (in lockstep
only one message per topic is ever in flight; in realtime mode a lagging controller skips to the newest
ticks instead of working through a backlog). Publishers keep the last :data:`PUBLISHER_DEPTH`: a
reliable keep-last writer overwrites samples that a slow reader has not acknowledged yet, so the
depth of the *writer* history is what a recorder that is descheduled for a while needs (1 s at 1 kHz;
with depth 10 a recorder that stalls for 10 ms loses messages). Depth does not affect QoS matching.

Best effort, for realtime runs over a lossy link: the controllers' sensor subscriptions
(``best_effort_inputs``) and the simulator's command subscriptions (``best_effort_commands``) can be
made best-effort readers (``biped-run --best-effort``). A reliable writer serves a best-effort reader
without retransmissions while its reliable readers (a recorder) still get everything, so a lost frame
costs the control loop one tick instead of a retransmission round (at 5 % loss the reliable readers saw
command ages of ~300 ms: ``bench/netns_experiment.py``). Lockstep needs every message and stays reliable.

Every publisher made by :func:`create_publisher` counts what it publishes (:func:`publish_counts`), so
that a node can report, at exit, exactly how many messages it sent per topic (compared with a bag's
counts by the zero-drop tests).
"""

from __future__ import annotations

import importlib
import weakref
from functools import lru_cache

from biped_core.layout import ALLOWED_SUBSCRIPTIONS, HUMAN, PROSTHESIS, TUNER_SUBSCRIPTIONS, Subsystem, Topic, topic

CLOCK = topic("/clock")
HUMAN_JOINT_STATES = topic("/human/joint_states")
PROSTHESIS_JOINT_STATES = topic("/prosthesis/joint_states")
IMU_LEFT_THIGH = topic("/imu/left_thigh")
IMU_RIGHT_THIGH = topic("/imu/right_thigh")
GAIT_PHASE = topic("/gait/phase")
HUMAN_EFFORT_COMMAND = topic("/human/effort_command")
PROSTHESIS_EFFORT_COMMAND = topic("/prosthesis/effort_command")
HUMAN_COMMAND_STATUS = topic("/human/command_status")
PROSTHESIS_COMMAND_STATUS = topic("/prosthesis/command_status")
BIPED_STATE = topic("/biped/state")
DIAGNOSTICS = topic("/diagnostics")
BIPED_MARKERS = topic("/biped/markers")

#: Node names, from the publisher column of the table.
SIM_NODE = CLOCK.publisher
HUMAN_NODE = HUMAN_EFFORT_COMMAND.publisher
PROSTHESIS_NODE = PROSTHESIS_EFFORT_COMMAND.publisher
CONTROLLER_NODES = (HUMAN_NODE, PROSTHESIS_NODE)
assert set(CONTROLLER_NODES) == set(ALLOWED_SUBSCRIPTIONS), "layout: controller nodes and ALLOWED_SUBSCRIPTIONS disagree"
#: The BMI tuner node (:mod:`bmi_tuner_node.node`) and the topics it subscribes to.
(TUNER_NODE,) = TUNER_SUBSCRIPTIONS
TUNER_TOPICS: tuple[Topic, ...] = tuple(topic(name) for name in sorted(TUNER_SUBSCRIPTIONS[TUNER_NODE]))

#: Topics the simulator publishes (every tick, except the markers: every ``markers_rate`` of sim time).
SIM_PUBLISHED: tuple[Topic, ...] = (
    CLOCK,
    HUMAN_JOINT_STATES,
    PROSTHESIS_JOINT_STATES,
    IMU_LEFT_THIGH,
    IMU_RIGHT_THIGH,
    GAIT_PHASE,
    BIPED_STATE,
    BIPED_MARKERS,
)
assert all(t.publisher == SIM_NODE for t in SIM_PUBLISHED)

#: The command topic of each subsystem, and the node that publishes it.
COMMAND_TOPIC: dict[str, Topic] = {HUMAN.name: HUMAN_EFFORT_COMMAND, PROSTHESIS.name: PROSTHESIS_EFFORT_COMMAND}
NODE_OF_SUBSYSTEM: dict[str, str] = {name: t.publisher for name, t in COMMAND_TOPIC.items()}
#: The command-status topic of each subsystem: the kind of a command that is not the control law's.
COMMAND_STATUS_TOPIC: dict[str, Topic] = {HUMAN.name: HUMAN_COMMAND_STATUS, PROSTHESIS.name: PROSTHESIS_COMMAND_STATUS}
assert all(COMMAND_STATUS_TOPIC[n].publisher == t.publisher for n, t in COMMAND_TOPIC.items())
#: The local joint-state topic of each subsystem (what its safe command takes the joint rates from).
JOINT_STATES_TOPIC: dict[str, Topic] = {HUMAN.name: HUMAN_JOINT_STATES, PROSTHESIS.name: PROSTHESIS_JOINT_STATES}


#: Topics the graph's own nodes publish (simulator, then the controllers' commands and diagnostics): what
#: a recorder must subscribe to before tick 0 (the simulator's ``wait_for_nodes``).
GRAPH_PUBLISHED: tuple[Topic, ...] = SIM_PUBLISHED + (
    HUMAN_EFFORT_COMMAND, PROSTHESIS_EFFORT_COMMAND, HUMAN_COMMAND_STATUS, PROSTHESIS_COMMAND_STATUS, DIAGNOSTICS,
)


def command_topic(subsystem: Subsystem) -> Topic:
    """The effort-command topic of ``subsystem`` (``layout.HUMAN`` or ``layout.PROSTHESIS``)."""
    return COMMAND_TOPIC[subsystem.name]


def command_status_topic(subsystem: Subsystem) -> Topic:
    """The command-status topic of ``subsystem`` (see :func:`biped_ros.conversions.command_status_msg`)."""
    return COMMAND_STATUS_TOPIC[subsystem.name]


def sensor_topics(node_name: str) -> tuple[Topic, ...]:
    """The topics a controller node subscribes to: exactly ``ALLOWED_SUBSCRIPTIONS[node_name]``, sorted by name.

    Raises
    ------
    KeyError
        If ``node_name`` is not a controller node of the table.
    """
    if node_name not in ALLOWED_SUBSCRIPTIONS:
        raise KeyError(f"{node_name!r} is not a controller node; known: {sorted(ALLOWED_SUBSCRIPTIONS)}")
    return tuple(topic(name) for name in sorted(ALLOWED_SUBSCRIPTIONS[node_name]))


@lru_cache(maxsize=None)
def message_class(msg_type: str) -> type:
    """The Python message class of a ``pkg/msg/Type`` string (e.g. ``sensor_msgs/msg/JointState``).

    Raises
    ------
    ValueError
        If the string is not of the form ``pkg/msg/Type``.
    ImportError
        If the message package is not installed.
    """
    parts = msg_type.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"message type {msg_type!r} is not of the form 'pkg/msg/Type'")
    module = importlib.import_module(f"{parts[0]}.msg")
    return getattr(module, parts[2])


#: Keep-last depth of the subscriptions of the graph.
SUBSCRIPTION_DEPTH = 10
#: Keep-last depth of the publishers of the graph (see the module docstring).
PUBLISHER_DEPTH = 1000


def qos(depth: int = SUBSCRIPTION_DEPTH, *, best_effort: bool = False):
    """The QoS profile of the graph's topics: reliable (``best_effort``: best effort), keep last
    ``depth`` (10), volatile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


class CountedPublisher:
    """An rclpy publisher that counts its :meth:`publish` calls (everything else is delegated).

    Attributes
    ----------
    topic : str
    count : int
        Messages published so far.
    """

    __slots__ = ("_pub", "topic", "count", "__weakref__")

    def __init__(self, pub, topic_name: str):
        self._pub = pub
        self.topic = topic_name
        self.count = 0

    def publish(self, msg) -> None:
        self._pub.publish(msg)
        self.count += 1

    @property
    def publisher(self):
        """The wrapped ``rclpy.publisher.Publisher``."""
        return self._pub

    def __getattr__(self, name):
        return getattr(self._pub, name)


_COUNTED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def publish_counts(node) -> dict[str, int]:
    """``{topic: messages published}`` by every publisher :func:`create_publisher` made on ``node``."""
    out: dict[str, int] = {}
    for pub in _COUNTED.get(node, ()):
        out[pub.topic] = out.get(pub.topic, 0) + pub.count
    return out


def create_publisher(node, t: Topic, depth: int = PUBLISHER_DEPTH) -> CountedPublisher:
    """``node.create_publisher`` for a topic of the table: its message class, :func:`qos` with keep-last
    ``depth`` (:data:`PUBLISHER_DEPTH`), counted (:func:`publish_counts`).

    A realtime simulator passes :data:`SUBSCRIPTION_DEPTH` for its sensor topics: with a deep writer
    history a controller that falls behind works through a backlog of old ticks (command ages of
    hundreds of ms were measured) instead of skipping to the newest; a recorder may then lose
    messages under load, which is the lesser evil in realtime mode."""
    pub = CountedPublisher(node.create_publisher(message_class(t.msg_type), t.name, qos(depth)), t.name)
    _COUNTED.setdefault(node, []).append(pub)
    return pub


def create_subscription(node, t: Topic, callback, *, best_effort: bool = False, fast_decode: bool = False):
    """``node.create_subscription`` for a topic of the table, with its message class and :func:`qos`
    (``best_effort``: a best-effort reader; see the module docstring).

    ``fast_decode``: for the types :mod:`biped_bag.cdr` decodes (``JointState``, ``Imu``), subscribe
    raw and hand ``callback`` a read-only view of the message decoded from its CDR bytes instead of an
    rclpy message (the same field values, several times cheaper per message); other types are
    subscribed as usual. Same topic, type and QoS either way."""
    from biped_bag.cdr import decoder

    cls = message_class(t.msg_type)
    decode = decoder(t.msg_type, cls) if fast_decode else None
    if decode is None:
        return node.create_subscription(cls, t.name, callback, qos(best_effort=best_effort))

    def on_raw(raw):
        callback(decode(raw))

    return node.create_subscription(cls, t.name, on_raw, qos(best_effort=best_effort), raw=True)

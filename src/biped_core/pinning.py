"""Publisher pinning of the control loop's subscriptions, without ROS.

Each subscriber of the loop (the simulator's two command subscriptions, each controller's sensor
subscriptions) accepts the messages of ONE publisher per topic, identified by its GID (the DDS writer
GUID), pinned when the graph forms:

* the publisher of the expected node (the topic's ``publisher`` column, e.g. ``biped_sim``), if the
  graph shows exactly one;
* with ``allow_sole`` (the controllers), else the topic's only publisher whatever its node name, so
  that a test driver or a replay tool that re-drives one controller in its own domain is pinned as a
  simulator would be (a WARN event naming it); when the expected node appears later it takes the pin
  and the stand-in becomes a foreign publisher (a rogue that was there before the simulator); once the
  expected node was pinned, no stand-in is taken again (the simulator gone, a rogue is still a rogue).

A message from any other publisher is dropped and counted by topic and node; a publisher that appears
on a pinned topic is reported when the graph shows it (before it sends anything). When the pinned
publisher leaves the graph the pin is released and taken again by the same rules (a restarted node).

What this does not do: it cannot tell a rogue that is the only publisher, or the first one with the
expected node name, from the real one (node names are not authenticated), and it protects nothing
but the control topics (see ``docs/faults.md``: real access control needs DDS Security).
"""

from __future__ import annotations

from typing import Callable, Iterable, Mapping

#: The node name reported for a GID the graph does not (yet) show.
UNKNOWN_NODE = "an unknown node"
#: Event levels.
WARN, ERROR = "WARN", "ERROR"


def gid_text(gid: bytes) -> str:
    """A GID as dotted hex (as ``ros2 topic info -v`` prints it)."""
    return ".".join(f"{b:02x}" for b in gid)


class PublisherPins:
    """Which publisher each topic accepts, and the foreign ones seen.

    Parameters
    ----------
    expected : mapping
        ``{topic: expected publisher node name}``.
    lookup : callable
        ``lookup(topic) -> [(node name, gid bytes), ...]``: the publishers the graph shows now.
    on_event : callable
        ``on_event(level, topic, message)`` for a pin, a foreign publisher, a dropped message.
    allow_sole : bool
        Pin the only publisher of a topic when the expected node does not publish it.

    Attributes
    ----------
    pinned : dict
        ``{topic: (node name, gid) or None}``.
    pinned_nodes : dict
        ``{topic: [node names pinned so far, in order]}``.
    foreign_messages : dict
        ``{topic: {node name: messages dropped}}``.
    foreign_publishers : dict
        ``{topic: {node name: gid text}}`` of every foreign publisher the graph showed.
    """

    def __init__(
        self,
        expected: Mapping[str, str],
        lookup: Callable[[str], Iterable[tuple[str, bytes]]],
        on_event: Callable[[str, str, str], None],
        *,
        allow_sole: bool = False,
    ):
        self.expected = dict(expected)
        self._lookup, self._on_event, self._allow_sole = lookup, on_event, allow_sole
        self.pinned: dict[str, tuple[str, bytes] | None] = {t: None for t in self.expected}
        self._gid: dict[str, bytes | None] = {t: None for t in self.expected}  # the fast path of accept
        self._names: dict[bytes, str] = {}
        self.pinned_nodes: dict[str, list[str]] = {t: [] for t in self.expected}
        self._had_expected: set[str] = set()  # topics once pinned to the expected node: no stand-in after it
        self.foreign_messages: dict[str, dict[str, int]] = {t: {} for t in self.expected}
        self.foreign_publishers: dict[str, dict[str, str]] = {t: {} for t in self.expected}

    def update(self, topic: str, publishers: Iterable[tuple[str, bytes]] | None = None) -> None:
        """Take the graph's publishers of ``topic`` (looked up when not given): pin, release, report."""
        pubs = [(n, bytes(g)) for n, g in (self._lookup(topic) if publishers is None else publishers)]
        for n, g in pubs:
            self._names[g] = n
        pin = self.pinned[topic]
        if pin is not None and pin[1] not in {g for _, g in pubs}:
            self._on_event(WARN, topic, f"the pinned publisher of {topic} ({pin[0]}) left the graph; pinning again")
            pin = self.pinned[topic] = None
            self._gid[topic] = None
        want = self.expected[topic]
        own = [(n, g) for n, g in pubs if n == want]
        if pin is not None and pin[0] != want and own:
            # a sole publisher stood in for the expected node until it appeared: the expected node wins
            self._on_event(WARN, topic, f"{topic}: {want} appeared; accepting it instead of {pin[0]}")
            pin = self.pinned[topic] = None
        if pin is None:
            if own:
                pin = own[0]
                self._had_expected.add(topic)
            elif self._allow_sole and len(pubs) == 1 and topic not in self._had_expected:
                pin = pubs[0]
                self._on_event(WARN, topic, f"{topic}: accepting only {pin[0]}, its only publisher ({want} does not publish it)")
            if pin is not None:
                self.pinned[topic], self._gid[topic] = pin, pin[1]
                if pin[0] not in self.pinned_nodes[topic]:
                    self.pinned_nodes[topic].append(pin[0])
        if pin is None:
            return
        for n, g in pubs:
            if g != pin[1] and n not in self.foreign_publishers[topic]:
                self.foreign_publishers[topic][n] = gid_text(g)
                self._on_event(ERROR, topic, f"intrusion: {n} publishes on {topic} (GID {gid_text(g)}); only {pin[0]}'s messages are accepted")

    def left(self, topic: str) -> bool:
        """Whether ``topic`` was pinned and its publisher has left the graph (nothing pinned since)."""
        return self.pinned[topic] is None and bool(self.pinned_nodes[topic])

    def accept(self, topic: str, gid: bytes) -> bool:
        """Whether a message of ``topic`` from publisher ``gid`` is taken (else it is counted and reported)."""
        if gid == self._gid[topic]:
            return True
        if gid not in self._names or self._gid[topic] is None:
            self.update(topic)
            if gid == self._gid[topic]:
                return True
        node = self._names.get(gid, UNKNOWN_NODE)
        counts = self.foreign_messages[topic]
        counts[node] = counts.get(node, 0) + 1
        pinned = self.pinned[topic]
        who = pinned[0] if pinned else f"nobody (no {self.expected[topic]} in the graph yet)"
        self._on_event(ERROR, topic, f"intrusion: dropped messages on {topic} from {node}; accepting only {who}")
        return False

    @property
    def dropped(self) -> int:
        """Foreign messages dropped, all topics."""
        return sum(sum(c.values()) for c in self.foreign_messages.values())

    def summary(self) -> dict:
        """``{topic: {"pinned": [nodes pinned, in order], "foreign_publishers": {node: gid}, "dropped":
        {node: n}}}`` of the topics with an intrusion (empty when there was none)."""
        out = {}
        for t in self.expected:
            if self.foreign_publishers[t] or self.foreign_messages[t]:
                out[t] = {"pinned": list(self.pinned_nodes[t]), "foreign_publishers": dict(self.foreign_publishers[t]),
                          "dropped": dict(self.foreign_messages[t])}  # fmt: skip
        return out

"""Publisher pinning without ROS: a fake graph of (node name, GID) per topic."""

from __future__ import annotations

from biped_core.pinning import ERROR, UNKNOWN_NODE, WARN, PublisherPins

T = "/prosthesis/effort_command"
SIM, ROGUE, DRIVER = b"\x01" * 16, b"\x02" * 16, b"\x03" * 16


def rig(graph, allow_sole=False):
    events = []
    pins = PublisherPins({T: "prosthesis_controller"}, lambda topic: list(graph[topic]), lambda *e: events.append(e), allow_sole=allow_sole)
    return pins, events


def test_the_expected_node_is_pinned_and_a_foreign_publisher_is_reported_and_dropped():
    graph = {T: [("prosthesis_controller", SIM)]}
    pins, events = rig(graph)
    pins.update(T)
    assert pins.pinned[T] == ("prosthesis_controller", SIM) and events == []
    graph[T].append(("rogue_commander", ROGUE))
    pins.update(T)  # the graph event: reported before the rogue sends anything
    assert events[-1][0] == ERROR and "rogue_commander publishes on /prosthesis/effort_command" in events[-1][2]
    assert pins.accept(T, SIM) and not pins.accept(T, ROGUE) and not pins.accept(T, ROGUE)
    assert pins.foreign_messages[T] == {"rogue_commander": 2} and pins.dropped == 2
    s = pins.summary()[T]
    assert s["pinned"] == ["prosthesis_controller"] and s["dropped"] == {"rogue_commander": 2} and "rogue_commander" in s["foreign_publishers"]


def test_a_message_from_a_gid_the_graph_does_not_show_is_dropped_as_unknown():
    pins, events = rig({T: [("prosthesis_controller", SIM)]})
    assert not pins.accept(T, ROGUE)
    assert pins.foreign_messages[T] == {UNKNOWN_NODE: 1} and events[-1][0] == ERROR


def test_without_the_expected_node_nothing_is_accepted_unless_a_sole_publisher_may_stand_in():
    graph = {T: [("replay_compare", DRIVER)]}
    strict, _ = rig(graph)
    assert not strict.accept(T, DRIVER) and strict.pinned[T] is None
    lenient, events = rig(graph, allow_sole=True)
    assert lenient.accept(T, DRIVER) and events[-1][0] == WARN and "accepting only replay_compare" in events[-1][2]


def test_the_expected_node_takes_the_pin_from_a_stand_in_that_came_first():
    """A rogue that was on the domain before the simulator is the only publisher at first."""
    graph = {T: [("rogue_imu", ROGUE)]}
    pins, events = rig(graph, allow_sole=True)
    pins.update(T)
    assert pins.pinned[T][0] == "rogue_imu"
    graph[T].append(("prosthesis_controller", SIM))
    pins.update(T)
    assert pins.pinned[T] == ("prosthesis_controller", SIM)
    assert not pins.accept(T, ROGUE) and pins.foreign_messages[T] == {"rogue_imu": 1}
    assert any(e[0] == ERROR and "rogue_imu publishes" in e[2] for e in events)


def test_a_pinned_publisher_that_leaves_is_released_and_its_successor_pinned():
    graph = {T: [("prosthesis_controller", SIM)]}
    pins, events = rig(graph)
    pins.update(T)
    graph[T] = [("prosthesis_controller", DRIVER)]  # the controller restarted: a new writer
    pins.update(T)
    assert pins.pinned[T] == ("prosthesis_controller", DRIVER) and "left the graph" in events[0][2]
    assert pins.accept(T, DRIVER) and not pins.accept(T, SIM)


def test_after_the_expected_node_left_no_stand_in_is_taken():
    graph = {T: [("prosthesis_controller", SIM), ("rogue_imu", ROGUE)]}
    pins, _ = rig(graph, allow_sole=True)
    pins.update(T)
    graph[T] = [("rogue_imu", ROGUE)]  # the run ended, the rogue stays
    pins.update(T)
    assert pins.pinned[T] is None and not pins.accept(T, ROGUE)

"""StampSync: one callback per complete stamp; stragglers, duplicates and stale partial sets dropped."""

from __future__ import annotations

import pytest

from biped_ros.stamps import stamp_from_ns
from biped_ros.sync import StampSync
from biped_ros.topics import GAIT_PHASE, HUMAN_JOINT_STATES

pytestmark = pytest.mark.ros


class FakeNode:
    """Records the handlers StampSync subscribes (no ROS)."""

    def __init__(self):
        self.handlers = {}

    def create_subscription(self, _cls, name, callback, _qos):
        self.handlers[name] = callback
        return name


class Msg:
    def __init__(self, ns):
        self.header = type("H", (), {"stamp": stamp_from_ns(ns)})()


@pytest.fixture()
def rig():
    node, calls = FakeNode(), []
    sync = StampSync(node, [HUMAN_JOINT_STATES, GAIT_PHASE], lambda ns, msgs: calls.append((ns, sorted(msgs))), max_pending=3)
    js, ph = node.handlers[HUMAN_JOINT_STATES.name], node.handlers[GAIT_PHASE.name]
    return sync, js, ph, calls


def test_calls_back_once_per_complete_stamp_in_any_arrival_order(rig):
    sync, js, ph, calls = rig
    js(Msg(0))
    assert calls == []
    ph(Msg(0))
    ph(Msg(1))
    js(Msg(1))
    assert calls == [(0, sorted([HUMAN_JOINT_STATES.name, GAIT_PHASE.name])), (1, sorted([HUMAN_JOINT_STATES.name, GAIT_PHASE.name]))]


def test_duplicates_stragglers_and_stale_partial_sets_are_dropped(rig):
    sync, js, ph, calls = rig
    js(Msg(1))  # tick 1 never completes (its phase message is lost)
    js(Msg(2))
    ph(Msg(2))
    assert [c[0] for c in calls] == [2] and sync.dropped == 1
    ph(Msg(1))  # a straggler of an older tick
    js(Msg(2))  # a duplicate
    assert [c[0] for c in calls] == [2]
    for k in range(10, 15):  # more incomplete stamps than max_pending
        js(Msg(k))
    assert sync.dropped == 1 + 2


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.fixture()
def faulty():
    """A StampSync with fault tracking, a fake wall clock and recorded callbacks."""
    from biped_ros.sync import FAULT_GRACE

    node, clock, log = FakeNode(), Clock(), []
    sync = StampSync(
        node, [HUMAN_JOINT_STATES, GAIT_PHASE], lambda ns, msgs: log.append(("tick", ns)),
        on_reject=lambda topic, ns, reason: log.append(("reject", topic, ns, reason)),
        on_faulted=lambda ns, msgs, faults: log.append(("faulted", ns, sorted(msgs), faults, set(sync.stale_faults))),
        input_timeout=0.5, clock=clock,
    )
    return sync, node.handlers[HUMAN_JOINT_STATES.name], node.handlers[GAIT_PHASE.name], clock, log, FAULT_GRACE


def test_a_mis_stamped_message_spoils_its_tick_after_the_grace(faulty):
    sync, js, ph, clock, log, grace = faulty
    js(Msg(1)), ph(Msg(1))
    ph(Msg(2))
    js(Msg(1))  # tick 2's joint states, stamped as tick 1
    assert log[-1] == ("reject", HUMAN_JOINT_STATES.name, 1, "stamp not after the last tick answered (out of order or duplicate)")
    sync.poll()
    assert log[-1][0] == "reject"  # within the grace: the tick still waits
    clock.t += grace
    sync.poll()
    assert log[-1][:3] == ("faulted", 2, [GAIT_PHASE.name]) and log[-1][4] == set()
    assert sync.last_complete == 2 and sync.out_of_order[HUMAN_JOINT_STATES.name] == 1


def test_a_fault_before_a_tick_does_not_spoil_it_when_the_valid_message_comes(faulty):
    sync, js, ph, clock, log, grace = faulty
    js(Msg(1)), ph(Msg(1))
    js(Msg(1)), ph(Msg(1))  # a whole old tick again: both rejected, nothing to answer
    assert [e[0] for e in log] == ["tick", "reject", "reject"]
    js(Msg(2))
    clock.t += grace / 2
    ph(Msg(2))  # arrives within the grace: a normal tick
    clock.t += grace
    sync.poll()
    assert log[-1] == ("tick", 2)


def test_duplicates_of_a_pending_tick_are_rejected(faulty):
    sync, js, ph, clock, log, grace = faulty
    js(Msg(5))
    js(Msg(5))
    assert log[-1][:3] == ("reject", HUMAN_JOINT_STATES.name, 5) and "duplicate" in log[-1][3]
    ph(Msg(5))
    assert log[-1] == ("tick", 5)


def test_a_stale_topic_lets_ticks_complete_without_it(faulty):
    """Every topic silent for 0.6 s after an answered tick (a pause: in lockstep, the other controller was
    slow), then the phase is back and the joint states are not: the pause is not silence, so the joint
    states are waited for, and only once they have been silent for input_timeout since the stream resumed
    is tick 2 answered without them."""
    sync, js, ph, clock, log, grace = faulty
    js(Msg(1)), ph(Msg(1))
    clock.t += 0.6
    assert sync.stale_topics() == {HUMAN_JOINT_STATES.name: pytest.approx(0.6), GAIT_PHASE.name: pytest.approx(0.6)}
    ph(Msg(2))  # the phase is back, the joint states are not
    assert sync.stale_topics() == {}
    clock.t += grace
    sync.poll()
    assert log[-1] == ("tick", 1)  # still waiting for the joint states
    clock.t += 0.5
    assert sync.stale_topics()[HUMAN_JOINT_STATES.name] == pytest.approx(0.5 + grace)
    sync.poll()
    kind, ns, present, faults, stale = log[-1]
    assert (kind, ns, present) == ("faulted", 2, [GAIT_PHASE.name]) and stale == {HUMAN_JOINT_STATES.name}
    assert faults == {HUMAN_JOINT_STATES.name: "no message for more than 0.5 s (stale)"}
    js(Msg(3)), ph(Msg(3))
    assert log[-1] == ("tick", 3) and sync.stale_topics() == {}

"""The controller shell without ROS: fake clock, dict messages, a recording publisher."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biped_core import controller_shell as cs

PERIOD_NS = 1_000_000
TOPICS = ("/joints", "/phase")
#: N m s/rad: the safe command's damping in these tests.
DAMPING = 5.0


class Bad(ValueError):
    """The message error of the fake conversions."""


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _check_joints(m):
    dq = np.asarray(m["dq"], dtype=float)
    if dq.shape != (3,) or not np.isfinite(dq).all():
        raise Bad("joint rates must be 3 finite values")
    return dq


def _check_phase(m):
    if not 0.0 <= m["theta"] <= 1.0:
        raise Bad("phase outside [0, 1]")
    return m["theta"]


class Meas:
    def __init__(self, dq, phase):
        self.dq, self.phase = dq, phase


class Law:
    """u = -dq (N m) unless ``fail``."""

    fail = False

    def command(self, meas):
        if self.fail:
            raise RuntimeError("law failed")
        return -np.asarray(meas.dq)


@pytest.fixture()
def rig():
    clock, sent, status, law = FakeClock(), [], [], Law()
    sh = cs.ControllerShell(
        3, TOPICS, "/joints",
        to_measurement=lambda msgs: Meas(_check_joints(msgs["/joints"]), _check_phase(msgs["/phase"])),
        checks={"/joints": _check_joints, "/phase": _check_phase}, joint_rates=_check_joints, actuated=[0, 1, 2],
        controller_for=lambda phase, ns: law, publish=lambda u, ns, kind: sent.append((np.array(u), ns, kind)),
        report=lambda level, msg, values, ns, force: status.append((level, msg, values)),
        safe_damping=DAMPING, input_timeout=0.5, diagnostics_period=1.0, period_ns=PERIOD_NS, clock=clock, message_error=Bad,
    )  # fmt: skip
    return sh, clock, sent, status, law


def tick(sh, k, dq=(1.0, 2.0, 3.0), theta=0.5):
    sh.sync.add("/joints", k * PERIOD_NS, {"dq": list(dq)})
    sh.sync.add("/phase", k * PERIOD_NS, {"theta": theta})


def test_valid_ticks_are_answered_by_the_law_with_their_stamp(rig):
    sh, _, sent, status, _ = rig
    tick(sh, 0)
    tick(sh, 1, dq=(0.5, 0.0, 0.0))
    assert [(ns, kind) for _, ns, kind in sent] == [(0, cs.LAW), (PERIOD_NS, cs.LAW)]
    np.testing.assert_array_equal(sent[1][0], [-0.5, 0.0, 0.0])
    assert sh.answered == 2 and status[0][0] == cs.OK and "running" in status[0][1]


def test_bad_input_gets_the_safe_command_with_the_last_valid_rates(rig):
    sh, _, sent, status, _ = rig
    tick(sh, 0, dq=(1.0, -2.0, 0.0))
    tick(sh, 1, theta=7.0)  # a bad phase: the joints are fine and give the damping rates
    u, ns, kind = sent[-1]
    assert kind == cs.SAFE and ns == PERIOD_NS
    np.testing.assert_array_equal(u, -DAMPING * np.array([1.0, 2.0, 3.0]))
    assert status[-1][0] == cs.WARN and "/phase: phase outside [0, 1]" in status[-1][1]
    assert sh.rejected == 1 and sh.rejected_by_topic == {"/joints": 0, "/phase": 1}
    tick(sh, 2)  # recovers by itself
    assert sent[-1][2] == cs.LAW and status[-1][0] == cs.OK and "after 1 safe ticks" in status[-1][1]


def test_safe_command_is_zero_torque_before_any_valid_rates(rig):
    sh, _, sent, _, _ = rig
    tick(sh, 0, dq=(math.nan, 0.0, 0.0))
    np.testing.assert_array_equal(sent[-1][0], np.zeros(3))


def test_a_failing_law_is_an_error_answered_safely(rig):
    sh, _, sent, status, law = rig
    law.fail = True
    tick(sh, 0)
    assert sent[-1][2] == cs.SAFE and sh.controller_failures == 1
    assert status[-1][0] == cs.ERROR and "RuntimeError: law failed" in status[-1][1]


def test_out_of_order_stamp_is_rejected_and_its_tick_answered_after_the_grace(rig):
    sh, clock, sent, status, _ = rig
    tick(sh, 0)
    sh.sync.add("/joints", 0, {"dq": [0.0, 0.0, 0.0]})  # a duplicate of tick 0
    assert status[-1][0] == cs.WARN and "out of order or duplicate" in status[-1][1]
    sh.sync.add("/phase", PERIOD_NS, {"theta": 0.5})  # tick 1 lacks only the faulted topic
    clock.t += cs.FAULT_GRACE / 2
    sh.watchdog()
    assert len(sent) == 1  # still within the grace: the valid message may come
    clock.t += cs.FAULT_GRACE
    sh.watchdog()
    assert sent[-1][1:] == (PERIOD_NS, cs.SAFE) and sh.sync.out_of_order["/joints"] == 1


def test_stale_inputs_hold_the_safe_command_with_extrapolated_stamps_and_recover(rig):
    sh, clock, sent, status, _ = rig
    tick(sh, 0)
    clock.t += 0.6  # > input_timeout: every topic stale
    sh.watchdog()
    u, ns, kind = sent[-1]
    assert kind == cs.STALE and ns == 600 * PERIOD_NS  # last stamp + 0.6 s of wall time in whole periods
    assert sh.stale_events == 1 and status[-1][0] == cs.ERROR and "stale input" in status[-1][1]
    clock.t += 0.5
    sh.watchdog()  # within the diagnostics period: no new stale command
    assert sh.stale_commands == 1
    clock.t += 0.6
    sh.watchdog()
    assert sh.stale_commands == 2 and sent[-1][1] > ns
    tick(sh, 5)
    sh.watchdog()
    assert sent[-1][2] == cs.LAW and status[-1][0] == cs.OK and sh.stale_events == 1


def test_gains_applied_are_counted_and_reported(rig):
    sh, _, _, status, _ = rig
    sh.on_gains_applied(3 * PERIOD_NS, "k0 900 -> 1600")
    assert sh.counters()["gains_applied"] == 1 and status[-1][0] == cs.OK and "k0 900 -> 1600" in status[-1][1]


def test_inputs_silent_because_their_publisher_left_are_an_end_not_a_stale_fault(rig):
    """The end of a run: the simulator left the graph, its topics go silent. Still the safe command, but
    reported as inputs ended (WARN) and not counted as a stale-input event."""
    sh, clock, sent, status, _ = rig
    sh._publisher_left = lambda topic: True
    tick(sh, 0)
    clock.t += 0.6
    sh.watchdog()
    assert sent[-1][2] == cs.STALE and sh.stale_events == 0 and sh.inputs_ended == 1
    assert status[-1][0] == cs.WARN and "inputs ended: the publisher of /joints, /phase left the graph" in status[-1][1]


def test_a_pause_of_the_stream_is_not_a_stale_topic(rig):
    """Lockstep: the simulator pauses while the other controller is slow. Tick 0 answered, 0.8 s of silence
    on every topic (> input_timeout 0.5 s: the watchdog holds the safe command meanwhile), then tick 1 with
    its phase 3 FAULT_GRACE after its joints: the pause is taken off the silence, so the phase is waited
    for and tick 1 is answered by the law, not faulted as stale."""
    sh, clock, sent, status, _ = rig
    tick(sh, 0)
    clock.t += 0.8
    sh.watchdog()
    assert sent[-1][2] == cs.STALE  # during the pause: the safe command, as before
    sh.sync.add("/joints", PERIOD_NS, {"dq": [1.0, 2.0, 3.0]})
    for _ in range(3):
        clock.t += cs.FAULT_GRACE
        sh.watchdog()
    assert sent[-1][2] == cs.STALE and sh.safe_ticks == 0  # tick 1 is still waited for
    sh.sync.add("/phase", PERIOD_NS, {"theta": 0.5})
    assert sent[-1][1:] == (PERIOD_NS, cs.LAW) and sh.safe_ticks == 0
    sh.watchdog()
    assert status[-1][0] == cs.OK


def test_without_the_pause_rule_the_same_late_phase_would_be_stale(rig):
    """The negative control of the test above: the same late phase after the same 0.8 s, but with tick 1's
    joints arriving while tick 0 is still pending (so the stream never paused with every tick answered):
    the phase topic has been silent for over input_timeout, and the tick is answered as faulted."""
    sh, clock, sent, status, _ = rig
    sh.sync.add("/joints", 0, {"dq": [1.0, 2.0, 3.0]})  # tick 0 lacks its phase: pending, never answered
    clock.t += 0.8
    sh.sync.add("/joints", PERIOD_NS, {"dq": [1.0, 2.0, 3.0]})
    clock.t += 2 * cs.FAULT_GRACE
    sh.watchdog()
    assert sent[-1][1:] == (PERIOD_NS, cs.SAFE) and sh.sync.stale_faults == set()
    assert any(lv == cs.ERROR and "/phase: no message for more than 0.5 s (stale)" in msg for lv, msg, _ in status)


def test_a_dead_sensor_in_lockstep_waits_input_timeout_once_then_only_the_grace(rig):
    """Lockstep with a dead phase topic: each tick is sent only after the last one was answered. The first
    tick without it is answered (safe, stale) after input_timeout; the waits this controller caused are not
    pauses, so every later tick without it is answered after FAULT_GRACE, and the stale state stays."""
    sh, clock, sent, status, _ = rig
    tick(sh, 0)
    clock.t += 1e-3
    sh.sync.add("/joints", PERIOD_NS, {"dq": [1.0, 2.0, 3.0]})  # the phase never comes again
    waits = []
    for k in range(1, 5):
        if k > 1:
            clock.t += 1e-3  # the simulator sends the next tick right after the answer
            sh.sync.add("/joints", k * PERIOD_NS, {"dq": [1.0, 2.0, 3.0]})
        start = clock.t
        while (k * PERIOD_NS, cs.SAFE) not in [c[1:] for c in sent]:
            assert clock.t - start < 1.0, f"tick {k} never answered"
            clock.t += 0.005
            sh.watchdog()
        waits.append(clock.t - start)
    assert 0.49 <= waits[0] <= 0.51  # input_timeout, to the 5 ms steps of the loop
    assert all(w <= cs.FAULT_GRACE + 0.005 for w in waits[1:]), waits
    assert status[-1][0] == cs.ERROR and "/phase" in status[-1][1]
    # every topic was silent while the first tick waited, but ticks were being answered: no stale hold
    assert [c[2] for c in sent[1:]] == [cs.SAFE] * 4


def test_a_source_that_stops_is_stale_after_input_timeout(rig):
    """An ongoing silence counts in full: the simulator stops for good after tick 0; after input_timeout
    every topic is stale and the safe command is held (the pause rule only acts when messages resume)."""
    sh, clock, sent, status, _ = rig
    tick(sh, 0)
    clock.t += 0.4
    sh.watchdog()
    assert sh.sync.stale_topics() == {}
    clock.t += 0.2
    sh.watchdog()
    assert set(sh.sync.stale_topics()) == set(TOPICS) and sent[-1][2] == cs.STALE

"""What a controller node does with its inputs, without ROS: stamp sync, validation, the safe/stale state machine.

:class:`StampCollector` groups the messages of the node's topics by stamp (the simulator stamps every
message of tick k alike) and calls back once per complete tick, or per *faulted* tick (one that can
only be answered without some topics). :class:`ControllerShell` answers every tick: with the control
law when every input is valid, else with the safe command, and keeps the counters and the status the
node publishes on ``/diagnostics``. Time is the injected wall clock; the node binds topics, the
publisher, the diagnostics and a watchdog timer to these classes.

Faults
------
* **Out-of-order stamps.** A message whose stamp is not after the last tick answered (a duplicate, a
  straggler, a clock that went backwards), or a second message for the same pending tick on one topic,
  is *rejected* (``on_reject(topic, stamp_ns, reason)``; the reason does not contain the stamps, so a
  repeating problem reads the same). The topic holds the fault until it delivers a valid message again.
* **Stale topics.** A topic that delivered nothing for more than ``input_timeout`` wall seconds
  (counted from the first message on any topic) is *stale*. A *pause* does not count: when the stream
  resumes after a time in which every tick had been answered and no topic delivered, that time is taken
  off every topic's silence. In lockstep the simulator pauses whenever the other controller is slow
  (a stall of it over ``input_timeout`` silenced every input of this one); the first messages of the next
  tick then find their topics fresh, and a topic of that tick that comes a little late is waited for, not
  declared stale. A pause this controller caused (a pending tick waiting for a dead sensor) is not
  taken off, so a dead sensor is stale after ``input_timeout`` once and every later tick without it is
  answered after :data:`FAULT_GRACE`; and an ongoing silence counts in full, so a source that stops is
  stale after ``input_timeout`` as before.
* A pending tick that lacks only topics holding a fault or stale, and has waited :data:`FAULT_GRACE`
  wall seconds (the valid message may still be on its way), is answered as a *faulted tick*: in
  lockstep this is what lets a controller answer a tick with a mis-stamped message, or with a dead
  sensor topic, with a safe command, so the run goes on.
* **Rejected input** (a message its topic's check refuses: NaN, wrong names or lengths, a bad phase or
  quaternion): the tick is answered with the safe command, status WARN naming the topic and problem.
* **Controller failure** (``command`` raises or returns non-finite torques): safe command, ERROR.
* **Stale input**: ERROR naming the silent topics (WARN "inputs ended" when they are silent because
  their pinned publisher left the graph: the simulator stopped at the end of a run); when every topic is
  silent and no tick was answered for ``input_timeout`` either, the safe command is
  published at once and again every ``diagnostics_period``, stamped with the sim time extrapolated from
  the last tick (last stamp + elapsed wall time, in whole periods). The shell recovers by itself.

The safe command is joint damping on the subsystem's own actuated joints, ``u = -safe_damping * dq``
(N m, with the last valid rates of its joint-state topic; zero torque when none was ever received).
"""

from __future__ import annotations

import math
import time
from typing import Callable, Mapping, Sequence

import numpy as np

from .direct import all_finite
from .stats import Timings

#: Wall seconds a pending tick waits for the message of a topic that holds a fault before it is
#: answered as a faulted tick.
FAULT_GRACE = 0.02
#: Status levels (the node maps them to ``diagnostic_msgs`` levels).
OK, WARN, ERROR = "OK", "WARN", "ERROR"
#: Kinds of the published commands: the control law's, a safe answer to a tick, one held while stale.
LAW, SAFE, STALE = "", "safe", "stale"


class StampCollector:
    """Call ``callback(stamp_ns, {topic: msg})`` once per stamp complete on every topic of ``topic_names``.

    Parameters
    ----------
    topic_names : sequence of str
    callback : callable
    max_pending : int
        Incomplete stamps kept at most (the oldest is dropped first).
    on_reject, on_faulted : callables, optional
        ``on_reject(topic, stamp_ns, reason)``; ``on_faulted(stamp_ns, msgs, {topic: reason})``. Without
        ``on_reject`` out-of-order messages are dropped silently and no faults are tracked.
    input_timeout : float, optional
        Wall s after which a silent topic is stale (None: never).
    clock : callable
        Wall clock, s.

    Attributes
    ----------
    dropped : int
        Incomplete stamps dropped.
    out_of_order : dict
        ``{topic: messages rejected for their stamp}``.
    last_complete : int or None
        Stamp (ns) of the last tick answered (complete or faulted).
    stale_faults : set
        During ``on_faulted``: the missing topics that are stale (the others hold a rejected message).
    """

    def __init__(
        self,
        topic_names: Sequence[str],
        callback: Callable[[int, dict], None],
        max_pending: int = 32,
        *,
        on_reject: Callable[[str, int, str], None] | None = None,
        on_faulted: Callable[[int, dict, dict], None] | None = None,
        input_timeout: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self._names = tuple(topic_names)
        self._callback = callback
        self._max_pending = int(max_pending)
        self._pending: dict[int, dict] = {}
        self._created: dict[int, float] = {}
        self.last_complete: int | None = None
        self.dropped = 0
        self.out_of_order = {name: 0 for name in self._names}
        self._on_reject = on_reject
        self._on_faulted = on_faulted
        self._timeout = input_timeout
        self._clock = clock
        self._held: dict[str, str] = {}  # topic -> reason of its last rejected message
        self._last_arrival: dict[str, float] = {}
        self._armed_at: float | None = None
        self._idle_since: float | None = None  # wall s at which the last pending tick was answered (None: one is pending)
        self.stale_faults: set[str] = set()

    @property
    def topic_names(self) -> tuple[str, ...]:
        return self._names

    def silence(self, now: float | None = None) -> dict[str, float]:
        """``{topic: wall seconds since its last message}`` (from the first message on any topic; empty before)."""
        if self._armed_at is None:
            return {}
        now = self._clock() if now is None else now
        return {n: now - self._last_arrival.get(n, self._armed_at) for n in self._names}

    def stale_topics(self, now: float | None = None) -> dict[str, float]:
        """Topics silent for more than ``input_timeout``: ``{topic: seconds of silence}``."""
        if self._timeout is None:
            return {}
        return {n: s for n, s in self.silence(now).items() if s > self._timeout}

    def add(self, name: str, ns: int, msg) -> None:
        """A message of topic ``name`` stamped ``ns``."""
        now = self._clock()
        if self._armed_at is None:
            self._armed_at = now
        elif self._idle_since is not None and not self._pending:
            self._forgive_pause(now)
        self._last_arrival[name] = now
        reason = None
        if self.last_complete is not None and ns <= self.last_complete:
            reason = "stamp not after the last tick answered (out of order or duplicate)"
        elif name in self._pending.get(ns, {}):
            reason = "a second message with the stamp of a pending tick (duplicate)"
        if reason is not None:
            self.out_of_order[name] += 1
            if self._on_reject is None:
                return
            self._held[name] = reason
            self._on_reject(name, ns, reason)
            self.poll(now)
            return
        self._held.pop(name, None)
        slot = self._pending.get(ns)
        if slot is None:
            slot = self._pending[ns] = {}
            self._created[ns] = now
        slot[name] = msg
        if len(slot) == len(self._names):
            self._complete(ns, None, now)
        else:
            if len(self._pending) > self._max_pending:
                self._discard(min(self._pending))
                self.dropped += 1
            self.poll(now)

    def _forgive_pause(self, now: float) -> None:
        """The stream resumes after a pause: every tick had been answered and no topic delivered since
        ``max(last arrival, idle since)``; take that time off every topic's silence (module docstring)."""
        last = max(self._last_arrival.values(), default=self._armed_at)
        pause = now - max(last, self._idle_since)
        if pause > 0:
            self._armed_at += pause
            for n in self._last_arrival:
                self._last_arrival[n] += pause
        self._idle_since = None

    def _discard(self, ns: int) -> dict:
        self._created.pop(ns, None)
        return self._pending.pop(ns)

    def _complete(self, ns: int, faults: dict | None, now: float) -> None:
        slot = self._discard(ns)
        older = [k for k in self._pending if k < ns]
        for k in older:
            self._discard(k)
        self.dropped += len(older)
        self.last_complete = ns
        if not self._pending:
            self._idle_since = now
        if faults:
            for name in faults:
                self._held.pop(name, None)
            try:
                self._on_faulted(ns, slot, faults)
            finally:
                self.stale_faults.clear()
        else:
            self._callback(ns, slot)

    def poll(self, now: float | None = None) -> None:
        """Answer the newest pending tick as faulted if the fault rules allow it (call from a timer)."""
        if self._on_faulted is None or not self._pending:
            return
        now = self._clock() if now is None else now
        ns = max(self._pending)
        if now - self._created[ns] < FAULT_GRACE:
            return
        stale = self.stale_topics(now)
        slot = self._pending[ns]
        missing = [n for n in self._names if n not in slot]
        if not all(n in self._held or n in stale for n in missing):
            return
        faults = {}
        for n in missing:
            if n in self._held:
                faults[n] = self._held[n]
            else:
                faults[n] = f"no message for more than {self._timeout:g} s (stale)"
                self.stale_faults.add(n)
        self._complete(ns, faults, now)


class ControllerShell:
    """Answers every tick of one local controller (see the module docstring).

    Parameters
    ----------
    nu : int
        Number of torques of the command.
    topic_names : sequence of str
        The controller's input topics; ``joint_topic`` is the one with its own joint states.
    to_measurement : callable
        ``to_measurement({topic: msg}) -> measurement`` (raises on a bad message).
    checks : mapping
        ``{topic: check(msg)}``, each raising on a bad message of its topic (to name the culprit).
    joint_rates : callable
        ``joint_rates(msg) -> (nu,) rad/s`` of the actuated joints from a joint-state message (raises
        ``message_error`` when bad).
    actuated : sequence of int
        Indices of the actuated joints in a measurement's ``dq``.
    message_error : exception type
        What the checks raise for a bad message (its text is the problem reported).
    publisher_left : callable
        ``publisher_left(topic) -> bool``: the publisher the topic was pinned to has left the graph. Inputs
        that go silent because their publisher left (the simulator stopped: the end of a run) are
        reported as *ended* (WARN, counted in ``inputs_ended``), not as a stale-input fault.
    controller_for : callable
        ``controller_for(phase, stamp_ns) -> controller`` with ``command(measurement) -> (nu,)``.
    publish : callable
        ``publish(u, stamp_ns, kind)``, kind one of :data:`LAW`, :data:`SAFE`, :data:`STALE`.
    report : callable
        ``report(level, message, values, stamp_ns, force)``: the node's status (``/diagnostics``, log).
    safe_damping : float
        N m s/rad.
    input_timeout : float
        Wall s (0: no stale check).
    diagnostics_period : float
        Wall s between stale safe commands (and, in the node, status publications).
    period_ns : int
        Control period, ns (for the stamps of stale commands).
    clock : callable
        Wall clock, s.
    cpu_clock : callable
        The process's CPU clock, s (``time.process_time``): :meth:`stats` gives the CPU time per tick
        answered by the control law (all the process's work per tick, whatever the machine's load).
    """

    def __init__(
        self,
        nu: int,
        topic_names: Sequence[str],
        joint_topic: str,
        *,
        to_measurement: Callable[[dict], object],
        checks: Mapping[str, Callable],
        joint_rates: Callable,
        actuated: Sequence[int],
        controller_for: Callable,
        publish: Callable[[np.ndarray, int, str], None],
        report: Callable[..., None],
        safe_damping: float,
        input_timeout: float,
        diagnostics_period: float,
        period_ns: int,
        clock: Callable[[], float] = time.monotonic,
        perf_clock: Callable[[], float] = time.perf_counter,
        cpu_clock: Callable[[], float] = time.process_time,
        message_error: type = ValueError,
        publisher_left: Callable[[str], bool] = lambda topic: False,
    ):
        self.nu = int(nu)
        self._joint_topic = joint_topic
        self._to_measurement, self._checks, self._joint_rates = to_measurement, dict(checks), joint_rates
        self._actuated, self._message_error = np.asarray(actuated, dtype=int), message_error
        self._publisher_left = publisher_left
        self._controller_for, self._publish, self._report_fn = controller_for, publish, report
        self.safe_damping, self.input_timeout, self.diagnostics_period = float(safe_damping), float(input_timeout), float(diagnostics_period)
        self._period_ns = int(period_ns)
        self._clock, self._perf, self._cpu = clock, perf_clock, cpu_clock
        self._cpu_span: list[float] = []  # process CPU time (s) at the first and the last tick answered by the law
        self.sync = StampCollector(
            topic_names, self.on_tick, on_reject=self.on_reject, on_faulted=self.on_faulted,
            input_timeout=self.input_timeout or None, clock=clock,
        )  # fmt: skip
        self.callback_s = Timings()  # wall s of the ticks answered by the control law
        self.answered = 0  # ticks answered by the control law
        self.safe_ticks = 0  # ticks answered with the safe command
        self.rejected = 0  # ticks with rejected input
        self.rejected_by_topic = {n: 0 for n in topic_names}
        self.controller_failures = 0
        self.stale_events = 0
        self.inputs_ended = 0
        self._ended = False
        self.stale_commands = 0
        self.gains_applied: list[dict] = []
        self.level, self.message = OK, ""
        self._stale: dict[str, float] = {}
        self._last_stale_command = -math.inf
        self._last_stale_stamp = -1
        self._last_tick_wall: float | None = None
        self._last_dq: np.ndarray | None = None
        self._problem = ""

    # --- status -----------------------------------------------------------------------------------

    def counters(self) -> dict:
        """The key/values of the diagnostic status."""
        out = {
            "answered": self.answered, "safe_ticks": self.safe_ticks, "rejected_ticks": self.rejected,
            "controller_failures": self.controller_failures, "stale_events": self.stale_events, "inputs_ended": self.inputs_ended,
            "stale_commands": self.stale_commands, "gains_applied": len(self.gains_applied), "safe_damping": self.safe_damping,
        }  # fmt: skip
        for name, n in self.rejected_by_topic.items():
            out[f"rejected {name}"] = n
        if self._stale:
            out["stale_topics"] = ", ".join(sorted(self._stale))
        if self._problem:
            out["last_problem"] = self._problem
        return out

    def report(self, level: str, message: str, stamp_ns: int, force: bool = False, **extra) -> None:
        """Set the status (the message stays the same for a repeating problem, so that it is rate limited)."""
        values = self.counters()
        values["stamp"] = f"{stamp_ns / 1e9:.6f}"
        values.update(extra)
        self.level, self.message = level, message
        self._report_fn(level, message, values, stamp_ns, force)

    def on_gains_applied(self, stamp_ns: int, description: str) -> None:
        self.gains_applied.append({"t": stamp_ns / 1e9, "changes": description})
        self.report(OK, f"gains applied at the impact t = {stamp_ns / 1e9:.4f} s: {description}", stamp_ns, force=True)

    def safe_command(self) -> np.ndarray:
        """(nu,) joint damping torques (N m) from the last valid joint rates (zero if none)."""
        if self._last_dq is None:
            return np.zeros(self.nu)
        return -self.safe_damping * self._last_dq

    # --- ticks ------------------------------------------------------------------------------------

    def diagnose(self, msgs: dict) -> dict:
        """``{topic: problem}`` of the messages of a tick that fail their own checks."""
        out = {}
        for name, msg in msgs.items():
            try:
                self._checks[name](msg)
            except self._message_error as err:
                out[name] = str(err)
            except Exception as err:  # noqa: BLE001 - whatever a malformed message makes the check raise
                out[name] = f"{type(err).__name__}: {err}"
        return out

    def on_tick(self, stamp_ns: int, msgs: dict) -> None:
        """A complete tick: the control law's command, or the safe one (with the reason) when it cannot be."""
        t0 = self._perf()
        self._last_tick_wall = self._clock()
        try:
            meas = self._to_measurement(msgs)
        except Exception as err:  # noqa: BLE001 - a bad message, or anything a malformed message raises
            self._safe_tick(stamp_ns, msgs, self.diagnose(msgs) or {"inputs": f"{type(err).__name__}: {err}"})
            return
        self._last_dq = np.asarray(meas.dq)[self._actuated]
        controller = self._controller_for(meas.phase, stamp_ns)
        try:
            u = np.asarray(controller.command(meas), dtype=float)
            if u.shape != (self.nu,) or not all_finite(u):
                raise ArithmeticError(f"the control law returned {u!r}, not {self.nu} finite torques")
        except Exception as err:  # noqa: BLE001 - a failing control law must not take the node down
            self.controller_failures += 1
            self._safe(stamp_ns, SAFE)
            self.report(ERROR, f"the controller failed at t = {stamp_ns / 1e9:.4f} s: {type(err).__name__}: {err}", stamp_ns)
            return
        self._publish(u, stamp_ns, LAW)
        self.answered += 1
        self.callback_s.add(self._perf() - t0)
        cpu = self._cpu()
        if self._cpu_span:
            self._cpu_span[1] = cpu
        else:
            self._cpu_span = [cpu, cpu]
        if self.level != OK or not self.message:
            note = f" after {self.safe_ticks} safe ticks" if self.safe_ticks else ""
            self._problem = ""
            self.report(OK, f"running: every input valid, answering with the control law{note}", stamp_ns)

    def _safe(self, stamp_ns: int, kind: str) -> None:
        self._publish(self.safe_command(), stamp_ns, kind)
        if kind == SAFE:
            self.safe_ticks += 1
        else:
            self.stale_commands += 1

    def _safe_tick(self, stamp_ns: int, msgs: dict, problems: dict, counted: tuple = (), level: str = WARN) -> None:
        """Answer a tick with rejected input: the safe command, a WARN (ERROR when a topic is stale) status."""
        js = msgs.get(self._joint_topic)
        if js is not None and self._joint_topic not in problems:
            try:
                self._last_dq = self._joint_rates(js)
            except self._message_error:
                pass
        self.rejected += 1
        for name in problems:
            if name in self.rejected_by_topic and name not in counted:
                self.rejected_by_topic[name] += 1
        self._safe(stamp_ns, SAFE)
        text = "; ".join(f"{name}: {problems[name]}" for name in sorted(problems))
        self._problem = text
        self.report(level, f"rejected {text}; answering with the safe command (joint damping {self.safe_damping:g} N m s/rad)", stamp_ns)

    def on_reject(self, topic: str, stamp_ns: int, reason: str) -> None:
        """An out-of-order message: count and report; its tick is answered later (a faulted tick)."""
        self.rejected_by_topic[topic] += 1
        self._problem = f"{topic}: {reason}"
        last = self.sync.last_complete
        self.report(WARN, f"rejected {topic}: {reason}", stamp_ns, last_answered=f"{last / 1e9:.6f}" if last is not None else "none")

    def on_faulted(self, stamp_ns: int, msgs: dict, faults: dict) -> None:
        self._last_tick_wall = self._clock()
        problems = dict(self.diagnose(msgs))
        problems.update(faults)
        stale = bool(self.sync.stale_faults)
        self._safe_tick(stamp_ns, msgs, problems, counted=tuple(faults), level=ERROR if stale else WARN)

    # --- watchdog ---------------------------------------------------------------------------------

    def _extrapolated_stamp(self, now: float) -> int:
        last = self.sync.last_complete
        base = 0 if last is None else last
        since = self._last_tick_wall if self._last_tick_wall is not None else now
        n = max(1, int(round((now - since) * 1e9 / self._period_ns)))
        return max(base + n * self._period_ns, self._last_stale_stamp + self._period_ns)

    def watchdog(self, now: float | None = None) -> None:
        """Faulted ticks and stale inputs (call from a timer, a few times per ``input_timeout``)."""
        now = self._clock() if now is None else now
        self.sync.poll(now)
        stale = self.sync.stale_topics(now)
        if not stale:
            self._stale = {}
            return
        # every topic silent and no tick answered for as long: the inputs have stopped (hold the safe
        # command). A tick answered within input_timeout means they flow: in lockstep every topic is silent
        # while this controller waits for a dead sensor, and the next tick is on its way.
        answered_recently = self._last_tick_wall is not None and now - self._last_tick_wall <= self.input_timeout
        every = len(stale) == len(self.sync.topic_names) and not answered_recently
        entering, changed = not self._stale, set(stale) != set(self._stale)
        self._stale = stale
        if entering:
            # silent because the publisher left the graph (the simulator stopped) is the end of the
            # inputs, not a fault of a running graph
            self._ended = all(self._publisher_left(t) for t in stale)
            if self._ended:
                self.inputs_ended += 1
            else:
                self.stale_events += 1
        if every and (changed or now - self._last_stale_command >= (self.diagnostics_period or 1.0)):
            stamp = self._extrapolated_stamp(now)
            self._safe(stamp, STALE)
            self._last_stale_stamp, self._last_stale_command = stamp, now
        if changed:
            names = ", ".join(sorted(stale))
            what = "holding the safe command" if every else "answering ticks without them with the safe command"
            self._problem = f"no input on {names}"
            stamp = self._last_stale_stamp if every else (self.sync.last_complete or 0)
            if self._ended:
                self.report(WARN, f"inputs ended: the publisher of {names} left the graph (the simulator stopped); {what}", stamp)
            else:
                self.report(ERROR, f"stale input: no message on {names} for {max(stale.values()):.3g} s "
                            f"(input_timeout {self.input_timeout:g} s); {what}", stamp)  # fmt: skip

    def stats(self) -> dict:
        """The counters written to the node's ``stats_file``."""
        return {
            "answered": self.answered, "safe_ticks": self.safe_ticks, "rejected": self.rejected,
            "rejected_by_topic": dict(self.rejected_by_topic), "out_of_order": dict(self.sync.out_of_order),
            "controller_failures": self.controller_failures, "stale_events": self.stale_events, "inputs_ended": self.inputs_ended,
            "stale_commands": self.stale_commands, "dropped": self.sync.dropped, "gains_applied": list(self.gains_applied),
            "cpu_per_tick_ms": self.cpu_per_tick() * 1e3 if self.answered > 1 else None,
        }  # fmt: skip

    def cpu_per_tick(self) -> float:
        """Process CPU seconds per tick between the first and the last tick answered by the law (0 before two)."""
        if self.answered < 2:
            return 0.0
        return (self._cpu_span[1] - self._cpu_span[0]) / (self.answered - 1)

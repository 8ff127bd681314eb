"""The shared shell of the two controller nodes.

A :class:`LocalControllerNode` subscribes to exactly ``layout.ALLOWED_SUBSCRIPTIONS[name]``, waits
for one message per topic with the same stamp (:class:`~biped_ros.sync.StampSync`), converts them to
the subsystem's measurement type (the subclass's :meth:`~LocalControllerNode.to_measurement`), makes
ONE call into the core -- ``controller.command(measurement)`` -- and publishes the torques on its
command topic with the stamp of the sensor tick it answers.

Bad input never crashes the node, and a tick is always answered
----------------------------------------------------------------------
* **Rejected input** -- a message with NaN/inf, wrong joint names or order, wrong array lengths, a
  bad phase encoding or IMU quaternion (:class:`~biped_ros.conversions.MessageError`), or with an
  out-of-order (not increasing) stamp (see :mod:`biped_ros.sync`): the tick is answered with the
  **safe command** (below) stamped with the tick's stamp, so a lockstep run goes on; a ``WARN`` status
  naming the topic and the problem is published on ``/diagnostics``.
* **Controller failure** -- ``command`` raises or returns a non-finite torque: safe command, ``ERROR``
  status.
* **Stale input** -- a topic silent for more than ``input_timeout`` wall seconds: ``ERROR`` status
  naming the silent topics. Ticks that lack only stale topics are answered with the safe command; when
  every topic is silent (the simulator stopped, or the sensor link is down) the safe command is
  published at once and again every ``diagnostics_period``, stamped with the sim time extrapolated
  from the last tick (last stamp + elapsed wall time, in whole periods; so a realtime simulator, which
  applies the newest command, takes it). Wall time, not sim time: when the inputs stop, so does
  ``/clock``. The node recovers by itself: the next valid tick is answered by the control law again,
  with an ``OK`` status.

The safe command is joint damping on the subsystem's own three actuated joints,
``u = -safe_damping * dq``, with the last valid joint rates of its own joint-state topic (zero torque
when none was ever received). Safe commands carry ``header.frame_id`` :data:`SAFE_FRAME` (answering a
tick) or :data:`STALE_FRAME` (published while stale); the control law's commands have an empty one.

``/diagnostics`` carries one ``DiagnosticStatus`` named ``'<node>: inputs and command'`` with the
counters as key/values (``answered``, ``safe_ticks``, ``rejected_ticks``, ``rejected <topic>``,
``controller_failures``, ``stale_events``, ``stale_commands``, ``gains_applied``); the status is
published when it changes and every ``diagnostics_period`` s (see :mod:`biped_ros.diagnostics`).

At exit the node prints one line of statistics and writes them, with its per-topic publish counts,
to ``stats_file`` (JSON) when set.
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np
from rclpy.node import Node

from biped_core.errors import ParameterError
from biped_core.gains import initial_gains
from biped_core.layout import HUMAN, PROSTHESIS, Subsystem

from . import diagnostics as diag
from .controller_factory import ControllerSettings, make_controller, validate_gains
from .conversions import (
    MessageError,
    effort_command_to_msg,
    imu_from_msg,
    local_joint_state_from_msg,
    phase_from_msg,
)
from .gain_parameters import GainParameters
from .stamps import period_ns, seconds
from .stats import Timings
from .sync import StampSync
from .topics import (
    GAIT_PHASE,
    HUMAN_JOINT_STATES,
    IMU_LEFT_THIGH,
    IMU_RIGHT_THIGH,
    JOINT_STATES_TOPIC,
    PROSTHESIS_JOINT_STATES,
    command_topic,
    create_publisher,
    publish_counts,
    sensor_topics,
)

#: ``header.frame_id`` of a safe command answering a tick (rejected input, controller failure).
SAFE_FRAME = "safe"
#: ``header.frame_id`` of a safe command published while the inputs are stale (no tick to answer).
STALE_FRAME = "stale"

#: N m s/rad: default joint damping of the safe command, and its upper bound.
DEFAULT_SAFE_DAMPING = 5.0
MAX_SAFE_DAMPING = 1e3
#: s (wall clock): default input timeout, and the upper bound.
DEFAULT_INPUT_TIMEOUT = 0.5
MAX_INPUT_TIMEOUT = 60.0
#: s (wall clock): default period of the /diagnostics status.
DEFAULT_DIAGNOSTICS_PERIOD = 1.0
#: s: period of the watchdog timer (stale inputs, faulted ticks); at most a quarter of the timeout.
WATCHDOG_PERIOD = 0.01

#: The node's parameters besides the gains: name -> (type, default, description). All read-only.
SETTINGS = {
    "control_period": (float, 1e-3, "control period of the simulator, s (for the gain checks and stale-command stamps)"),
    "gait_file": (str, "", "gait file of the output-zeroing controller (empty: the shipped gait)"),
    "subject_file": (str, "", "subject/device YAML the gait was designed for (empty: today's subject); a mismatch is refused"),
    "stats_file": (str, "", "at exit, write tick statistics and publish counts as JSON to this path (empty: do not)"),
    "safe_damping": (float, DEFAULT_SAFE_DAMPING, f"joint damping of the safe command u = -d dq, N m s/rad, in [0, {MAX_SAFE_DAMPING:g}]"),
    "input_timeout": (float, DEFAULT_INPUT_TIMEOUT, f"wall seconds without input before the node holds the safe command (0: never), <= {MAX_INPUT_TIMEOUT:g}"),
    "diagnostics_period": (float, DEFAULT_DIAGNOSTICS_PERIOD, "wall seconds between /diagnostics publications of an unchanged status (0: changes only)"),
    "best_effort_inputs": (bool, False, "subscribe to the sensor topics best effort: a lost message is skipped, not retransmitted (realtime runs over a lossy link)"),
}

_TOPIC_PARSERS = {
    HUMAN_JOINT_STATES.name: lambda m: local_joint_state_from_msg(HUMAN, m),
    PROSTHESIS_JOINT_STATES.name: lambda m: local_joint_state_from_msg(PROSTHESIS, m),
    IMU_LEFT_THIGH.name: lambda m: imu_from_msg(m, what="left thigh IMU"),
    IMU_RIGHT_THIGH.name: lambda m: imu_from_msg(m, what="right thigh IMU"),
    GAIT_PHASE.name: phase_from_msg,
}


def _finite_in(name: str, value: float, lo: float, hi: float, unit: str) -> float:
    if not (isinstance(value, float) and math.isfinite(value) and lo <= value <= hi):
        raise ParameterError(f"{name} = {value!r} {unit} must be a finite number in [{lo:g}, {hi:g}]")
    return value


class LocalControllerNode(Node):
    """One decentralized controller as a ROS node (see the module docstring for the fault handling).

    Parameters
    ----------
    subsystem : Subsystem
        ``layout.HUMAN`` or ``layout.PROSTHESIS``; the node name is the publisher of its command topic.
    validate : callable, optional
        Replaces the controller-provided gain check ``validate(gains)`` (default
        :func:`~biped_ros.controller_factory.validate_gains` for this subsystem and the node's settings).
    clock : callable
        Wall clock in seconds for the stale-input watchdog (default ``time.monotonic``; tests pass a fake).
    **node_kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``cli_args``, ``context``).

    ROS parameters
    --------------
    Gains (see :mod:`biped_ros.gain_parameters`), plus the read-only :data:`SETTINGS`:
    ``control_period`` (s, 0.001), ``gait_file`` (string), ``stats_file`` (string), ``safe_damping``
    (N m s/rad, 5), ``input_timeout`` (s of wall time, 0.5; 0 disables the stale check) and
    ``diagnostics_period`` (s of wall time, 1), ``best_effort_inputs`` (bool, false: reliable
    sensor subscriptions). ``use_sim_time`` must stay false: ``/clock`` is not
    one of the controllers' inputs.

    Raises
    ------
    biped_core.errors.ParameterError
        For a parameter out of range, an invalid gain set, or a controller that cannot be built (e.g. a
        missing or malformed gait file).
    """

    def __init__(self, subsystem: Subsystem, *, validate=None, clock=time.monotonic, **node_kwargs):
        name = command_topic(subsystem).publisher
        super().__init__(name, **node_kwargs)
        from rcl_interfaces.msg import ParameterDescriptor

        self.subsystem = subsystem
        values = {}
        for pname, (ptype, default, doc) in SETTINGS.items():
            try:
                values[pname] = self.declare_parameter(pname, default, ParameterDescriptor(description=doc, read_only=True)).value
            except Exception as err:  # a wrongly typed override from the command line or a file
                raise ParameterError(f"parameter {pname!r} of {name}: {err} (it is a {ptype.__name__})") from None
        if self.get_parameter("use_sim_time").value:
            raise ParameterError(f"{name}: use_sim_time must be false: /clock is not one of the controller's inputs")
        self.stats_file = values["stats_file"]
        if not isinstance(values["best_effort_inputs"], bool):
            raise ParameterError(f"best_effort_inputs = {values['best_effort_inputs']!r} must be true or false")
        self.best_effort_inputs = values["best_effort_inputs"]
        self.safe_damping = _finite_in("safe_damping", values["safe_damping"], 0.0, MAX_SAFE_DAMPING, "N m s/rad")
        self.input_timeout = _finite_in("input_timeout", values["input_timeout"], 0.0, MAX_INPUT_TIMEOUT, "s")
        self.diagnostics_period = diag_period = _finite_in("diagnostics_period", values["diagnostics_period"], 0.0, 3600.0, "s")
        try:
            self.settings = ControllerSettings(control_period=float(values["control_period"]), gait_file=str(values["gait_file"]),
                                               subject_file=str(values["subject_file"]))
            self._period_ns = period_ns(self.settings.control_period)
        except ValueError as err:
            raise ParameterError(f"control_period: {err}") from None
        defaults = initial_gains()[0 if subsystem is HUMAN else 1]
        check = validate or (lambda gains: validate_gains(subsystem, gains, self.settings))
        try:
            self.gains = GainParameters(
                self,
                subsystem,
                defaults=defaults,
                build=lambda gains: make_controller(subsystem, gains, self.settings),
                validate=check,
                on_applied=self._on_gains_applied,
            )
        except ParameterError:
            raise
        except (ValueError, OSError) as err:  # e.g. GaitFileError from the controller factory
            raise ParameterError(f"{name}: the controller cannot be built: {type(err).__name__}: {err}") from None
        self.add_on_set_parameters_callback(self._on_set_node_parameters)

        self._publisher = create_publisher(self, command_topic(subsystem))
        self._command_msg = None
        self._clock_fn = clock
        self._joint_topic = JOINT_STATES_TOPIC[subsystem.name].name
        self._actuated = np.array([subsystem.coordinate_names.index(n) for n in subsystem.input_names])
        self._last_dq: np.ndarray | None = None  # rates (rad/s) of the actuated joints, last valid message
        self.diagnostics = diag.DiagnosticsReporter(self, f"{name}: inputs and command", subsystem.name, diag_period, clock)
        self._sync = StampSync(
            self,
            sensor_topics(name),
            self._on_tick,
            on_reject=self._on_reject,
            on_faulted=self._on_faulted,
            input_timeout=self.input_timeout or None,
            clock=clock,
            best_effort=self.best_effort_inputs,
            fast_decode=True,  # read-only message views from the CDR bytes (biped_ros.cdr): cheaper per tick
        )
        self.timings = Timings()
        self.answered = 0  # ticks answered by the control law
        self.safe_ticks = 0  # ticks answered with the safe command
        self.rejected = 0  # ticks with rejected input
        self.rejected_by_topic = {n: 0 for n in self._sync.topic_names}
        self.controller_failures = 0
        self.stale_events = 0
        self.stale_commands = 0
        self.gains_applied: list[dict] = []
        self._stale: dict[str, float] = {}
        self._last_stale_command = -math.inf
        self._last_stale_stamp = -1
        self._last_tick_wall: float | None = None
        self._problem = ""
        self._timer = self.create_timer(min(WATCHDOG_PERIOD, (self.input_timeout or 1.0) / 4), self._on_watchdog, clock=self._steady_clock())
        self.get_logger().info(
            f"{subsystem.name} controller ready: subscribes to {[t.name for t in sensor_topics(name)]}, "
            f"publishes {command_topic(subsystem).name}; safe command: damping {self.safe_damping:g} N m s/rad, "
            f"input timeout {self.input_timeout:g} s"
        )

    @staticmethod
    def _steady_clock():
        from rclpy.clock import Clock, ClockType

        return Clock(clock_type=ClockType.STEADY_TIME)

    def to_measurement(self, msgs: dict):
        """The subsystem's measurement from ``{topic name: message}``; raises :class:`MessageError`."""
        raise NotImplementedError

    # --- parameters -----------------------------------------------------------------------------------

    def _on_set_node_parameters(self, params):
        from rcl_interfaces.msg import SetParametersResult

        for p in params:
            if p.name == "use_sim_time" and p.value is not False:
                return SetParametersResult(
                    successful=False, reason="use_sim_time must stay false: /clock is not one of the controller's inputs"
                )
        return SetParametersResult(successful=True)

    def _on_gains_applied(self, stamp_ns: int, description: str) -> None:
        self.gains_applied.append({"t": seconds(stamp_ns), "changes": description})
        self.diagnostics.update(
            diag.OK, f"gains applied at the impact t = {seconds(stamp_ns):.4f} s: {description}", self.counters(), stamp_ns, force=True
        )

    # --- ticks ------------------------------------------------------------------------------------------

    def counters(self) -> dict:
        """The key/values of the diagnostic status."""
        out = {
            "answered": self.answered,
            "safe_ticks": self.safe_ticks,
            "rejected_ticks": self.rejected,
            "controller_failures": self.controller_failures,
            "stale_events": self.stale_events,
            "stale_commands": self.stale_commands,
            "gains_applied": len(self.gains_applied),
            "safe_damping": self.safe_damping,
        }
        for name, n in self.rejected_by_topic.items():
            out[f"rejected {name}"] = n
        if self._stale:
            out["stale_topics"] = ", ".join(sorted(self._stale))
        if self._problem:
            out["last_problem"] = self._problem
        return out

    def safe_command(self) -> np.ndarray:
        """(3,) joint damping torques (N m) from the last valid joint rates (zero if none)."""
        if self._last_dq is None:
            return np.zeros(self.subsystem.nu)
        return -self.safe_damping * self._last_dq

    def _publish(self, u, stamp_ns: int, frame_id: str = "") -> None:
        msg = effort_command_to_msg(self.subsystem, u, stamp_ns=stamp_ns, out=self._command_msg, frame_id=frame_id)
        self._publisher.publish(msg)  # serialized at once: the message is refilled next tick
        self._command_msg = msg

    def _diagnose(self, msgs: dict) -> dict:
        """``{topic: problem}`` of the messages of a tick that fail their own checks."""
        out = {}
        for name, msg in msgs.items():
            try:
                _TOPIC_PARSERS[name](msg)
            except MessageError as err:
                out[name] = str(err)
            except Exception as err:  # noqa: BLE001 - whatever a malformed message makes the parser raise
                out[name] = f"{type(err).__name__}: {err}"
        return out

    def _on_tick(self, stamp_ns: int, msgs: dict) -> None:
        t0 = time.perf_counter()
        self._last_tick_wall = self._clock_fn()
        try:
            meas = self.to_measurement(msgs)
        except Exception as err:  # noqa: BLE001 - MessageError, or anything a malformed message raises
            problems = self._diagnose(msgs) or {"inputs": f"{type(err).__name__}: {err}"}
            self._safe_tick(stamp_ns, msgs, problems)
            return
        self._last_dq = np.asarray(meas.dq)[self._actuated]
        controller = self.gains.controller_for(meas.phase, stamp_ns)
        try:
            u = np.asarray(controller.command(meas), dtype=float)
            if u.shape != (self.subsystem.nu,) or not np.isfinite(u).all():
                raise ArithmeticError(f"the control law returned {u!r}, not {self.subsystem.nu} finite torques")
        except Exception as err:  # noqa: BLE001 - a failing control law must not take the node down
            self.controller_failures += 1
            self._safe(stamp_ns, SAFE_FRAME)
            self._report(diag.ERROR, f"the controller failed at t = {seconds(stamp_ns):.4f} s: {type(err).__name__}: {err}", stamp_ns)
            return
        self._publish(u, stamp_ns)
        self.answered += 1
        self.timings.add(time.perf_counter() - t0)
        if self.diagnostics.level != diag.OK or not self.diagnostics.message:
            note = f" after {self.safe_ticks} safe ticks" if self.safe_ticks else ""
            self._problem = ""
            self._report(diag.OK, f"running: every input valid, answering with the control law{note}", stamp_ns)

    def _safe(self, stamp_ns: int, frame_id: str) -> None:
        self._publish(self.safe_command(), stamp_ns, frame_id)
        if frame_id == SAFE_FRAME:
            self.safe_ticks += 1
        else:
            self.stale_commands += 1

    def _safe_tick(self, stamp_ns: int, msgs: dict, problems: dict, counted: tuple = (), level=diag.WARN) -> None:
        """Answer a tick with rejected input: the safe command, a WARN (ERROR when a topic is stale) status."""
        js = msgs.get(self._joint_topic)
        if js is not None and self._joint_topic not in problems:
            try:
                _, dq = local_joint_state_from_msg(self.subsystem, js)
                self._last_dq = dq[self._actuated]
            except MessageError:
                pass
        self.rejected += 1
        for name in problems:
            if name in self.rejected_by_topic and name not in counted:
                self.rejected_by_topic[name] += 1
        self._safe(stamp_ns, SAFE_FRAME)
        text = "; ".join(f"{name}: {problems[name]}" for name in sorted(problems))
        self._problem = text
        self._report(
            level,
            f"rejected {text}; answering with the safe command (joint damping {self.safe_damping:g} N m s/rad)",
            stamp_ns,
        )

    def _on_reject(self, topic: str, stamp_ns: int, reason: str) -> None:
        """An out-of-order message (see :mod:`biped_ros.sync`): count and report; the tick it belongs to
        is answered later (a faulted tick)."""
        self.rejected_by_topic[topic] += 1
        self._problem = f"{topic}: {reason}"
        last = self._sync.last_complete
        self._report(
            diag.WARN,
            f"rejected {topic}: {reason}",
            stamp_ns,
            last_answered=f"{seconds(last):.6f}" if last is not None else "none",
        )

    def _on_faulted(self, stamp_ns: int, msgs: dict, faults: dict) -> None:
        self._last_tick_wall = self._clock_fn()
        problems = dict(self._diagnose(msgs))
        problems.update(faults)
        stale = bool(self._sync.stale_faults)
        self._safe_tick(stamp_ns, msgs, problems, counted=tuple(faults), level=diag.ERROR if stale else diag.WARN)

    def _report(self, level, message: str, stamp_ns: int, **extra) -> None:
        """Set the /diagnostics status (the message stays the same for a repeating problem, so that it is
        rate limited; the stamp concerned is the header stamp and the ``stamp`` value)."""
        values = self.counters()
        values["stamp"] = f"{seconds(stamp_ns):.6f}"
        values.update(extra)
        self.diagnostics.update(level, message, values, stamp_ns)
        if level != diag.OK:
            self.get_logger().warning(message, throttle_duration_sec=1.0)

    # --- watchdog ---------------------------------------------------------------------------------------

    def _extrapolated_stamp(self, now: float) -> int:
        last = self._sync.last_complete
        base = 0 if last is None else last
        since = self._last_tick_wall if self._last_tick_wall is not None else now
        n = max(1, int(round((now - since) * 1e9 / self._period_ns)))
        return max(base + n * self._period_ns, self._last_stale_stamp + self._period_ns)

    def _on_watchdog(self) -> None:
        now = self._clock_fn()
        self._sync.poll(now)
        stale = self._sync.stale_topics(now)
        if stale:
            every = len(stale) == len(self._sync.topic_names)
            entering = not self._stale
            changed = set(stale) != set(self._stale)
            self._stale = stale
            if entering:
                self.stale_events += 1
            if every and (changed or now - self._last_stale_command >= (self.diagnostics_period or 1.0)):
                stamp = self._extrapolated_stamp(now)
                self._safe(stamp, STALE_FRAME)
                self._last_stale_stamp = stamp
                self._last_stale_command = now
            if changed:
                names = ", ".join(sorted(stale))
                silent = max(stale.values())
                what = "holding the safe command" if every else "answering ticks without them with the safe command"
                self._problem = f"no input on {names}"
                stamp = self._last_stale_stamp if every else (self._sync.last_complete or 0)
                self._report(diag.ERROR, f"stale input: no message on {names} for {silent:.3g} s "
                             f"(input_timeout {self.input_timeout:g} s); {what}", stamp)
        elif self._stale:
            self._stale = {}
        self.diagnostics.heartbeat(self.counters)

    # --- exit -------------------------------------------------------------------------------------------

    def stats(self) -> dict:
        """The statistics written to ``stats_file``."""
        return {
            "node": self.get_name(),
            "answered": self.answered,
            "safe_ticks": self.safe_ticks,
            "rejected": self.rejected,
            "rejected_by_topic": dict(self.rejected_by_topic),
            "out_of_order": dict(self._sync.out_of_order),
            "controller_failures": self.controller_failures,
            "stale_events": self.stale_events,
            "stale_commands": self.stale_commands,
            "dropped": self._sync.dropped,
            "gains_applied": list(self.gains_applied),
            "diagnostics_published": self.diagnostics.published,
            "published": publish_counts(self),
            "callback_s": self.timings.summary(),
        }

    def finish(self) -> None:
        """At exit: print :meth:`report` on stderr (the context may be gone: no ROS logging) and
        write :meth:`stats` to ``stats_file`` when set."""
        print(self.report(), file=sys.stderr, flush=True)
        if self.stats_file:
            with open(self.stats_file, "w") as fh:
                json.dump(self.stats(), fh)

    def report(self) -> str:
        """One line of statistics: ticks answered, safe, rejected, callback time percentiles."""
        return (
            f"{self.get_name()}: answered {self.answered} ticks, safe {self.safe_ticks} (rejected input {self.rejected}, "
            f"controller failures {self.controller_failures}), stale events {self.stale_events}, "
            f"dropped incomplete {self._sync.dropped}; callback time {self.timings.describe(scale=1e3, unit='ms')}"
        )

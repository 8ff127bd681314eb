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
when none was ever received). Every command's ``header.frame_id`` is empty (it names no frame); what kind
of command it is goes on the node's command-status topic (``/human/command_status``,
``/prosthesis/command_status``; :func:`biped_ros.conversions.command_status_msg`): a status with the
command's stamp is published just before each safe command (``'safe'``: answering a tick; ``'stale'``:
held while the inputs are silent) and before the first control-law command after those
(``'control_law'``), so the kind of a command without a status of its stamp is the control law.

``/diagnostics`` carries one ``DiagnosticStatus`` named ``'<node>: inputs and command'`` with the
counters as key/values (``answered``, ``safe_ticks``, ``rejected_ticks``, ``rejected <topic>``,
``controller_failures``, ``stale_events``, ``stale_commands``, ``gains_applied``); the status is
published when it changes and every ``diagnostics_period`` s (see :mod:`biped_ros.diagnostics`).

The state machine and the counters are :class:`biped_core.controller_shell.ControllerShell`
(ROS-free, unit-tested with a fake clock); this class binds it to the topics, the command publisher,
``/diagnostics``, the gain parameters and a watchdog timer.

Parameters besides the gains (:data:`PARAMETERS`, read-only):

{parameters}

With ``gains_locked`` every gain change is rejected with that reason (for deployments where no tuner
may touch the gains; the parameter services are otherwise open to any node of the domain, see
``docs/faults.md``).

At exit the node prints one line of statistics and writes them, with its per-topic publish counts,
to ``stats_file`` (JSON) when set.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from rclpy.node import Node

from biped_core import controller_shell as shell
from biped_core.controllers import FEEDBACK_TORQUE_LIMIT_BOUNDS
from biped_core.errors import ParameterError
from biped_core.estimation import MAX_TAU as MAX_IMU_FILTER_TAU
from biped_core.gains import initial_gains
from biped_core.layout import HUMAN, PROSTHESIS, Subsystem
from biped_core.parameter_spec import ParamSpec, docstring_lines

from . import diagnostics as diag
from .controller_factory import ControllerSettings, make_controller, validate_gains
from .conversions import (
    COMMAND_LAW,
    COMMAND_SAFE,
    COMMAND_STALE,
    MessageError,
    command_status_msg,
    effort_command_to_cdr,
    effort_command_writer,
    imu_from_msg,
    local_joint_state_from_msg,
    phase_from_msg,
)
from .gain_parameters import GainParameters
from .pinned import PinnedInputs
from .read_only_parameters import declare_read_only
from .stamps import ns_from_stamp, period_ns
from .topics import (
    GAIT_PHASE,
    HUMAN_JOINT_STATES,
    IMU_LEFT_THIGH,
    IMU_RIGHT_THIGH,
    JOINT_STATES_TOPIC,
    PROSTHESIS_JOINT_STATES,
    command_status_topic,
    command_topic,
    create_publisher,
    publish_counts,
    sensor_topics,
)

#: The command-status kind of each kind of command of the shell (the law, a safe answer, a stale hold).
COMMAND_KIND = {shell.LAW: COMMAND_LAW, shell.SAFE: COMMAND_SAFE, shell.STALE: COMMAND_STALE}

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

#: The node's parameters besides the gains. All read-only.
PARAMETERS = (
    ParamSpec("control_period", "double", 1e-3, "s", (0.0, 1.0), exclusive_low=True,
              doc="control period of the simulator (for the gain checks and stale-command stamps)"),  # fmt: skip
    ParamSpec("gait_file", "string", "", doc="gait file of the output-zeroing controller (empty: the shipped gait)"),
    ParamSpec("subject_file", "string", "", doc="subject/device YAML the gait was designed for (empty: today's subject); a mismatch is refused"),
    ParamSpec("stats_file", "string", "", doc="at exit, write tick statistics and publish counts as JSON to this path (empty: do not)"),
    ParamSpec("safe_damping", "double", DEFAULT_SAFE_DAMPING, "N m s/rad", (0.0, MAX_SAFE_DAMPING), doc="joint damping of the safe command u = -d dq"),
    ParamSpec("input_timeout", "double", DEFAULT_INPUT_TIMEOUT, "s", (0.0, MAX_INPUT_TIMEOUT),
              doc="wall time without input before the node holds the safe command (0: never)"),  # fmt: skip
    ParamSpec("diagnostics_period", "double", DEFAULT_DIAGNOSTICS_PERIOD, "s", (0.0, 3600.0),
              doc="wall time between /diagnostics publications of an unchanged status (0: changes only)"),  # fmt: skip
    ParamSpec("best_effort_inputs", "bool", False,
              doc="subscribe to the sensor topics best effort: a lost message is skipped, not retransmitted (realtime runs over a lossy link)"),  # fmt: skip
    ParamSpec("gains_locked", "bool", False, doc="reject every gain change (the gains stay those of the start)"),
    ParamSpec("feedback_torque_limit", "double", 0.0, "N m", (0.0, FEEDBACK_TORQUE_LIMIT_BOUNDS[1]),
              doc="clip each joint's feedback torque at +-this, the feedforward never (biped_core.controllers.OutputZeroingController; 0: off, else >= 1)"),  # fmt: skip
)
#: The prosthesis controller's own parameters (it alone reads IMUs), read-only like :data:`PARAMETERS`.
PROSTHESIS_PARAMETERS = (
    ParamSpec("imu_filter_tau", "double", 0.0, "s", (0.0, MAX_IMU_FILTER_TAU),
              doc="time constant of the complementary filter on the thigh-IMU angles (biped_core.estimation; 0: the raw angles)"),  # fmt: skip
)
__doc__ = __doc__.format(parameters=docstring_lines(PARAMETERS) + "\n\nThe prosthesis controller's own:\n\n" + docstring_lines(PROSTHESIS_PARAMETERS))


def node_parameters(subsystem: Subsystem) -> tuple:
    """The spec table of ``subsystem``'s controller node: :data:`PARAMETERS`, and for the prosthesis
    :data:`PROSTHESIS_PARAMETERS` too."""
    return PARAMETERS + (PROSTHESIS_PARAMETERS if subsystem is PROSTHESIS else ())

_TOPIC_PARSERS = {
    HUMAN_JOINT_STATES.name: lambda m: local_joint_state_from_msg(HUMAN, m),
    PROSTHESIS_JOINT_STATES.name: lambda m: local_joint_state_from_msg(PROSTHESIS, m),
    IMU_LEFT_THIGH.name: lambda m: imu_from_msg(m, what="left thigh IMU"),
    IMU_RIGHT_THIGH.name: lambda m: imu_from_msg(m, what="right thigh IMU"),
    GAIT_PHASE.name: phase_from_msg,
}
_LEVELS = {shell.OK: diag.OK, shell.WARN: diag.WARN, shell.ERROR: diag.ERROR}
#: The reason every gain change gets while ``gains_locked`` is true.
LOCKED_REASON = "gains_locked is true: this controller accepts no gain change (restart it with gains_locked:=false to tune)"


class LocalControllerNode(Node):
    """One decentralized controller as a ROS node (see the module docstring).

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

    Raises
    ------
    biped_core.errors.ParameterError
        For a parameter out of range, an invalid gain set, or a controller that cannot be built (e.g. a
        missing or malformed gait file).
    """

    def __init__(self, subsystem: Subsystem, *, validate=None, clock=time.monotonic, **node_kwargs):
        name = command_topic(subsystem).publisher
        super().__init__(name, **node_kwargs)
        self.subsystem = subsystem
        values = declare_read_only(self, node_parameters(subsystem))
        self.parameter_values = values
        if self.get_parameter("use_sim_time").value:
            raise ParameterError(f"{name}: use_sim_time must be false: /clock is not one of the controller's inputs")
        self.stats_file, self.best_effort_inputs = values["stats_file"], values["best_effort_inputs"]
        self.safe_damping, self.input_timeout = values["safe_damping"], values["input_timeout"]
        self.diagnostics_period, self.gains_locked = values["diagnostics_period"], values["gains_locked"]
        try:
            self.settings = ControllerSettings(control_period=values["control_period"], gait_file=values["gait_file"],
                                               subject_file=values["subject_file"],
                                               feedback_torque_limit=values["feedback_torque_limit"])
            self._period_ns = period_ns(self.settings.control_period)
        except ParameterError as err:  # the message names the parameter
            raise ParameterError(f"{name}: {err}") from None
        except ValueError as err:
            raise ParameterError(f"control_period: {err}") from None
        check = validate or (lambda gains: validate_gains(subsystem, gains, self.settings))
        locked = []  # armed after the start-up gains are in: then every change is refused

        def guarded(gains):
            if locked:
                raise ParameterError(LOCKED_REASON)
            check(gains)

        try:
            self.gains = GainParameters(
                self, subsystem, defaults=initial_gains()[0 if subsystem is HUMAN else 1],
                build=lambda gains: make_controller(subsystem, gains, self.settings), validate=guarded, on_applied=self._on_gains_applied,
            )  # fmt: skip
        except ParameterError:
            raise
        except (ValueError, OSError) as err:  # e.g. GaitFileError from the controller factory
            raise ParameterError(f"{name}: the controller cannot be built: {type(err).__name__}: {err}") from None
        if self.gains_locked:
            locked.append(True)
        self.add_on_set_parameters_callback(self._on_set_node_parameters)

        self._publisher = create_publisher(self, command_topic(subsystem))
        self._status_publisher = create_publisher(self, command_status_topic(subsystem))
        self._command_writer = effort_command_writer(subsystem)  # the command's CDR bytes, refilled per tick (biped_bag.cdr)
        self._last_kind = shell.LAW  # a status goes out with every non-law command and the first law one after
        self.diagnostics = diag.DiagnosticsReporter(self, f"{name}: inputs and command", subsystem.name, self.diagnostics_period, clock)
        joint_topic = JOINT_STATES_TOPIC[subsystem.name].name
        actuated = np.array([subsystem.coordinate_names.index(n) for n in subsystem.input_names])
        topics = sensor_topics(name)
        self.shell = shell.ControllerShell(
            subsystem.nu, [t.name for t in topics], joint_topic, to_measurement=self.to_measurement,
            checks={t.name: _TOPIC_PARSERS[t.name] for t in topics},
            joint_rates=lambda m: local_joint_state_from_msg(subsystem, m)[1][actuated], actuated=actuated,
            controller_for=self.gains.controller_for, publish=self._publish, report=self._report,
            safe_damping=self.safe_damping, input_timeout=self.input_timeout, diagnostics_period=self.diagnostics_period,
            period_ns=self._period_ns, clock=clock, message_error=MessageError, publisher_left=lambda t: self.inputs.pins.left(t),
        )  # fmt: skip
        self._sync = self.shell.sync
        # each sensor topic accepts one publisher (the simulator, or the only publisher: a test driver, a
        # replay tool); messages are read-only views decoded from the CDR bytes (biped_bag.cdr)
        add = self.shell.sync.add
        self.inputs = PinnedInputs(self, topics, lambda topic, msg: add(topic, ns_from_stamp(msg.header.stamp), msg),
                                   expected={t.name: t.publisher for t in topics}, allow_sole=True, best_effort=self.best_effort_inputs)  # fmt: skip
        self._subscriptions_in = self.inputs.wakeups
        self._timer = self.create_timer(min(WATCHDOG_PERIOD, (self.input_timeout or 1.0) / 4), self._on_watchdog, clock=self._steady_clock())
        self.get_logger().info(
            f"{subsystem.name} controller ready: subscribes to {[t.name for t in topics]}, "
            f"publishes {command_topic(subsystem).name}; safe command: damping {self.safe_damping:g} N m s/rad, "
            f"input timeout {self.input_timeout:g} s{'; gains locked' if self.gains_locked else ''}"
        )

    @staticmethod
    def _steady_clock():
        from rclpy.clock import Clock, ClockType

        return Clock(clock_type=ClockType.STEADY_TIME)

    def to_measurement(self, msgs: dict):
        """The subsystem's measurement from ``{topic name: message}``; raises :class:`MessageError`."""
        raise NotImplementedError

    # --- bindings ---------------------------------------------------------------------------------------

    def _on_set_node_parameters(self, params):
        from rcl_interfaces.msg import SetParametersResult

        for p in params:
            if p.name == "use_sim_time" and p.value is not False:
                return SetParametersResult(
                    successful=False, reason="use_sim_time must stay false: /clock is not one of the controller's inputs"
                )
        return SetParametersResult(successful=True)

    def _on_gains_applied(self, stamp_ns: int, description: str) -> None:
        self.shell.on_gains_applied(stamp_ns, description)

    def _publish(self, u, stamp_ns: int, kind: str) -> None:
        if kind != shell.LAW or self._last_kind != shell.LAW:
            # the status first: a reader that has the command can look its kind up
            self._status_publisher.publish(command_status_msg(self.subsystem, COMMAND_KIND[kind], stamp_ns=stamp_ns, node=self.get_name()))
        self._last_kind = kind
        self._publisher.publish(effort_command_to_cdr(self._command_writer, u, stamp_ns=stamp_ns))  # the bytes of effort_command_to_msg

    def _report(self, level: str, message: str, values: dict, stamp_ns: int, force: bool) -> None:
        self.diagnostics.update(_LEVELS[level], message, values, stamp_ns, force=force)
        if level != shell.OK:
            self.get_logger().warning(message, throttle_duration_sec=1.0)

    def _on_watchdog(self) -> None:
        self.inputs.poll()  # samples a wake-up missed (see biped_ros.pinned)
        self.shell.watchdog()
        self.diagnostics.heartbeat(self.shell.counters)
        self.inputs.heartbeat()

    def destroy_node(self):
        self.inputs.destroy()
        super().destroy_node()

    # --- the shell's figures ----------------------------------------------------------------------------

    def counters(self) -> dict:
        return self.shell.counters()

    def safe_command(self) -> np.ndarray:
        return self.shell.safe_command()

    # --- exit -------------------------------------------------------------------------------------------

    def stats(self) -> dict:
        """The statistics written to ``stats_file``."""
        return {
            "node": self.get_name(), **self.shell.stats(), "diagnostics_published": self.diagnostics.published,
            "published": publish_counts(self), "callback_s": self.shell.callback_s.summary(), "intrusions": self.inputs.pins.summary(),
        }  # fmt: skip

    def finish(self) -> None:
        """At exit: print :meth:`report` on stderr (the context may be gone: no ROS logging) and
        write :meth:`stats` to ``stats_file`` when set."""
        print(self.report(), file=sys.stderr, flush=True)
        if self.stats_file:
            with open(self.stats_file, "w") as fh:
                json.dump(self.stats(), fh)

    def report(self) -> str:
        """One line of statistics: ticks answered, safe, rejected, callback time percentiles."""
        sh = self.shell
        return (
            f"{self.get_name()}: answered {sh.answered} ticks, safe {sh.safe_ticks} (rejected input {sh.rejected}, "
            f"controller failures {sh.controller_failures}), stale events {sh.stale_events}, "
            f"dropped incomplete {sh.sync.dropped}; callback time {sh.callback_s.describe(scale=1e3, unit='ms')}"
            + (f"; INTRUSION: {self.inputs.pins.dropped} foreign messages dropped ({self.inputs.pins.summary()})" if self.inputs.pins.summary() else "")
        )


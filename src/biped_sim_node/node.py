"""The simulator node ``biped_sim``: binds the closed-loop plant and the tick scheduler to the topics.

Each tick k (sim time ``k * control_period``, stamped exactly in integer nanoseconds) it publishes the
sensor topics, ``/clock`` and ``/biped/state`` with the tick's stamp, then holds the two controllers'
torques over one period (:class:`biped_core.loop.Plant`). When a tick runs, and on which commands, is
:class:`biped_core.scheduler.TickScheduler`'s job (``lockstep``: both commands stamped k, bit-identical
to the offline loop; ``realtime``: the start handshake, then paced ticks on the newest commands). Each
command topic accepts its controller's publisher only (:class:`biped_ros.pinned.PinnedInputs`).

Before tick 0 it waits (``startup_timeout``) until the controllers, the ``wait_for_nodes`` listeners (a
recorder: every topic of ``topics.GRAPH_PUBLISHED``) and ``wait_for_subscribers`` are there and matched.
It publishes ``/biped/markers`` every ``markers_rate`` of sim time, stops after ``steps`` impacts or a
fall, spins :data:`LINGER` s more (and lets the listeners acknowledge the tail), prints a summary and
writes it as JSON to ``summary_file``.

Parameters (:data:`biped_sim_node.settings.PARAMETERS`, all read-only):

{parameters}

Exit codes: 0 the run ended (completed or fell: see the summary), 2 bad parameters, 3 a timeout.
"""

from __future__ import annotations

import os
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.task import Future

from biped_core.errors import ParameterError
from biped_core.layout import HUMAN, PROSTHESIS, SUBSYSTEMS, Stance
from biped_core.loop import Plant, combine_torques
from biped_core.model import build_model
from biped_core.parameter_spec import docstring_lines
from biped_core.scheduler import LockstepTimeout, StartupTimeout, TickScheduler, summary_fields
from biped_core.simulate import HybridState, SimOptions
from biped_core.visual import head_length, robot_geometry
from biped_ros import graph
from biped_bag.cdr import ClockWriter
from biped_ros import conversions as C
from biped_ros.conversions import MessageError, effort_command_from_msg
from biped_ros.markers import RobotMarkers
from biped_ros.pinned import OWED_POLL, PinnedInputs
from biped_ros.read_only_parameters import declare_read_only
from biped_ros.spin import EXIT_BAD_PARAMETERS, EXIT_OK, make_executor, spin_for
from biped_ros.stamps import ns_from_stamp, seconds
from biped_ros.summary import COMPLETED, FELL, INTERRUPTED, TIMEOUT, RunSummary, deviation_from
from biped_ros import topics as T

from .settings import PARAMETERS, SimSettings

__doc__ = __doc__.format(parameters=docstring_lines(PARAMETERS))

EXIT_TIMEOUT = 3
#: Wall s: spinning after the graph is complete, before tick 0 (discovery is not atomic: lets the
#: controllers' readers finish matching); after the last tick; at most waiting for the listeners' acks.
SETTLE_TIME, LINGER, FLUSH_TIMEOUT = 0.2, 0.1, 3.0
_SUBSYSTEM_OF = {T.COMMAND_TOPIC[sub.name].name: sub for sub in SUBSYSTEMS}


class BipedSimNode(Node):
    """The simulator (see the module docstring). Raises ParameterError for a parameter outside its range."""

    def __init__(self, **node_kwargs):
        super().__init__(T.SIM_NODE, **node_kwargs)
        self.settings = s = SimSettings.from_values(declare_read_only(self, PARAMETERS))
        self.mode, self.dt, self.period_ns, self.steps = s.mode, s.dt, s.period_ns, s.steps
        self.marker_every, self.summary_file = s.marker_every, s.summary_file
        self.model = build_model(s.subject)
        self.plant = Plant(self.model, HybridState(0.0, s.x_start, s.stance0), s.dt, SimOptions(), s.noise)
        self.impacts: list[dict] = []
        self.reason = ""
        # lockstep: a deep writer history, so that a recorder that stalls loses nothing; realtime: the
        # controllers must see the newest ticks, not a backlog (see biped_ros.topics.create_publisher)
        depth = T.PUBLISHER_DEPTH if s.mode == "lockstep" else T.SUBSCRIPTION_DEPTH
        self._pubs = {t.name: T.create_publisher(self, t, depth) for t in T.SIM_PUBLISHED}
        self._markers = RobotMarkers(head_length(self.model), s.trace_length) if s.marker_every else None
        self._marker_ws = self.model.create_workspace()  # the markers never touch the plant's scratch memory
        frame_id = {leg: self.model.pin_model.frames[self.model.thigh_frame[leg]].name for leg in Stance}
        cov = s.noise.variances
        self._writers = {  # the per-tick messages, refilled in place (biped_bag.cdr)
            T.HUMAN_JOINT_STATES.name: C.local_joint_state_writer(HUMAN), T.PROSTHESIS_JOINT_STATES.name: C.local_joint_state_writer(PROSTHESIS),
            T.GAIT_PHASE.name: C.phase_writer(), T.IMU_LEFT_THIGH.name: C.imu_writer(frame_id[Stance.LEFT], cov),
            T.IMU_RIGHT_THIGH.name: C.imu_writer(frame_id[Stance.RIGHT], cov), T.BIPED_STATE.name: C.state_writer(), T.CLOCK.name: ClockWriter(),
        }  # fmt: skip
        self.scheduler = TickScheduler(
            s.mode, s.period_ns, {sub.name: sub.nu for sub in SUBSYSTEMS}, self._publish_tick, self._step,
            node_of=T.NODE_OF_SUBSYSTEM, topic_of={k: t.name for k, t in T.COMMAND_TOPIC.items()},
            lockstep_timeout=s.lockstep_timeout, startup_timeout=s.startup_timeout, real_time_factor=s.real_time_factor,
            present=lambda: graph.node_names(self),
        )  # fmt: skip
        self.inputs = PinnedInputs(self, [T.COMMAND_TOPIC[sub.name] for sub in SUBSYSTEMS], self._on_input, allow_sole=False,
                                   expected={t.name: t.publisher for t in T.COMMAND_TOPIC.values()}, best_effort=s.best_effort_commands)  # fmt: skip
        self._command_subs = self.inputs.wakeups
        self.rejected = 0
        self._ended = Future()  # done when a tick ends the run (the lockstep loop spins until then)

    @property
    def state(self) -> HybridState:
        return self.plant.state

    def destroy_node(self):
        self.inputs.destroy()
        super().destroy_node()

    # --- inputs -----------------------------------------------------------------------------------

    def _on_input(self, topic: str, msg) -> None:
        self._on_command(_SUBSYSTEM_OF[topic], msg)

    def reject(self, what: str, reason: str) -> None:
        """THE place where a bad command message is rejected: log (throttled) and count."""
        self.rejected += 1
        self.get_logger().warning(f"rejected a {what} ({self.rejected} so far): {reason}", throttle_duration_sec=1.0)

    def _on_command(self, subsystem, msg) -> None:
        topic = T.COMMAND_TOPIC[subsystem.name].name
        try:
            u = effort_command_from_msg(subsystem, msg)
        except MessageError as err:
            self.scheduler.received += 1
            self.reject(f"{topic} message", str(err))
            return
        stamp = ns_from_stamp(msg.header.stamp)
        if not self.scheduler.on_command(subsystem.name, stamp, u):
            self.get_logger().warning(f"{topic} stamped {stamp} ns, after the newest tick ({self.scheduler.tick_ns} ns): taken as the answer "
                                      "to the newest tick", throttle_duration_sec=1.0)  # fmt: skip

    # --- ticks ------------------------------------------------------------------------------------

    def _publish_tick(self, tick: int | None = None) -> None:
        """Sense and publish tick k: the controllers' inputs first, then /clock and the ground truth
        (each as the CDR bytes of a writer built once: :mod:`biped_bag.cdr`)."""
        ns = (self.scheduler.tick if tick is None else tick) * self.period_ns
        f = self.plant.sense()
        w, pub = self._writers, self._pubs
        pub[T.HUMAN_JOINT_STATES.name].publish(C.local_joint_state_to_cdr(w[T.HUMAN_JOINT_STATES.name], f.human.q, f.human.dq, stamp_ns=ns))
        pub[T.GAIT_PHASE.name].publish(C.phase_to_cdr(w[T.GAIT_PHASE.name], f.phase, stamp_ns=ns))
        pub[T.PROSTHESIS_JOINT_STATES.name].publish(C.local_joint_state_to_cdr(w[T.PROSTHESIS_JOINT_STATES.name], f.prosthesis_q, f.prosthesis_dq, stamp_ns=ns))
        for leg, t in ((Stance.LEFT, T.IMU_LEFT_THIGH), (Stance.RIGHT, T.IMU_RIGHT_THIGH)):
            pub[t.name].publish(C.imu_to_cdr(w[t.name], f.imu[leg], stamp_ns=ns))
        pub[T.CLOCK.name].publish(w[T.CLOCK.name].to_bytes(ns))
        pub[T.BIPED_STATE.name].publish(C.state_to_cdr(w[T.BIPED_STATE.name], self.state.x, self.state.stance, stamp_ns=ns))
        if self.marker_every and (ns // self.period_ns) % self.marker_every == 0:
            self._publish_markers(ns)

    def _publish_markers(self, ns: int) -> None:
        """``/biped/markers`` for the current state (the stance foot at its world position)."""
        st = self.state
        geometry = robot_geometry(self.model, self._marker_ws, st.x, st.stance, st.stance_foot_world)
        self._pubs[T.BIPED_MARKERS.name].publish(self._markers.update(geometry, stamp_ns=ns, step_index=st.step_index, sim_time=seconds(ns)))

    def _step(self, torques: dict) -> str:
        """Hold the commands over one period (THE call into the core); the run's status after it."""
        r = self.plant.step(combine_torques(torques[HUMAN.name], torques[PROSTHESIS.name]))
        for rec in r.impacts:
            self.impacts.append({"index": int(rec.index), "stance": rec.stance.name.lower(), "t_impact": float(rec.t_impact), "x_plus": [float(v) for v in rec.x_plus]})
            self.get_logger().info(f"impact {rec.index} at t = {rec.t_impact:.4f} s ({rec.stance.name.lower()} stance ended)")
        self.reason = r.fall_reason or self.reason
        status = FELL if r.fall_reason else COMPLETED if self.state.step_index >= self.steps else ""
        if status:
            self._ended.set_result(status)
        return status

    # --- the run ----------------------------------------------------------------------------------

    def run(self, executor) -> RunSummary:
        """Wait for the graph, run the ticks until done; return the summary. Raises StartupTimeout, LockstepTimeout."""

        def spin_once(timeout, ticks=False):  # lockstep ticks run in the command callbacks: spin until the run ends;
            t = OWED_POLL if self.inputs.poll() else timeout  # samples a wake-up missed (see biped_ros.pinned) are polled for
            spin_for(executor, t, self._ended) if ticks else executor.spin_once(timeout_sec=t)
            self.inputs.heartbeat()
            if not rclpy.ok(context=self.context):
                raise KeyboardInterrupt

        subs, pubs = self.settings.required_endpoints()
        graph.wait_for_graph(self, self._pubs, self.inputs.subs, subs, pubs, self.settings.wait_for_nodes,
                             (t.name for t in T.GRAPH_PUBLISHED), spin_once, self.settings.startup_timeout)  # fmt: skip
        graph.wait_until(lambda: False, spin_once, SETTLE_TIME)
        self.inputs.pin()  # each command topic accepts its controller's publisher only (biped_core.pinning)
        self.get_logger().info(f"graph complete; running {self.mode} at {1 / self.dt:g} Hz for {self.steps} steps")
        wall0, cpu0 = time.monotonic(), time.process_time()
        try:
            self.scheduler.run((lambda t: spin_once(t, ticks=True)) if self.mode == "lockstep" else spin_once)
            self.cpu_per_tick = (time.process_time() - cpu0) / max(1, self.scheduler.tick)
            ns = self.scheduler.tick_ns
            self._pubs[T.BIPED_STATE.name].publish(C.state_to_cdr(self._writers[T.BIPED_STATE.name], self.state.x, self.state.stance, stamp_ns=ns))
            if self.marker_every:
                self._publish_markers(ns)
            graph.wait_until(lambda: False, spin_once, LINGER)  # the last messages out, stragglers in
            if self.settings.wait_for_nodes:  # listeners (a recorder) must get the tail too
                graph.flush_writers(self._pubs.values(), FLUSH_TIMEOUT)
        except KeyboardInterrupt:
            if not self.scheduler.status:
                self.scheduler.status, self.reason = INTERRUPTED, "interrupted (SIGINT/SIGTERM)"
        finally:
            self.wall_time = time.monotonic() - wall0
        return self.summary()

    def summary(self) -> RunSummary:
        s, dev = self.settings, None
        if self.impacts:
            last = self.impacts[-1]
            dev = deviation_from(s.x0, s.stance0, last["x_plus"], Stance[last["stance"].upper()].other)
        return RunSummary(
            status=self.scheduler.status or INTERRUPTED, reason=self.reason, mode=s.mode, steps_requested=s.steps,
            steps_walked=int(self.state.step_index), sim_time=float(self.state.t), wall_time=float(getattr(self, "wall_time", 0.0)),
            control_period=s.dt, real_time_factor=s.real_time_factor if s.mode == "realtime" else None,
            initial_state=[float(v) for v in s.x0], initial_stance=s.stance0.name.lower(),
            perturbation_deg_s=[float(v) for v in s.perturb_deg_s], impacts=list(self.impacts), final_deviation=dev,
            domain_id=os.environ.get("ROS_DOMAIN_ID", ""), published=T.publish_counts(self), intrusions=self.inputs.pins.summary(), **summary_fields(self.scheduler),
            cpu_per_tick_ms=getattr(self, "cpu_per_tick", None) and self.cpu_per_tick * 1e3,
        )  # fmt: skip


def main(args=None) -> int:
    """Entry point of ``biped-sim-node`` / ``python -m biped_sim_node``."""
    from rclpy.executors import ExternalShutdownException

    graph.use_prompt_acks()  # the end-of-run flush within 0.1 s, not Fast DDS's 3 s: no stale input at the end
    rclpy.init(args=args)
    node, code, summary = None, EXIT_OK, None
    try:
        node = BipedSimNode()
        executor = make_executor()
        executor.add_node(node)
        summary = node.run(executor)
    except ParameterError as err:
        print(f"{T.SIM_NODE}: error: {err}", file=sys.stderr)
        code = EXIT_BAD_PARAMETERS
    except (StartupTimeout, LockstepTimeout) as err:
        print(f"{T.SIM_NODE}: {err}", file=sys.stderr)
        code = EXIT_TIMEOUT
        summary = node.summary()
        summary.status, summary.reason = TIMEOUT, str(err)
    except (KeyboardInterrupt, ExternalShutdownException):
        summary = node.summary() if node is not None else None
    finally:
        if summary is not None:
            print(summary.format(), flush=True)
            if node is not None and node.summary_file:
                summary.write(node.summary_file)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code

"""The simulator node ``biped_sim``: owns the model and the hybrid state, publishes sensors, applies commands.

Each tick k (sim time ``k * control_period``, stamped exactly in integer nanoseconds) it publishes
``/clock`` and the sensor topics of the table (all with the tick's stamp), then integrates one
control period with :func:`biped_core.simulate.advance` and the combined torques of the two
controllers (zero-order hold).

Modes (parameter ``mode``):

``lockstep`` (default, deterministic)
    publish tick k, wait for BOTH effort commands stamped tick k, integrate, publish tick k+1. With
    ideal IMUs the run equals the offline loop of the same controllers (:func:`biped_ros.sensors.sense`
    -> measurement -> ``command`` -> ``advance``) bit for bit. A command missing for
    ``lockstep_timeout`` s stops the run with a message naming the silent node.
``realtime``
    tick k starts at wall time ``start + k * control_period / real_time_factor``: publish tick k, take
    the latest command of each controller (zero torque until the first one arrives), integrate. The age
    of the applied commands (tick time minus command stamp, in sim time) is reported as percentiles.
    Before the clock starts, tick 0 is published and both controllers' commands for it are awaited
    (a handshake that proves both directions of every link; ``startup_timeout``).
    ``real_time_factor`` (sim seconds per wall second, default 1) below 1 paces the loop slower than
    the wall clock, for a machine that cannot hold the control rate (a tick here costs ~1 ms of
    publishing and integration on one core): the controllers then have ``control_period /
    real_time_factor`` of wall time to answer each tick, and a wall-clock delay D on a link is a
    delay of ``D * real_time_factor`` in sim time.

Before tick 0 the node waits (up to ``startup_timeout`` s) until both controllers are subscribed to
their topics and publish their commands, the nodes of ``wait_for_nodes`` (e.g. a recorder) subscribe to
every topic the graph's nodes publish (``biped_ros.topics.GRAPH_PUBLISHED``: the simulator's, the
commands, ``/diagnostics``), the ``NODE:TOPIC`` entries of ``wait_for_subscribers`` (e.g. the tuner's
``bmi_tuner:/gait/phase``) are subscribed, and all of these endpoints are matched.

Every ``markers_rate`` of sim time (default 50 Hz: every 20th tick at 1 kHz) it also publishes the
robot geometry on ``/biped/markers`` (``visualization_msgs/MarkerArray`` in frame ``world``, built by
:class:`biped_ros.markers.RobotMarkers` from :func:`biped_core.visual.robot_geometry`); on the ticks in
between this costs one integer comparison. It stops after ``steps`` impacts or a fall, spins
:data:`LINGER` s more (so the last messages get out), prints a summary and writes it as JSON to
``summary_file`` when set; the summary holds the number of messages published per topic
(``published``).

Exit codes: 0 the run ended (completed or fell: see the summary), 2 bad parameters, 3 a timeout.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

from biped_ros.read_only_parameters import declare_read_only
from biped_core.errors import ParameterError
from biped_core.layout import ALLOWED_SUBSCRIPTIONS, HUMAN, NQ, NX, PROSTHESIS, SUBSYSTEMS, Stance
from biped_core.model import build_model
from biped_core.simulate import HybridState, SimOptions, advance
from biped_core.visual import head_length, robot_geometry
from biped_ros import graph
def orbit_start(gait_file: str, stance_name: str, subject_file: str = "") -> np.ndarray:
    """The gait's state at the start of a right (x*) or left stance phase (the mirror of x* for a
    symmetric gait); refuses a gait designed for another subject than ``subject_file``."""
    from biped_core.gait import Gait
    from biped_core.subject import check_subject_match, subject_or_default

    gait = Gait.load(gait_file or None)
    check_subject_match(gait.subject, subject_or_default(subject_file or None), what="the simulator's subject_file")
    return gait.start_state(Stance.LEFT if stance_name == "left" else Stance.RIGHT)


from biped_ros.conversions import (
    MessageError,
    combine_commands,
    effort_command_from_msg,
    imu_to_msg,
    local_joint_state_to_msg,
    phase_to_msg,
    state_to_msg,
)
from biped_ros.markers import RobotMarkers
from biped_ros.sensors import ImuNoise, sense
from biped_ros.spin import EXIT_BAD_PARAMETERS, EXIT_OK, make_executor
from biped_ros.stamps import check_real_time_factor, clock_msg, ns_from_stamp, period_ns, seconds
from biped_ros.stats import Timings
from biped_ros.summary import COMPLETED, FELL, INTERRUPTED, TIMEOUT, RunSummary, deviation_from
from biped_ros.topics import (
    BIPED_MARKERS,
    BIPED_STATE,
    CLOCK,
    COMMAND_TOPIC,
    GAIT_PHASE,
    GRAPH_PUBLISHED,
    HUMAN_JOINT_STATES,
    IMU_LEFT_THIGH,
    IMU_RIGHT_THIGH,
    NODE_OF_SUBSYSTEM,
    PROSTHESIS_JOINT_STATES,
    PUBLISHER_DEPTH,
    SUBSCRIPTION_DEPTH,
    SIM_NODE,
    SIM_PUBLISHED,
    create_publisher,
    create_subscription,
    publish_counts,
)

EXIT_TIMEOUT = 3
MODES = ("lockstep", "realtime")
#: Wall seconds to keep spinning after the graph is complete, before tick 0 (lets the readers of
#: the controllers finish matching the simulator's writers; discovery is not atomic).
SETTLE_TIME = 0.2
#: Wall seconds the node keeps spinning after the last tick, before it reports and exits.
LINGER = 0.1
#: Realtime mode: at most this many pending callbacks are processed between two ticks.
MAX_DRAIN = 8
#: Realtime handshake: republish tick 0 after this many wall seconds without both answers.
HANDSHAKE_REPUBLISH = 0.2


class StartupTimeout(RuntimeError):
    """The controllers (or a node of ``wait_for_nodes``) did not appear in the graph in time."""


class LockstepTimeout(RuntimeError):
    """A controller did not answer a lockstep tick in time; the message names it."""



class BipedSimNode(Node):
    """The simulator. See the module docstring for the protocol; the parameters are:

    ``mode`` (str, ``lockstep``), ``control_period`` (s, 0.001), ``steps`` (int, 10),
    ``gait_file`` (str, empty: the shipped gait), ``initial_state`` (18 doubles, q rad then dq rad/s;
    default: the gait's fixed point x*),
    ``initial_stance`` (``right``/``left``), ``perturb_deg_s`` (1 or 9 doubles, deg/s added to dq),
    ``real_time_factor`` (sim s per wall s, realtime mode, 1; in (0, 100]),
    ``lockstep_timeout`` (s, 5), ``startup_timeout`` (s, 60), ``wait_for_nodes`` (string array),
    ``wait_for_subscribers`` (string array of ``NODE:TOPIC``),
    ``imu.orientation_std`` (rad), ``imu.gyro_std`` (rad/s), ``imu.gyro_bias`` (3 doubles, rad/s),
    ``imu.accel_std`` (m/s^2), ``imu.seed`` (int), ``summary_file`` (path, empty: none),
    ``markers_rate`` (Hz of sim time, 50; 0: no markers), ``markers_trace_length`` (int, 150),
    ``best_effort_commands`` (bool, false; realtime only).

    Raises
    ------
    biped_core.errors.ParameterError
        For a parameter outside its documented range.
    """

    def __init__(self, **node_kwargs):
        super().__init__(SIM_NODE, **node_kwargs)
        p = self._declare_parameters()
        self.mode = p["mode"]
        if self.mode not in MODES:
            raise ParameterError(f"mode must be one of {MODES}, got {self.mode!r}")
        self.dt = float(p["control_period"])
        try:
            self.period_ns = period_ns(self.dt)
        except ValueError as err:
            raise ParameterError(str(err)) from None
        try:
            self.real_time_factor = check_real_time_factor(p["real_time_factor"])
        except ValueError as err:
            raise ParameterError(f"real_time_factor: {err}") from None
        self.best_effort_commands = p["best_effort_commands"]
        if not isinstance(self.best_effort_commands, bool):
            raise ParameterError(f"best_effort_commands = {self.best_effort_commands!r} must be true or false")
        if self.best_effort_commands and self.mode == "lockstep":
            raise ParameterError("best_effort_commands needs mode realtime: lockstep waits for every command, a lost one would stall the run")
        self.steps = int(p["steps"])
        if self.steps < 1:
            raise ParameterError(f"steps must be >= 1, got {self.steps}")
        if p["initial_state"] is None or len(p["initial_state"]) == 0:
            try:
                x0 = orbit_start(p["gait_file"], p["initial_stance"], p["subject_file"])
            except ValueError as err:  # GaitFileError, SubjectMismatchError
                raise ParameterError(str(err)) from None
        else:
            x0 = np.asarray(p["initial_state"], dtype=float)
        if x0.shape != (NX,) or not np.all(np.isfinite(x0)):
            raise ParameterError(f"initial_state must be {NX} finite doubles (q rad, dq rad/s), got {x0.size} values")
        stance_name = p["initial_stance"]
        if stance_name not in ("right", "left"):
            raise ParameterError(f"initial_stance must be 'right' or 'left', got {stance_name!r}")
        self.stance0 = Stance[stance_name.upper()]
        perturb = np.asarray(p["perturb_deg_s"], dtype=float)
        if perturb.size not in (1, NQ) or not np.all(np.isfinite(perturb)):
            raise ParameterError(f"perturb_deg_s must be 1 or {NQ} finite values (deg/s), got {perturb.size}")
        self.x0 = x0
        self.perturb_deg_s = np.broadcast_to(perturb, (NQ,)).astype(float)
        x_start = x0.copy()
        x_start[NQ:] += np.deg2rad(np.broadcast_to(perturb, (NQ,)))
        self.lockstep_timeout = float(p["lockstep_timeout"])
        self.startup_timeout = float(p["startup_timeout"])
        self.wait_for_nodes = [n for n in (p["wait_for_nodes"] or []) if n]
        self.wait_for_subscribers: dict[str, set[str]] = {}
        for entry in p["wait_for_subscribers"] or []:
            who, sep, what = entry.partition(":")
            if not sep or not who or what not in {t.name for t in SIM_PUBLISHED}:
                raise ParameterError(
                    f"wait_for_subscribers entry {entry!r} must be 'NODE:TOPIC' with a topic the simulator publishes "
                    f"({', '.join(t.name for t in SIM_PUBLISHED)})"
                )
            self.wait_for_subscribers.setdefault(who, set()).add(what)
        self.noise = ImuNoise(p["imu.orientation_std"], p["imu.gyro_std"], tuple(p["imu.gyro_bias"]), p["imu.accel_std"], int(p["imu.seed"]))
        self.rng = np.random.default_rng(self.noise.seed)
        self.summary_file = p["summary_file"]
        markers_rate = float(p["markers_rate"])
        if not (np.isfinite(markers_rate) and markers_rate >= 0):
            raise ParameterError(f"markers_rate must be >= 0 Hz of sim time (0: no markers), got {markers_rate!r}")
        trace_length = int(p["markers_trace_length"])
        if trace_length < 2:
            raise ParameterError(f"markers_trace_length must be >= 2 points, got {trace_length}")
        #: Publish /biped/markers on every this many ticks (0: never).
        self.marker_every = max(1, round(1.0 / (markers_rate * self.dt))) if markers_rate > 0 else 0

        from biped_core.subject import subject_or_default

        try:
            self.subject = subject_or_default(p["subject_file"] or None)
        except (ValueError, FileNotFoundError) as err:
            raise ParameterError(f"subject_file: {err}") from None
        self.model = build_model(self.subject)
        self.ws = self.model.create_workspace()
        self.options = SimOptions()
        self.state = HybridState(0.0, x_start, self.stance0)
        self.tick = 0
        self.u_held = np.zeros(HUMAN.nu + PROSTHESIS.nu)
        self.impacts = []
        self.status = ""
        self.reason = ""
        self.tick_compute = Timings()
        # lockstep: a deep writer history, so that a recorder that stalls loses nothing; realtime: the
        # controllers must see the newest ticks, not a backlog (see biped_ros.topics.create_publisher)
        depth = PUBLISHER_DEPTH if self.mode == "lockstep" else SUBSCRIPTION_DEPTH
        self._pubs = {t.name: create_publisher(self, t, depth) for t in SIM_PUBLISHED}
        self._markers = RobotMarkers(head_length(self.model), trace_length) if self.marker_every else None
        self._marker_ws = self.model.create_workspace()  # the markers never touch the dynamics' scratch memory
        self._msgs: dict = {}  # the messages of the last tick, refilled in place
        self._clock_msg = clock_msg(0)  # likewise /clock (only its stamp changes)
        self._frame_id = {leg: self.model.pin_model.frames[self.model.thigh_frame[leg]].name for leg in Stance}
        self._commands: dict[str, tuple[int, np.ndarray] | None] = {s.name: None for s in SUBSYSTEMS}
        self._command_subs = [
            create_subscription(
                self, COMMAND_TOPIC[s.name], self._command_handler(s), best_effort=self.best_effort_commands, fast_decode=True
            )
            for s in SUBSYSTEMS
        ]
        self.command_age = {s.name: Timings() for s in SUBSYSTEMS}
        self.without_command = {s.name: 0 for s in SUBSYSTEMS}
        self.late_ticks = 0
        self.rejected = 0
        self._received = 0
        self._tick_published_at = 0.0

    def _declare_parameters(self) -> dict:
        specs = [
            ("gait_file", "", "gait file whose fixed point x* is the default initial state (empty: the shipped gait)"),
            ("subject_file", "", "subject/device YAML of the simulated body (empty: today's subject); the gait must be designed for it"),
            ("mode", "lockstep", "lockstep (deterministic: wait for both commands of each tick) or realtime"),
            ("control_period", 1e-3, "control period, s (a whole number of nanoseconds)"),
            ("steps", 10, "stop after this many impacts (steps), >= 1"),
            ("real_time_factor", 1.0, "realtime mode: sim seconds per wall second, in (0, 100] (1: realtime; 0.25: four times slower than the wall clock)"),
            ("initial_state", Parameter.Type.DOUBLE_ARRAY, "initial state: 9 coordinates (rad) then 9 rates (rad/s), layout order; empty: the gait's fixed point x* (or its mirror for a left-stance start)"),
            ("initial_stance", "right", "stance leg of the first step: right or left"),
            ("perturb_deg_s", [0.0], "deg/s added to the initial rates: 1 value (all 9 rates) or 9 values"),
            ("lockstep_timeout", 5.0, "lockstep: wall seconds to wait for a tick's commands before stopping, s"),
            ("startup_timeout", 60.0, "wall seconds to wait for the controllers to appear in the graph, s"),
            ("wait_for_nodes", Parameter.Type.STRING_ARRAY, "extra nodes (e.g. a recorder) that must subscribe to every topic of the graph (topics.GRAPH_PUBLISHED) before tick 0"),
            ("wait_for_subscribers", Parameter.Type.STRING_ARRAY, "'NODE:TOPIC' entries: NODE must subscribe to TOPIC before tick 0 (e.g. 'bmi_tuner:/gait/phase')"),
            ("imu.orientation_std", 0.0, "IMU orientation noise, rad per axis (0: off)"),
            ("imu.gyro_std", 0.0, "IMU angular velocity noise, rad/s (0: off)"),
            ("imu.gyro_bias", [0.0, 0.0, 0.0], "IMU angular velocity bias, sensor frame, rad/s"),
            ("imu.accel_std", 0.0, "IMU specific force noise, m/s^2 (0: off)"),
            ("imu.seed", 0, "seed of the IMU noise"),
            ("summary_file", "", "write the run summary as JSON to this path (empty: do not)"),
            ("markers_rate", 50.0, "publish /biped/markers at this rate, Hz of sim time (0: never)"),
            ("markers_trace_length", 150, "pelvis positions in the torso trace of /biped/markers (>= 2)"),
            ("best_effort_commands", False, "realtime mode: subscribe to the effort commands best effort (a lost command is skipped, not retransmitted)"),
        ]
        return declare_read_only(self, specs)

    # --- inputs -----------------------------------------------------------------------------------

    def _command_handler(self, subsystem):
        def handler(msg):
            self._on_command(subsystem, msg)

        return handler

    def reject(self, what: str, reason: str) -> None:
        """THE place where a bad command message is rejected: log (throttled) and count."""
        self.rejected += 1
        self.get_logger().warning(f"rejected a {what} ({self.rejected} so far): {reason}", throttle_duration_sec=1.0)

    def _on_command(self, subsystem, msg) -> None:
        self._received += 1
        stamp = ns_from_stamp(msg.header.stamp)
        try:
            u = effort_command_from_msg(subsystem, msg)
        except MessageError as err:
            self.reject(f"{COMMAND_TOPIC[subsystem.name].name} message", str(err))
            return
        tick_ns = self.tick * self.period_ns
        if self.mode == "lockstep":
            if stamp != tick_ns or self.status:
                return  # a duplicate or a straggler
            self._commands[subsystem.name] = (stamp, u)
            if all(c is not None for c in self._commands.values()):
                self._lockstep_step()
        else:
            if stamp > tick_ns:
                # No tick after tick_ns has been published, so this answers none: a controller's
                # stale-input (safe) command, stamped by extrapolating the wall clock while the simulator
                # runs slower than real time (real_time_factor < 1, a lagging loop, the start handshake).
                # It is still the controller's current command: taken as its answer to the newest tick,
                # so that it cannot shadow the answers to the ticks that follow.
                self.get_logger().warning(
                    f"{COMMAND_TOPIC[subsystem.name].name} stamped {stamp} ns, after the newest tick ({tick_ns} ns): "
                    "taken as the answer to the newest tick", throttle_duration_sec=1.0,
                )
                stamp = tick_ns
            latest = self._commands[subsystem.name]
            if latest is None or stamp > latest[0]:
                self._commands[subsystem.name] = (stamp, u)

    # --- ticks ------------------------------------------------------------------------------------

    def _publish_tick(self) -> None:
        """Measure and publish tick k: the controllers' inputs first, then /clock and the ground truth."""
        ns = self.tick * self.period_ns
        frame = sense(self.model, self.ws, self.state, self.u_held, self.noise, self.rng)
        pub, buf = self._pubs, self._msgs
        cov = self.noise.variances
        out = {
            HUMAN_JOINT_STATES.name: local_joint_state_to_msg(HUMAN, frame.human.q, frame.human.dq, stamp_ns=ns, out=buf.get(HUMAN_JOINT_STATES.name)),
            GAIT_PHASE.name: phase_to_msg(frame.phase, stamp_ns=ns, out=buf.get(GAIT_PHASE.name)),
            PROSTHESIS_JOINT_STATES.name: local_joint_state_to_msg(
                PROSTHESIS, frame.prosthesis_q, frame.prosthesis_dq, stamp_ns=ns, out=buf.get(PROSTHESIS_JOINT_STATES.name)
            ),
            IMU_LEFT_THIGH.name: imu_to_msg(
                frame.imu[Stance.LEFT], stamp_ns=ns, frame_id=self._frame_id[Stance.LEFT], covariance=cov, out=buf.get(IMU_LEFT_THIGH.name)
            ),
            IMU_RIGHT_THIGH.name: imu_to_msg(
                frame.imu[Stance.RIGHT], stamp_ns=ns, frame_id=self._frame_id[Stance.RIGHT], covariance=cov, out=buf.get(IMU_RIGHT_THIGH.name)
            ),
        }
        for name, msg in out.items():  # publishing serializes at once: the messages are reused next tick
            pub[name].publish(msg)
        clock = self._clock_msg.clock
        clock.sec, clock.nanosec = divmod(ns, 1_000_000_000)
        pub[CLOCK.name].publish(self._clock_msg)
        out[BIPED_STATE.name] = state_to_msg(self.state.x, self.state.stance, stamp_ns=ns, out=buf.get(BIPED_STATE.name))
        pub[BIPED_STATE.name].publish(out[BIPED_STATE.name])
        self._msgs = out
        if self.marker_every and self.tick % self.marker_every == 0:
            self._publish_markers(ns)
        self._tick_published_at = time.monotonic()

    def _publish_markers(self, ns: int) -> None:
        """``/biped/markers`` for the current state (the stance foot at its world position)."""
        st = self.state
        geometry = robot_geometry(self.model, self._marker_ws, st.x, st.stance, st.stance_foot_world)
        msg = self._markers.update(geometry, stamp_ns=ns, step_index=st.step_index, sim_time=seconds(ns))
        self._pubs[BIPED_MARKERS.name].publish(msg)

    def _advance(self, u: np.ndarray) -> None:
        """Integrate one period with ``u`` (THE call into the core) and do the bookkeeping."""
        state, impacts, reason = advance(self.model, self.ws, self.state, u, self.dt, self.options)
        self.state, self.u_held = state, u
        self.tick += 1
        for rec in impacts:
            self.impacts.append(
                {"index": int(rec.index), "stance": rec.stance.name.lower(), "t_impact": float(rec.t_impact), "x_plus": [float(v) for v in rec.x_plus]}
            )
            self.get_logger().info(f"impact {rec.index} at t = {rec.t_impact:.4f} s ({rec.stance.name.lower()} stance ended)")
        if reason:
            self.status, self.reason = FELL, reason
        elif self.state.step_index >= self.steps:
            self.status = COMPLETED

    def _lockstep_step(self) -> None:
        t0 = time.perf_counter()
        u = combine_commands({name: c[1] for name, c in self._commands.items()})
        self._commands = {name: None for name in self._commands}
        self._advance(u)
        if not self.status:
            self._publish_tick()
        self.tick_compute.add(time.perf_counter() - t0)

    def _realtime_tick(self, publish: bool = True) -> None:
        t0 = time.perf_counter()
        if publish:
            self._publish_tick()
        tick_ns = self.tick * self.period_ns
        torques = {}
        for sub in SUBSYSTEMS:
            latest = self._commands[sub.name]
            if latest is None:
                self.without_command[sub.name] += 1
                torques[sub.name] = np.zeros(sub.nu)
            else:
                self.command_age[sub.name].add((tick_ns - latest[0]) / 1e6)
                torques[sub.name] = latest[1]
        self._advance(combine_commands(torques))
        self.tick_compute.add(time.perf_counter() - t0)

    # --- the run ----------------------------------------------------------------------------------

    def wait_for_graph(self, spin_once) -> None:
        """Spin until the controllers and ``wait_for_nodes`` are subscribed and matched.

        Raises
        ------
        StartupTimeout
            Naming every node that is missing and what it does not subscribe to / publish.
        """
        subs = {who: set(topics) for who, topics in ALLOWED_SUBSCRIPTIONS.items()}
        for who, topics in self.wait_for_subscribers.items():
            subs.setdefault(who, set()).update(topics)
        pubs = {NODE_OF_SUBSYSTEM[name]: {t.name} for name, t in COMMAND_TOPIC.items()}
        sim_topics = {t.name for t in GRAPH_PUBLISHED}

        def extra_missing():  # a recorder must hear every topic from tick 0 on
            out = {}
            for n in self.wait_for_nodes:
                lacking = sim_topics - graph.subscriptions_of_node(self, n)
                if lacking:
                    out[n] = [f"subscription to {t}" for t in sorted(lacking)]
            return out

        def matched():
            for name, pub in self._pubs.items():
                if pub.get_subscription_count() < len(graph.subscribers_of(self, name)):
                    return False
            return all(s.get_publisher_count() >= 1 for s in self._command_subs)

        def ready():
            return not graph.missing_endpoints(self, subs, pubs) and not extra_missing() and matched()

        if not graph.wait_until(ready, spin_once, self.startup_timeout):
            missing = graph.missing_endpoints(self, subs, pubs)
            missing.update(extra_missing())
            detail = graph.describe_missing(missing, graph.node_names(self)) or "endpoints discovered but not matched"
            raise StartupTimeout(
                f"startup timeout after {self.startup_timeout:g} s on ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}: {detail}"
            )
        graph.wait_until(lambda: False, spin_once, SETTLE_TIME)

    def _realtime_handshake(self, spin_once) -> None:
        """Realtime mode, before the clock starts: publish tick 0 and wait for both controllers'
        commands stamped tick 0.

        Matching is checked from the simulator's side only (its writers see the readers), but a
        reader accepts samples only from writers *it* has matched, and over a lossy link that can take
        seconds longer (at 20 % loss the prosthesis saw 22 of the first 542 ticks). A command that
        answers tick 0 proves both directions, so no tick runs on the zero torque of a missing command.

        Raises
        ------
        StartupTimeout
            If a controller does not answer tick 0 within ``startup_timeout`` (naming it).
        """
        self._publish_tick()
        t_pub = time.monotonic()
        deadline = t_pub + self.startup_timeout
        while any(c is None for c in self._commands.values()):
            now = time.monotonic()
            if now > deadline:
                silent = [NODE_OF_SUBSYSTEM[s.name] for s in SUBSYSTEMS if self._commands[s.name] is None]
                raise StartupTimeout(
                    f"realtime start: no command for tick 0 from {', '.join(silent)} within {self.startup_timeout:g} s "
                    "(the graph was matched; is its link dropping everything?)"
                )
            # tick 0 itself may have been lost (best effort); republishing also keeps the controllers'
            # inputs from going stale (input_timeout, 0.5 s by default) while we wait
            if now - t_pub > HANDSHAKE_REPUBLISH:
                self._publish_tick()
                t_pub = now
            spin_once(0.01)

    def _drain(self, spin_once) -> None:
        """Process the commands that arrived during a tick, without waiting (realtime mode: a tick
        that overruns its period would otherwise never give the commands a turn)."""
        for _ in range(MAX_DRAIN):
            before = self._received
            spin_once(0.0)
            if self._received == before:
                break

    def _silent_nodes_message(self) -> str:
        t = seconds(self.tick * self.period_ns)
        silent = [s.name for s in SUBSYSTEMS if self._commands[s.name] is None]
        answered = [NODE_OF_SUBSYSTEM[s.name] for s in SUBSYSTEMS if self._commands[s.name] is not None]
        present = graph.node_names(self)
        parts = []
        for name in silent:
            who = NODE_OF_SUBSYSTEM[name]
            state = "still in the graph" if who in present else "no longer in the graph"
            parts.append(f"{who} is silent: no {COMMAND_TOPIC[name].name} stamped t = {t:.4f} s (tick {self.tick}), {state}")
        msg = f"lockstep timeout after {self.lockstep_timeout:g} s: " + "; ".join(parts)
        if answered:
            msg += f" ({', '.join(answered)} answered)"
        return msg

    def run(self, executor) -> RunSummary:
        """Wait for the graph, run the ticks until done; return the summary.

        Raises
        ------
        StartupTimeout, LockstepTimeout
        """

        def spin_once(timeout):
            executor.spin_once(timeout_sec=timeout)
            if not rclpy.ok(context=self.context):
                raise KeyboardInterrupt

        self.wait_for_graph(spin_once)
        self.get_logger().info(
            f"graph complete; running {self.mode} at {1 / self.dt:g} Hz for {self.steps} steps"
        )
        wall0 = time.monotonic()
        try:
            if self.mode == "lockstep":
                self._publish_tick()
                while not self.status:
                    spin_once(0.05)
                    if not self.status and time.monotonic() - self._tick_published_at > self.lockstep_timeout:
                        self.status = TIMEOUT
                        self.reason = self._silent_nodes_message()
                        raise LockstepTimeout(self.reason)
            else:
                self._realtime_handshake(spin_once)
                start = time.perf_counter()
                wall_period = self.dt / self.real_time_factor
                first = True
                while not self.status:
                    deadline = start + self.tick * wall_period
                    now = time.perf_counter()
                    if now < deadline:
                        spin_once(deadline - now)
                        continue
                    if now - deadline > wall_period:
                        self.late_ticks += 1
                    self._realtime_tick(publish=not first)  # tick 0 went out in the handshake
                    first = False
                    self._drain(spin_once)
            if self.status:
                self._pubs[BIPED_STATE.name].publish(
                    state_to_msg(self.state.x, self.state.stance, stamp_ns=self.tick * self.period_ns)
                )
                if self.marker_every:
                    self._publish_markers(self.tick * self.period_ns)
                # let the last messages go out (and stragglers come in) before the summary and the exit;
                # wait_for_all_acked is no use here: Fast DDS readers acknowledge on the writer's
                # heartbeat, which can take a second
                graph.wait_until(lambda: False, spin_once, LINGER)
        except KeyboardInterrupt:
            if not self.status:
                self.status, self.reason = INTERRUPTED, "interrupted (SIGINT/SIGTERM)"
        finally:
            self.wall_time = time.monotonic() - wall0
        return self.summary()

    def summary(self) -> RunSummary:
        dev = None
        if self.impacts:
            last = self.impacts[-1]
            new_stance = Stance[last["stance"].upper()].other
            dev = deviation_from(self.x0, self.stance0, last["x_plus"], new_stance)
        return RunSummary(
            status=self.status or INTERRUPTED,
            reason=self.reason,
            mode=self.mode,
            steps_requested=self.steps,
            steps_walked=int(self.state.step_index),
            ticks=int(self.tick),
            sim_time=float(self.state.t),
            wall_time=float(getattr(self, "wall_time", 0.0)),
            control_period=self.dt,
            real_time_factor=self.real_time_factor if self.mode == "realtime" else None,
            initial_state=[float(v) for v in self.x0],
            initial_stance=self.stance0.name.lower(),
            perturbation_deg_s=[float(v) for v in self.perturb_deg_s],
            impacts=list(self.impacts),
            final_deviation=dev,
            tick_compute=self.tick_compute.summary(),
            command_age_ms={k: v.summary() for k, v in self.command_age.items()} if self.mode == "realtime" else {},
            ticks_without_command=dict(self.without_command) if self.mode == "realtime" else {},
            late_ticks=self.late_ticks,
            domain_id=os.environ.get("ROS_DOMAIN_ID", ""),
            published=publish_counts(self),
        )


def main(args=None) -> int:
    """Entry point of ``biped-sim-node`` / ``python -m biped_sim_node``."""
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    code = EXIT_OK
    summary = None
    try:
        node = BipedSimNode()
        executor = make_executor()
        executor.add_node(node)
        summary = node.run(executor)
    except ParameterError as err:
        print(f"{SIM_NODE}: error: {err}", file=sys.stderr)
        code = EXIT_BAD_PARAMETERS
    except (StartupTimeout, LockstepTimeout) as err:
        print(f"{SIM_NODE}: {err}", file=sys.stderr)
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

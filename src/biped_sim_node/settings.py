"""The simulator's parameters: the spec table, and the checked settings built from their values (no ROS)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from biped_core.errors import ParameterError
from biped_core.layout import NQ, NX, TOPICS, Stance
from biped_core.loop import ImuNoise
from biped_core.parameter_spec import ParamSpec
from biped_core.scheduler import MODES
from biped_ros.stamps import MAX_REAL_TIME_FACTOR, period_ns

#: Wall s: the upper bound of the timeouts (a day).
MAX_TIMEOUT = 86400.0
#: Topics the simulator publishes (``wait_for_subscribers`` may name only these).
SIM_TOPICS = tuple(t.name for t in TOPICS if t.publisher == "biped_sim")

#: The simulator's parameters, all read-only (set at start).
PARAMETERS = (
    ParamSpec("gait_file", "string", "", doc="gait file whose fixed point x* is the default initial state (empty: the shipped gait)"),
    ParamSpec("subject_file", "string", "", doc="subject/device YAML of the simulated body (empty: today's subject); the gait must be designed for it"),
    ParamSpec("mode", "string", "lockstep", choices=MODES, doc="lockstep (deterministic: wait for both commands of each tick) or realtime"),
    ParamSpec("control_period", "double", 1e-3, "s", (0.0, 1.0), exclusive_low=True, doc="control period (a whole number of nanoseconds)"),
    ParamSpec("steps", "int", 10, "", (1, 1_000_000), doc="stop after this many impacts (steps)"),
    ParamSpec("real_time_factor", "double", 1.0, "sim s per wall s", (0.0, MAX_REAL_TIME_FACTOR), exclusive_low=True,
              doc="realtime mode: pace of the loop (1: realtime; 0.25: four times slower than the wall clock)"),  # fmt: skip
    ParamSpec("initial_state", "double_array", (), "rad, rad/s", lengths=(0, NX),
              doc="initial state: 9 coordinates then 9 rates, layout order; empty: the gait's x* (or its mirror for a left-stance start)"),  # fmt: skip
    ParamSpec("initial_stance", "string", "right", choices=("right", "left"), doc="stance leg of the first step"),
    ParamSpec("perturb_deg_s", "double_array", (0.0,), "deg/s", lengths=(1, NQ), doc="added to the initial rates: 1 value (all 9 rates) or 9 values"),
    ParamSpec("lockstep_timeout", "double", 5.0, "s", (0.0, MAX_TIMEOUT), exclusive_low=True, doc="lockstep: wall time to wait for a tick's commands before stopping"),
    ParamSpec("startup_timeout", "double", 60.0, "s", (0.0, MAX_TIMEOUT), exclusive_low=True, doc="wall time to wait for the controllers to appear in the graph"),
    ParamSpec("wait_for_nodes", "string_array", (), doc="extra nodes (e.g. a recorder) that must subscribe to every topic of the graph (topics.GRAPH_PUBLISHED) before tick 0"),
    ParamSpec("wait_for_subscribers", "string_array", (), doc="'NODE:TOPIC' entries: NODE must subscribe to TOPIC before tick 0 (e.g. 'bmi_tuner:/gait/phase')"),
    ParamSpec("imu.orientation_std", "double", 0.0, "rad", (0.0, 1.0), doc="IMU orientation noise per axis (0: off)"),
    ParamSpec("imu.gyro_std", "double", 0.0, "rad/s", (0.0, 100.0), doc="IMU angular velocity noise (0: off)"),
    ParamSpec("imu.gyro_bias", "double_array", (0.0, 0.0, 0.0), "rad/s", (-100.0, 100.0), lengths=(3,), doc="IMU angular velocity bias, sensor frame"),
    ParamSpec("imu.accel_std", "double", 0.0, "m/s^2", (0.0, 1000.0), doc="IMU specific force noise (0: off)"),
    ParamSpec("imu.seed", "int", 0, "", (0, 2**63 - 1), doc="seed of the IMU noise"),
    ParamSpec("summary_file", "string", "", doc="write the run summary as JSON to this path (empty: do not)"),
    ParamSpec("markers_rate", "double", 50.0, "Hz", (0.0, 1e6), doc="publish /biped/markers at this rate of sim time (0: never)"),
    ParamSpec("markers_trace_length", "int", 150, "", (2, 100_000), doc="pelvis positions in the torso trace of /biped/markers"),
    ParamSpec("best_effort_commands", "bool", False,
              doc="realtime mode: subscribe to the effort commands best effort (a lost command is skipped, not retransmitted)"),  # fmt: skip
)


def orbit_start(gait_file: str, stance_name: str, subject=None) -> np.ndarray:
    """The gait's state at the start of a right (x*) or left stance phase (the mirror of x* for a
    symmetric gait); refuses a gait designed for another subject than ``subject`` (default: today's)."""
    from biped_core.gait import Gait
    from biped_core.subject import DEFAULT_SUBJECT, check_subject_match

    gait = Gait.load(gait_file or None)
    check_subject_match(gait.subject, subject or DEFAULT_SUBJECT, what="the simulator's subject_file")
    return gait.start_state(Stance.LEFT if stance_name == "left" else Stance.RIGHT)


@dataclass(frozen=True)
class SimSettings:
    """The simulator's checked settings (see :data:`PARAMETERS` for units and ranges)."""

    mode: str
    dt: float
    period_ns: int
    steps: int
    real_time_factor: float
    x0: np.ndarray
    stance0: Stance
    perturb_deg_s: np.ndarray
    lockstep_timeout: float
    startup_timeout: float
    wait_for_nodes: tuple
    wait_for_subscribers: dict
    noise: ImuNoise
    summary_file: str
    marker_every: int
    trace_length: int
    best_effort_commands: bool
    subject: object = None  # biped_core.subject.Subject of the simulated body

    @property
    def x_start(self) -> np.ndarray:
        """x0 with the perturbation added to its rates (the state of tick 0)."""
        x = self.x0.copy()
        x[NQ:] += np.deg2rad(self.perturb_deg_s)
        return x

    def required_endpoints(self) -> tuple[dict, dict]:
        """``({node: topics it must subscribe to}, {node: topics it must publish})`` before tick 0: the
        controllers' inputs (the information structure) and commands, plus ``wait_for_subscribers``."""
        from biped_core.layout import ALLOWED_SUBSCRIPTIONS
        from biped_ros.topics import COMMAND_TOPIC

        subs = {who: set(topics) for who, topics in ALLOWED_SUBSCRIPTIONS.items()}
        for who, topics in self.wait_for_subscribers.items():
            subs.setdefault(who, set()).update(topics)
        return subs, {t.publisher: {t.name} for t in COMMAND_TOPIC.values()}

    @classmethod
    def from_values(cls, p: dict) -> "SimSettings":
        """Settings from the validated parameter values; the checks the table cannot express.

        Raises
        ------
        ParameterError
        """
        try:
            pns = period_ns(p["control_period"])
        except ValueError as err:
            raise ParameterError(str(err)) from None
        if p["best_effort_commands"] and p["mode"] == "lockstep":
            raise ParameterError("best_effort_commands needs mode realtime: lockstep waits for every command, a lost one would stall the run")
        from biped_core.subject import subject_or_default

        try:
            subject = subject_or_default(p["subject_file"] or None)
            x0 = (np.asarray(p["initial_state"], dtype=float) if p["initial_state"]
                  else orbit_start(p["gait_file"], p["initial_stance"], subject))
        except (ValueError, FileNotFoundError) as err:  # SubjectError, GaitFileError, SubjectMismatchError
            raise ParameterError(f"subject_file/gait_file: {err}") from None
        subs: dict[str, set[str]] = {}
        for entry in p["wait_for_subscribers"]:
            who, sep, what = entry.partition(":")
            if not sep or not who or what not in SIM_TOPICS:
                raise ParameterError(
                    f"wait_for_subscribers entry {entry!r} must be 'NODE:TOPIC' with a topic the simulator publishes ({', '.join(SIM_TOPICS)})"
                )
            subs.setdefault(who, set()).add(what)
        rate, dt = p["markers_rate"], p["control_period"]
        return cls(
            mode=p["mode"], dt=dt, period_ns=pns, steps=p["steps"], real_time_factor=p["real_time_factor"],
            x0=x0, stance0=Stance[p["initial_stance"].upper()],
            perturb_deg_s=np.broadcast_to(np.asarray(p["perturb_deg_s"], dtype=float), (NQ,)).copy(),
            lockstep_timeout=p["lockstep_timeout"], startup_timeout=p["startup_timeout"],
            wait_for_nodes=tuple(n for n in p["wait_for_nodes"] if n), wait_for_subscribers=subs,
            noise=ImuNoise(p["imu.orientation_std"], p["imu.gyro_std"], p["imu.gyro_bias"], p["imu.accel_std"], p["imu.seed"]),
            summary_file=p["summary_file"], marker_every=max(1, round(1.0 / (rate * dt))) if rate > 0 else 0,
            trace_length=p["markers_trace_length"], best_effort_commands=p["best_effort_commands"], subject=subject,
        )  # fmt: skip

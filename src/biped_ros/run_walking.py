"""``biped-run``: start the walking graph (recorder, simulator, two controllers, the tuner for --tune-after), wait for the run, stop everything.

::

    biped-run [--steps 50] [--gains tuned|initial|FILE] [--gait FILE]
              [--perturb-deg-s -2] [--perturb-component torso_roll|NAME|all] [--tune-after N [--tune-gains tuned|robust|FILE | --tune-live]]
              [--mode lockstep|realtime [--real-time-factor 1] [--best-effort]] [--bag DIR | --no-bag] [--period 0.001] [--wait-for NODE ...]
              [--log-dir DIR] [--summary FILE] [--startup-timeout S] [--lockstep-timeout S]
              [--netns NODE=NAMESPACE]

Every node runs as its own process (:class:`biped_ros.launcher.ProcessGroup`) with localhost-only
discovery and one ROS_DOMAIN_ID: the caller's when ``ROS_DOMAIN_ID`` is set (so other tools can join
the graph), else a random one. The run ends when the simulator exits; the controllers and then the
recorder are stopped and the summary is printed. A child that exits before the simulator stops the run
with a message naming it. Ctrl-C / SIGTERM stop every child.

Recording
---------
Every run is recorded (:mod:`biped_bag.recorder`) unless ``--no-bag`` is given: into ``--bag DIR``, or
by default into ``ros2_ws/bags/<UTC time>`` (``$BIPED_BAG_ROOT/<UTC time>`` when that variable is set).
In lockstep the bag is on sim time (every message logged at its sim time, ``biped-recorder
--use-sim-time``); ``--bag-clock wall`` logs the reception time instead (the realtime default).
The recorder starts first and the simulator does not publish tick 0 before it subscribes to every topic
of the graph. However the run ends -- normally, on SIGINT/SIGTERM, or because a child died -- the
recorder is stopped last with SIGINT and up to :data:`RECORDER_GRACE` s to finalize the bag; if it
could not (it was killed), the launcher recovers the bag itself (:func:`biped_bag.bag.recover`). The
last lines printed say where the bag is and how many messages it holds.

Gains and the tuner
-------------------
``--gains tuned`` (the default) starts both controllers with ``ros2_ws/config/tuned.yaml`` (written by
``bmi-tune``: the paper's BMI plus the transient refinement), ``initial`` with xi0
(:func:`biped_core.gains.initial_gains`), ``FILE`` with a parameter YAML. ``--tune-after N`` also starts
the tuner node (:mod:`bmi_tuner_node.node`): it loads the tuned gains (``--tune-gains robust|FILE``:
another set; ``--tune-live``: runs the BMI at start-up instead; minutes, and the simulator waits for it), watches the stance on ``/gait/phase``
(nothing else), and pushes them to both controllers once step N has begun; the controllers apply them
at the impact that ends step N, so steps N+1, ... walk with the tuned gains. The summary says when the
gains were pushed, whether each controller accepted them, and at which impact each applied them.

Perturbation
------------
The paper's test starts at the orbit's fixed point x* with "-2 deg/s in the velocity components". Two
readings: (a) one velocity component at a time, (b) all nine at once. ``--perturb-component NAME``
(default ``torso_roll``) is reading (a) for the rate of coordinate NAME (:data:`biped_core.layout.COORDINATE_NAMES`),
``all`` is reading (b); ``--perturb-deg-s`` is the amplitude (default -2; 0: start exactly at x*). With the
tuned gains both converge (``biped_core.verification``). With ``--tune-after`` the default amplitude is 0:
the hand-over demo starts at x*, and the sampled loop's own offset from x* is the disturbance that the
unstable xi0 amplifies until the tuned gains take over. From -2 deg/s no hand-over converges (the
initial gains' first step already carries the state out of the tuned basin; ``python bench/handover.py``).

Parameter files
---------------
``--gains FILE`` is read and checked before anything starts (:func:`biped_ros.param_files.controller_parameters`:
names, types, ranges, the gain set, the controller's construction), so a malformed file is an error
naming the file and the problem; the controllers get a normalized copy. ``--gait FILE`` is loaded
(:meth:`biped_core.gait.Gait.load`) and passed to both controllers as ``gait_file``.

Each controller writes its statistics (ticks answered, safe ticks, rejected input, publish counts) to
``NODE.stats.json`` in ``--log-dir`` (a temporary directory without it); one line per controller is
printed after the summary.

Network namespaces
------------------
``--netns prosthesis_controller=NS`` starts that node inside the network namespace NS (``ip netns add
NS``, linked to the root namespace by the caller, e.g. a veth pair): the node on its own "host". DDS
discovery must then cross a network link, so with ``--netns`` every node gets
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (instead of LOCALHOST) and ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``
(Fast DDS's shared-memory transport would otherwise carry the data past the link: the namespaces
share /dev/shm); ``ROS_STATIC_PEERS`` and ``ROS_DOMAIN_ID`` are taken from the caller's environment.
``bench/netns_experiment.py`` sets this up and tears it down.

Exit codes: 0 the requested steps were walked; 1 the robot fell; 2 an error (a child died early, a
timeout, a bad argument or file); 128 + signal number when interrupted.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import random
import signal
import sys
import tempfile
import time
from pathlib import Path

from biped_core.cli_text import plain

from .launcher import ProcessGroup, describe_returncode
from .param_files import ParameterFileError, controller_parameters, write_parameter_file
from .summary import COMPLETED, FELL, RunSummary
from .topics import GAIT_PHASE, HUMAN_NODE, PROSTHESIS_NODE, SIM_NODE, TUNER_NODE

EXIT_WALKED = 0
EXIT_FELL = 1
EXIT_ERROR = 2
#: Domain ids drawn when the caller sets none (valid on Linux: 0..101; the low ones are left to humans).
RANDOM_DOMAIN_RANGE = (10, 101)
POLL_PERIOD = 0.05
#: Seconds the recorder gets after SIGINT (and again after SIGTERM) to finalize the bag.
RECORDER_GRACE = 30.0
#: Environment variable that replaces the default bag root ``ros2_ws/bags``.
BAG_ROOT_ENV = "BIPED_BAG_ROOT"

#: Node modules, run as ``python -m MODULE``.
NODE_MODULES = {
    HUMAN_NODE: "human_controller_node",
    PROSTHESIS_NODE: "prosthesis_controller_node",
    SIM_NODE: "biped_sim_node",
    TUNER_NODE: "bmi_tuner_node.node",
}
REPO = Path(__file__).resolve().parents[2]
#: ``--gains`` names and their files (``initial``: the controllers' declared defaults, xi0).
GAIN_FILES = {"tuned": REPO / "ros2_ws" / "config" / "tuned.yaml", "initial": None,
              "robust": REPO / "ros2_ws" / "config" / "robust.yaml"}  # bmi-tune --robust (docs/robust.md)
#: ``--perturb-component`` default: reading (a) of the paper's test on the torso roll rate.
DEFAULT_PERTURB_COMPONENT = "torso_roll"
#: The paper's perturbation (deg/s); ``--tune-after`` runs default to 0 (see the module docstring).
DEFAULT_PERTURB_DEG_S = -2.0
#: ``--startup-timeout`` default, s, and with ``--tune-live`` (the simulator waits for the BMI).
STARTUP_TIMEOUT = 60.0
STARTUP_TIMEOUT_TUNE_LIVE = 3600.0


class Interrupted(Exception):
    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


# --- recording --------------------------------------------------------------------------------------

#: Node name of the bag recorder (``biped_bag.recorder``); the simulator waits for it before tick 0.
RECORDER_NODE = "recorder"
RECORDER_MODULE = "biped_bag.recorder"
#: The live view (``--foxglove``): a Foxglove WebSocket server of every topic (``biped_bag.live_view``).
LIVE_VIEW_NODE = "foxglove_bridge"
LIVE_VIEW_MODULE = "biped_bag.live_view"
DEFAULT_FOXGLOVE_PORT = 8765
#: The extra processes the simulator waits for before tick 0 (they must hear every message).
GATING_EXTRAS = (RECORDER_NODE,)


def default_bag_root(env: dict | None = None) -> Path:
    """``$BIPED_BAG_ROOT``, else ``ros2_ws/bags`` of this repository (``./ros2_ws/bags`` when not run from one)."""
    env = os.environ if env is None else env
    if env.get(BAG_ROOT_ENV):
        return Path(env[BAG_ROOT_ENV])
    repo = Path(__file__).resolve().parents[2]
    if (repo / "ros2_ws").is_dir():
        return repo / "ros2_ws" / "bags"
    return Path.cwd() / "ros2_ws" / "bags"


def default_bag_dir(root: Path, now: datetime.datetime | None = None) -> Path:
    """``root/<UTC time, e.g. 20250101T120000Z>``, with ``-2``, ``-3``, ... when that exists already."""
    now = now or datetime.datetime.now(datetime.timezone.utc)
    base = root / now.strftime("%Y%m%dT%H%M%SZ")
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def extra_processes(args) -> list[tuple[str, list[str]]]:
    """HOOK: extra processes to start with the graph, as ``[(node name, argv), ...]``.

    Started before the nodes and stopped after them; the simulator waits until each of them in
    :data:`GATING_EXTRAS` subscribes to every topic of the graph. Today: the bag recorder (unless
    ``--no-bag``; with ``--foxglove`` it also serves the live view) and, for ``--foxglove --no-bag``, the
    live-view bridge (not gating: it subscribes to a topic only while a Foxglove client watches it).
    """
    out = []
    live = getattr(args, "foxglove", None)
    if args.bag:
        clock = ["--use-sim-time"] if bag_clock(args) == "sim" else []
        # the recorder serves the live view itself: it receives every message anyway (no extra DDS reader)
        view = ["--foxglove", str(live)] if live is not None else []
        out.append((RECORDER_NODE, [sys.executable, "-m", RECORDER_MODULE, "--bag", str(args.bag), *clock, *view]))
    elif live is not None:
        wall = [] if bag_clock(args) == "sim" else ["--wall-time"]
        out.append((LIVE_VIEW_NODE, [sys.executable, "-m", LIVE_VIEW_MODULE, "--port", str(args.foxglove), *wall]))
    return out


def bag_clock(args) -> str:
    """``"sim"`` or ``"wall"``: the bag's time axis (``--bag-clock``; default sim time in lockstep, wall time
    in realtime)."""
    choice = getattr(args, "bag_clock", None)
    if choice:
        return choice
    return "sim" if getattr(args, "mode", "lockstep") == "lockstep" else "wall"


def tuner_command(args, result_path: str) -> tuple[str, list[str]]:
    """``(node name, argv)`` of the tuner node for ``--tune-after N``: pushes the tuned gains once step N
    has begun, then stays up (the simulator waits for its ``/gait/phase`` subscription)."""
    ros = [
        "--ros-args",
        "-p", f"tune_after_steps:={int(args.tune_after)}",
        "-p", "exit_after_push:=false",
        "-p", f"result_file:={result_path}",
        "-p", f"service_timeout:={float(args.startup_timeout)!r}",
        "-p", f"source:={'tune' if args.tune_live else 'cache'}",
        "-p", f"gains_file:={tune_gains_file(args)}",
    ]  # fmt: skip
    if args.gait:
        ros += ["-p", f"gait_file:={os.path.abspath(args.gait)}"]
    if getattr(args, "subject", None):
        ros += ["-p", f"subject_file:={os.path.abspath(args.subject)}"]
    return TUNER_NODE, [sys.executable, "-m", NODE_MODULES[TUNER_NODE], *ros]


def perturbation_vector(args) -> list[float]:
    """The simulator's ``perturb_deg_s`` (9 values) from ``--perturb-deg-s`` and ``--perturb-component``."""
    from biped_core.layout import COORDINATE_NAMES, NQ

    amp = float(args.perturb_deg_s)
    if args.perturb_component == "all":
        return [amp] * NQ
    out = [0.0] * NQ
    out[COORDINATE_NAMES.index(args.perturb_component)] = amp
    return out


def finalize_bag(bag_dir: str, recorder_code: int | None) -> str:
    """Make sure the recorded bag is readable; return the line that says where it is.

    A bag whose recorder did not finalize it (killed, or died) is recovered (:func:`biped_bag.bag.recover`).
    """
    from biped_bag.bag import open_bag, recover
    from biped_bag.errors import BagIncompleteError, BagNotFoundError

    how = "finalized by the recorder"
    try:
        bag = open_bag(bag_dir)
        bag.summary()
    except (BagIncompleteError, BagNotFoundError) as err:
        if not os.path.isdir(bag_dir) or not any(Path(bag_dir).glob("*.mcap")):
            return f"bag: none written to {bag_dir} ({err})"
        try:
            recover(bag_dir)
            bag = open_bag(bag_dir)
            how = f"recovered by biped-run (the recorder {describe_returncode(recorder_code) if recorder_code is not None else 'did not finish'})"
        except (OSError, ValueError) as err2:
            return f"bag: {bag_dir} is NOT readable ({err2}); try `biped-bag recover {bag_dir}`"
    except (OSError, ValueError) as err:
        return f"bag: {bag_dir} is NOT readable ({type(err).__name__}: {err}); try `biped-bag recover {bag_dir}`"
    return f"bag: {bag_dir} ({bag.info.message_count} messages, {bag.info.duration_ns / 1e9:.3f} s; {how})"


# --- command line -----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="biped-run", description=plain(__doc__.split("\n\n")[0]))
    from biped_core.layout import COORDINATE_NAMES

    p.add_argument("--steps", type=int, default=50, help="steps to walk (impacts), >= 1 (50)")
    p.add_argument(
        "--gains",
        default="tuned",
        help="'tuned' (default: ros2_ws/config/tuned.yaml, the BMI result written by bmi-tune), 'robust' "
        "(ros2_ws/config/robust.yaml, bmi-tune --robust), 'initial' "
        "(xi0 from physical intuition) or a parameter YAML FILE for the controllers (/human_controller:, "
        "/prosthesis_controller: or /**)",
    )
    p.add_argument("--gait", metavar="FILE", help="gait file for the simulator and the controllers (their gait_file parameter)")
    p.add_argument("--imu-noise", type=float, nargs=2, metavar=("DEG", "DEG_S"),
                   help="white noise on the simulated thigh IMUs: orientation DEG per axis and angular velocity DEG_S (1 sigma; "
                   "the simulator's imu.orientation_std / imu.gyro_std)")
    p.add_argument("--imu-filter-tau", type=float, default=0.0, metavar="S",
                   help="the prosthesis filters its thigh-IMU angles with this time constant, s (its imu_filter_tau "
                   "parameter; default 0: the raw angles)")
    p.add_argument("--feedback-torque-limit", type=float, default=0.0, metavar="N_M",
                   help="both controllers clip each joint's feedback torque at +-N_M N m, the feedforward never (their "
                   "feedback_torque_limit parameter; default 0: the paper's law)")
    p.add_argument("--subject", metavar="FILE",
                   help="subject/device YAML (ros2_ws/subjects/): the simulator, both controllers and the tuner use its model; "
                   "the gait defaults to FILE's sibling STEM.gait.npz and '--gains tuned' to ros2_ws/config/tuned_NAME.yaml")
    p.add_argument(
        "--perturb-deg-s", type=float, default=None,
        help=f"amplitude of the initial velocity perturbation at x*, deg/s (default {DEFAULT_PERTURB_DEG_S:g}, the paper's "
        "test; 0 with --tune-after, whose demo starts at x*; 0: none)",
    )  # fmt: skip
    p.add_argument(
        "--perturb-component", default=DEFAULT_PERTURB_COMPONENT, choices=(*COORDINATE_NAMES, "all"), metavar="NAME|all",
        help=f"which rate is perturbed: a coordinate name ({', '.join(COORDINATE_NAMES)}) -- reading (a) of the "
        f"paper's '-2 deg/s in the velocity components', one component at a time, which the tuned gains "
        f"reject for every component -- or 'all' -- reading (b), all nine at once, which they reject too "
        f"(default: {DEFAULT_PERTURB_COMPONENT}, reading (a))",
    )  # fmt: skip
    p.add_argument(
        "--tune-after", type=int, metavar="N",
        help="start the BMI tuner node, which pushes the tuned gains to both controllers once step N has begun; "
        "they apply them at the impact that ends step N (use with --gains initial or FILE; e.g. --gains initial "
        "--tune-after 5). The start is then x* unless --perturb-deg-s is given: from -2 deg/s the state after "
        "one step of the initial gains is already outside the tuned gains' basin",
    )  # fmt: skip
    p.add_argument(
        "--tune-gains", default="tuned", metavar="tuned|robust|FILE",
        help="with --tune-after: the gains the tuner pushes: 'tuned' (default: ros2_ws/config/tuned.yaml), 'robust' "
        "(ros2_ws/config/robust.yaml) or a parameter YAML FILE (e.g. ros2_ws/config/corrected.yaml, the post-impact "
        "correction's set: its impact_correction is pushed with the other gains)",
    )  # fmt: skip
    p.add_argument(
        "--tune-live", action="store_true",
        help="with --tune-after: the tuner runs the paper's BMI (and the transient refinement) at start-up "
        "instead of loading ros2_ws/config/tuned.yaml (minutes; the simulator waits)",
    )  # fmt: skip
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="simulator mode (lockstep)")
    rec = p.add_mutually_exclusive_group()
    rec.add_argument("--bag", metavar="DIR", help="record into this bag directory (default: ros2_ws/bags/<UTC time>)")
    rec.add_argument("--no-bag", action="store_true", help="do not record the run")
    p.add_argument("--foxglove", type=int, nargs="?", const=DEFAULT_FOXGLOVE_PORT, metavar="PORT",
                   help=f"serve the running graph live over the Foxglove WebSocket protocol on PORT "
                        f"({DEFAULT_FOXGLOVE_PORT}); open ws://localhost:PORT in Foxglove (docs/bags.md)")
    p.add_argument("--bag-clock", choices=("sim", "wall"),
                   help="the bag's time axis: sim (each message at its sim time: biped-recorder --use-sim-time; "
                        "the default in lockstep) or wall (the reception time; the default in realtime)")
    p.add_argument("--period", type=float, default=1e-3, help="control period, s (0.001)")
    p.add_argument("--real-time-factor", type=float, default=1.0, metavar="R",
                   help="realtime mode: sim seconds per wall second (1); below 1 for a machine that cannot hold the control rate")
    p.add_argument("--best-effort", action="store_true",
                   help="realtime mode: controllers read their sensors and the simulator its commands best effort "
                   "(a lost message is skipped, not retransmitted; for lossy links)")
    p.add_argument("--wait-for", nargs="+", default=[], metavar="NODE", help="extra nodes the simulator waits for before tick 0")
    p.add_argument("--log-dir", metavar="DIR", help="write each process's output to DIR/NAME.log (default: this terminal)")
    p.add_argument("--summary", metavar="FILE", help="keep the simulator's JSON summary here (default: a temporary file)")
    p.add_argument(
        "--startup-timeout", type=float, default=None,
        help=f"s to wait for the graph ({STARTUP_TIMEOUT:g}; {STARTUP_TIMEOUT_TUNE_LIVE:g} with --tune-live)",
    )  # fmt: skip
    p.add_argument("--lockstep-timeout", type=float, default=5.0, help="s to wait for a tick's commands (5)")
    p.add_argument("--netns", action="append", default=[], metavar="NODE=NAMESPACE",
                   help="run NODE inside the named network namespace (repeatable); discovery becomes SUBNET, "
                   "transport UDPv4 (see the module docstring)")
    return p


#: Environment of every node when one of them runs in another network namespace.
NETNS_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}


def netns_assignments(specs: list[str]) -> dict[str, str]:
    """``{node: namespace}`` from ``--netns NODE=NAMESPACE`` values.

    Raises
    ------
    ValueError
        For a malformed value, an unknown node, a node given twice, or a namespace that does not exist.
    """
    from .launcher import netns_argv

    known = (RECORDER_NODE, *NODE_MODULES)
    out = {}
    for spec in specs:
        node, sep, ns = spec.partition("=")
        if not sep or not node or not ns:
            raise ValueError(f"--netns {spec!r}: expected NODE=NAMESPACE, e.g. prosthesis_controller=pros")
        if node not in known:
            raise ValueError(f"--netns {spec!r}: unknown node {node!r}; the graph's nodes are {', '.join(known)}")
        if node in out:
            raise ValueError(f"--netns: node {node!r} given twice")
        netns_argv(ns, [])  # raises when the namespace does not exist
        out[node] = ns
    return out


def domain_id(env: dict) -> str:
    """The caller's ``ROS_DOMAIN_ID`` if set, else a random id in :data:`RANDOM_DOMAIN_RANGE`."""
    given = env.get("ROS_DOMAIN_ID", "").strip()
    return given if given else str(random.randint(*RANDOM_DOMAIN_RANGE))


def _ros_list(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def controller_parameter_sections(args) -> dict[str, dict]:
    """``{node: {name: value}}`` for both controllers from ``--gains FILE``, ``--gait`` and ``--period``.

    Raises
    ------
    ParameterFileError
        For a malformed or invalid ``--gains`` file, or a ``--gait`` file that does not load.
    """
    from biped_core.layout import HUMAN, PROSTHESIS

    overrides = {"control_period": float(args.period)}
    if args.gait:
        overrides["gait_file"] = os.path.abspath(args.gait)
    if getattr(args, "subject", None):
        overrides["subject_file"] = os.path.abspath(args.subject)
    out = {}
    path = gains_file(args.gains)
    for node, sub in ((HUMAN_NODE, HUMAN), (PROSTHESIS_NODE, PROSTHESIS)):
        if path is None:
            out[node] = dict(overrides)
        else:
            values = controller_parameters(path, sub, overrides={k: overrides[k] for k in ("gait_file", "subject_file") if k in overrides} or None)
            file_period = values.get("control_period")
            if file_period is not None and file_period != overrides["control_period"]:
                raise ParameterFileError(
                    f"parameter file {str(path)!r}: /{node}: control_period = {file_period!r} differs from --period {args.period!r}"
                )
            values.update(overrides)
            out[node] = values
    return out


def subject_gait_file(subject_file: str) -> Path:
    """The gait designed for a subject file: its sibling ``STEM.gait.npz`` (``biped-gait design --subject FILE
    --out ros2_ws/subjects/STEM.gait.npz``)."""
    p = Path(subject_file)
    return p.with_name(p.stem + ".gait.npz")


def tune_gains_file(args) -> Path:
    """The gains the tuner pushes (``--tune-gains``): 'tuned' is :func:`subject_tuned_gains`, 'robust'
    ros2_ws/config/robust.yaml, anything else a parameter file."""
    choice = getattr(args, "tune_gains", "tuned") or "tuned"
    if choice == "tuned":
        return subject_tuned_gains(args)
    return Path(os.path.abspath(gains_file(choice)))  # absolute: the node's cwd may differ


def subject_tuned_gains(args) -> Path:
    """The tuned gains of ``--subject`` (``bmi-tune --subject FILE`` writes ros2_ws/config/tuned_NAME.yaml);
    today's tuned.yaml without ``--subject``."""
    if not getattr(args, "subject", None):
        return GAIN_FILES["tuned"]
    from biped_core.subject import load_subject

    return GAIN_FILES["tuned"].with_name(f"tuned_{load_subject(args.subject).name}.yaml")


def resolve_subject(args) -> None:
    """With ``--subject``: default ``--gait`` to the subject's gait and ``--gains tuned`` to its tuned gains,
    and refuse a gait designed for another subject (``ValueError`` with the fix)."""
    from biped_core.errors import GaitFileError
    from biped_core.gait import Gait
    from biped_core.subject import SubjectMismatchError, check_subject_match, subject_or_default

    try:
        subject = subject_or_default(args.subject)
    except (ValueError, FileNotFoundError) as err:
        raise ValueError(f"--subject: {err}") from None
    if args.subject and not args.gait and subject_gait_file(args.subject).is_file():
        args.gait = str(subject_gait_file(args.subject))
    try:
        gait = Gait.load(args.gait)
        check_subject_match(gait.subject, subject, what="--subject")
    except (GaitFileError, SubjectMismatchError) as err:
        raise ValueError(f"--gait: {err}") from None
    if args.subject and args.gains == "tuned":
        tuned = subject_tuned_gains(args)
        if not tuned.is_file():
            raise ValueError(f"--subject {args.subject}: no tuned gains {tuned}; run bmi-tune --subject {args.subject} "
                             f"--gait {args.gait} (or pass --gains initial|FILE)")
        args.gains = str(tuned)


def gains_file(gains: str):
    """The parameter file of ``--gains`` (None for ``initial``: the controllers' defaults)."""
    return GAIN_FILES[gains] if gains in GAIN_FILES else gains


def node_commands(args, summary_path: str, wait_for: list[str], params_file: str | None = None, stats_dir: str | None = None,
                  wait_for_subscribers: list[str] = ()):
    """``[(node name, argv), ...]`` of the three nodes, controllers first."""
    py = sys.executable
    out = []
    for name in (HUMAN_NODE, PROSTHESIS_NODE):
        ros = ["--ros-args"]
        if params_file:
            ros += ["--params-file", params_file]
        else:
            ros += ["-p", f"control_period:={float(args.period)!r}"]
        if stats_dir:
            ros += ["-p", f"stats_file:={os.path.join(stats_dir, f'{name}.stats.json')}"]
        if args.best_effort:
            ros += ["-p", "best_effort_inputs:=true"]
        if name == PROSTHESIS_NODE and getattr(args, "imu_filter_tau", 0.0):
            ros += ["-p", f"imu_filter_tau:={float(args.imu_filter_tau)!r}"]
        if getattr(args, "feedback_torque_limit", 0.0):
            ros += ["-p", f"feedback_torque_limit:={float(args.feedback_torque_limit)!r}"]
        out.append((name, [py, "-m", NODE_MODULES[name], *ros]))
    sim_args = [
        "--ros-args",
        "-p", f"mode:={args.mode}",
        "-p", f"steps:={int(args.steps)}",
        "-p", f"control_period:={float(args.period)!r}",
        "-p", f"real_time_factor:={float(args.real_time_factor)!r}",
        "-p", f"best_effort_commands:={'true' if args.best_effort else 'false'}",
        "-p", f"perturb_deg_s:={_ros_list(perturbation_vector(args))}",
        "-p", f"summary_file:={summary_path}",
        "-p", f"startup_timeout:={float(args.startup_timeout)!r}",
        "-p", f"lockstep_timeout:={float(args.lockstep_timeout)!r}",
    ]  # fmt: skip
    if args.gait:
        sim_args += ["-p", f"gait_file:={os.path.abspath(args.gait)}"]
    if getattr(args, "subject", None):
        sim_args += ["-p", f"subject_file:={os.path.abspath(args.subject)}"]
    if getattr(args, "imu_noise", None):
        angle_deg, rate_deg_s = args.imu_noise
        sim_args += ["-p", f"imu.orientation_std:={math.radians(angle_deg)!r}", "-p", f"imu.gyro_std:={math.radians(rate_deg_s)!r}"]
    if wait_for:
        sim_args += ["-p", "wait_for_nodes:=[" + ", ".join(f"'{n}'" for n in wait_for) + "]"]
    if wait_for_subscribers:
        sim_args += ["-p", "wait_for_subscribers:=[" + ", ".join(f"'{n}'" for n in wait_for_subscribers) + "]"]
    out.append((SIM_NODE, [py, "-m", NODE_MODULES[SIM_NODE], *sim_args]))
    return out


def check_arguments(args) -> None:
    """Raise ``ValueError`` for arguments that cannot run (files are checked by
    :func:`controller_parameter_sections`)."""
    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    tau = getattr(args, "imu_filter_tau", 0.0)
    if not (math.isfinite(tau) and 0.0 <= tau <= 10.0):
        raise ValueError(f"--imu-filter-tau must be in [0, 10] s (0: off), got {tau}")
    from biped_core.controllers import check_feedback_torque_limit

    try:
        check_feedback_torque_limit(getattr(args, "feedback_torque_limit", 0.0))
    except ValueError as err:
        raise ValueError(f"--feedback-torque-limit: {err}") from None
    noise = getattr(args, "imu_noise", None)
    if noise and not all(math.isfinite(v) and 0.0 <= v for v in noise):
        raise ValueError(f"--imu-noise DEG DEG_S must be two finite numbers >= 0, got {noise}")
    from .stamps import check_real_time_factor

    try:
        check_real_time_factor(args.real_time_factor)
    except ValueError as err:
        raise ValueError(f"--real-time-factor: {err}") from None
    if args.best_effort and args.mode != "realtime":
        raise ValueError("--best-effort needs --mode realtime (lockstep waits for every message; a lost one would stall the run)")
    if args.real_time_factor != 1.0 and args.mode != "realtime":
        raise ValueError("--real-time-factor paces the realtime mode; add --mode realtime (lockstep runs as fast as the graph answers)")
    if args.gains not in GAIN_FILES and not os.path.isfile(args.gains):
        raise ValueError(f"--gains {args.gains!r}: no such parameter file (or use 'tuned' or 'initial')")
    if args.perturb_deg_s is None:
        args.perturb_deg_s = 0.0 if args.tune_after is not None else DEFAULT_PERTURB_DEG_S
    if not math.isfinite(args.perturb_deg_s):
        raise ValueError(f"--perturb-deg-s must be a finite number of deg/s, got {args.perturb_deg_s}")
    if args.tune_after is not None:
        if args.tune_after < 1:
            raise ValueError(f"--tune-after must be >= 1 (the tuned gains take effect at the impact that ends step N), got {args.tune_after}")
        if args.tune_gains == "initial":
            raise ValueError("--tune-gains initial: the tuner pushes a tuned set (tuned, robust or a parameter FILE)")
        if args.gains == args.tune_gains:
            raise ValueError(f"--tune-after pushes the {args.tune_gains} gains (--tune-gains), which --gains {args.gains} "
                             "already starts with; add --gains initial (or --gains FILE)")
        if args.tune_live and args.tune_gains != "tuned":
            raise ValueError(f"--tune-live runs the paper's BMI at start-up; it cannot push --tune-gains {args.tune_gains}")
        if args.tune_after >= args.steps:
            raise ValueError(f"--tune-after {args.tune_after} must be less than --steps {args.steps} (the gains apply at the end of step N)")
    elif args.tune_live:
        raise ValueError("--tune-live needs --tune-after N")
    elif args.tune_gains != "tuned":
        raise ValueError(f"--tune-gains {args.tune_gains} needs --tune-after N (the gains the tuner pushes)")
    if args.startup_timeout is None:
        args.startup_timeout = STARTUP_TIMEOUT_TUNE_LIVE if args.tune_live else STARTUP_TIMEOUT
    if args.tune_after is not None and not args.tune_live and not tune_gains_file(args).is_file():
        raise ValueError(f"--tune-after: the gains to push, {tune_gains_file(args)} (--tune-gains {args.tune_gains}), are missing; "
                         "run bmi-tune (or use --tune-live)")
    if args.bag and os.path.exists(args.bag) and (not os.path.isdir(args.bag) or os.listdir(args.bag)):
        raise ValueError(f"--bag {args.bag!r} exists and is not an empty directory")
    netns_assignments(args.netns)
    resolve_subject(args)
    if args.gait:
        from biped_core.errors import GaitFileError
        from biped_core.gait import Gait

        try:
            Gait.load(args.gait)
        except GaitFileError as err:
            raise ValueError(f"--gait: {err}") from None


def _raise_interrupted(signum, _frame):
    raise Interrupted(signum)


def _controller_lines(stats_dir: str) -> list[str]:
    lines = []
    for name in (HUMAN_NODE, PROSTHESIS_NODE):
        path = os.path.join(stats_dir, f"{name}.stats.json")
        try:
            with open(path) as fh:
                s = json.load(fh)
        except (OSError, ValueError):
            lines.append(f"  {name}: no statistics (it did not exit cleanly)")
            continue
        lines.append(
            f"  {name}: answered {s['answered']} ticks with the control law, {s['safe_ticks']} with the safe command "
            f"(rejected input {s['rejected']}, controller failures {s['controller_failures']}), "
            f"stale events {s['stale_events']}, gains applied {len(s['gains_applied'])}"
        )
    return lines


def _impact_ending(summary, t: float) -> int | None:
    """Index of the last impact at or before sim time ``t`` (None: none)."""
    idx = [imp["index"] for imp in summary.impacts if imp["t_impact"] <= t + 1e-12]
    return idx[-1] if idx else None


def _gains_lines(args, summary, stats_dir: str, tuner_result: str | None) -> list[str]:
    """What the gains were and when they changed: the start set, the tuner's push, each controller's application."""
    start = {"tuned": f"tuned ({GAIN_FILES['tuned']})", "robust": f"robust ({GAIN_FILES['robust']})",
             "initial": "initial (xi0)"}.get(args.gains, f"from {args.gains}")
    lines = [f"  gains at the start: {start}"]
    if tuner_result is not None:
        try:
            with open(tuner_result) as fh:
                r = json.load(fh)
        except (OSError, ValueError):
            r = None
        if r is None:
            lines.append(f"  {TUNER_NODE}: no result (it did not get as far as the push)")
        elif not r["pushed"]:
            lines.append(f"  {TUNER_NODE}: did not push (the run ended before step {args.tune_after} began)")
        else:
            verdicts = ", ".join(
                f"{node} {'accepted' if t['accepted'] else 'REJECTED (' + t['reason'] + ')'}" for node, t in r["targets"].items()
            )
            when = f" in step {r['pushed_in_step']} (t = {r['pushed_at']:.4f} s)" if r["pushed_at"] is not None else ""
            lines.append(f"  {TUNER_NODE} pushed the tuned gains ({r['description']}){when}: {verdicts}")
    for name in (HUMAN_NODE, PROSTHESIS_NODE):
        try:
            with open(os.path.join(stats_dir, f"{name}.stats.json")) as fh:
                applied = json.load(fh)["gains_applied"]
        except (OSError, ValueError, KeyError):
            continue
        for a in applied:
            k = _impact_ending(summary, a["t"]) if summary is not None else None
            at = f" (the impact ending step {k + 1})" if k is not None else ""
            lines.append(f"  {name} applied new gains at t = {a['t']:.4f} s{at}: {a['changes']}")
    return lines


def run(argv=None) -> int:
    """Run the graph once; see the module docstring. Returns the exit code."""
    args = build_parser().parse_args(argv)
    if not args.no_bag and not args.bag:
        args.bag = str(default_bag_dir(default_bag_root()))
    if args.bag:
        args.bag = os.path.abspath(args.bag)
    try:
        check_arguments(args)
        sections = controller_parameter_sections(args)
    except ValueError as err:  # ParameterFileError is a ValueError
        print(f"biped-run: {err}", file=sys.stderr)
        return EXIT_ERROR

    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = domain_id(env)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    netns = netns_assignments(args.netns)
    if netns:
        env.update(NETNS_ENV)
    tmp = tempfile.TemporaryDirectory(prefix="biped-run-")
    summary_path = os.path.abspath(args.summary) if args.summary else os.path.join(tmp.name, "summary.json")
    if args.log_dir:
        os.makedirs(args.log_dir, exist_ok=True)
    stats_dir = os.path.abspath(args.log_dir) if args.log_dir else tmp.name
    params_file = None
    if args.gains != "initial" or args.gait:
        params_file = str(write_parameter_file(os.path.join(tmp.name, "controllers.yaml"), sections))
    if args.bag:
        os.makedirs(os.path.dirname(args.bag), exist_ok=True)
    extras = extra_processes(args)
    wait_for = [name for name, _ in extras if name in GATING_EXTRAS] + list(args.wait_for)
    tuner, tuner_result, wait_subs = [], None, []
    if args.tune_after is not None:
        tuner_result = os.path.join(tmp.name, "tuner.json")
        tuner = [tuner_command(args, tuner_result)]
        wait_subs = [f"{TUNER_NODE}:{GAIT_PHASE.name}"]
    commands = tuner + node_commands(args, summary_path, wait_for, params_file, stats_dir, wait_subs)
    nodes = [name for name, _ in commands]

    group = ProcessGroup(env)
    old = {s: signal.signal(s, _raise_interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
    code = EXIT_ERROR
    t0 = time.monotonic()
    try:
        print(
            f"biped-run: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, mode {args.mode}, {args.steps} steps, gains {args.gains}"
            + (f", tuned gains pushed once step {args.tune_after} has begun" if args.tune_after is not None else "")
            + "; perturbation "
            + ("none" if args.perturb_deg_s == 0 else f"{args.perturb_deg_s:+g} deg/s on "
               + ("all nine rates (reading (b))" if args.perturb_component == "all" else f"d {args.perturb_component} (reading (a))")),
            flush=True,
        )
        if netns:
            print(f"biped-run: discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}, transport {env['FASTDDS_BUILTIN_TRANSPORTS']}, "
                  f"ROS_STATIC_PEERS={env.get('ROS_STATIC_PEERS', '')!r}", flush=True)
        for name, argv_ in extras + commands:
            log = os.path.join(args.log_dir, f"{name}.log") if args.log_dir else None
            child = group.start(name, argv_, log_path=log, grace=RECORDER_GRACE if name == RECORDER_NODE else None,
                                netns=netns.get(name))
            where = f" in network namespace {netns[name]}" if name in netns else ""
            print(f"biped-run: started {name} (pid {child.pid}){where}", flush=True)
        sim_code = None
        died = None
        while sim_code is None and died is None:
            time.sleep(POLL_PERIOD)
            for child in group.newly_exited():
                if child.name == SIM_NODE:
                    sim_code = child.returncode
                elif died is None:
                    died = child
        if died is not None:
            print(
                f"biped-run: {died.name} (pid {died.pid}) exited early ({describe_returncode(died.returncode)}); "
                "stopping the others",
                file=sys.stderr,
                flush=True,
            )
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # stopping: a second Ctrl-C must not cut the bag short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        codes = group.stop_all(first=nodes)
        wall = time.monotonic() - t0
        summary = RunSummary.read(summary_path) if os.path.isfile(summary_path) else None
        if summary is not None:
            print(summary.format())
            print("\n".join(_gains_lines(args, summary, stats_dir, tuner_result)))
            print("\n".join(_controller_lines(stats_dir)))
        if died is not None:
            code = EXIT_ERROR
            print(
                f"biped-run: run aborted: {died.name} died ({describe_returncode(died.returncode)})"
                + (f" after {summary.ticks} ticks" if summary is not None else ""),
                file=sys.stderr,
            )
        elif summary is None:
            print(f"biped-run: {SIM_NODE} exited ({describe_returncode(sim_code)}) without a summary", file=sys.stderr)
            code = EXIT_ERROR
        elif summary.status == COMPLETED:
            code = EXIT_WALKED
        elif summary.status == FELL:
            code = EXIT_FELL
        else:
            code = EXIT_ERROR
        rec_code = died.returncode if died is not None and died.name == RECORDER_NODE else codes.get(RECORDER_NODE)
        bag = finalize_bag(args.bag, rec_code) if args.bag else "bag: none (--no-bag)"
        print(f"biped-run: {bag}")
        print(f"biped-run: total wall time {wall:.1f} s; summary {summary_path if args.summary else '(temporary)'}", flush=True)
    except Interrupted as sig:
        print(f"biped-run: {sig} received; stopping every process", file=sys.stderr, flush=True)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        codes = group.stop_all(first=nodes)
        if args.bag:
            print(f"biped-run: {finalize_bag(args.bag, codes.get(RECORDER_NODE))}", flush=True)
        code = 128 + sig.signum
    finally:
        group.stop_all(first=nodes)
        for s, handler in old.items():
            signal.signal(s, handler)
        tmp.cleanup()
    return code


def main() -> None:
    """Console script ``biped-run``."""
    sys.exit(run())


if __name__ == "__main__":
    main()

"""``biped-run``: start the walking graph (recorder, simulator, two controllers), wait for the run, stop everything.

::

    biped-run [--steps 50] [--gains initial|tuned|FILE] [--gait FILE] [--perturb-deg-s -2] [--tune-after N]
              [--mode lockstep|realtime] [--bag DIR | --no-bag] [--period 0.001] [--wait-for NODE ...]
              [--log-dir DIR] [--summary FILE] [--startup-timeout S] [--lockstep-timeout S]
              [--netns NODE=NAMESPACE]

Every node runs as its own process (:class:`biped_ros.launcher.ProcessGroup`) with localhost-only
discovery and one ROS_DOMAIN_ID: the caller's when ``ROS_DOMAIN_ID`` is set (so other tools can join
the graph), else a random one. The run ends when the simulator exits; the controllers and then the
recorder are stopped and the summary is printed. A child that exits before the simulator stops the run
with a message naming it. Ctrl-C / SIGTERM stop every child.

Recording
---------
Every run is recorded (:mod:`biped_ros.recorder`) unless ``--no-bag`` is given: into ``--bag DIR``, or
by default into ``ros2_ws/bags/<UTC time>`` (``$BIPED_BAG_ROOT/<UTC time>`` when that variable is set).
The recorder starts first and the simulator does not publish tick 0 before it subscribes to every topic
of the graph. However the run ends -- normally, on SIGINT/SIGTERM, or because a child died -- the
recorder is stopped last with SIGINT and up to :data:`RECORDER_GRACE` s to finalize the bag; if it
could not (it was killed), the launcher recovers the bag itself (:func:`biped_ros.bag.recover`). The
last lines printed say where the bag is and how many messages it holds.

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
timeout, a bad argument or file, a feature that is not available yet); 128 + signal number when
interrupted.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import random
import signal
import sys
import tempfile
import time
from pathlib import Path

from .launcher import ProcessGroup, describe_returncode
from .param_files import ParameterFileError, controller_parameters, write_parameter_file
from .summary import COMPLETED, FELL, RunSummary
from .topics import HUMAN_NODE, PROSTHESIS_NODE, SIM_NODE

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
}


class Interrupted(Exception):
    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class NotAvailable(Exception):
    """A requested feature needs a component that is not merged yet."""


# --- recording --------------------------------------------------------------------------------------

#: Node name of the bag recorder (``biped_ros.recorder``); the simulator waits for it before tick 0.
RECORDER_NODE = "recorder"
RECORDER_MODULE = "biped_ros.recorder"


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

    Started before the nodes and stopped after them; the simulator waits until each of them
    subscribes to every topic of the graph. Today: the bag recorder (unless ``--no-bag``).
    """
    out = []
    if args.bag:
        out.append((RECORDER_NODE, [sys.executable, "-m", RECORDER_MODULE, "--bag", str(args.bag)]))
    return out


def finalize_bag(bag_dir: str, recorder_code: int | None) -> str:
    """Make sure the recorded bag is readable; return the line that says where it is.

    A bag whose recorder did not finalize it (killed, or died) is recovered (:func:`biped_ros.bag.recover`).
    """
    from .bag import open_bag, recover
    from .bag_errors import BagIncompleteError, BagNotFoundError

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
    p = argparse.ArgumentParser(prog="biped-run", description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=50, help="steps to walk (impacts), >= 1 (50)")
    p.add_argument(
        "--gains",
        default="initial",
        help="'initial' (xi0 from physical intuition), 'tuned' (BMI result: not available yet) or a "
        "parameter YAML FILE for the controllers (/human_controller:, /prosthesis_controller: or /**)",
    )
    p.add_argument("--gait", metavar="FILE", help="gait file for the controllers (their gait_file parameter)")
    p.add_argument("--perturb-deg-s", type=float, default=0.0, help="deg/s added to every initial rate (0)")
    p.add_argument("--tune-after", type=int, metavar="N", help="run the BMI tuner after N steps (not available yet)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="simulator mode (lockstep)")
    rec = p.add_mutually_exclusive_group()
    rec.add_argument("--bag", metavar="DIR", help="record into this bag directory (default: ros2_ws/bags/<UTC time>)")
    rec.add_argument("--no-bag", action="store_true", help="do not record the run")
    p.add_argument("--period", type=float, default=1e-3, help="control period, s (0.001)")
    p.add_argument("--wait-for", nargs="+", default=[], metavar="NODE", help="extra nodes the simulator waits for before tick 0")
    p.add_argument("--log-dir", metavar="DIR", help="write each process's output to DIR/NAME.log (default: this terminal)")
    p.add_argument("--summary", metavar="FILE", help="keep the simulator's JSON summary here (default: a temporary file)")
    p.add_argument("--startup-timeout", type=float, default=60.0, help="s to wait for the graph (60)")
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
    out = {}
    for node, sub in ((HUMAN_NODE, HUMAN), (PROSTHESIS_NODE, PROSTHESIS)):
        if args.gains in ("initial", "tuned"):
            out[node] = dict(overrides)
        else:
            values = controller_parameters(args.gains, sub, overrides={"gait_file": overrides["gait_file"]} if args.gait else None)
            file_period = values.get("control_period")
            if file_period is not None and file_period != overrides["control_period"]:
                raise ParameterFileError(
                    f"parameter file {args.gains!r}: /{node}: control_period = {file_period!r} differs from --period {args.period!r}"
                )
            values.update(overrides)
            out[node] = values
    return out


def node_commands(args, summary_path: str, wait_for: list[str], params_file: str | None = None, stats_dir: str | None = None):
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
        out.append((name, [py, "-m", NODE_MODULES[name], *ros]))
    sim_args = [
        "--ros-args",
        "-p", f"mode:={args.mode}",
        "-p", f"steps:={int(args.steps)}",
        "-p", f"control_period:={float(args.period)!r}",
        "-p", f"perturb_deg_s:={_ros_list([args.perturb_deg_s])}",
        "-p", f"summary_file:={summary_path}",
        "-p", f"startup_timeout:={float(args.startup_timeout)!r}",
        "-p", f"lockstep_timeout:={float(args.lockstep_timeout)!r}",
    ]  # fmt: skip
    if wait_for:
        sim_args += ["-p", "wait_for_nodes:=[" + ", ".join(f"'{n}'" for n in wait_for) + "]"]
    out.append((SIM_NODE, [py, "-m", NODE_MODULES[SIM_NODE], *sim_args]))
    return out


def check_arguments(args) -> None:
    """Raise ``ValueError`` / :class:`NotAvailable` for arguments that cannot run (files are checked by
    :func:`controller_parameter_sections`)."""
    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    if args.gains == "tuned":
        raise NotAvailable("--gains tuned needs the BMI tuner's result, which is not available yet; use --gains initial or a FILE")
    if args.tune_after is not None:
        raise NotAvailable("--tune-after needs the BMI tuner node, which is not available yet")
    if args.gains != "initial" and not os.path.isfile(args.gains):
        raise ValueError(f"--gains {args.gains!r}: no such parameter file (or use 'initial')")
    if args.bag and os.path.exists(args.bag) and (not os.path.isdir(args.bag) or os.listdir(args.bag)):
        raise ValueError(f"--bag {args.bag!r} exists and is not an empty directory")
    netns_assignments(args.netns)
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
    except (ValueError, NotAvailable) as err:  # ParameterFileError is a ValueError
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
    wait_for = [name for name, _ in extras] + list(args.wait_for)
    commands = node_commands(args, summary_path, wait_for, params_file, stats_dir)
    nodes = [name for name, _ in commands]

    group = ProcessGroup(env)
    old = {s: signal.signal(s, _raise_interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
    code = EXIT_ERROR
    t0 = time.monotonic()
    try:
        print(f"biped-run: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, mode {args.mode}, {args.steps} steps", flush=True)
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

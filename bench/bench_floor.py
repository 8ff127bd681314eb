"""The transport floor of the lockstep graph: the same three processes, node names, topics, message
types, QoS and executor (:func:`biped_ros.spin.make_executor`) as ``biped-run --mode lockstep``, but no
work: the simulator publishes tick k from pre-filled writers (the CDR bytes the simulator node publishes,
:mod:`biped_bag.cdr`; only the stamps change), each controller answers with a pre-built command as soon
as :class:`biped_ros.sync.StampSync` holds its inputs for k, and the simulator publishes tick k+1 when
both answers are in. Every input is a raw subscription read by the fast CDR decoders, as in the nodes.
The controllers answer with their writers' bytes too. ``--messages`` alternates with runs where every
process publishes rclpy messages (what the nodes did before the writers).

With an executor, each process loops as the nodes do (:func:`biped_ros.spin.spin_for`): the simulator
publishes tick k+1 from the callback of the last answer to tick k and its loop only waits for the end,
the controllers answer from their callbacks.

Prints the wall seconds per simulated second at 1 kHz of this empty round trip (the best a lockstep run
on this machine can do with this transport and executor), and the same with the simulator's compute per
tick replaced by a busy wait of ``--sim-work-us`` (to see how the simulator's own work adds to it).

``--pinned`` alternates each variant with the nodes' pinned inputs (:mod:`biped_ros.pinned`: a data and
a wake-up reader per input topic, the GID checked per message), to show what pinning costs the transport.

``--executor`` runs the round trip with other ways of waiting for the messages, alternating: ``events``
(:func:`biped_ros.spin.make_executor`, the nodes' executor, the default), ``single`` (rclpy's
``SingleThreadedExecutor``) and ``waitset`` (no executor: each process waits on one rcl wait set holding
its input subscriptions and takes the messages itself).

Usage: ``python bench/bench_floor.py [--runs 3] [--ticks 2000] [--sim-work-us 0 300] [--pinned]
[--executor events single waitset]`` (after ``source ros2_ws/bootstrap.sh``). The load average is printed first.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time

import numpy as np

PERIOD_NS = 1_000_000
MARKER_EVERY = 20  # the simulator's default: 50 Hz of sim time at 1 kHz


def _sim_messages():
    """The simulator's per-tick messages at x* (what it publishes, filled once): ``(sensor messages,
    /clock, /biped/state, markers, {topic: CDR writer})``; the writers hold the same values as the messages
    (what the simulator node publishes: :func:`biped_ros.conversions.local_joint_state_to_cdr` ...)."""
    from biped_bag.cdr import ClockWriter
    from biped_core.gait import Gait
    from biped_core.layout import HUMAN, PROSTHESIS, Stance
    from biped_core.model import build_model
    from biped_core.simulate import HybridState
    from biped_core.visual import head_length, robot_geometry
    from biped_ros import conversions as conv
    from biped_ros import topics as T
    from biped_ros.markers import RobotMarkers
    from biped_core.loop import sense
    from biped_ros.stamps import clock_msg

    model = build_model()
    ws = model.create_workspace()
    x = Gait.load().x_star
    state = HybridState(0.0, x, Stance.RIGHT)
    f = sense(model, ws, state, np.zeros(6))
    msgs = {
        T.HUMAN_JOINT_STATES.name: conv.local_joint_state_to_msg(HUMAN, f.human.q, f.human.dq, stamp_ns=0),
        T.GAIT_PHASE.name: conv.phase_to_msg(f.phase, stamp_ns=0),
        T.PROSTHESIS_JOINT_STATES.name: conv.local_joint_state_to_msg(PROSTHESIS, f.prosthesis_q, f.prosthesis_dq, stamp_ns=0),
        T.IMU_LEFT_THIGH.name: conv.imu_to_msg(f.imu[Stance.LEFT], stamp_ns=0, frame_id="left_thigh"),
        T.IMU_RIGHT_THIGH.name: conv.imu_to_msg(f.imu[Stance.RIGHT], stamp_ns=0, frame_id="right_thigh"),
    }
    clock = clock_msg(0)
    state_msg = conv.state_to_msg(x, Stance.RIGHT, stamp_ns=0)
    markers = RobotMarkers(head_length(model), 150).update(
        robot_geometry(model, model.create_workspace(), x, Stance.RIGHT, np.zeros(3)), stamp_ns=0, step_index=0, sim_time=0.0
    )
    writers = {T.HUMAN_JOINT_STATES.name: conv.local_joint_state_writer(HUMAN), T.GAIT_PHASE.name: conv.phase_writer(),
               T.PROSTHESIS_JOINT_STATES.name: conv.local_joint_state_writer(PROSTHESIS),
               T.IMU_LEFT_THIGH.name: conv.imu_writer("left_thigh"), T.IMU_RIGHT_THIGH.name: conv.imu_writer("right_thigh"),
               T.BIPED_STATE.name: conv.state_writer(), T.CLOCK.name: ClockWriter()}  # fmt: skip
    conv.local_joint_state_to_cdr(writers[T.HUMAN_JOINT_STATES.name], f.human.q, f.human.dq, stamp_ns=0)
    conv.phase_to_cdr(writers[T.GAIT_PHASE.name], f.phase, stamp_ns=0)
    conv.local_joint_state_to_cdr(writers[T.PROSTHESIS_JOINT_STATES.name], f.prosthesis_q, f.prosthesis_dq, stamp_ns=0)
    conv.imu_to_cdr(writers[T.IMU_LEFT_THIGH.name], f.imu[Stance.LEFT], stamp_ns=0)
    conv.imu_to_cdr(writers[T.IMU_RIGHT_THIGH.name], f.imu[Stance.RIGHT], stamp_ns=0)
    conv.state_to_cdr(writers[T.BIPED_STATE.name], x, Stance.RIGHT, stamp_ns=0)
    return msgs, clock, state_msg, markers, writers


def _set(header, ns):
    header.stamp.sec, header.stamp.nanosec = divmod(ns, 1_000_000_000)


EXECUTORS = ("events", "single", "waitset")


def _executor(style: str):
    """The executor of a process of the round trip (None for ``waitset``: the process waits itself)."""
    from biped_ros.spin import make_executor

    if style == "events":
        return make_executor()
    if style == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()
    return None


def _waiter(node, subs):
    """``wait(timeout s)``: wait on one rcl wait set for any of the rclpy subscriptions ``subs``, then
    take every message they hold and call each one's callback (the ``waitset`` style: no executor)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)
    handles = [(s.handle, s.msg_type, s.raw, s.callback) for s in subs]

    def wait(timeout: float) -> None:
        ws.clear_entities()
        for h, *_ in handles:
            ws.add_subscription(h)
        ws.wait(int(timeout * 1e9))
        for h, cls, raw, cb in handles:
            while True:
                with h:
                    got = h.take_message(cls, raw)
                if got is None:
                    break
                cb(got[0])

    return wait


def run_sim(ticks: int, work_us: float, out: str, pinned: bool = False, style: str = "events", raw: bool = True) -> None:
    import rclpy

    from biped_ros import topics as T

    rclpy.init()
    node = rclpy.create_node(T.SIM_NODE)
    pubs = {t.name: T.create_publisher(node, t) for t in T.SIM_PUBLISHED}
    answers: dict[str, int] = {}

    def on_command(name):
        def cb(msg):
            answers[name] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if stepper:
                stepper["on_answer"]()

        return cb

    if pinned:  # the simulator's pinned command inputs (biped_ros.pinned): two readers per topic, GID checked
        from biped_ros.pinned import PinnedInputs

        inputs = PinnedInputs(node, list(T.COMMAND_TOPIC.values()), lambda name, msg: on_command(name)(msg), allow_sole=False,
                              expected={t.name: t.publisher for t in T.COMMAND_TOPIC.values()})  # fmt: skip
        subs = inputs.subs  # a sample a wake-up missed is taken again by a task of the executor (biped_ros.pinned)
    else:
        subs = [T.create_subscription(node, t, on_command(t.name), fast_decode=True) for t in T.COMMAND_TOPIC.values()]
    ex = _executor(style)
    if ex is None:  # waitset: this process waits on its command subscriptions itself
        if pinned:
            raise SystemExit("floor sim: --pinned runs with an executor (the wake-up readers are callbacks)")
        spin = _waiter(node, subs)
    else:
        ex.add_node(node)

        def spin(timeout):
            ex.spin_once(timeout_sec=timeout)
    stepper = {}  # events/single: the next tick goes out from the callback of the last answer, as the simulator node does
    sensor = {t.name for n in T.CONTROLLER_NODES for t in T.sensor_topics(n)}
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        spin(0.05)
        if all(pubs[n].get_subscription_count() >= 1 for n in sensor) and all(s.get_publisher_count() >= 1 for s in subs):
            break
    else:
        raise SystemExit("floor sim: the controllers did not appear")
    t_settle = time.monotonic() + 0.5
    while time.monotonic() < t_settle:
        spin(0.05)
    msgs, clock, state_msg, markers, writers = _sim_messages()
    work_s = work_us * 1e-6
    order = [*msgs, T.CLOCK.name, T.BIPED_STATE.name]

    def publish(k):
        ns = k * PERIOD_NS
        if raw:  # what the simulator node does: the CDR bytes of a writer (biped_bag.cdr)
            for name in order:
                pubs[name].publish(writers[name].to_bytes(ns))
        else:
            for name, m in msgs.items():
                _set(m.header, ns)
                pubs[name].publish(m)
            clock.clock.sec, clock.clock.nanosec = divmod(ns, 1_000_000_000)
            pubs[T.CLOCK.name].publish(clock)
            _set(state_msg.header, ns)
            pubs[T.BIPED_STATE.name].publish(state_msg)
        if k % MARKER_EVERY == 0:
            pubs[T.BIPED_MARKERS.name].publish(markers)

    def work_and_publish(k):
        if work_s:
            t_end = time.perf_counter() + work_s
            while time.perf_counter() < t_end:
                pass
        publish(k)

    wall0, cpu0 = time.perf_counter(), time.process_time()
    if ex is not None:  # the simulator node's loop: the ticks run in the callbacks, the loop waits for the end
        from rclpy.task import Future

        from biped_ros.spin import spin_for

        done, tick, progress = Future(), [0], [time.monotonic()]

        def on_answer():
            ns = tick[0] * PERIOD_NS
            if all(answers.get(t.name) == ns for t in T.COMMAND_TOPIC.values()):
                tick[0] += 1
                progress[0] = time.monotonic()
                if tick[0] == ticks:
                    done.set_result(True)
                else:
                    work_and_publish(tick[0])

        stepper["on_answer"] = on_answer
        work_and_publish(0)
        while not done.done():
            spin_for(ex, 0.05, done)
            if time.monotonic() - progress[0] > 5.0:
                raise SystemExit(f"floor sim: no answers to tick {tick[0]}")
    else:
        for k in range(ticks):
            work_and_publish(k)
            ns = k * PERIOD_NS
            t_wait = time.monotonic() + 5.0
            while not all(answers.get(t.name) == ns for t in T.COMMAND_TOPIC.values()):
                spin(0.05)
                if time.monotonic() > t_wait:
                    raise SystemExit(f"floor sim: no answers to tick {k}")
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    with open(out, "w") as fh:
        json.dump({"ticks": ticks, "wall_s": wall, "sim_cpu_s": cpu}, fh)
    node.destroy_node()
    rclpy.try_shutdown()


def run_controller(name: str, pinned: bool = False, style: str = "events", raw: bool = True, out: str = "") -> None:
    import signal

    import rclpy

    from biped_core.layout import HUMAN, PROSTHESIS
    from biped_ros import topics as T
    from biped_ros.conversions import effort_command_to_msg, effort_command_writer
    from biped_ros.sync import StampSync

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node(name)
    sub = HUMAN if name == T.HUMAN_NODE else PROSTHESIS
    pub = T.create_publisher(node, T.command_topic(sub))
    cmd = effort_command_to_msg(sub, np.zeros(3), stamp_ns=0)
    writer = effort_command_writer(sub)  # zero torques, as cmd

    cpu = []  # process CPU time at the first and the last tick answered (as the controller shell's stats)

    def on_tick(ns, msgs):
        c = time.process_time()
        cpu[1:] = [c] if cpu else [c, c]
        if raw:  # what the controller node does: its writer's CDR bytes
            pub.publish(writer.to_bytes(ns))
        else:
            _set(cmd.header, ns)
            pub.publish(cmd)

    if pinned:  # the controllers' pinned sensor inputs feeding the same stamp sync
        from biped_core.controller_shell import StampCollector
        from biped_ros.pinned import PinnedInputs
        from biped_ros.stamps import ns_from_stamp

        topics = T.sensor_topics(name)
        sync = StampCollector([t.name for t in topics], on_tick)
        inputs = PinnedInputs(node, topics, lambda topic, msg: sync.add(topic, ns_from_stamp(msg.header.stamp), msg),
                              expected={t.name: t.publisher for t in topics}, allow_sole=True)  # fmt: skip
        node.create_timer(0.01, inputs.poll)  # what the controller node's watchdog does: samples a wake-up missed
    else:
        sync = StampSync(node, T.sensor_topics(name), on_tick, fast_decode=True)
    ex = _executor(style)
    if ex is None:
        if pinned:
            raise SystemExit("floor controller: --pinned runs with an executor (the wake-up readers are callbacks)")
        spin = _waiter(node, sync.subscriptions)
    else:
        ex.add_node(node)
        from biped_ros.spin import spin_for

        def spin(timeout):  # the controller nodes' loop (biped_ros.spin.run_node)
            spin_for(ex, timeout)
    while rclpy.ok() and not stop:
        spin(0.1)
    if out and cpu:
        with open(f"{out}.{name}.json", "w") as fh:
            json.dump({"cpu_s": cpu[-1] - cpu[0]}, fh)
    node.destroy_node()
    rclpy.try_shutdown()


def one_run(ticks: int, work_us: float, tmp: str, pinned: bool = False, style: str = "events", raw: bool = True) -> dict:
    from biped_ros.launcher import ProcessGroup
    from biped_ros.topics import CONTROLLER_NODES

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(10, 101)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    out = os.path.join(tmp, "floor.json")
    if os.path.exists(out):
        os.remove(out)  # never read the result of an earlier run
    me = os.path.abspath(__file__)
    with ProcessGroup(env, grace=3.0) as group:
        for name in CONTROLLER_NODES:
            group.start(name, [sys.executable, me, "--role", name, "--executor", style, "--out", out, *(["--pinned"] if pinned else []), *([] if raw else ["--messages"])],
                        log_path=os.path.join(tmp, f"{name}.log"))
        sim = group.start("sim", [sys.executable, me, "--role", "sim", "--ticks", str(ticks), "--work-us", repr(work_us), "--out", out,
                                  "--executor", style, *(["--pinned"] if pinned else []), *([] if raw else ["--messages"])],
                          log_path=os.path.join(tmp, "sim.log"))  # fmt: skip
        sim.process.wait(timeout=600)
        group.stop_all()
    if not os.path.exists(out):
        logs = "".join(open(os.path.join(tmp, f)).read()[-1500:] for f in sorted(os.listdir(tmp)) if f.endswith(".log"))
        raise SystemExit(f"floor run failed (no result):\n{logs}")
    with open(out) as fh:
        res = json.load(fh)
    for name in CONTROLLER_NODES:  # written at their exit (SIGTERM): process CPU over the ticks
        path = f"{out}.{name}.json"
        if os.path.exists(path):
            with open(path) as fh:
                res[f"{name}_cpu_s"] = json.load(fh)["cpu_s"]
            os.remove(path)
    return res


def _label(work_us: float, pinned: bool, executor: str, raw: bool) -> str:
    return f"{executor}, {'CDR bytes' if raw else 'messages'}, simulator busy wait {work_us:g} us per tick{', pinned inputs' if pinned else ''}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--sim-work-us", type=float, nargs="+", default=[0.0], help="busy wait per tick in the simulator, us (0)")
    ap.add_argument("--pinned", action="store_true", help="also runs with the nodes' pinned inputs (biped_ros.pinned), alternating")
    ap.add_argument("--executor", nargs="+", choices=EXECUTORS, default=["events"],
                    help="how each process waits for its messages, alternating (events: the nodes' executor)")
    ap.add_argument("--messages", action="store_true",
                    help="also runs where the processes publish rclpy messages instead of their writers' CDR bytes (the nodes before the writers), alternating")
    ap.add_argument("--json", metavar="FILE", help="write the figures of every variant (with the commit, the machine and the load) to FILE")
    ap.add_argument("--role", default="", help=argparse.SUPPRESS)
    ap.add_argument("--work-us", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--out", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "sim":
        run_sim(args.ticks, args.work_us, args.out, args.pinned, args.executor[0], raw=not args.messages)
        return
    if args.role:
        run_controller(args.role, args.pinned, args.executor[0], raw=not args.messages, out=args.out)
        return
    from biped_ros.topics import CONTROLLER_NODES

    print(f"load average (1, 5, 15 min): {os.getloadavg()}; cores: {os.cpu_count()}")
    variants = [(w, p, e, raw) for w in args.sim_work_us for e in args.executor for p in ((False, True) if args.pinned and e != "waitset" else (False,))
                for raw in ((True, False) if args.messages else (True,))]  # fmt: skip
    results = {v: [] for v in variants}
    cpu_rows: dict = {}  # {variant: [{process: CPU ms per tick}]}
    with tempfile.TemporaryDirectory(prefix="bench-floor-") as tmp:
        for r in range(args.runs):
            for w, pin, ex, raw in variants:  # alternate, so that the machine's load hits every variant alike
                res = one_run(args.ticks, w, tmp, pin, ex, raw)
                wps = res["wall_s"] / (res["ticks"] * PERIOD_NS * 1e-9)
                results[(w, pin, ex, raw)].append(wps)
                cpu_rows.setdefault((w, pin, ex, raw), []).append(
                    {n: res[f"{n}_cpu_s"] / res["ticks"] * 1e3 for n in ("sim", *CONTROLLER_NODES) if f"{n}_cpu_s" in res})
                print(f"run {r + 1}, {_label(w, pin, ex, raw)}: {res['ticks']} ticks in {res['wall_s']:.3f} s -> "
                      f"{wps:.2f} wall s per sim s ({res['wall_s'] / res['ticks'] * 1e3:.3f} ms per tick; "
                      f"process CPU per tick: simulator {res['sim_cpu_s'] / res['ticks'] * 1e3:.3f}"
                      + "".join(f", {n} {res[n + '_cpu_s'] / res['ticks'] * 1e3:.3f}" for n in CONTROLLER_NODES if n + "_cpu_s" in res) + " ms)")  # fmt: skip
    if args.json:
        from biped_core.provenance import run_meta

        with open(args.json, "w") as fh:
            json.dump({**run_meta(command=" ".join(sys.argv)), "load_average": os.getloadavg(), "ticks": args.ticks,
                       "variants": [{"executor": ex, "cdr_bytes": raw, "pinned": pin, "sim_work_us": w, "wall_per_sim": rows,
                                     "median": float(np.median(rows)), "cpu_ms_per_tick": cpu_rows.get((w, pin, ex, raw), [])}
                                    for (w, pin, ex, raw), rows in results.items()]}, fh, indent=1)  # fmt: skip
    for key, rows in results.items():
        print(f"empty lockstep round trip, {_label(*key)}: median {np.median(rows):.2f} wall s per sim s "
              f"(min {min(rows):.2f}, max {max(rows):.2f}, {len(rows)} runs)")  # fmt: skip


if __name__ == "__main__":
    main()

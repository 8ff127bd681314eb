"""Benchmark of the 3-process node graph at 1 kHz.

Prints

1. lockstep walking speed: wall seconds per simulated second of the simulator's tick loop (discovery
   excluded), and the simulator's own work per tick;
2. the controller callback time per tick (conversion + ``command`` + publish), as measured inside
   each controller process during the lockstep run, and in-process on synthetic messages (no
   transport, no other process competing for the cores);
3. realtime mode: the distribution of the age of the applied commands (tick time - command stamp).

The controllers run the paper's output-zeroing law with the tuned gains (``ros2_ws/config/tuned.yaml``);
the robot starts at the gait's fixed point x* with the paper's -2 deg/s on the torso roll rate and walks
``--steps`` steps (default 4: ~2,000 ticks per run).

Each lockstep run is followed by a run of the empty-transport floor (``bench/bench_floor.py``: the same
processes, topics, QoS and executor, no work) of as many ticks, and the ratio of the two (wall s per sim
s) is printed per pair and as the median: the load of the machine hits both alike, so the ratio is what
the per-tick work outside the transport costs (``--no-floor`` skips it). ``--pinned-floor`` pairs each
run with the floor with the nodes' pinned inputs too (one reader per input topic taken with its writer's GID: a transport cost of
the nodes that the plain floor may not have). Each process's CPU time per tick (all its threads) is
printed as well: the work per tick whatever the load, which on the shared machine moves the wall figures
by the minute.

``--profile DIR`` instead runs once with every node under ``cProfile`` and prints each node's functions
by their own time (the per-tick Python work, with the profiler's overhead on every call).

Usage: ``python bench/bench_lockstep.py [--runs 2] [--steps 4] [--period 0.001] [--no-floor] [--pinned-floor] [--json FILE]``
``[--profile DIR [--profile-top 30]]``
(after ``source ros2_ws/bootstrap.sh``). Figures depend on the load of the machine: the load average is
printed first.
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

from biped_core.layout import COORDINATE_NAMES, HUMAN, NQ, PROSTHESIS, Stance
from biped_core.model import build_model

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TUNED = os.path.join(REPO, "ros2_ws", "config", "tuned.yaml")
#: The paper's perturbation, reading (a): -2 deg/s on the torso roll rate.
PERTURB = [0.0] * NQ
PERTURB[COORDINATE_NAMES.index("torso_roll")] = -2.0
STEPS = 4


def run_graph(mode: str, period: float, workdir: str, sim_params: tuple[str, ...] = (), steps: int = STEPS, profile: str | None = None) -> dict:
    """Start the three nodes, wait for the simulator, return its summary and the controllers' stats;
    ``profile``: run each node under ``cProfile`` and write ``DIR/<node>.prof``."""
    from biped_ros.launcher import ProcessGroup
    from biped_ros.run_walking import NODE_MODULES
    from biped_ros.summary import RunSummary
    from biped_ros.topics import HUMAN_NODE, PROSTHESIS_NODE, SIM_NODE

    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(10, 101)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    summary = os.path.join(workdir, f"{mode}-summary.json")
    stats = {n: os.path.join(workdir, f"{mode}-{n}.json") for n in (HUMAN_NODE, PROSTHESIS_NODE)}
    def python(name):
        return [sys.executable, "-m", "cProfile", "-o", os.path.join(profile, f"{name}.prof")] if profile else [sys.executable]

    with ProcessGroup(env, grace=3.0) as group:
        for name in (HUMAN_NODE, PROSTHESIS_NODE):
            group.start(
                name,
                [*python(name), "-m", NODE_MODULES[name], "--ros-args", "--params-file", TUNED,
                 "-p", f"stats_file:={stats[name]}", "-p", f"control_period:={period!r}"],
                log_path=os.path.join(workdir, f"{mode}-{name}.log"),
            )
        sim = group.start(
            SIM_NODE,
            [
                *python(SIM_NODE), "-m", NODE_MODULES[SIM_NODE], "--ros-args",
                "-p", f"mode:={mode}", "-p", f"steps:={steps}", "-p", f"control_period:={period!r}",
                "-p", "perturb_deg_s:=[" + ", ".join(repr(float(v)) for v in PERTURB) + "]",
                "-p", f"summary_file:={summary}",
                *[a for p in sim_params for a in ("-p", p)],
            ],
            log_path=os.path.join(workdir, f"{mode}-sim.log"),
        )  # fmt: skip
        sim.process.wait(timeout=600)
        group.stop_all()
    out = {"summary": RunSummary.read(summary), "controllers": {}}
    for name, path in stats.items():
        with open(path) as fh:
            out["controllers"][name] = json.load(fh)
    return out


def in_process_callback_times(n: int = 3000) -> dict:
    """Controller callback time (tuned gains) on synthetic messages near x*, nodes in this process, no transport."""
    import rclpy

    from biped_core.simulate import HybridState
    from biped_ros import conversions as conv
    from biped_ros import topics
    from biped_core.loop import sense
    from human_controller_node.node import HumanControllerNode
    from prosthesis_controller_node.node import ProsthesisControllerNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=random.randint(10, 101))
    model = build_model()
    ws = model.create_workspace()
    from biped_core.gait import Gait

    x = Gait.load().x_star.copy()
    x[NQ:] += np.deg2rad(PERTURB)
    frame = sense(model, ws, HybridState(0.0, x, Stance.RIGHT), np.zeros(6))
    out = {}
    try:
        for cls in (HumanControllerNode, ProsthesisControllerNode):
            node = cls(context=ctx, cli_args=["--ros-args", "--params-file", TUNED])
            for k in range(n):
                ns = k * 1_000_000
                msgs = {
                    topics.HUMAN_JOINT_STATES.name: conv.local_joint_state_to_msg(HUMAN, frame.human.q, frame.human.dq, stamp_ns=ns),
                    topics.PROSTHESIS_JOINT_STATES.name: conv.local_joint_state_to_msg(
                        PROSTHESIS, frame.prosthesis_q, frame.prosthesis_dq, stamp_ns=ns
                    ),
                    topics.IMU_LEFT_THIGH.name: conv.imu_to_msg(frame.imu[Stance.LEFT], stamp_ns=ns, frame_id="left_thigh"),
                    topics.IMU_RIGHT_THIGH.name: conv.imu_to_msg(frame.imu[Stance.RIGHT], stamp_ns=ns, frame_id="right_thigh"),
                    topics.GAIT_PHASE.name: conv.phase_to_msg(frame.phase, stamp_ns=ns),
                }
                node.shell.on_tick(ns, msgs)
            out[node.get_name()] = node.shell.callback_s.summary()
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return out


def markers_ab(args) -> None:
    """Lockstep speed with the markers off and on, alternating (the machine load hits both alike)."""
    print(f"load average (1, 5, 15 min): {os.getloadavg()}; cores: {os.cpu_count()}")
    rates = {"off": ("markers_rate:=0.0",), "on (50 Hz)": ()}
    out: dict[str, list] = {k: [] for k in rates}
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as tmp:
        for r in range(args.runs):
            for label, params in rates.items():
                s = run_graph("lockstep", args.period, tmp, params, steps=args.steps)["summary"]
                out[label].append((s.ticks / s.wall_time, s.tick_compute["p50"], s.tick_compute["p90"]))
                print(f"run {r + 1}, markers {label}: {s.ticks / s.wall_time:.0f} ticks/s, {s.wall_per_sim:.2f} wall s per sim s, "
                      f"simulator work per tick p50 {ms(s.tick_compute, 'p50')} / p90 {ms(s.tick_compute, 'p90')} ms")
    for label, rows in out.items():
        a = np.array(rows)
        print(f"markers {label}: median {np.median(a[:, 0]):.0f} ticks/s, work per tick p50 {np.median(a[:, 1]) * 1e3:.3f} ms "
              f"(median of {len(rows)} runs)")


def floor_run(ticks: int, tmp: str, pinned: bool = False) -> tuple[float, float]:
    """Wall s per sim s of the empty lockstep round trip (``bench/bench_floor.py``) over ``ticks`` ticks,
    and its simulator's process CPU per tick (ms); ``pinned``: with the nodes' pinned inputs."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_floor", os.path.join(REPO, "bench", "bench_floor.py"))
    floor = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(floor)
    res = floor.one_run(ticks, 0.0, tmp, pinned)
    return res["wall_s"] / (res["ticks"] * floor.PERIOD_NS * 1e-9), res["sim_cpu_s"] / res["ticks"] * 1e3


def profile_run(args) -> None:
    """One lockstep run with every node under ``cProfile``; prints each node's functions by own time."""
    import pstats

    os.makedirs(args.profile, exist_ok=True)
    print(f"load average (1, 5, 15 min): {os.getloadavg()}; cores: {os.cpu_count()}")
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as tmp:
        s = run_graph("lockstep", args.period, tmp, steps=args.steps, profile=args.profile)["summary"]
    print(f"{s.ticks} ticks ({s.status}) under cProfile: {s.wall_per_sim:.2f} wall s per sim s (the profiler's own cost included)")
    for name in sorted(os.listdir(args.profile)):
        if name.endswith(".prof"):
            print(f"\n== {name[:-5]}: own time (tottime), top {args.profile_top}")
            pstats.Stats(os.path.join(args.profile, name)).sort_stats("tottime").print_stats(args.profile_top)


def ms(stats: dict, key: str) -> str:
    return f"{stats[key] * 1e3:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=2, help="lockstep runs (2)")
    ap.add_argument("--period", type=float, default=1e-3, help="control period, s (0.001)")
    ap.add_argument("--steps", type=int, default=STEPS, help=f"steps per run ({STEPS})")
    ap.add_argument(
        "--markers-ab", action="store_true",
        help="only lockstep, alternating runs with /biped/markers off (markers_rate 0) and on (default rate)",
    )  # fmt: skip
    ap.add_argument("--lockstep-only", action="store_true", help="only the lockstep runs (and their floor runs)")
    ap.add_argument("--no-floor", action="store_true", help="do not pair each lockstep run with a run of the empty-transport floor")
    ap.add_argument("--pinned-floor", action="store_true",
                    help="also pair each lockstep run with the floor run with the nodes' pinned inputs (what pinning costs the transport)")
    ap.add_argument("--json", metavar="FILE", help="write the lockstep and floor figures (with the commit and the load) to FILE")
    ap.add_argument("--profile", metavar="DIR", help="only one lockstep run with each node under cProfile (DIR/<node>.prof); prints the top functions")
    ap.add_argument("--profile-top", type=int, default=30, help="functions printed per node with --profile (30)")
    args = ap.parse_args()
    if args.profile:
        profile_run(args)
        return
    if args.markers_ab:
        markers_ab(args)
        return
    print(f"load average (1, 5, 15 min): {os.getloadavg()}; cores: {os.cpu_count()}")
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as tmp:
        print(f"\n== lockstep, 3 processes, {1 / args.period:g} Hz")
        pairs: list[tuple[float, float]] = []
        pieces: list[dict] = []
        floor_cpu: list[float] = []
        pinned_floor: list[float] = []
        for r in range(args.runs):
            t0 = time.monotonic()
            res = run_graph("lockstep", args.period, tmp, steps=args.steps)
            s = res["summary"]
            print(
                f"run {r + 1}: {s.ticks} ticks, {s.sim_time:.3f} s simulated in {s.wall_time:.3f} s -> "
                f"{s.wall_per_sim:.2f} wall s per sim s ({s.status}; process start to exit {time.monotonic() - t0:.1f} s)"
            )
            if not args.no_floor:
                f, f_cpu = floor_run(s.ticks, tmp)
                pairs.append((s.wall_per_sim, f))
                floor_cpu.append(f_cpu)
                print(f"  empty-transport floor, {s.ticks} ticks: {f:.2f} wall s per sim s -> lockstep / floor = {s.wall_per_sim / f:.2f} "
                      f"(floor simulator process CPU {f_cpu:.3f} ms per tick)")
                if args.pinned_floor:
                    fp, _ = floor_run(s.ticks, tmp, pinned=True)
                    pinned_floor.append(fp)
                    print(f"  the same with the nodes' pinned inputs: {fp:.2f} wall s per sim s -> lockstep / pinned floor = {s.wall_per_sim / fp:.2f}")
            tc = s.tick_compute
            pieces.append({"sim_work_p50_ms": tc["p50"] * 1e3, "load_average": os.getloadavg()[0], "sim_cpu_per_tick_ms": getattr(s, "cpu_per_tick_ms", None),
                           **{f"{name}_callback_p50_ms": st["callback_s"]["p50"] * 1e3 for name, st in res["controllers"].items()},
                           **{f"{name}_cpu_per_tick_ms": st.get("cpu_per_tick_ms") for name, st in res["controllers"].items()}})  # fmt: skip
            if getattr(s, "cpu_per_tick_ms", None) is not None:
                cpu = ", ".join(f"{n} {st['cpu_per_tick_ms']:.3f}" for n, st in res["controllers"].items() if st.get("cpu_per_tick_ms") is not None)
                print(f"  process CPU per tick (all threads; the work whatever the load): simulator {s.cpu_per_tick_ms:.3f}, {cpu} ms")
            print(f"  simulator work per tick (advance + measure + publish): p50 {ms(tc, 'p50')} / p90 {ms(tc, 'p90')} / p99 {ms(tc, 'p99')} ms")
            for name, st in res["controllers"].items():
                cb = st["callback_s"]
                print(f"  {name} callback per tick: p50 {ms(cb, 'p50')} / p90 {ms(cb, 'p90')} / p99 {ms(cb, 'p99')} ms (n = {cb['n']})")
        if pairs:
            a = np.array(pairs)
            ratios = a[:, 0] / a[:, 1]
            print(f"lockstep / floor: median {np.median(ratios):.2f} (runs: {', '.join(f'{x:.2f}' for x in ratios)}); "
                  f"lockstep median {np.median(a[:, 0]):.2f}, floor median {np.median(a[:, 1]):.2f} wall s per sim s")
            if args.json:
                from biped_core.provenance import run_meta

                def med(key):
                    vals = [p[key] for p in pieces if p[key] is not None]
                    return float(np.median(vals)) if vals else None

                with open(args.json, "w") as fh:
                    json.dump({**run_meta(command=" ".join(sys.argv)), "load_average": os.getloadavg(), "cores": os.cpu_count(), "steps": args.steps,
                               "lockstep_wall_per_sim": a[:, 0].tolist(), "floor_wall_per_sim": a[:, 1].tolist(),
                               "ratio": ratios.tolist(), "ratio_median": float(np.median(ratios)),
                               "lockstep_median": float(np.median(a[:, 0])), "floor_median": float(np.median(a[:, 1])), "runs": pieces,
                               "floor_sim_cpu_per_tick_ms": floor_cpu, "floor_sim_cpu_median_ms": float(np.median(floor_cpu)),
                               "pinned_floor_wall_per_sim": pinned_floor,
                               "ratio_to_pinned_floor": (a[:, 0] / np.array(pinned_floor)).tolist() if pinned_floor else [],
                               "median": {k: med(k) for k in pieces[0]}}, fh, indent=1)  # fmt: skip
        if args.lockstep_only:
            return
        print("\n== controller callback in-process (synthetic messages, no transport)")
        for name, cb in in_process_callback_times().items():
            print(f"  {name}: p50 {ms(cb, 'p50')} / p90 {ms(cb, 'p90')} / p99 {ms(cb, 'p99')} ms (n = {cb['n']})")
        print(f"\n== realtime, 3 processes, {1 / args.period:g} Hz (zero-order hold on the latest commands)")
        res = run_graph("realtime", args.period, tmp, steps=args.steps)
        s = res["summary"]
        print(f"{s.ticks} ticks ({s.status}), {s.wall_per_sim:.2f} wall s per sim s, late ticks (> 1 period behind): {s.late_ticks}")
        for sub, age in s.command_age_ms.items():
            if age.get("n"):
                print(
                    f"  {sub} command age: p50 {age['p50']:.2f} / p90 {age['p90']:.2f} / p99 {age['p99']:.2f} / "
                    f"max {age['max']:.2f} ms; {s.ticks_without_command[sub]} ticks without a command"
                )


if __name__ == "__main__":
    main()
